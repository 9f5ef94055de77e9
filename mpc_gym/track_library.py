"""Where tracks come from: built-in designs, shipped circuits, procedural tracks, highway-env, CSV files.

:func:`make_track` turns any track spec the environment accepts into a :class:`Track`, and
:func:`list_tracks` lists every name it accepts:

===========================  =========================================================
spec                         track
===========================  =========================================================
a :class:`Track`             returned as is
a built-in name              :func:`builtin_track` (table below)
a shipped circuit's name     :func:`~mpc_gym.track.shipped.shipped_track`: ``"lake"``
                             (the Udacity lake track) and the 20 TUM circuits
                             (``"Spielberg"``, ``"BrandsHatch"``, ...), package data
``"random:<seed>"``          :func:`procedural_track` (deterministic per integer seed)
``"hairpin:<seed>"``         :func:`procedural_track` with ``hairpin=True``: a long
                             straight into a tight hairpin (R 9-14 m) in every loop
``"racetrack-v0"``,          :func:`highway_env_track`: highway-env's racetracks,
``"racetrack-large-v0"``,    converted at run time from highway-env's own road network
``"racetrack-oval-v0"``
a path to a ``.csv`` file    :meth:`Track.from_csv` (``make_track(path, close=True)``
                             joins the ends of an open path)
===========================  =========================================================

Built-in tracks (designed here from straights and arcs joined by clothoid-like transitions;
lengths are those of the built centre line, tests check them to 1 m):

============  ========  =====  ======  =======================================================
name          length    width  min R   character
============  ========  =====  ======  =======================================================
``lakeside``  1121.8 m  9 m    19.6 m  the environment's default: a lakeside road course the
                                       size of the classic 1.1 km lake track; a long fast
                                       left onto a straight along the water, a gentle bend,
                                       a tight left onto the back straight, then esses
                                       round the bay (a tight right and a tight left)
``oval``      1428.3 m  12 m   98.6 m  fast oval: two 400 m straights, 100 m radius ends
``technical`` 1468.7 m  10 m   13.8 m  stop and go: a 14 m hairpin, a 16 m chicane, S-bends,
                                       right-angle corners and a 260 m main straight
``sweeper``   1962.8 m  11 m   78.1 m  flowing high-speed sweepers in both directions, few
                                       straights: grip-limited at 28-45 m/s
``kidney``    1088.6 m  10 m   44.3 m  kidney bean: a long left-hand loop with one concave
                                       right-hander on the inside
``circle``    314.2 m   10 m   50.0 m  radius 50 m circle, counter-clockwise (analytic tests)
============  ========  =====  ======  =======================================================

The exact figures are in :data:`BUILTIN_LENGTHS` (m).

Names (built-in and shipped) are matched case-insensitively and before file paths: ``"Oval"`` is
``"oval"``, ``"spielberg"`` is ``"Spielberg"``. :func:`track_name` tells the name a spec's track
will carry (results and plots use it) without building the track.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .track import Track
from .track.shipped import SHIPPED_TRACKS, shipped_track, shipped_track_name

__all__ = [
    "BUILTIN_TRACKS",
    "BUILTIN_LENGTHS",
    "HIGHWAY_ENV_TRACKS",
    "HIGHWAY_ENV_LENGTHS",
    "builtin_track",
    "procedural_track",
    "highway_env_track",
    "make_track",
    "list_tracks",
    "track_name",
    "segments_to_xy",
]

# Segment design language -----------------------------------------------------------------------
# ("S", length_m | None) straight (None: solved so that the loop closes; exactly two of these,
# not parallel, or none for a design that closes by symmetry), ("L", radius_m, degrees) left arc,
# ("R", radius_m, degrees) right arc. Headings sum to +360 degrees (counter-clockwise loop).
Segment = tuple


def _turn_profile(segments: Sequence[Segment], free: Sequence[float],
                  h: float) -> tuple[np.ndarray, np.ndarray]:
    """Step lengths (m, about ``h`` each) and heading increments (rad) along the designed loop."""
    steps, turns = [], []
    k_free = 0
    for seg in segments:
        if seg[0] == "S":
            if seg[1] is None:
                length = float(free[k_free])
                k_free += 1
            else:
                length = float(seg[1])
            angle = 0.0
        else:
            radius, deg = seg[1], seg[2]
            length = radius * math.radians(deg)
            angle = (1.0 if seg[0] == "L" else -1.0) * math.radians(deg)
        if length <= 0.0:
            raise ValueError(f"track design needs a non-positive straight ({length:.1f} m): redesign it")
        count = max(1, int(math.ceil(length / h)))
        steps.append(np.full(count, length / count))  # exact lengths keep the closure smooth
        turns.append(np.full(count, angle / count))
    return np.concatenate(steps), np.concatenate(turns)


def _integrate(steps: np.ndarray, turns: np.ndarray, blend: float) -> np.ndarray:
    """Positions of the loop, heading increments smoothed over ``blend`` m (clothoid ramps)."""
    w = max(1, int(round(blend / float(np.mean(steps)))))
    if w > 1:  # periodic moving average: a step in curvature becomes a linear ramp
        ext = np.concatenate([turns[-w:], turns, turns[:w]])
        c = np.cumsum(np.concatenate([[0.0], ext]))
        lo = w - w // 2
        turns = (c[lo + w:lo + w + len(turns)] - c[lo:lo + len(turns)]) / w
    theta = np.concatenate([[0.0], np.cumsum(turns)])
    mid = 0.5 * (theta[1:] + theta[:-1])
    d = steps[:, None] * np.column_stack([np.cos(mid), np.sin(mid)])
    return np.vstack([[0.0, 0.0], np.cumsum(d, axis=0)])


def segments_to_xy(segments: Sequence[Segment], *, h: float = 0.5, blend: float = 12.0,
                   sample: float = 2.0) -> np.ndarray:
    """Waypoints (every ~``sample`` m, closing point not repeated) of a straights-and-arcs design.

    Curvature steps are smoothed over ``blend`` m, so straights meet arcs through clothoid-like
    ramps. The two free straights (``("S", None)``) are solved so that the loop closes.
    """
    turn = sum((1 if s[0] == "L" else -1) * s[2] for s in segments if s[0] != "S")
    if abs(turn - 360.0) > 1e-9:
        raise ValueError(f"a counter-clockwise design must turn +360 degrees in total, got {turn}")
    n_free = sum(1 for s in segments if s[0] == "S" and s[1] is None)
    free = np.zeros(n_free)
    if n_free not in (0, 2):
        raise ValueError("a design has either two free straights or none")
    if n_free == 2:
        # Each free straight translates everything after it along its heading: the closure
        # error is (nearly) linear in the two lengths, with those headings as the Jacobian.
        heading, dirs = 0.0, []
        for s in segments:
            if s[0] == "S" and s[1] is None:
                dirs.append((math.cos(heading), math.sin(heading)))
            elif s[0] != "S":
                heading += (1 if s[0] == "L" else -1) * math.radians(s[2])
        jac = np.array(dirs).T
        free = np.full(2, 50.0)
        for _ in range(6):
            xy = _integrate(*_turn_profile(segments, free, h), blend)
            err = xy[-1] - xy[0]
            if np.hypot(*err) < 1e-9:
                break
            free = free - np.linalg.solve(jac, err)
    xy = _integrate(*_turn_profile(segments, free, h), blend)
    if np.hypot(*(xy[-1] - xy[0])) > 1e-3:
        raise ValueError("track design does not close; make it symmetric or give two free straights")
    step = max(1, int(round(sample / h)))
    return xy[:-1:step]


_DESIGNS: dict[str, tuple[list[Segment], float]] = {
    # Fast oval: 400 m straights, 100 m radius ends (closes by symmetry).
    "oval": ([("S", 400.0), ("L", 100.0, 180.0), ("S", 400.0), ("L", 100.0, 180.0)], 6.0),
    "lakeside": ([
        ("S", None),            # start/finish straight along the shore
        ("L", 150.0, 60.0),     # long fast left
        ("L", 35.0, 70.0),
        ("S", 165.0),
        ("L", 250.0, 40.0),     # gentle bend along the water
        ("L", 30.0, 80.0),
        ("S", None),            # back straight
        ("L", 60.0, 50.0),
        ("R", 25.0, 70.0),      # the esses round the bay: a tight right...
        ("L", 20.0, 110.0),     # ...and a tight left
        ("L", 150.0, 20.0),
    ], 4.5),
    "technical": ([
        ("S", None),            # main straight
        ("L", 30.0, 90.0),
        ("S", 100.0),
        ("R", 30.0, 90.0),
        ("S", 80.0),
        ("L", 14.0, 180.0),     # hairpin
        ("S", 120.0),
        ("R", 16.0, 60.0),      # chicane
        ("L", 16.0, 120.0),
        ("R", 16.0, 60.0),
        ("S", 60.0),
        ("R", 35.0, 90.0),
        ("S", 60.0),
        ("L", 40.0, 90.0),
        ("S", 100.0),
        ("L", 30.0, 90.0),
        ("S", None),
        ("L", 40.0, 90.0),
    ], 5.0),
    "sweeper": ([
        ("S", None),
        ("L", 140.0, 60.0),
        ("R", 190.0, 30.0),
        ("L", 95.0, 100.0),
        ("S", 160.0),
        ("R", 130.0, 50.0),
        ("L", 80.0, 110.0),
        ("L", 240.0, 30.0),
        ("S", None),
        ("L", 110.0, 90.0),
        ("R", 160.0, 30.0),
        ("L", 130.0, 80.0),
    ], 5.5),
    "kidney": ([
        ("S", None),
        ("L", 60.0, 100.0),
        ("S", 60.0),
        ("L", 45.0, 80.0),
        ("R", 70.0, 100.0),     # the concave right-hander
        ("L", 45.0, 80.0),
        ("S", 60.0),
        ("L", 60.0, 100.0),
        ("S", None),
        ("L", 70.0, 100.0),
    ], 5.0),
}
"""Built-in designs: name -> (segments, half width m)."""


def _circle() -> Track:
    theta = np.linspace(0.0, 2.0 * np.pi, 256, endpoint=False)
    return Track(np.column_stack([50.0 * np.cos(theta), 50.0 * np.sin(theta)]), 5.0, 5.0, name="circle")


BUILTIN_TRACKS: tuple[str, ...] = ("lakeside", "oval", "technical", "sweeper", "kidney", "circle")
"""Names of the built-in tracks; ``"lakeside"`` is the environment's default."""

