"""Where the car has driven, and the least grip it found there: a map of the road kept by an agent.

The grip of the road is only observable where the tyres work near their limit (in corners), and
then only once the car is already there: an agent that meets a low-grip stretch (a puddle) at the
pace of dry road finds out at turn-in, too late. :class:`GripMap` lets a planner tell road it has
driven from road it has not. It divides the plane into square cells of ``cell`` m, and records
for each cell the car has passed through (its position and the 3 x 3 block of cells around it)
when it first did and the lowest grip scale (a factor on the nominal car's grip, as
:attr:`agents.adaptation.ModelGripEstimator.scale`) the agent's estimate held while it was there.

:meth:`GripMap.scale_at` answers, for points of the road ahead (world frame, m): on road driven at
least ``memory`` s ago (the previous lap), the lower of the current estimate and the least
recorded there; on road not yet driven, the lower of the current estimate and ``prior`` (the
grip a cautious driver assumes on unknown road). Keyed by world position, the map needs no lap
count or arc length: it works from the pose and waypoints the observation carries.

With ``explore``, known road is not trusted at once either: the grip planned with on a cell rises
from ``prior`` by ``explore`` per earlier visit (``prior + explore * visits``, at most 1), as a
driver raises the pace lap by lap. The reason is the estimate's blind spot: grip is observable only
where the tyres work near their limit, so a lap driven at the prior's pace on a wet road shows
nothing, and the estimate stays at the nominal grip; without the ramp the next lap would be
planned at full grip on road that has less. With the ramp each lap asks a little more of the
tyres, and the estimate sees the limit when the road has one (and keeps it in the map).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["GripMap"]


class GripMap:
    """The road driven and the least grip scale estimated on it, in square cells of the plane.

    ``prior`` in (0, 1]: the grip scale assumed on road not yet driven (1: none assumed lower);
    ``cell`` m: the side of a cell; ``memory`` s: how long ago a cell must have been first driven
    for it to count as known road (shorter would let the cells the car is in and just ahead of it
    count as known on the first lap), and the gap between two records of a cell that makes the
    second a new visit; ``explore`` >= 0 (or None: no ramp, known road at the least grip found):
    the rise of the grip planned with per earlier visit of a cell.
    """

    def __init__(self, prior: float = 1.0, cell: float = 5.0, memory: float = 10.0,
                 explore: float | None = None) -> None:
        if explore is not None and not (isinstance(explore, (int, float)) and math.isfinite(explore) and explore >= 0):
            raise ValueError(f"GripMap.explore must be a finite number >= 0 or None, got {explore!r}")
        self.explore = None if explore is None else float(explore)
        for name, value in (("prior", prior), ("cell", cell), ("memory", memory)):
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"GripMap.{name} must be a finite number, got {value!r}")
        if not 0.0 < prior <= 1.0:
            raise ValueError(f"GripMap.prior must be a grip scale in (0, 1], got {prior!r}")
        if cell <= 0.0 or memory < 0.0:
            raise ValueError(f"GripMap.cell must be > 0 m and memory >= 0 s, got {cell!r} and {memory!r}")
        self.prior, self.cell, self.memory = float(prior), float(cell), float(memory)
        self.reset()

    def reset(self) -> None:
        """Forget the road (a new episode)."""
        self._least: dict[tuple[int, int], float] = {}  # cell -> least grip scale recorded there
        self._seen: dict[tuple[int, int], float] = {}  # cell -> time last recorded, s
        self._start: dict[tuple[int, int], float] = {}  # cell -> time its latest visit began, s
        self._visits: dict[tuple[int, int], int] = {}  # cell -> visits, the latest included

    def __len__(self) -> int:
        """Cells driven."""
        return len(self._seen)

    def _key(self, x: float, y: float) -> tuple[int, int]:
        return (math.floor(x / self.cell), math.floor(y / self.cell))

    def record(self, x: float, y: float, scale: float, time: float) -> None:
        """The car is at ``(x, y)`` (world, m) at ``time`` (s) with the grip estimate ``scale``:
        mark its cell and the eight around it driven, and keep the lowest ``scale`` seen in each.
        A record more than ``memory`` s after a cell's last one begins a new visit of it."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(scale)):
            return
        i0, j0 = self._key(x, y)
        for i in (i0 - 1, i0, i0 + 1):
            for j in (j0 - 1, j0, j0 + 1):
                key = (i, j)
                self._least[key] = min(self._least.get(key, scale), scale)
                last = self._seen.get(key)
                if last is None or time - last >= self.memory:
                    self._visits[key] = self._visits.get(key, 0) + 1
                    self._start[key] = time
                self._seen[key] = time

    def scale_at(self, points: np.ndarray, scale: float, time: float) -> np.ndarray:
        """Grip scale to plan with at ``points`` (K, 2) world m, given the estimate ``scale`` now
        and the time ``time`` s: ``min(scale, least recorded)`` on known road (and with ``explore``
        at most ``prior + explore * visits``, the visits that began ``memory`` s ago or earlier),
        ``min(scale, prior)`` elsewhere (K,)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(len(pts), min(scale, self.prior))
        if not self._seen:
            return out
        for k, (x, y) in enumerate(pts):
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            key = self._key(x, y)
            if key not in self._seen:
                continue
            # Known road: a visit that began memory s ago or earlier (the one under way does not count).
            visits = self._visits[key] - (time - self._start[key] < self.memory)
            if visits >= 1:
                ramp = 1.0 if self.explore is None else min(1.0, self.prior + self.explore * visits)
                out[k] = min(scale, self._least[key], ramp)
        return out
