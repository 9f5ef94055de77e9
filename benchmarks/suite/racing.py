"""The report's racing table: best laps against both reference lines, and the track limits.

Beside the tracking figures (lap against cross-track error to the centre line), racing asks
another question: how fast does an agent lap while it keeps the whole car on the road? Per
(plant, delay, track, agent) cell of the main runs it gives

* the best lap (s, mean over the finished seeds, as :mod:`benchmarks.suite.scores` defines it)
  over the quasi-steady-state lap along the **centre line** (``reference_lap_time``) and along
  the car's **racing line** (``racing_reference_lap_time``, :func:`mpc_gym.racing_line`), as ratios
  (1.00 = the reference's time; a racing agent aims under 1 against the centre line, and near 1
  against the racing line);
* the **track-limit time** (s with part of the car body over an edge, ``edge_margin < 0``), summed
  over the seeds' runs, finished or not, and the **min edge margin** (m, the closest the body came
  to an edge; negative: over it), the worst seed's.

Only records the report reads are used; a run without the racing fields (an older results file,
an external controller) shows "-". Units: s, m.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from typing import Any

from .report import _fmt, _laps, markdown_table
from .scores import Cell, aggregate, order_agents

__all__ = ["RacingCell", "racing_cells", "racing_table", "racing_summary", "racing_section"]


def _num(value: Any) -> float | None:
    """``value`` as a finite float, else None (booleans are not numbers here)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        return None
    return float(value)


class RacingCell:
    """The racing figures of one (plant, delay, track, agent) cell (see the module docstring)."""

    def __init__(self, cell: Cell, runs: list[dict[str, Any]]) -> None:
        self.cell = cell
        ok = [r for r in runs if r.get("error") is None]
        racing = [v for r in runs if (v := _num(r.get("racing_reference_lap_time"))) is not None]
        self.racing_reference: float | None = racing[0] if racing else None
        """Quasi-steady-state lap along the racing line of the same car, s."""
        limits = [v for r in ok if (v := _num(r.get("track_limit_time"))) is not None]
        self.track_limit_time: float | None = sum(limits) if limits else None
        """Time over the track limits, summed over the seeds' runs, s."""
        margins = [v for r in ok if (v := _num(r.get("min_edge_margin"))) is not None]
        self.min_edge_margin: float | None = min(margins) if margins else None
        """The smallest edge margin of any seed, m."""

    @property
    def over_centre(self) -> float | None:
        """Best lap over the centre-line reference (ratio), None without a lap."""
        best, ref = self.cell.best_lap_time, self.cell.reference_lap_time
        return best / ref if best is not None and ref else None

    @property
    def over_racing(self) -> float | None:
        """Best lap over the racing-line reference (ratio), None without a lap."""
        best = self.cell.best_lap_time
        return best / self.racing_reference if best is not None and self.racing_reference else None

    @property
    def clean(self) -> bool:
        """Every seed finished without a moment over the track limits."""
        return self.cell.finished and self.track_limit_time == 0.0


def racing_cells(runs: list[dict[str, Any]]) -> dict[tuple, RacingCell]:
    """:class:`RacingCell` keyed by ``(plant, delay, track, agent)`` for ``runs`` (the main runs)."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        groups[(r["plant"], float(r["delay"]), r["track"], r["agent"])].append(r)
    cells = aggregate(runs)
    return {key: RacingCell(cells[key], rs) for key, rs in groups.items()}


def racing_table(cells: dict[tuple, RacingCell], plant: str, delay: float, agents: list[str],
                 tracks: list[str]) -> str | None:
    """One row per track and agent: best lap, its ratio to both references, track-limit time, min
    edge margin, laps; None when no run carries the racing fields."""
    rows = []
    for t in tracks:
        for a in agents:
            c = cells.get((plant, delay, t, a))
            if c is None:
                continue
            rows.append([t, a, _fmt(c.cell.best_lap_time, 2), _fmt(c.over_centre, 3), _fmt(c.over_racing, 3),
                         _fmt(c.track_limit_time, 1), _fmt(c.min_edge_margin, 2), _laps(c.cell)])
    if not rows or all(c.track_limit_time is None and c.racing_reference is None for c in cells.values()):
        return None
    header = ["track", "agent", "best lap (s)", "/ centre ref", "/ racing ref", "track-limit time (s)",
              "min edge margin (m)", "laps"]
    return markdown_table(header, rows, "llrrrrrr")


def racing_summary(cells: dict[tuple, RacingCell], plant: str, delay: float, agents: list[str],
                   tracks: list[str]) -> str:
    """Per agent: the median ratios to both references over the tracks it lapped, and on how many
    tracks it drove every lap clean (no time over the limits)."""
    rows = []
    for a in agents:
        mine = [c for t in tracks if (c := cells.get((plant, delay, t, a))) is not None]
        if not mine:
            continue
        centre = [c.over_centre for c in mine if c.over_centre is not None]
        racing = [c.over_racing for c in mine if c.over_racing is not None]
        limits = [c.track_limit_time for c in mine if c.track_limit_time is not None]
        rows.append([a, _fmt(statistics.median(centre) if centre else None, 3),
                     _fmt(statistics.median(racing) if racing else None, 3),
                     f"{sum(c.clean for c in mine)}/{len(mine)}", _fmt(sum(limits) if limits else None, 1)])
    return markdown_table(["agent", "median / centre ref", "median / racing ref", "clean tracks",
                           "track-limit time, all tracks (s)"], rows, "lrrrr")


def racing_section(runs: list[dict[str, Any]], plant: str, delay: float) -> list[str]:
    """The report lines of the racing table for one plant and delay (empty without racing fields)."""
    main = [r for r in runs if r.get("kind", "main") == "main" and r["plant"] == plant
            and float(r["delay"]) == float(delay)]
    cells = racing_cells(main)
    agents = order_agents(r["agent"] for r in main)
    tracks = list(dict.fromkeys(r["track"] for r in main))
    table = racing_table(cells, plant, delay, agents, tracks)
    if table is None:
        return []
    return ["", "Racing: best lap over the quasi-steady-state lap along the centre line and along the car's "
            "racing line (`mpc_gym.racing_line`; ratios, 1.000 = the reference), time with part of the car over "
            "the track edges (summed over the seeds' runs) and the closest the body came to an edge (negative: "
            "over it). A track is **clean** when every lap was driven without a moment over the limits.", "",
            racing_summary(cells, plant, delay, agents, tracks), "",
            "<details><summary>Racing figures per track and agent</summary>", "", table, "", "</details>"]