BUILTIN_LENGTHS: dict[str, float] = {
    "lakeside": 1121.8,
    "oval": 1428.3,
    "technical": 1468.7,
    "sweeper": 1962.8,
    "kidney": 1088.6,
    "circle": 314.2,
}
"""Documented centre-line length of each built-in track, m (the tests hold them to 1 m)."""


@functools.lru_cache(maxsize=None)
def builtin_track(name: str) -> Track:
    """The built-in track ``name`` (see the module table). Cached: tracks are immutable."""
    if name == "circle":
        return _circle()
    if name not in _DESIGNS:
        raise ValueError(f"unknown built-in track {name!r}; choose one of {', '.join(BUILTIN_TRACKS)}")
    segments, half_width = _DESIGNS[name]
    return Track(segments_to_xy(segments), half_width, half_width, name=name)


# Procedural tracks -----------------------------------------------------------------------------
HAIRPIN_RADIUS = (9.0, 14.0)
"""Range of a hairpin track's hairpin radius, m (the shipped circuits' tightest corners: 9.6-14 m)."""
HAIRPIN_APPROACH = (300.0, 900.0)
"""Range of the straight before a hairpin track's hairpin, m."""


def procedural_track(seed: int, hairpin: bool = False) -> Track:
    """A random closed track, deterministic per ``seed``: 0.8-2.5 km, 8-12 m wide, R >= 15 m.

    ``hairpin=True`` (the ``"hairpin:<seed>"`` spec, its own family of seeds) turns the design's
    sharpest left corner into a hairpin of radius :data:`HAIRPIN_RADIUS` after a straight of
    :data:`HAIRPIN_APPROACH` (up to 3.5 km then): the braking from speed into a tight corner that
    real circuits have and the plain designs rarely do.

    Drawn in the same straights-and-arcs language as the built-ins: 5-10 corners (mostly left,
    some right; radii log-uniform 15-150 m; angles scaled so the loop turns +360 degrees),
    random straights between them, two of them solved so that the loop closes. A candidate
    whose closing straights come out negative, whose length is out of range, or whose
    centre line comes within a road width plus 6 m of a distant part of itself (which also
    excludes crossings) is redrawn from the same generator, so the track depends on ``seed``
    only. About 10 ms to build (median; rarely over 50 ms).
    """
    salt = 0x6D7068 if hairpin else 0x6D7063
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), salt]))
    longest = 3500.0 if hairpin else 2500.0
    for _ in range(500):
        width = float(rng.uniform(8.0, 12.0))
        segments = _random_design(rng)
        if segments is None:
            continue
        if hairpin:
            segments = _with_hairpin(segments, rng)
            if segments is None:
                continue
        try:
            xy = segments_to_xy(segments, sample=2.0)
        except ValueError:
            continue
        length = float(np.sum(np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T)))
        if not 800.0 <= length <= longest or not _loop_is_clear(xy, width + 6.0):
            continue
        return Track(xy, 0.5 * width, 0.5 * width, name=f"{'hairpin' if hairpin else 'random'}:{seed}")
    raise RuntimeError(f"no valid procedural track found for seed {seed}")  # not seen in practice


