"""The actuation delay line: a FIFO at physics resolution.

A command issued at time ``t`` acts on the car from ``t + delay`` on. The line holds exactly the
values that were issued but have not reached the actuator yet; at reset it is filled with the
neutral command (0: straight ahead, no throttle). Commands are held over a control period, so the
line is fed a whole period at a time and hands back the value applied at each physics step.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["delay_steps", "DelayLine", "BatchDelayLine"]


def delay_steps(delay: float, physics_dt: float, name: str = "delay") -> int:
    """Number of physics steps in ``delay`` seconds; ValueError unless a non-negative multiple.

    >>> delay_steps(0.1, 0.01)
    10
    """
    try:
        value = float(delay)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number of seconds, a non-negative multiple of the physics step {physics_dt} s, got {delay!r}") from None
    steps = round(value / physics_dt) if math.isfinite(value) else -1
    if value < 0 or not math.isfinite(value) or abs(steps * physics_dt - value) > 1e-9:
        raise ValueError(
            f"{name} must be a non-negative multiple of the physics step {physics_dt} s "
            f"(0, {physics_dt:g}, {2 * physics_dt:g}, ..., e.g. 0.1), got {delay!r}"
        )
    return int(steps)


class DelayLine:
    """Delay line of one scalar channel for the single environment (plain floats: fast)."""

    def __init__(self, steps: int, neutral: float = 0.0) -> None:
        self.steps = int(steps)
        self.neutral = float(neutral)
        self._pending: list[float] = []
        self.reset()

    def reset(self) -> None:
        """Fill the line with the neutral command."""
        self._pending = [self.neutral] * self.steps

    def feed(self, value: float, repeat: int) -> list[float]:
        """Issue ``value`` for ``repeat`` physics steps; return the ``repeat`` values applied."""
        pending = self._pending
        pending.extend([value] * repeat)
        applied = pending[:repeat]
        del pending[:repeat]
        return applied

    @property
    def pending(self) -> list[float]:
        """Issued values not applied yet, oldest first (length ``steps``)."""
        return list(self._pending)


class BatchDelayLine:
    """Delay line of one channel for ``batch`` independent cars (NumPy)."""

    def __init__(self, steps: int, batch: int, neutral: float = 0.0) -> None:
        self.steps = int(steps)
        self.neutral = float(neutral)
        self._pending = np.full((batch, self.steps), self.neutral)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Refill the lines of the cars in ``mask`` (all when None) with the neutral command."""
        if mask is None:
            self._pending[:] = self.neutral
        else:
            self._pending[mask] = self.neutral

    def feed(self, value: np.ndarray, repeat: int) -> np.ndarray:
        """Issue ``value`` (batch,) for ``repeat`` physics steps; return applied values (repeat, batch)."""
        if self.steps == 0:
            return np.broadcast_to(value, (repeat, value.shape[0]))
        line = np.concatenate([self._pending, np.repeat(value[:, None], repeat, axis=1)], axis=1)
        self._pending = line[:, repeat:]
        return line[:, :repeat].T

    @property
    def pending(self) -> np.ndarray:
        """Issued values not applied yet, (batch, steps), oldest first."""
        return self._pending.copy()
