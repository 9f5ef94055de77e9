"""The real circuits shipped in the package (``mpc_gym/data/tracks``), loaded by name.

==============================  ===============================================================
name                            file (package data), source
==============================  ===============================================================
``lake``                        ``udacity/lake_track_waypoints.csv``: the Udacity simulator's
                                lake track (70 waypoints, ~1.14 km, 10 m road)
``Austin`` ... ``YasMarina``    ``tumftm/<name>.csv``: the 20 circuits of the TUM
                                racetrack-database (LGPL-3.0), centre line and widths
==============================  ===============================================================

Names are matched case-insensitively (``"spielberg"`` is ``"Spielberg"``); :data:`SHIPPED_TRACKS`
spells them as the files do. A circuit loaded by name is exactly the :class:`Track` that
:meth:`Track.from_csv` gives for its file, name included: the name of a track is its file's stem
(``"Spielberg"``, and ``"lake_track_waypoints"`` for ``lake``), so results keep the labels they
had when the files were loaded by path. Attribution and licenses: ``data/tracks/README.md`` and
``data/tracks/tumftm/LICENSE`` in the package. The files are read with :mod:`importlib.resources`,
so they load from an installed wheel as from a checkout.
"""

from __future__ import annotations

import functools
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import PurePosixPath

from .spline import Track

__all__ = ["SHIPPED_TRACKS", "LAKE_TRACK", "shipped_track", "shipped_track_file", "shipped_track_name"]

LAKE_TRACK = "lake"
"""The name of the Udacity lake-track waypoints."""

_ROOT = "data/tracks"
"""Folder of the shipped circuits inside the ``mpc_gym`` package."""


def _data_dir() -> Traversable:
    return resources.files("mpc_gym").joinpath(_ROOT)


def _scan() -> dict[str, str]:
    """Shipped name -> file path relative to the data folder (POSIX), lake first, TUM sorted."""
    files = {LAKE_TRACK: "udacity/lake_track_waypoints.csv"}
    tum = sorted(e.name for e in _data_dir().joinpath("tumftm").iterdir() if e.name.endswith(".csv"))
    files.update((n.removesuffix(".csv"), f"tumftm/{n}") for n in tum)
    return files


_FILES: dict[str, str] = _scan()
_BY_LOWER: dict[str, str] = {n.lower(): n for n in _FILES}

SHIPPED_TRACKS: tuple[str, ...] = tuple(_FILES)
"""Names of the shipped circuits: ``"lake"``, then the 20 TUM circuits in alphabetical order."""


def _canonical(name: str) -> str:
    key = _BY_LOWER.get(str(name).lower())
    if key is None:
        raise ValueError(f"unknown shipped circuit {name!r}; choose one of {', '.join(SHIPPED_TRACKS)}")
    return key


def shipped_track_file(name: str) -> Traversable:
    """The package-data file of the shipped circuit ``name`` (case-insensitive)."""
    return _data_dir().joinpath(_FILES[_canonical(name)])


def shipped_track_name(name: str) -> str:
    """The name the :class:`Track` of shipped circuit ``name`` carries: its file's stem."""
    return PurePosixPath(_FILES[_canonical(name)]).stem


def shipped_track(name: str) -> Track:
    """The shipped circuit ``name`` (case-insensitive) as a :class:`Track`. Cached: tracks are immutable.

    Same as ``Track.from_csv(<its file>)``: default smoothing by spacing (the TUM surveys get
    6 m smoothing and a 10 m radius floor, the lake waypoints none), 10 m road where the file has
    no widths.
    """
    return _load(_canonical(name))


@functools.lru_cache(maxsize=None)
def _load(name: str) -> Track:
    with resources.as_file(_data_dir().joinpath(_FILES[name])) as path:
        return Track.from_csv(path)