def _random_design(rng: np.random.Generator) -> list[Segment] | None:
    """A random segment list turning +360 degrees with two non-parallel free straights."""
    n = int(rng.integers(5, 11))
    left = rng.random(n) < 0.7
    if not left.any():
        return None
    angles = np.where(left, rng.uniform(30.0, 150.0, n), rng.uniform(20.0, 90.0, n))
    total_right = float(angles[~left].sum())
    angles[left] *= (360.0 + total_right) / float(angles[left].sum())
    if angles[left].max() > 200.0:
        return None
    radii = np.exp(rng.uniform(math.log(16.0), math.log(150.0), n))
    straights = np.where(rng.random(n) < 0.7, rng.uniform(20.0, 250.0, n), 0.0)
    # Headings of the straight after each corner; pick two well apart in direction as free.
    signed = np.where(left, angles, -angles)
    headings = np.radians(np.cumsum(signed))
    i, j = sorted(rng.choice(n, size=2, replace=False).tolist())
    if abs(math.sin(headings[j] - headings[i])) < 0.5:
        return None
    segments: list[Segment] = []
    for k in range(n):
        segments.append(("L" if left[k] else "R", float(radii[k]), float(angles[k])))
        if k in (i, j):
            segments.append(("S", None))
        elif straights[k] > 0.0:
            segments.append(("S", float(straights[k])))
    # Rotate so the lap starts on a straight: the start line should not sit in a corner.
    first = next(k for k, s in enumerate(segments) if s[0] == "S")
    return segments[first:] + segments[:first]


