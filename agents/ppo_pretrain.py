"""Warm start for PPO: behaviour cloning of a vectorised pursuit driver, then a critic warm-up.

PPO from scratch needs many samples before it brakes for tight corners under the 100 ms delay.
The training script can instead start the actor from a simple driver that sees exactly the
policy's information (the raw observation and the commands still in the pipeline):

1. :func:`teacher_actions` - the pure-pursuit baseline's vectorised law
   (:func:`agents.pure_pursuit.pursuit_actions`: latency-compensated pure pursuit and a
   curvature speed profile with braking), for a whole batch at once (NumPy);
2. :func:`collect_demonstrations` - drive the training VecEnv with it (plus exploration noise, so
   the data also covers recoveries) and record (raw features, driver action) pairs; the VecEnv's
   ``VecNormalize`` statistics warm up on the way;
3. :func:`behaviour_clone` - fit the actor's mean to those actions (MSE) on normalised features;
   :func:`dagger` then lets the cloned actor drive part of the cars and relabels the states it
   visits with the driver's actions (DAgger), which removes most of plain cloning's drift;
4. :func:`make_freeze_callback` - the first PPO updates train the critic only, so the first policy
   gradients use a sensible value baseline instead of wrecking the cloned actor.

PPO then improves on the driver (lap time, tracking) with the environment's own reward.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpc_gym.task import TaskSpec

from .pure_pursuit import pursuit_actions

__all__ = ["teacher_actions", "collect_demonstrations", "behaviour_clone", "dagger",
           "make_freeze_callback"]


def teacher_actions(obs: dict[str, np.ndarray], pending: np.ndarray, task: TaskSpec,
                    delays: np.ndarray | None = None) -> np.ndarray:
    """The teacher's actions (n, 2) float32 for a batched raw observation and pending commands.

    The benchmark's pure-pursuit law as it is (:func:`agents.pure_pursuit.pursuit_actions`):
    predicted through each car's delay (``delays`` s per car, NaN or None: the task's steering and
    throttle delays) with the pending commands (n, K, 2), oldest first.
    """
    if delays is not None and not np.all(np.isfinite(delays)):
        delays = None  # split steering/throttle delays: the task carries both
    actions, _ = pursuit_actions(obs, pending, task, delays=delays)
    return actions.astype(np.float32)


def collect_demonstrations(venv: Any, steps: int, noise: float = 0.15, seed: int = 0,
                           student: Any = None, student_share: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Drive ``venv`` (VecNormalize over VecMonitor over `BatchedSB3VecEnv`) and label with the driver.

    Returns raw (unnormalised) features (N, D) and the driver's actions (N, 2). The executed
    action is the driver's plus Gaussian noise of std ``noise`` (the label stays the clean one);
    with a ``student`` (a function of the normalised features -> actions) a ``student_share`` of
    the cars act with the student instead (DAgger: labels on the states the student visits).
    """
    base = venv.unwrapped if hasattr(venv, "unwrapped") else venv
    sim, hist = base.sim, base.history
    rng = np.random.default_rng(seed)
    venv.reset()
    feats, acts = [], []
    by_student = rng.uniform(size=sim.num_envs) < student_share if student is not None else None
    for _ in range(int(steps)):
        raw_obs = sim.observation()
        f = base.features(raw_obs)
        feats.append(f)
        a = teacher_actions(raw_obs, hist.commands, sim.task, sim.delays)
        acts.append(a)
        executed = np.clip(a + rng.normal(0.0, noise, a.shape), -1.0, 1.0).astype(np.float32)
        if by_student is not None and by_student.any():
            executed[by_student] = np.clip(student(venv.normalize_obs(f))[by_student], -1.0, 1.0)
        venv.step(executed)
    return np.concatenate(feats), np.concatenate(acts)


def dagger(model: Any, venv: Any, feats: np.ndarray, acts: np.ndarray, *, iterations: int, steps: int,
           student_share: float, epochs: int, batch_size: int, lr: float, clip_obs: float,
           seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    """DAgger rounds: the cloned actor drives part of the cars, the driver labels, the actor refits.

    Returns the aggregated data set and the last training loss.
    """
    loss = float("nan")

    def student(z: np.ndarray) -> np.ndarray:
        action, _ = model.predict(z.astype(np.float32), deterministic=True)
        return action

    for k in range(int(iterations)):
        f_new, a_new = collect_demonstrations(venv, steps, noise=0.05, seed=seed + 1 + k, student=student,
                                              student_share=student_share)
        feats, acts = np.concatenate([feats, f_new]), np.concatenate([acts, a_new])
        loss = behaviour_clone(model, feats, acts, venv.obs_rms, epochs=epochs, batch_size=batch_size, lr=lr,
                               clip_obs=clip_obs, seed=seed + k)
    return feats, acts, loss


def behaviour_clone(model: Any, features: np.ndarray, actions: np.ndarray, obs_rms: Any, *, epochs: int = 10,
                    batch_size: int = 4096, lr: float = 1e-3, clip_obs: float = 10.0, epsilon: float = 1e-8,
                    seed: int = 0) -> float:
    """Fit the PPO actor's mean action to ``actions`` (MSE); returns the final training loss."""
    import torch

    policy = model.policy
    z = np.clip((features - obs_rms.mean) / np.sqrt(obs_rms.var + epsilon), -clip_obs, clip_obs).astype(np.float32)
    obs_t = torch.as_tensor(z)
    act_t = torch.as_tensor(actions, dtype=torch.float32)
    params = list(policy.mlp_extractor.policy_net.parameters()) + list(policy.action_net.parameters())
    if not policy.share_features_extractor:
        params += list(policy.pi_features_extractor.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    gen = torch.Generator().manual_seed(seed)
    loss_value = float("nan")
    for _ in range(int(epochs)):
        perm = torch.randperm(obs_t.shape[0], generator=gen)
        for start in range(0, obs_t.shape[0], batch_size):
            idx = perm[start:start + batch_size]
            feats = policy.extract_features(obs_t[idx], policy.pi_features_extractor)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(feats))
            loss = torch.mean((mean - act_t[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_value = float(loss.item())
    return loss_value


def _freeze_actor(policy: Any, frozen: bool) -> None:
    parts = [policy.mlp_extractor.policy_net, policy.action_net]
    for module in parts:
        for prm in module.parameters():
            prm.requires_grad_(not frozen)
    policy.log_std.requires_grad_(not frozen)


def make_freeze_callback(updates: int):
    """SB3 callback: the actor (and log std) stays frozen for the first ``updates`` PPO updates."""
    from stable_baselines3.common.callbacks import BaseCallback

    class FreezeActorCallback(BaseCallback):
        """Critic-only PPO updates first; then the whole policy learns."""

        def __init__(self) -> None:
            super().__init__()
            self.rollouts = 0

        def _on_training_start(self) -> None:
            if updates > 0:
                _freeze_actor(self.model.policy, True)

        def _on_rollout_end(self) -> None:
            self.rollouts += 1
            if self.rollouts > updates:
                _freeze_actor(self.model.policy, False)

        def _on_step(self) -> bool:
            return True

    return FreezeActorCallback()

