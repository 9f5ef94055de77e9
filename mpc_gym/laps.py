"""Lap timing from the unwrapped distance travelled along the centre line."""

from __future__ import annotations

import math

__all__ = ["LapTimer"]


class LapTimer:
    """Counts start-line crossings and times laps, interpolating the crossing within a step.

    The start line is at ``s = 0``. Laps are timed from the first crossing; a car that starts on
    the line (``s_start == 0``) crosses it at ``t = 0``. Driving backwards over the line and
    forwards again does not count twice: the next line to cross only ever moves forward.
    """

    def __init__(self, track_length: float) -> None:
        self.track_length = float(track_length)
        self.reset(0.0)

    def reset(self, s_start: float, time: float = 0.0) -> None:
        """Start timing a car at arc length ``s_start`` (m) at ``time`` (s)."""
        length = self.track_length
        self.distance = s_start % length  # unwrapped arc length, m
        self.lap_times: list[float] = []
        if self.distance == 0.0:
            self.last_crossing: float | None = time
            self.next_line = length
        else:
            self.last_crossing = None
            self.next_line = math.ceil(self.distance / length) * length

    @property
    def laps(self) -> int:
        """Completed, timed laps."""
        return len(self.lap_times)

    def current_lap_time(self, time: float) -> float:
        """Time since the last crossing (0 before the first), s."""
        return 0.0 if self.last_crossing is None else time - self.last_crossing

    def advance(self, ds: float, t_prev: float, t_now: float) -> int:
        """Add ``ds`` metres driven between ``t_prev`` and ``t_now``; return laps completed now."""
        before = self.distance
        self.distance = before + ds
        completed = 0
        while self.distance >= self.next_line:
            frac = (self.next_line - before) / ds if ds > 0 else 1.0
            t_cross = t_prev + frac * (t_now - t_prev)
            if self.last_crossing is not None:
                self.lap_times.append(t_cross - self.last_crossing)
                completed += 1
            self.last_crossing = t_cross
            self.next_line += self.track_length
        return completed
