"""The actuation delay line: a FIFO at physics resolution.

A command issued at time ``t`` acts on the car from ``t + delay`` on. The line holds exactly the
values that were issued but have not reached the actuator yet; at reset it is filled with the
neutral command (0: straight ahead, no throttle). Commands are held over a control period, so the
line is fed a whole period at a time and hands back the value applied at each physics step.

`VariableDelayLine` is the same line when each command has a delay of its own (the jitter and
realtime scenarios of `mpc_gym.scenarios`): a command acts from its arrival until the next one
arrives, and arrivals keep the order the commands were issued in (no command overtakes another).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .checks import is_real

__all__ = ["PHYSICS_DT", "Timing", "resolve_timing", "delay_steps", "compute_steps", "DelayLine",
           "VariableDelayLine", "BatchDelayLine"]

PHYSICS_DT = 0.01
"""Physics step, s. Delays and the control period are multiples of it."""


def delay_steps(delay: float, physics_dt: float, name: str = "delay") -> int:
    """Number of physics steps in ``delay`` seconds; ValueError unless a non-negative multiple.

    ``delay`` must be a real number (`mpc_gym.checks.is_real`: not a bool, not a string).

    >>> delay_steps(0.1, 0.01)
    10
    """
    if not is_real(delay):
        raise ValueError(f"{name} must be a number of seconds, a non-negative multiple of the physics step "
                         f"{physics_dt} s, got {delay!r} ({type(delay).__name__})")
    value = float(delay)
    steps = round(value / physics_dt) if math.isfinite(value) else -1
    if value < 0 or not math.isfinite(value) or abs(steps * physics_dt - value) > 1e-9:
        raise ValueError(
            f"{name} must be a non-negative multiple of the physics step {physics_dt} s "
            f"(0, {physics_dt:g}, {2 * physics_dt:g}, ..., e.g. 0.1), got {delay!r}"
        )
    return int(steps)


def compute_steps(seconds: float, physics_dt: float = PHYSICS_DT) -> int:
    """``seconds`` (s, >= 0) rounded UP to whole physics steps: 0 -> 0, 3 ms -> 1, 10 ms -> 1, 10.5 ms -> 2.

    A float quotient a hair above a whole number (0.07 / 0.01 = 7.000000000000001) counts as that
    number. ValueError for a negative or non-finite time.

    >>> compute_steps(0.0031, 0.01), compute_steps(0.07, 0.01)
    (1, 7)
    """
    if not is_real(seconds) or not math.isfinite(float(seconds)) or float(seconds) < 0.0:
        raise ValueError(f"a compute time must be a finite number of seconds >= 0, got {seconds!r}")
    return int(math.ceil(float(seconds) / physics_dt - 1e-9))


@dataclass(frozen=True)
class Timing:
    """The validated clock of an environment: control period and delays, s and physics steps."""

    control_dt: float
    """Control period, s."""
    substeps: int
    """Physics steps per control period."""
    delay: float
    """Nominal actuation delay, s."""
    steer_delay: float
    """Steering delay, s."""
    throttle_delay: float
    """Throttle delay, s."""
    steer_steps: int
    """Steering delay in physics steps."""
    throttle_steps: int
    """Throttle delay in physics steps."""


def resolve_timing(control_dt: float, delay: float, steer_delay: float | None = None,
                   throttle_delay: float | None = None, physics_dt: float = PHYSICS_DT) -> Timing:
    """Validate the control period and delays (ValueError naming the allowed values)."""
    substeps = delay_steps(control_dt, physics_dt, "control_dt")
    if substeps < 1:
        raise ValueError(f"control_dt must be at least the physics step {physics_dt} s, got {control_dt!r}")
    delay_steps(delay, physics_dt, "delay")
    steer = float(delay) if steer_delay is None else steer_delay
    throttle = float(delay) if throttle_delay is None else throttle_delay
    steer_steps = delay_steps(steer, physics_dt, "steer_delay")
    throttle_steps = delay_steps(throttle, physics_dt, "throttle_delay")
    return Timing(substeps * physics_dt, substeps, float(delay), steer_steps * physics_dt,
                  throttle_steps * physics_dt, steer_steps, throttle_steps)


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


class VariableDelayLine:
    """Delay line of one scalar channel whose delay may differ per command (plain floats).

    The command fed at physics step ``t`` with ``extra`` steps arrives at ``t + steps + extra``,
    but never before the previous command's arrival: arrivals are non-decreasing, so commands act
    in the order they were issued (one that would overtake is held back to arrive with its
    predecessor, which it then replaces). A command acts from its arrival until the next
    arrival; before the first one the neutral value acts. With ``extra = 0`` throughout this is
    exactly :class:`DelayLine` of ``steps``.
    """

    def __init__(self, steps: int, neutral: float = 0.0) -> None:
        self.steps = int(steps)
        self.neutral = float(neutral)
        self.reset()

    def reset(self) -> None:
        """Forget every command: the neutral value acts, nothing is on its way."""
        self._now = 0  # physics steps fed since reset
        self._acting = self.neutral
        self._queue: deque[tuple[int, float]] = deque()  # (arrival step, value), in issue order
        self._last_arrival = 0

    def feed(self, value: float, repeat: int, extra: int = 0) -> list[float]:
        """Issue ``value`` now with ``extra`` (>= 0) physics steps on top of ``steps``; return the
        ``repeat`` values applied over the next ``repeat`` physics steps."""
        if extra < 0:
            raise ValueError(f"extra delay must be >= 0 physics steps, got {extra!r}")
        arrival = max(self._now + self.steps + int(extra), self._last_arrival)
        self._last_arrival = arrival
        queue = self._queue
        queue.append((arrival, float(value)))
        applied = []
        for t in range(self._now, self._now + repeat):
            while queue and queue[0][0] <= t:
                self._acting = queue.popleft()[1]
            applied.append(self._acting)
        self._now += repeat
        return applied

    @property
    def arrivals(self) -> list[int]:
        """Arrival steps (since reset) of the commands on their way, oldest first."""
        return [a for a, _ in self._queue]


class BatchDelayLine:
    """Delay line of one channel for ``batch`` independent cars (NumPy).

    ``steps`` is one lag for every car (an int: the fast path) or per-car lags (an int array of
    shape (batch,)). With per-car lags the line keeps the last ``capacity`` issued values of every
    car (``capacity`` >= every lag, default the largest lag) and car i reads its own lag back
    from that window; :meth:`set_steps` changes lags, e.g. at a reset.
    """

    def __init__(self, steps: int | np.ndarray, batch: int, neutral: float = 0.0,
                 capacity: int | None = None) -> None:
        self.neutral = float(neutral)
        self.batch = int(batch)
        if np.ndim(steps) == 0 and capacity is None:
            self.per_car = False
            self.steps = int(steps)
            self.capacity = self.steps
        else:
            self.per_car = True
            lags = np.broadcast_to(np.asarray(steps, dtype=np.int64), (self.batch,)).copy()
            self.capacity = int(lags.max()) if capacity is None else int(capacity)
            if lags.min() < 0 or lags.max() > self.capacity:
                raise ValueError(f"per-car delay steps must lie in [0, {self.capacity}], got {lags}")
            self.steps = lags
        self._pending = np.full((self.batch, self.capacity), self.neutral)

    def set_steps(self, steps: int | np.ndarray, mask: np.ndarray | None = None) -> None:
        """Set the lags of the cars in ``mask`` (all when None); per-car lines only."""
        if not self.per_car:
            raise ValueError("set_steps needs a line built with per-car steps")
        lags = np.asarray(steps, dtype=np.int64)
        if lags.size and (lags.min() < 0 or lags.max() > self.capacity):
            raise ValueError(f"per-car delay steps must lie in [0, {self.capacity}], got {lags}")
        if mask is None:
            self.steps[:] = lags
        else:
            self.steps[mask] = lags

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Refill the lines of the cars in ``mask`` (all when None) with the neutral command."""
        if mask is None:
            self._pending[:] = self.neutral
        else:
            self._pending[mask] = self.neutral

    def feed(self, value: np.ndarray, repeat: int) -> np.ndarray:
        """Issue ``value`` (batch,) for ``repeat`` physics steps; return applied values (repeat, batch)."""
        if self.capacity == 0:
            return np.broadcast_to(value, (repeat, value.shape[0]))
        line = np.concatenate([self._pending, np.repeat(value[:, None], repeat, axis=1)], axis=1)
        self._pending = line[:, repeat:]
        if not self.per_car:
            return line[:, :repeat].T
        # Car i's value applied at physics step k was issued steps[i] steps before it.
        cols = (self.capacity - self.steps)[:, None] + np.arange(repeat)[None, :]
        return np.take_along_axis(line, cols, axis=1).T

    @property
    def pending(self) -> np.ndarray:
        """Issued values not applied yet, (batch, capacity), oldest first.

        With per-car lags car i's last ``steps[i]`` entries are its pending values and the older
        ones (already applied) read as the neutral value.
        """
        out = self._pending.copy()
        if self.per_car:
            out[np.arange(self.capacity)[None, :] < (self.capacity - self.steps)[:, None]] = self.neutral
        return out
