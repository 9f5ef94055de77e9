"""Waypoint file formats: CSV parsing into arrays (no geometry, no :class:`Track`).

Accepted layouts (see :meth:`mpc_gym.track.Track.from_csv`):

* a header ``x,y`` (the lake-track waypoint file), metres;
* the TUM racetrack-database header ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` (right and left
  widths, m);
* no header, 2 columns (x, y) or 4 columns (x, y, right width, left width).

Other header spellings of the width columns: see ``_WR_NAMES`` / ``_WL_NAMES``. Rows whose first
cell starts with ``#`` after the header are comments. Bad input raises a ``ValueError`` naming
the file and the row.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

__all__ = ["read_waypoint_csv"]

_X_NAMES = ("x", "x_m")
_Y_NAMES = ("y", "y_m")
_WR_NAMES = ("w_tr_right_m", "w_right", "width_right", "w_right_m")
_WL_NAMES = ("w_tr_left_m", "w_left", "width_left", "w_left_m")


def read_waypoint_csv(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Parse a waypoint CSV: ``(xy, width_right, width_left)``; widths ``None`` if absent."""
    if not path.is_file():
        raise ValueError(f"track file {str(path)!r} does not exist or is not a file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read track file {str(path)!r}: {exc}") from exc
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    if not rows:
        raise ValueError(f"track file {str(path)!r} is empty; expected 'x,y' waypoints")
    header: list[str] | None = None
    first = [c.strip() for c in rows[0]]
    try:
        [float(c) for c in first]
    except ValueError:
        header = [c.strip().lstrip("#").strip().lower() for c in rows[0]]
        rows = rows[1:]
    rows = [r for r in rows if not r[0].lstrip().startswith("#")]
    if header is None:
        ncol = len(first)
        if ncol not in (2, 4):
            raise ValueError(
                f"track file {str(path)!r} has no header and {ncol} columns; expected 2 (x, y) "
                "or 4 (x, y, right width, left width) columns, or a header naming them"
            )
        cols = {"x": 0, "y": 1}
        if ncol == 4:
            cols.update(wr=2, wl=3)
    else:
        cols = {}
        for key, names in (("x", _X_NAMES), ("y", _Y_NAMES), ("wr", _WR_NAMES), ("wl", _WL_NAMES)):
            for nm in names:
                if nm in header:
                    cols[key] = header.index(nm)
                    break
        if "x" not in cols or "y" not in cols:
            raise ValueError(
                f"track file {str(path)!r}: header {header} names no x/y columns; use 'x,y' or "
                "'# x_m,y_m,w_tr_right_m,w_tr_left_m'"
            )
        if ("wr" in cols) != ("wl" in cols):
            raise ValueError(f"track file {str(path)!r}: give both left and right widths or neither")
    need = max(cols.values()) + 1
    data = np.empty((len(rows), need))
    for k, r in enumerate(rows):
        if len(r) < need:
            raise ValueError(f"track file {str(path)!r}, data row {k + 1}: expected {need} columns, got {len(r)}")
        try:
            data[k] = [float(c) for c in r[:need]]
        except ValueError as exc:
            raise ValueError(f"track file {str(path)!r}, data row {k + 1}: not a number ({exc})") from exc
    if len(data) == 0:
        raise ValueError(f"track file {str(path)!r} has a header but no waypoints")
    xy = data[:, [cols["x"], cols["y"]]]
    if "wr" in cols:
        return xy, data[:, cols["wr"]], data[:, cols["wl"]]
    return xy, None, None
