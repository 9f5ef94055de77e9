"""Warm start for PPO: behaviour cloning of a vectorised pursuit driver, then a critic warm-up.

PPO from scratch needs many samples before it brakes for tight corners under the 100 ms delay.
The training script can instead start the actor from a simple driver that sees exactly the
policy's information (the raw observation and the commands still in the pipeline):

1. :func:`pursuit_actions` - a latency-compensated pure-pursuit steering law and a curvature
   speed profile with a braking envelope, for a whole batch at once (NumPy, microseconds);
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

from dataclasses import dataclass
from typing import Any

import numpy as np

from mpc_gym.wrappers import CommandHistory, delay_features

__all__ = ["PursuitParams", "pursuit_actions", "collect_demonstrations", "behaviour_clone", "dagger",
           "make_freeze_callback"]


@dataclass(frozen=True)
class PursuitParams:
    """Driver constants (SI units)."""

    wheelbase: float = 2.67
    """m, for the pure-pursuit law and the kinematic forward prediction."""
    max_steer: float = 0.436332
    """rad, the normalised steering's full scale."""
    lookahead_gain: float = 0.45
    """s: lookahead distance = gain * speed + ``lookahead_min``."""
    lookahead_min: float = 6.0
    """m."""
    lateral_accel: float = 5.0
    """m/s^2, corner speed limit sqrt(a / |kappa|)."""
    brake_accel: float = 4.0
    """m/s^2, braking envelope ahead of a corner."""
    top_speed: float = 42.0
    """m/s."""
    speed_gain: float = 0.6
    """1/(m/s): throttle per m/s of speed error."""


def pursuit_actions(obs: dict[str, np.ndarray], pending: np.ndarray, control_dt: float = 0.05,
                    p: PursuitParams | None = None, delay: np.ndarray | float | None = None) -> np.ndarray:
    """Actions (n, 2) of the pursuit driver for a batched raw observation and pending commands.

    The car is predicted forward through the pending steering commands (kinematic bicycle, speed
    held), the waypoints are taken into that predicted frame, the steering aims at the point one
    lookahead distance down the polyline and the throttle tracks the curvature speed profile.
    ``delay`` (s, scalar or per car; default: every slot of ``pending`` is pending) limits the
    prediction to each car's own ``ceil(delay / control_dt)`` newest commands.
    """
    p = p or PursuitParams()
    wp = np.asarray(obs["waypoints"], float)
    x, y, psi = (np.asarray(obs["pose"], float)[:, i].copy() for i in range(3))
    v = np.asarray(obs["speed"], float).reshape(-1)
    n, m = wp.shape[0], wp.shape[1]
    slots = pending.shape[1]
    if delay is None:
        need = np.full(n, slots)
    else:
        need = np.ceil(np.broadcast_to(np.asarray(delay, float), (n,)) / control_dt - 1e-9).astype(np.int64)
    for k in range(slots):  # predict through each car's delay line
        live = k >= slots - need
        delta = pending[:, k, 0] * p.max_steer
        psi = np.where(live, psi + v / p.wheelbase * np.tan(delta) * control_dt, psi)
        x = np.where(live, x + v * np.cos(psi) * control_dt, x)
        y = np.where(live, y + v * np.sin(psi) * control_dt, y)
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    dx, dy = wp[..., 0] - x[:, None], wp[..., 1] - y[:, None]
    px, py = c * dx + s * dy, -s * dx + c * dy
    # Target: the first polyline point at least the lookahead distance away from the predicted car.
    ld = p.lookahead_gain * v + p.lookahead_min
    dist = np.hypot(px, py)
    ahead = (dist >= ld[:, None]) & (px > 0)
    idx = np.where(ahead.any(axis=1), ahead.argmax(axis=1), m - 1)
    tx, ty = px[np.arange(n), idx], py[np.arange(n), idx]
    l2 = np.maximum(tx * tx + ty * ty, 1.0)
    steer = np.arctan(2.0 * p.wheelbase * ty / l2) / p.max_steer
    # Speed profile from the curvature of the waypoint polyline.
    seg = np.diff(wp, axis=1)
    head = np.arctan2(seg[..., 1], seg[..., 0])
    turn = (np.diff(head, axis=1) + np.pi) % (2 * np.pi) - np.pi
    seg_len = np.maximum(np.hypot(seg[..., 0], seg[..., 1]), 1e-6)
    kappa = np.abs(turn) / (0.5 * (seg_len[:, 1:] + seg_len[:, :-1]))  # at points 1..m-2
    v_lim = np.sqrt(p.lateral_accel / np.maximum(kappa, 1e-4))
    d = np.cumsum(seg_len, axis=1)[:, :-1] - (v * control_dt * need)[:, None]
    v_env = np.sqrt(v_lim ** 2 + 2.0 * p.brake_accel * np.maximum(d, 0.0))
    v_target = np.minimum(v_env.min(axis=1), p.top_speed)
    throttle = p.speed_gain * (v_target - v)
    return np.clip(np.stack([steer, throttle], axis=1), -1.0, 1.0).astype(np.float32)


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
        f = base.features(raw_obs) if hasattr(base, "features") else delay_features(raw_obs, hist.commands)
        feats.append(f)
        a = pursuit_actions(raw_obs, hist.commands, sim.control_dt, delay=sim.delays)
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

