"""Named reward terms shared by the single environment and the batched simulation.

The functions use only arithmetic operators, so they take Python floats and NumPy arrays alike.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

__all__ = ["RewardWeights", "reward_terms"]


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (per control step)."""

    progress: float = 0.1
    """Reward per metre of progress along the centre line, 1/m (negative when driving back)."""
    cte: float = 0.02
    """Penalty per squared metre of cross-track error, 1/m^2."""
    action_rate: float = 0.05
    """Penalty per squared change of the normalised command between control steps."""
    off_track: float = 10.0
    """One-off penalty when the car leaves the track (episode terminates)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or value < 0:
                raise ValueError(f"RewardWeights.{f.name} must be a non-negative number, got {value!r}")


def reward_terms(progress: Any, cte: Any, d_steer: Any, d_throttle: Any, off_track: Any,
                 w: RewardWeights) -> dict[str, Any]:
    """Named reward terms of one control step; the reward is their sum.

    ``progress`` in m along the centre line, ``cte`` in m, ``d_steer``/``d_throttle`` the change of
    the normalised command since the previous step, ``off_track`` bool (or bool array).
    """
    return {
        "progress": w.progress * progress,
        "cte": -w.cte * cte * cte,
        "action_rate": -w.action_rate * (d_steer * d_steer + d_throttle * d_throttle),
        "off_track": -w.off_track * off_track,
    }
