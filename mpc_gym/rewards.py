"""Named reward terms shared by the single environment and the batched simulation.

The functions take Python floats and NumPy arrays alike (scalars come back as NumPy floats).

The ``tracking`` term makes driving on the line pay: it takes back the share
``1 - exp(-|cte| / tracking_scale)`` of the metres just gained, so with ``tracking <= progress``
the per-step reward for driving forward never goes negative (stopping never beats driving) and
its slope at the centre line is not zero (unlike the squared ``cte`` term, which vanishes there
and outgrows the progress term at large errors).

Because ``tracking`` scales with the metres gained, a policy can also shrink it by driving
slower. The ``offset`` term is the same bounded shape charged per control step instead, whatever
the speed: slowing down no longer buys a smaller tracking cost, only precision does (with
``offset`` below the progress reward of a step at cruising speed, driving still pays; the stall
rule of the batched simulation removes standing still as a refuge).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .checks import finite_number

__all__ = ["RewardWeights", "reward_terms"]


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (per control step): finite, non-negative numbers (not bools).

    ``tracking_scale`` must be positive. A bad weight is a ``ValueError`` naming the field.
    """

    progress: float = 0.1
    """Reward per metre of progress along the centre line, 1/m (negative when driving back)."""
    cte: float = 0.02
    """Penalty per squared metre of cross-track error, 1/m^2."""
    action_rate: float = 0.05
    """Penalty per squared change of the normalised command between control steps."""
    off_track: float = 10.0
    """One-off penalty when the car leaves the track (episode terminates)."""
    tracking: float = 0.0
    """Reward per metre of progress taken back at large cross-track error, 1/m (see the module)."""
    tracking_scale: float = 1.0
    """Cross-track error at which the tracking term takes back 63% of the progress (and the offset
    term charges 63% of its weight), m."""
    offset: float = 0.0
    """Penalty per control step at large cross-track error, whatever the speed: ``offset x (1 -
    exp(-|cte| / tracking_scale))`` (see the module)."""
    limits: float = 0.0
    """Penalty per control step per metre of the car body over the nearer track edge (``edge_margin``
    below zero), 1/m: the track limits of racing, inside which the whole width is free."""

    def __post_init__(self) -> None:
        for f in fields(self):
            finite_number(getattr(self, f.name), f"RewardWeights.{f.name}", non_negative=True)
        finite_number(self.tracking_scale, "RewardWeights.tracking_scale", "m", positive=True)


def reward_terms(progress: Any, cte: Any, d_steer: Any, d_throttle: Any, off_track: Any,
                 w: RewardWeights, edge_margin: Any = None) -> dict[str, Any]:
    """Named reward terms of one control step; the reward is their sum.

    ``progress`` in m along the centre line, ``cte`` in m, ``d_steer``/``d_throttle`` the change of
    the normalised command since the previous step, ``off_track`` bool (or bool array),
    ``edge_margin`` m from the car body to the nearer edge (``mpc_gym.env.edge_margin``; None: no
    step driven, no ``limits`` penalty, as in the terms a reset reports).
    """
    off_line = 1.0 - np.exp(-np.abs(cte) / w.tracking_scale)
    return {
        "progress": w.progress * progress,
        "tracking": -w.tracking * np.maximum(progress, 0.0) * off_line,
        "offset": -w.offset * off_line,
        "cte": -w.cte * cte * cte,
        "action_rate": -w.action_rate * (d_steer * d_steer + d_throttle * d_throttle),
        "off_track": -w.off_track * off_track,
        "limits": 0.0 * off_line if edge_margin is None else -w.limits * np.maximum(-edge_margin, 0.0),
    }
