"""Learning-rate schedules for PPO training beyond SB3's built-in constant / linear ones.

`KLAdaptiveLR` is the KL-adaptive rule of massively parallel PPO (as in rl_games and legged_gym):
after each update, the learning rate is divided by ``factor`` when the approximate KL divergence
between the old and the new policy exceeded twice the target, and multiplied by ``factor`` when
it stayed below half of it, within ``[lr_min, lr_max]``. It keeps the size of a policy step
constant as the action noise shrinks (a fixed learning rate then takes ever larger steps in KL,
which is how the from-scratch runs degraded after their best; see agents/policies/ppo/README.md).

SB3 calls the schedule with the progress remaining; `KLAdaptiveCallback` feeds it the KL that
SB3's PPO logs for each update (``train/approx_kl``).
"""

from __future__ import annotations

import math
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from mpc_gym.checks import finite_number

__all__ = ["KLAdaptiveLR", "KLAdaptiveCallback", "LogStdCeiling", "LogStdCeilingCallback"]


class KLAdaptiveLR:
    """A learning rate (1/step units of Adam) adapted to a target KL per update.

    Callable as an SB3 schedule (``lr(progress_remaining) -> float``; the progress is ignored).
    """

    def __init__(self, lr0: float, target_kl: float, *, factor: float = 1.5,
                 lr_min: float = 1e-5, lr_max: float = 1e-3) -> None:
        for name, value in (("lr0", lr0), ("target_kl", target_kl), ("lr_min", lr_min), ("lr_max", lr_max)):
            finite_number(value, f"KLAdaptiveLR: {name}", positive=True)
        if not factor > 1:
            raise ValueError(f"KLAdaptiveLR: factor must be > 1, got {factor!r}")
        if not lr_min <= lr0 <= lr_max:
            raise ValueError(f"KLAdaptiveLR: need lr_min <= lr0 <= lr_max, got {lr_min} <= {lr0} <= {lr_max}")
        self.lr = float(lr0)
        self.target_kl = float(target_kl)
        self.factor = float(factor)
        self.lr_min = float(lr_min)
        self.lr_max = float(lr_max)

    def __call__(self, progress_remaining: float) -> float:
        return self.lr

    def update(self, kl: float) -> float:
        """Adapt to the KL (nats) of the update just made; returns the new learning rate."""
        if not math.isfinite(kl):
            return self.lr
        if kl > 2.0 * self.target_kl:
            self.lr = max(self.lr / self.factor, self.lr_min)
        elif kl < 0.5 * self.target_kl:
            self.lr = min(self.lr * self.factor, self.lr_max)
        return self.lr

    def __repr__(self) -> str:
        return f"KLAdaptiveLR(lr={self.lr:.3g}, target_kl={self.target_kl})"


class KLAdaptiveCallback(BaseCallback):
    """Feeds each PPO update's ``train/approx_kl`` to a `KLAdaptiveLR` before the next update.

    SB3 logs the KL in ``train()``, then collects the next rollout; at the start of that rollout
    the logger still holds the values of the update just made.
    """

    def __init__(self, schedule: KLAdaptiveLR) -> None:
        super().__init__()
        self.schedule = schedule

    def _on_rollout_start(self) -> None:
        kl = self.model.logger.name_to_value.get("train/approx_kl")
        if kl is not None:
            self.schedule.update(float(kl))

    def _on_step(self) -> bool:
        return True

    @staticmethod
    def find(model: Any) -> "KLAdaptiveLR | None":
        """The `KLAdaptiveLR` inside a model's learning-rate schedule, if it has one."""
        inner = getattr(model.lr_schedule, "value_schedule", model.lr_schedule)
        return inner if isinstance(inner, KLAdaptiveLR) else None


class LogStdCeiling:
    """The largest log standard deviation (of the normalised action, nats) allowed at an env step.

    ``start`` up to ``from_steps``, then linear to ``end`` at ``to_steps``, then ``end``.
    """

    def __init__(self, start: float, end: float, from_steps: int, to_steps: int) -> None:
        finite_number(start, "LogStdCeiling: start")
        finite_number(end, "LogStdCeiling: end")
        if not end <= start:
            raise ValueError(f"LogStdCeiling: end ({end}) must not exceed start ({start}): the ceiling only falls")
        if not 0 <= int(from_steps) < int(to_steps):
            raise ValueError(f"LogStdCeiling: need 0 <= from_steps < to_steps, got {from_steps}, {to_steps}")
        self.start, self.end = float(start), float(end)
        self.from_steps, self.to_steps = int(from_steps), int(to_steps)

    def __call__(self, steps: int) -> float:
        share = min(max((steps - self.from_steps) / (self.to_steps - self.from_steps), 0.0), 1.0)
        return self.start + share * (self.end - self.start)

    @classmethod
    def from_config(cls, cfg: dict[str, Any] | None) -> "LogStdCeiling | None":
        """From ``run.log_std_ceiling`` (``{start, end, from_steps, to_steps}``; null: no ceiling)."""
        if cfg is None:
            return None
        keys = {"start", "end", "from_steps", "to_steps"}
        missing = keys - set(cfg)
        if missing:
            raise ValueError(f"run.log_std_ceiling needs start, end, from_steps and to_steps; missing {sorted(missing)}")
        unknown = set(cfg) - keys
        if unknown:
            raise ValueError(f"run.log_std_ceiling: unknown keys {sorted(unknown)} (start, end, from_steps, to_steps)")
        return cls(cfg["start"], cfg["end"], cfg["from_steps"], cfg["to_steps"])


class LogStdCeilingCallback(BaseCallback):
    """Clamps ``model.policy.log_std`` to the `LogStdCeiling` at the start of every rollout (and logs it)."""

    def __init__(self, ceiling: LogStdCeiling) -> None:
        super().__init__()
        self.ceiling = ceiling

    def _on_rollout_start(self) -> None:
        import torch

        cap = self.ceiling(self.num_timesteps)
        with torch.no_grad():
            self.model.policy.log_std.clamp_(max=cap)
        self.model.logger.record("train/log_std_ceiling", cap)

    def _on_step(self) -> bool:
        return True