def _with_hairpin(segments: list[Segment], rng: np.random.Generator) -> list[Segment] | None:
    """``segments`` with its sharpest left corner (>= 120 degrees) made a hairpin after a long straight
    (:data:`HAIRPIN_RADIUS`, :data:`HAIRPIN_APPROACH`); None when it has no such corner or the straight
    before it is one the loop's closure solves."""
    corners = [k for k, seg in enumerate(segments) if seg[0] == "L" and seg[2] >= 120.0]
    if not corners:
        return None
    k = max(corners, key=lambda c: segments[c][2])
    out = list(segments)
    out[k] = ("L", float(rng.uniform(*HAIRPIN_RADIUS)), segments[k][2])
    before = out[k - 1]
    approach = ("S", float(rng.uniform(*HAIRPIN_APPROACH)))
    if before[0] == "S":
        if before[1] is None:  # a free straight: its length closes the loop
            return None
        out[k - 1] = approach
    else:
        out.insert(k, approach)
    return out


def _loop_is_clear(xy: np.ndarray, gap: float) -> bool:
    """Whether points of the closed polyline farther apart along it than ``3 gap`` are >= gap apart."""
    from scipy.spatial import cKDTree

    seg = np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    length = float(seg.sum())
    pairs = cKDTree(xy).query_pairs(gap, output_type="ndarray")
    if len(pairs) == 0:
        return True
    sep = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]])
    sep = np.minimum(sep, length - sep)
    return not bool(np.any(sep > 3.0 * gap))


