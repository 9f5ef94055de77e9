"""A geometric baseline: pure pursuit steering with a curvature-based speed profile.

The benchmark's context agent: no optimisation, no learning, just geometry. One vectorised law,
:func:`pursuit_actions`, drives a whole batch of cars (the PPO warm start's teacher,
:mod:`agents.ppo_pretrain`, uses it as it is); :class:`PurePursuitAgent` is its batch of one
(or of N) with stable-baselines3's ``predict``. Per control step:

1. **Latency.** The car is predicted forward through the task's steering and throttle delays
   with the kinematic bicycle of :mod:`mpc_gym.vehicle` and the commands still in the pipeline
   (:func:`mpc_gym.pipeline.predict_through_delay`, the MPC's latency compensation too), so the
   command is computed for the pose at which it will take effect.
2. **Steering (pure pursuit).** From the rear axle, the target is the point of the waypoint
   polyline at distance ``Ld = clip(lookahead_gain * v + lookahead_min, lookahead_min,
   lookahead_max)``; the steering angle is ``atan(2 L sin(alpha) / Ld)`` with ``alpha`` the
   bearing of the target in the car frame (the circle through the rear axle and the target).
3. **Speed.** The curvature of the waypoints limits the speed to ``sqrt(a_lat / |kappa|)``,
   capped by ``v_max``; a backward pass with ``a_brake`` makes every later limit reachable,
   starting from ``v_horizon_end`` at the last visible waypoint (what lies beyond is unknown):
   :func:`agents.geometry.braking_speed_profile`. Throttle is a proportional speed loop with a
   drag feed-forward.

Units: metres, seconds, radians, m/s, m/s^2. Actions are normalised like the environment's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from mpc_gym.pipeline import predict_through_delay
from mpc_gym.task import TaskSpec
from mpc_gym.vehicle import VehicleParams, kinematic_steering
from mpc_gym.wrappers import CommandHistory

from .geometry import (along_heading, braking_speed_profile, polyline_curvature, rear_axle_offset, to_car_frame,
                       to_world_frame)

__all__ = ["PurePursuitConfig", "PurePursuitAgent", "pursuit_actions", "BRAKE_COMMAND"]

BRAKE_COMMAND = (0.0, -0.5)
"""Command for an observation the law cannot use (non-finite pose, speed or waypoints)."""


@dataclass(frozen=True)
class PurePursuitConfig:
    """Configuration of :class:`PurePursuitAgent`; override with :func:`dataclasses.replace`."""

    lookahead_gain: float = 0.55
    """Lookahead distance per unit speed, s (``Ld = gain * v + min``)."""
    lookahead_min: float = 6.0
    """Smallest lookahead distance, m."""
    lookahead_max: float = 35.0
    """Largest lookahead distance, m."""
    a_lat: float = 7.0
    """Lateral acceleration the speed profile allows, m/s^2 (below the grip limit mu g)."""
    a_brake: float = 6.0
    """Deceleration the profile's backward pass assumes, m/s^2."""
    v_max: float = 44.0
    """Speed cap, m/s."""
    v_horizon_end: float = 20.0
    """Speed assumed reachable at the last visible waypoint, m/s."""
    speed_gain: float = 0.5
    """Throttle per m/s of speed error, 1/(m/s)."""
    preview_time: float = 0.3
    """The target speed is read this far ahead (at the current speed) beyond the delay, s."""
    latency_compensation: bool = True
    """Predict the car through the task's delays with the commands still in the pipeline."""
    slip_compensation: bool = True
    """Correct for the tyres' steady-state slip (dynamic plant): aim along the rear axle's course
    rather than its heading, and add the understeer angle ``K v^2 kappa``."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"PurePursuitConfig.{f.name} must be a finite number >= 0, got {value!r}")
        for name in ("lookahead_min", "a_lat", "a_brake", "v_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PurePursuitConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.lookahead_max < self.lookahead_min:
            raise ValueError("PurePursuitConfig.lookahead_max must be >= lookahead_min")


def _interp_rows(q: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``np.interp(q[i], xp[i], fp[i])`` for every row i (``xp`` non-decreasing rows)."""
    m = xp.shape[1]
    qc = np.clip(q, xp[:, 0], xp[:, -1])
    hi = np.clip(np.sum(xp <= qc[:, None], axis=1), 1, m - 1)
    rows = np.arange(xp.shape[0])
    x0, x1, f0, f1 = xp[rows, hi - 1], xp[rows, hi], fp[rows, hi - 1], fp[rows, hi]
    span = x1 - x0
    t = np.divide(qc - x0, span, out=np.zeros_like(qc), where=span > 0)
    return f0 + t * (f1 - f0)


