"""The actor-critic policy of the from-scratch PPO recipe: SB3's MLP policy with a bounded mean.

SB3's ``MlpPolicy`` for a ``Box`` action space is a Gaussian whose mean is a linear output, and
the env clips the sampled action to [-1, 1]. Nothing keeps the mean inside the box: once full
throttle pays on the straights, the throttle mean drifts past 1 (to 1.3-2.4 in the earlier runs,
the action noise shrinking to 0.05-0.08), every sample clips to 1.0, partial throttle is never
explored again, and the policy brakes too late for the next corner. That drift is what made
every from-scratch run degrade after its best evaluation (agents/policies/ppo/README.md).
`BoundedMeanPolicy` puts a tanh on the mean, so the mean (the deterministic action) stays
inside the box and the noise around it is always partly inside too; the log-likelihood is still
that of the Gaussian (the env clips the sample, as before).
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

__all__ = ["BoundedMeanPolicy"]


class BoundedMeanPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose Gaussian mean is ``tanh`` of the action layer (in (-1, 1))."""

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        # Same parameters (the optimizer built above already holds them); tanh has none.
        self.action_net = nn.Sequential(self.action_net, nn.Tanh())
