"""Waypoint file formats: CSV parsing into arrays (no geometry, no :class:`Track`).

Accepted layouts (see :meth:`mpc_gym.track.Track.from_csv`):

* a header ``x,y`` (the lake-track waypoint file), metres;
* the TUM racetrack-database header ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` (right and left
  widths, m);
* no header, 2 columns (x, y) or 4 columns (x, y, right width, left width).

Cells are separated by commas; a file separated by semicolons or tabs is refused with a hint
to save it comma-separated. Other header spellings of the width columns: see ``_WR_NAMES`` /
``_WL_NAMES``. Rows whose first cell starts with ``#`` after the header are comments, blank
lines are skipped. Bad input raises a ``ValueError`` naming the file and the line, counted as
an editor counts them (from 1, header, comments and blank lines included).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["read_waypoint_csv", "read_waypoint_table", "WaypointTable"]

_X_NAMES = ("x", "x_m")
_Y_NAMES = ("y", "y_m")
_WR_NAMES = ("w_tr_right_m", "w_right", "width_right", "w_right_m")
_WL_NAMES = ("w_tr_left_m", "w_left", "width_left", "w_left_m")
_OTHER_DELIMITERS = {";": "semicolon", "\t": "tab"}


@dataclass(frozen=True)
class WaypointTable:
    """The data rows of a waypoint file: points (m), widths (m, or None) and where each row is."""

    xy: np.ndarray
    """Waypoints ``(N, 2)``, m."""
    width_right: np.ndarray | None
    """Right widths ``(N,)``, m, or None when the file has none."""
    width_left: np.ndarray | None
    """Left widths ``(N,)``, m, or None when the file has none."""
    lines: np.ndarray
    """The file line of each row ``(N,)``, counted from 1 as an editor does."""


def _delimiter_hint(line: str) -> str:
    """A hint when ``line`` looks separated by something other than commas ("" otherwise)."""
    for sep, word in _OTHER_DELIMITERS.items():
        if sep in line:
            return (f"; the file looks {word}-separated ({sep!r} between the cells): save it comma-separated "
                    "(e.g. 'x,y' then '12.5,-3.0'), with '.' as the decimal point")
    return ""


def read_waypoint_table(path: Path) -> WaypointTable:
    """Parse a waypoint CSV into a :class:`WaypointTable`; ValueError naming the file and line."""
    where = f"track file {str(path)!r}"
    if not path.is_file():
        raise ValueError(f"{where} does not exist or is not a file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read {where}: {exc}") from exc
    reader = csv.reader(text.splitlines())
    rows: list[tuple[int, list[str]]] = []
    for r in reader:
        if r and any(c.strip() for c in r):
            rows.append((reader.line_num, r))
    if not rows:
        raise ValueError(f"{where} is empty; expected 'x,y' waypoints")
    first_line, first = rows[0][0], [c.strip() for c in rows[0][1]]
    hint = _delimiter_hint(",".join(rows[0][1]))
    header: list[str] | None = None
    try:
        [float(c) for c in first]
    except ValueError:
        header = [c.strip().lstrip("#").strip().lower() for c in rows[0][1]]
        rows = rows[1:]
    rows = [(k, r) for k, r in rows if not r[0].lstrip().startswith("#")]
    if header is None:
        ncol = len(first)
        if ncol not in (2, 4):
            raise ValueError(
                f"{where}, line {first_line}: no header and {ncol} columns; expected 2 (x, y) "
                f"or 4 (x, y, right width, left width) columns, or a header naming them{hint}"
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
                f"{where}, line {first_line}: header {header} names no x/y columns; use 'x,y' or "
                f"'# x_m,y_m,w_tr_right_m,w_tr_left_m'{hint}"
            )
        if ("wr" in cols) != ("wl" in cols):
            raise ValueError(f"{where}, line {first_line}: give both left and right widths or neither")
    need = max(cols.values()) + 1
    data = np.empty((len(rows), need))
    for k, (line, r) in enumerate(rows):
        if len(r) < need:
            raise ValueError(f"{where}, line {line}: expected {need} columns, got {len(r)}"
                             f"{_delimiter_hint(','.join(r))}")
        try:
            data[k] = [float(c) for c in r[:need]]
        except ValueError as exc:
            raise ValueError(f"{where}, line {line}: not a number ({exc}){_delimiter_hint(','.join(r))}") from exc
    if len(data) == 0:
        raise ValueError(f"{where} has a header but no waypoints")
    xy = data[:, [cols["x"], cols["y"]]]
    lines = np.array([line for line, _ in rows], dtype=np.int64)
    if "wr" in cols:
        return WaypointTable(xy, data[:, cols["wr"]], data[:, cols["wl"]], lines)
    return WaypointTable(xy, None, None, lines)


def read_waypoint_csv(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Parse a waypoint CSV: ``(xy, width_right, width_left)``; widths ``None`` if absent.

    The arrays of :func:`read_waypoint_table`, without the line numbers.
    """
    table = read_waypoint_table(path)
    return table.xy, table.width_right, table.width_left
