"""The stall rule: a car stalls when it gains less than `STALL_DISTANCE` along the track in a window.

One rule for the evaluation (`agents.evaluation.EpisodeBook` ends a stalled episode) and for
training (`mpc_gym.sb3_vec_env.BatchedSB3VecEnv` with ``stall_time`` ends it with the off-track
penalty, so that standing still is never a refuge from a crash).
"""

from __future__ import annotations

import numpy as np

__all__ = ["STALL_DISTANCE", "StallWatch"]

STALL_DISTANCE = 1.0
"""Least progress along the track over the stall window, m."""


class StallWatch:
    """Sliding-window stall check of ``num_cars`` cars over ``window_steps`` control steps.

    :meth:`update` takes each car's distance driven along the centre line (m) after a step and
    returns the cars whose distance grew by less than `STALL_DISTANCE` over the last
    ``window_steps`` steps (never before a car has driven that many steps since its reset).
    :meth:`reset` restarts the window of some cars. ``window_steps`` must be >= 1.
    """

    def __init__(self, num_cars: int, window_steps: int) -> None:
        if int(window_steps) < 1:
            raise ValueError(f"StallWatch needs window_steps >= 1, got {window_steps!r}")
        self.window = int(window_steps)
        self._history = np.zeros((self.window, int(num_cars)))  # ring buffer: distances of the last steps
        self._steps = np.zeros(int(num_cars), dtype=np.int64)    # steps since each car's reset
        self._cursor = 0

    @classmethod
    def for_time(cls, num_cars: int, stall_time: float, control_dt: float) -> "StallWatch":
        """A watch over ``stall_time`` s of control steps of ``control_dt`` s (rounded, at least one)."""
        return cls(num_cars, max(1, int(round(stall_time / control_dt))))

    def update(self, distance: np.ndarray) -> np.ndarray:
        """Book the distances (m, (num_cars,)) after one step; return the stalled mask."""
        distance = np.asarray(distance, dtype=float)
        self._steps += 1  # steps driven since the reset, this one included
        oldest = self._history[self._cursor]  # the distance window_steps steps ago (the reset's: the start)
        stalled = (self._steps >= self.window) & (distance - oldest < STALL_DISTANCE)
        self._history[self._cursor] = distance
        self._cursor = (self._cursor + 1) % self.window
        return stalled

    def reset(self, rows: np.ndarray | None = None, distance: float | np.ndarray = 0.0) -> None:
        """Restart the window of the cars ``rows`` (a mask or indices; all when None) at ``distance`` m."""
        rows = slice(None) if rows is None else rows
        self._history[:, rows] = distance
        self._steps[rows] = 0