# highway-env ------------------------------------------------------------------------------------
HIGHWAY_ENV_TRACKS: tuple[str, ...] = ("racetrack-v0", "racetrack-large-v0", "racetrack-oval-v0")
"""highway-env racetrack ids that :func:`highway_env_track` converts."""

HIGHWAY_ENV_LENGTHS: dict[str, float] = {
    "racetrack-v0": 360.6,        # 2 lanes of 5 m: 10 m wide
    "racetrack-large-v0": 580.4,  # 3 lanes: 15 m wide
    "racetrack-oval-v0": 411.2,   # 3 lanes: 15 m wide
}
"""Centre-line lengths (m) of the converted highway-env racetracks (highway-env 1.12)."""


@functools.lru_cache(maxsize=None)
def highway_env_track(env_id: str) -> Track:
    """highway-env's racetrack ``env_id`` as a :class:`Track`, built from its road network.

    The environment is instantiated (no rendering) and its lanes walked edge by edge in
    network order. The centre line is midway between the innermost and outermost lane
    centres (sampled at the same fraction of each lane's length), the width on either side is
    half the lanes' total width. highway-env draws with y pointing down; y is flipped here so
    the track looks the same in the project's y-up frame (and still runs counter-clockwise
    where highway-env's runs clockwise on screen). Its lane pieces overlap or miss each other
    by up to about a metre at the joins, so a light smoothing (3 m filter length) is applied.
    """
    if env_id not in HIGHWAY_ENV_TRACKS:
        raise ValueError(f"unknown highway-env track {env_id!r}; choose one of {', '.join(HIGHWAY_ENV_TRACKS)}")
    import warnings

    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the racetrack environments)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(env_id)
        env.reset(seed=0)
    try:
        network = env.unwrapped.road.network
        edges = _walk_loop(network.graph)
        points, half_widths = [], []
        for a, b in edges:
            lanes = network.graph[a][b]
            inner, outer = lanes[0], lanes[-1]
            total = sum(float(lane.width) for lane in lanes)
            count = max(2, int(math.ceil(max(inner.length, outer.length) / 2.0)))
            for f in (np.arange(count) + 0.5) / count:  # skip the ends: pieces overlap there
                p0 = np.asarray(inner.position(f * inner.length, 0.0))
                p1 = np.asarray(outer.position(f * outer.length, 0.0))
                points.append(0.5 * (p0 + p1))
                half_widths.append(0.5 * total)
    finally:
        env.close()
    xy = np.array(points) * np.array([1.0, -1.0])
    w = np.array(half_widths)
    # Orient counter-clockwise (positive signed area) like the built-ins.
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    if area < 0.0:
        xy, w = xy[::-1], w[::-1]
    return Track(xy, w, w, name=env_id, smoothing=3.0)


def _walk_loop(graph: dict) -> list[tuple[str, str]]:
    """The edges of a road network that forms one loop, in driving order from its first node."""
    start = next(iter(graph))
    edges, node, seen = [], start, set()
    while True:
        nxt = next(iter(graph[node]))
        edges.append((node, nxt))
        seen.add(node)
        node = nxt
        if node == start:
            return edges
        if node in seen or node not in graph:
            raise ValueError("highway-env road network is not a single loop")