def _steer(pts: np.ndarray, v: np.ndarray, cfg: PurePursuitConfig, veh: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """Pure-pursuit steering angles (n,) rad towards the lookahead points of ``pts`` (n, M, 2) in
    each car's frame at speeds ``v`` (n,) m/s; and those targets (n, 2), m."""
    n, m = pts.shape[0], pts.shape[1]
    rows = np.arange(n)
    ld = np.minimum(np.maximum(cfg.lookahead_gain * v + cfg.lookahead_min, cfg.lookahead_min), cfg.lookahead_max)
    dist = np.hypot(pts[..., 0], pts[..., 1])
    ahead = (dist >= ld[:, None]) & (pts[..., 0] > 0)
    found = ahead.any(axis=1)
    k = np.where(found, ahead.argmax(axis=1), m - 1)
    # Interpolate the crossing of the lookahead circle on segment k-1 -> k (k >= 1).
    km1 = np.maximum(k - 1, 0)
    a, b = pts[rows, km1], pts[rows, k]
    da, db = dist[rows, km1], dist[rows, k]
    t = np.divide(ld - da, db - da, out=np.zeros(n), where=db != da)
    t = np.where(found & (k > 0), np.clip(t, 0.0, 1.0), 1.0)
    target = a + t[:, None] * (b - a)
    ld_actual = np.maximum(np.hypot(target[:, 0], target[:, 1]), 1e-3)
    alpha = np.arctan2(target[:, 1], target[:, 0])
    kappa = 2.0 * np.sin(alpha) / ld_actual
    delta = kinematic_steering(kappa, veh.wheelbase)
    if cfg.slip_compensation:
        # Steady state at lateral acceleration a_y = v^2 kappa: the rear axle drifts outwards by
        # its slip angle m lf a_y / (L C_r), and the front needs the understeer angle K a_y.
        a_y = v * v * kappa
        beta_r = veh.mass * veh.lf * a_y / (veh.wheelbase * veh.cornering_stiffness_rear)
        kappa = 2.0 * np.sin(alpha + beta_r) / ld_actual
        understeer = veh.mass / veh.wheelbase * (veh.lr / veh.cornering_stiffness_front
                                                 - veh.lf / veh.cornering_stiffness_rear)
        delta = kinematic_steering(kappa, veh.wheelbase) + understeer * v * v * kappa
    return np.clip(delta, -veh.max_steer, veh.max_steer), target


def _speed_limits(pts: np.ndarray, cfg: PurePursuitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Arc length (n, M) m along ``pts`` (n, M, 2) and the profile's speed limit there (n, M) m/s."""
    seg = np.diff(pts, axis=1)
    s = np.concatenate((np.zeros((pts.shape[0], 1)), np.cumsum(np.hypot(seg[..., 0], seg[..., 1]), axis=1)), axis=1)
    kappa = np.abs(polyline_curvature(pts, ends=True))
    if kappa.shape[1] >= 3:  # smooth lightly: 5 m waypoints make single-point curvature spikes
        padded = np.pad(kappa, ((0, 0), (1, 1)))
        kappa = np.maximum(kappa, (padded[:, :-2] + padded[:, 1:-1] + padded[:, 2:]) / 3.0)
    return s, braking_speed_profile(s, kappa, cfg.v_max, cfg.a_lat, cfg.a_brake, v_end=cfg.v_horizon_end)


def _throttle(pts: np.ndarray, v: np.ndarray, cfg: PurePursuitConfig, veh: VehicleParams) -> np.ndarray:
    """Throttle (n,) in [-1, 1]: proportional speed loop on the profile, drag feed-forward."""
    s, vlim = _speed_limits(pts, cfg)
    rows = np.arange(pts.shape[0])
    i0 = np.argmin(np.hypot(pts[..., 0], pts[..., 1]), axis=1)  # the car's projection: nearest point
    x0 = pts[rows, i0, 0]
    s_here = np.where(x0 <= 0, s[rows, i0], np.maximum(s[rows, i0] - x0, 0.0))
    v_target = _interp_rows(s_here + v * cfg.preview_time, s, vlim)
    ff = (veh.drag_coefficient * v * v + veh.rolling_resistance) / veh.max_drive_accel
    err = v_target - v
    # Braking: command the deceleration that removes the error, normalised by max braking.
    gain = np.where(err >= 0, cfg.speed_gain, cfg.speed_gain * veh.max_drive_accel / veh.max_brake_accel)
    return np.clip(ff + gain * err, -1.0, 1.0)


def pursuit_actions(obs: dict[str, np.ndarray], pending: np.ndarray, task: TaskSpec,
                    config: PurePursuitConfig | None = None,
                    delays: np.ndarray | float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The pure-pursuit law for a batch: actions (n, 2) in [-1, 1] and the pursuit targets (n, 2)
    in the world frame (m), for n cars.

    ``obs`` is the environment's observation with a leading batch axis (waypoints (n, M, 2),
    pose (n, 3), speed (n, 1)); ``pending`` (n, K, 2) each car's last K commands, oldest first
    (a :class:`mpc_gym.wrappers.CommandHistory`); ``task`` the contract (vehicle, plant, periods,
    delays); ``delays`` (s, scalar or (n,)) per-car delays on both channels instead of the task's
    (the batched simulation's ``delays``). Cars with a non-finite observation get
    :data:`BRAKE_COMMAND`.
    """
    cfg = config if config is not None else PurePursuitConfig()
    veh = task.vehicle
    wps = np.asarray(obs["waypoints"], dtype=float)
    pose = np.asarray(obs["pose"], dtype=float).reshape(-1, 3)
    n = pose.shape[0]
    speed = np.asarray(obs["speed"], dtype=float).reshape(n)
    if wps.ndim != 3 or wps.shape[0] != n or wps.shape[1] < 2:
        raise ValueError(f"waypoints must be (n={n}, M >= 2, 2), got shape {wps.shape}")
    valid = np.isfinite(pose).all(axis=1) & np.isfinite(speed) & np.isfinite(wps).all(axis=(1, 2))
    pose = np.where(valid[:, None], pose, 0.0)
    wps = np.where(valid[:, None, None], wps, np.arange(wps.shape[1])[None, :, None] * (1.0, 0.0))
    v = np.where(valid, np.maximum(speed, 0.0), 0.0)
    x, y, psi = pose[:, 0], pose[:, 1], pose[:, 2]
    xr, yr = along_heading(x, y, psi, -rear_axle_offset(task))  # the rear axle
    local = to_car_frame(wps, xr, yr, psi)
    now = np.column_stack((np.zeros((n, 3)), v))
    # Where the rear axle will be when this command acts (car frame now).
    px, py, ph, pv = (predict_through_delay(now, pending, task, delays=delays) if cfg.latency_compensation
                      else now).T
    pts = to_car_frame(local, px, py, ph)
    delta, target = _steer(pts, pv, cfg, veh)
    throttle = _throttle(pts, pv, cfg, veh)
    actions = np.clip(np.column_stack((delta / veh.max_steer, throttle)), -1.0, 1.0)
    actions[~valid] = BRAKE_COMMAND
    target_world = to_world_frame(to_world_frame(target[:, None, :], px, py, ph), xr, yr, psi)[:, 0]
    return actions, target_world


class PurePursuitAgent:
    """Pure pursuit with a curvature speed profile; stable-baselines3's ``predict`` interface.

    Built from a :class:`mpc_gym.task.TaskSpec` (:meth:`from_task`, :meth:`for_env`) for
    ``batch`` cars (1: one observation dict at a time).
    """

    def __init__(self, config: PurePursuitConfig | None = None, task: TaskSpec | None = None, batch: int = 1) -> None:
        self.config = config if config is not None else PurePursuitConfig()
        if not isinstance(self.config, PurePursuitConfig):
            raise ValueError(f"config must be a PurePursuitConfig, got {type(self.config).__name__}")
        self.task = task if task is not None else TaskSpec()
        if not isinstance(self.task, TaskSpec):
            raise ValueError(f"task must be a mpc_gym.task.TaskSpec (env.unwrapped.task), got {type(self.task).__name__}")
        self.vehicle = self.task.vehicle
        self.history = CommandHistory(batch, self.task.pending_slots)
        """The commands sent, per car (the pipeline the prediction rolls through)."""
        self.targets = np.zeros((self.history.batch, 2))
        """World-frame pursuit targets of the last step, (batch, 2) m (for overlays)."""

    @classmethod
    def from_task(cls, task: TaskSpec, config: PurePursuitConfig | None = None, batch: int = 1) -> "PurePursuitAgent":
        """An agent for ``task`` (delays, periods, vehicle, plant) driving ``batch`` cars."""
        return cls(config, task, batch)

    @classmethod
    def for_env(cls, env: Any, config: PurePursuitConfig | None = None) -> "PurePursuitAgent":
        """:meth:`from_task` for ``env.unwrapped.task``."""
        return cls.from_task(env.unwrapped.task, config)

    @property
    def target(self) -> np.ndarray:
        """World-frame pursuit target of the first car's last step, (2,) m."""
        return self.targets[0]

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the commands sent by the cars in ``mask`` (bool (batch,); all when None)."""
        self.history.reset(mask)

    # Acting ----------------------------------------------------------------------------------
    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Actions float32 in [-1, 1]: (2,) for one observation dict, (n, 2) for a batch of n.

        ``episode_start`` (bool or (n,) bools) forgets the pipeline of the cars starting afresh.
        ValueError when n differs from the agent's ``batch``.
        """
        pose = np.asarray(observation["pose"], dtype=float)
        batched = pose.ndim == 2
        n = pose.shape[0] if batched else 1
        if n != self.history.batch:
            raise ValueError(f"agent built for {self.history.batch} car(s), got {n} observations; "
                             f"build it with PurePursuitAgent.from_task(task, batch={n})")
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
            if starts.any():
                self.reset(starts.copy())
        obs = observation if batched else {k: np.asarray(v)[None] for k, v in observation.items()}
        actions, self.targets = pursuit_actions(obs, self.history.commands, self.task, self.config)
        self.history.push(actions)
        out = actions.astype(np.float32)
        return (out if batched else out[0]), state
