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
    count as known on the first lap).
    """

    def __init__(self, prior: float = 1.0, cell: float = 5.0, memory: float = 10.0) -> None:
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
        self._first: dict[tuple[int, int], float] = {}  # cell -> time first driven, s
        self._least: dict[tuple[int, int], float] = {}  # cell -> least grip scale recorded there

    def __len__(self) -> int:
        """Cells driven."""
        return len(self._first)

    def _key(self, x: float, y: float) -> tuple[int, int]:
        return (math.floor(x / self.cell), math.floor(y / self.cell))

    def record(self, x: float, y: float, scale: float, time: float) -> None:
        """The car is at ``(x, y)`` (world, m) at ``time`` (s) with the grip estimate ``scale``:
        mark its cell and the eight around it driven, and keep the lowest ``scale`` seen in each."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(scale)):
            return
        i0, j0 = self._key(x, y)
        for i in (i0 - 1, i0, i0 + 1):
            for j in (j0 - 1, j0, j0 + 1):
                key = (i, j)
                self._first.setdefault(key, time)
                self._least[key] = min(self._least.get(key, scale), scale)

    def scale_at(self, points: np.ndarray, scale: float, time: float) -> np.ndarray:
        """Grip scale to plan with at ``points`` (K, 2) world m, given the estimate ``scale`` now
        and the time ``time`` s: ``min(scale, least recorded)`` on known road, ``min(scale, prior)``
        elsewhere (K,)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(len(pts), min(scale, self.prior))
        if not self._first:
            return out
        for k, (x, y) in enumerate(pts):
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            key = self._key(x, y)
            first = self._first.get(key)
            if first is not None and time - first >= self.memory:
                out[k] = min(scale, self._least[key])
        return out