# Dispatch -----------------------------------------------------------------------------------
def list_tracks() -> list[str]:
    """Every track name ``make_track`` / ``gym.make(..., track=...)`` accepts, as they are spelled.

    The built-ins (:data:`BUILTIN_TRACKS`, ``"lakeside"`` first), then the circuits shipped in the
    package (:data:`~mpc_gym.track.shipped.SHIPPED_TRACKS`: ``"lake"``, the Udacity lake track,
    and the 20 TUM circuits). Names match case-insensitively. Not listed but accepted too:
    ``"random:<seed>"`` (a procedural track per non-negative integer seed), the highway-env
    racetrack ids (:data:`HIGHWAY_ENV_TRACKS`), a path to a CSV file, or a :class:`Track`.
    """
    return [*BUILTIN_TRACKS, *SHIPPED_TRACKS]


_NAMES: dict[str, str] = {name.lower(): name for name in list_tracks()}
"""Lower-cased name -> name, for the case-insensitive lookup (the tests check no two collide)."""


def _is_csv_path(text: str) -> bool:
    return text.lower().endswith(".csv") or Path(text).is_file()


def track_name(spec: Track | str | os.PathLike[str]) -> str:
    """The name of the track ``make_track(spec)`` gives, without building it.

    A built-in's name, a shipped circuit's file stem (``"Spielberg"``; ``"lake"`` gives
    ``"lake_track_waypoints"``), a CSV path's file stem, a :class:`Track`'s name, otherwise the
    spec itself (``"random:7"``, ``"racetrack-v0"``).
    """
    if isinstance(spec, Track):
        return spec.name
    if isinstance(spec, os.PathLike):
        return Path(spec).stem
    text = str(spec)
    name = _NAMES.get(text.lower())
    if name is not None:
        return name if name in BUILTIN_TRACKS else shipped_track_name(name)
    return Path(text).stem if _is_csv_path(text) else text


def make_track(spec: Track | str | os.PathLike[str], *, close: bool = False) -> Track:
    """Turn a track spec (see the module table and :func:`list_tracks`) into a :class:`Track`.

    ``close=True`` joins the ends of a CSV file whose path is open (see :meth:`Track.from_csv`);
    it applies to CSV paths only (the other specs are closed loops by construction).
    """
    if not isinstance(close, (bool, np.bool_)):
        raise ValueError(f"close must be True or False, got {close!r}")
    if isinstance(spec, os.PathLike):
        return Track.from_csv(spec, close=bool(close))
    if isinstance(spec, str) and spec.lower() not in _NAMES and spec not in HIGHWAY_ENV_TRACKS \
            and not spec.startswith(("random:", "hairpin:")) and _is_csv_path(spec):
        return Track.from_csv(spec, close=bool(close))
    if close:
        raise ValueError(f"close=True applies to CSV files only, not to {spec!r}: built-in, shipped, "
                         "procedural and highway-env tracks are closed loops already")
    if isinstance(spec, Track):
        return spec
    if isinstance(spec, str):
        name = _NAMES.get(spec.lower())
        if name in BUILTIN_TRACKS:
            return builtin_track(name)
        if name is not None:
            return shipped_track(name)
        if spec in HIGHWAY_ENV_TRACKS:
            return highway_env_track(spec)
        if spec.startswith(("random:", "hairpin:")):
            family, tail = spec.split(":", 1)
            try:
                seed = int(tail)
            except ValueError:
                seed = -1
            if seed < 0:
                raise ValueError(f"procedural track spec {spec!r} needs a non-negative integer seed, e.g. "
                                 f"'{family}:42'")
            return procedural_track(seed, hairpin=family == "hairpin")
    raise ValueError(
        f"unknown track {spec!r}; valid choices: a Track, a built-in name ({', '.join(BUILTIN_TRACKS)}), "
        f"a shipped circuit ({', '.join(SHIPPED_TRACKS)}), "
        f"'random:<seed>', 'hairpin:<seed>', a highway-env racetrack ({', '.join(HIGHWAY_ENV_TRACKS)}), or a path to a CSV file"
    )
