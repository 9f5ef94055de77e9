"""Lap timing from the unwrapped distance travelled along the centre line, for a batch of cars.

One timer serves the single environment (a batch of one) and the batched simulation: the
start line is at ``s = 0``; laps are timed from the first crossing, interpolated within the
step; a step may cross the line several times (a short track or a long step), and driving
backwards over the line and forwards again does not count twice.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LapTimer", "arc_step"]


def arc_step(s_prev: float | np.ndarray, s_now: float | np.ndarray,
             track_length: float | np.ndarray) -> float | np.ndarray:
    """Signed arc length driven from ``s_prev`` to ``s_now`` (m) on a loop of ``track_length`` m.

    The shorter way round: in [-L/2, L/2), so a step over the start line reads as a small step.
    """
    return (s_now - s_prev + 0.5 * track_length) % track_length - 0.5 * track_length


class LapTimer:
    """Counts start-line crossings of ``num_cars`` cars and times their laps.

    Per car it keeps the unwrapped arc length driven (``distance``, m), the next line to cross
    (``next_line``, m: it only ever moves forward), the time of the last crossing
    (``last_crossing``, s, NaN before the first), the completed laps (``laps``) and their times
    (``lap_times``, one list per car, s; ``last_lap_time`` the newest, NaN before the first).

    A car that starts on the line (``s_start == 0``) crosses it at its reset time; a car that
    starts mid-track starts timing when it first reaches the line.

    >>> timer = LapTimer(100.0)                 # one car on a 100 m track, on the line at t = 0
    >>> timer.advance(250.0, 0.0, 10.0)         # 25 m/s for 10 s: the line at 100 m and 200 m
    array([2])
    >>> timer.lap_times[0]
    [4.0, 4.0]
    """

    def __init__(self, track_length: float | np.ndarray, num_cars: int = 1) -> None:
        if num_cars < 1:
            raise ValueError(f"num_cars must be >= 1, got {num_cars}")
        self.num_cars = int(num_cars)
        self.track_length = self._per_car(track_length, "track_length")
        """Each car's track length, m (set again at each of its resets)."""
        if not np.all(self.track_length > 0):
            raise ValueError(f"track_length must be > 0 m, got {track_length!r}")
        n = self.num_cars
        self.distance = np.zeros(n)
        self.next_line = np.zeros(n)
        self.last_crossing = np.full(n, np.nan)
        self.last_lap_time = np.full(n, np.nan)
        self.laps = np.zeros(n, dtype=np.int64)
        self.lap_times: list[list[float]] = [[] for _ in range(n)]
        self._none = np.zeros(n, dtype=np.int64)
        self._none.flags.writeable = False
        self.reset(0.0)

    def _per_car(self, value: float | np.ndarray, name: str, rows: np.ndarray | None = None) -> np.ndarray:
        size = self.num_cars if rows is None else rows.size
        if type(value) is np.ndarray and value.shape == (size,):  # the batched sim's resets: one copy
            return value.astype(float)
        if type(value) is float:
            return np.full(size, value)
        try:
            return np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
        except ValueError:
            raise ValueError(f"{name} must be a number or {size} numbers, got shape {np.shape(value)}") from None

    def reset(self, s_start: float | np.ndarray, time: float | np.ndarray = 0.0, rows: np.ndarray | None = None,
              track_length: float | np.ndarray | None = None) -> None:
        """Start timing the cars ``rows`` (indices; all when None) at arc length ``s_start`` (m) at ``time`` (s).

        ``track_length`` (m) replaces those cars' track length (a car that changed tracks).
        """
        idx = np.arange(self.num_cars) if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)
        if track_length is not None:
            self.track_length[idx] = self._per_car(track_length, "track_length", idx)
        length = self.track_length[idx]
        distance = self._per_car(s_start, "s_start", idx) % length
        self.distance[idx] = distance
        # The next line is one length on (0 <= distance < length: from the line itself too), NaN for a NaN start.
        self.next_line[idx] = length + 0.0 * distance
        start = time if type(time) is float else self._per_car(time, "time", idx)
        self.last_crossing[idx] = np.where(distance == 0.0, start, np.nan)
        self.last_lap_time[idx] = np.nan
        self.laps[idx] = 0
        for i in idx.tolist():
            self.lap_times[i] = []

    def current_lap_time(self, time: float | np.ndarray) -> np.ndarray:
        """Time since each car's last crossing (0 before its first), s."""
        return np.where(np.isnan(self.last_crossing), 0.0, time - self.last_crossing)

    def advance(self, ds: float | np.ndarray, t_prev: float | np.ndarray, t_now: float | np.ndarray) -> np.ndarray:
        """Add ``ds`` metres driven between ``t_prev`` and ``t_now`` (s); return the laps each car completed.

        Every crossing in the step is found (one per track length driven) and timed by linear
        interpolation of the distance over the step. The returned array is read-only when no car
        crossed the line. One car fed a float ``ds`` (the single env) takes a fast path through
        the same arithmetic in plain floats (a test checks that both paths agree exactly).
        """
        if self.num_cars == 1 and type(ds) is float:
            # The single env's fast path: the same sums in plain floats, arrays only at a crossing.
            distance = self.distance
            before_1 = float(distance[0])
            distance[0] = after_1 = before_1 + ds
            if after_1 < self.next_line[0]:
                return self._none
            before, after = np.array([before_1]), distance.copy()
        else:
            before = self.distance
            self.distance = after = before + ds
            if not (after >= self.next_line).any():  # the common case: one comparison per car
                return self._none
        return self._cross(before, after, ds, t_prev, t_now)

    def _cross(self, before: np.ndarray, after: np.ndarray, ds: float | np.ndarray, t_prev: float | np.ndarray,
               t_now: float | np.ndarray) -> np.ndarray:
        """Time every crossing of the line between the distances ``before`` and ``after`` (m)."""
        n = self.num_cars
        ds = np.broadcast_to(ds, (n,))
        t_prev = np.broadcast_to(t_prev, (n,))
        span = np.broadcast_to(t_now, (n,)) - t_prev
        completed = np.zeros(n, dtype=np.int64)
        crossed = after >= self.next_line
        while crossed.any():
            i = np.flatnonzero(crossed)
            d = ds[i]
            forward = d > 0
            frac = np.where(forward, (self.next_line[i] - before[i]) / np.where(forward, d, 1.0), 1.0)
            t_cross = t_prev[i] + frac * span[i]
            timed = ~np.isnan(self.last_crossing[i])
            lap_time = t_cross - self.last_crossing[i]
            for car, value in zip(i[timed].tolist(), lap_time[timed].tolist()):
                self.lap_times[car].append(value)
            self.last_lap_time[i[timed]] = lap_time[timed]
            self.laps[i[timed]] += 1
            completed[i[timed]] += 1
            self.last_crossing[i] = t_cross
            self.next_line[i] += self.track_length[i]
            crossed = after >= self.next_line
        return completed
