"""A geometric baseline: pure pursuit steering with a curvature-based speed profile.

The benchmark's context agent: no optimisation, no learning, just geometry. Per control step:

1. **Latency.** The car is predicted forward through the actuation delay with the kinematic
   bicycle and the commands still in the pipeline (the same cheap idea as the MPC's latency
   compensation), so the command is computed for the pose at which it will take effect.
2. **Steering (pure pursuit).** From the rear axle, the target is the point of the waypoint
   polyline at distance ``Ld = clip(lookahead_gain * v + lookahead_min, lookahead_min,
   lookahead_max)``; the steering angle is ``atan(2 L sin(alpha) / Ld)`` with ``alpha`` the
   bearing of the target in the car frame (the circle through the rear axle and the target).
3. **Speed.** The curvature of the waypoints (heading change per metre) limits the speed to
   ``sqrt(a_lat / |kappa|)``, capped by ``v_max``; a backward pass with ``a_brake`` makes every
   later limit reachable, starting from ``v_horizon_end`` at the last visible waypoint (what lies
   beyond is unknown). Throttle is a proportional speed loop with a drag feed-forward.

Units: metres, seconds, radians, m/s, m/s^2. Actions are normalised like the environment's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from mpc_gym.vehicle import VehicleParams

__all__ = ["PurePursuitConfig", "PurePursuitAgent"]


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
    """Predict the car through the delay with the commands still in the pipeline."""
    slip_compensation: bool = True
    """Correct for the tyres' steady-state slip (dynamic plant): aim along the rear axle's course
    rather than its heading, and add the understeer angle ``K v^2 kappa``."""
    delay: float = 0.1
    """Actuation delay, s (set from the environment by :meth:`PurePursuitAgent.for_env`)."""
    control_dt: float = 0.05
    """Control period, s."""
    reference_point_offset: float = 0.0
    """Distance from the rear axle forward to the observed pose point, m (``lr`` on the dynamic
    plant, 0 on the kinematic one)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"PurePursuitConfig.{f.name} must be a finite number >= 0, got {value!r}")
        for name in ("lookahead_min", "a_lat", "a_brake", "v_max", "control_dt"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PurePursuitConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.lookahead_max < self.lookahead_min:
            raise ValueError("PurePursuitConfig.lookahead_max must be >= lookahead_min")


def _car_frame(points: np.ndarray, x: float, y: float, psi: float) -> np.ndarray:
    """World points (M, 2) into the frame at (x, y) heading psi: x forward, y left (m)."""
    c, s = math.cos(psi), math.sin(psi)
    d = points - (x, y)
    return np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))


def polyline_curvature(points: np.ndarray) -> np.ndarray:
    """Curvature (1/m) at each point of a polyline: heading change over the adjacent arc."""
    n = len(points)
    if n < 3:
        return np.zeros(n)
    seg = np.diff(points, axis=0)
    ds = np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-6)
    head = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    kappa = np.zeros(n)
    kappa[1:-1] = np.diff(head) / (0.5 * (ds[:-1] + ds[1:]))
    kappa[0], kappa[-1] = kappa[1], kappa[-2]
    return kappa


class PurePursuitAgent:
    """Pure pursuit with a curvature speed profile; stable-baselines3's ``predict`` interface."""

    def __init__(self, config: PurePursuitConfig | None = None, vehicle: VehicleParams | None = None) -> None:
        self.config = config if config is not None else PurePursuitConfig()
        if not isinstance(self.config, PurePursuitConfig):
            raise ValueError(f"config must be a PurePursuitConfig, got {type(self.config).__name__}")
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        self.target = np.zeros(2)
        """World-frame pursuit target of the last step, m (for overlays)."""
        self.reset()

    @classmethod
    def for_env(cls, env: Any, config: PurePursuitConfig | None = None) -> "PurePursuitAgent":
        """An agent configured from ``env``: delay, control period, vehicle, reference point."""
        base = env.unwrapped
        vehicle: VehicleParams = getattr(base, "vehicle", VehicleParams())
        plant = getattr(base, "plant", "dynamic")
        cfg = config if config is not None else PurePursuitConfig()
        cfg = replace(cfg, delay=float(base.delay), control_dt=float(base.control_dt),
                      reference_point_offset=vehicle.lr if plant == "dynamic" else 0.0)
        return cls(cfg, vehicle)

    def reset(self) -> None:
        """Forget the commands sent in the episode."""
        self._commands: list[tuple[float, float]] = []

    # Acting ----------------------------------------------------------------------------------
    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action float32 (2,) in [-1, 1] for one observation dict (or (1, 2) for a batch of one)."""
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        pose = np.asarray(observation["pose"], dtype=float)
        batched = pose.ndim == 2
        obs = {k: np.asarray(v)[0] for k, v in observation.items()} if batched else observation
        action = np.nan_to_num(self._act(obs), nan=0.0)
        action = np.clip(action, -1.0, 1.0)
        self._commands.append((float(action[0]), float(action[1])))
        if len(self._commands) > 64:
            del self._commands[:-32]
        out = action.astype(np.float32)
        return (out[None, :] if batched else out), state

    def _act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cfg, veh = self.config, self.vehicle
        x, y, psi = (float(q) for q in np.asarray(obs["pose"], dtype=float).ravel()[:3])
        v = max(float(np.asarray(obs["speed"], dtype=float).ravel()[0]), 0.0)
        if not all(math.isfinite(q) for q in (x, y, psi, v)):
            return np.array([0.0, -0.5])
        off = cfg.reference_point_offset
        xr, yr = x - off * math.cos(psi), y - off * math.sin(psi)
        wps = np.asarray(obs["waypoints"], dtype=float).reshape(-1, 2)
        wps = wps[np.all(np.isfinite(wps), axis=1)]
        if len(wps) < 2:
            return np.array([0.0, -0.5])
        local = _car_frame(wps, xr, yr, psi)
        # Where the rear axle will be when this command acts.
        px, py, ph, pv = self._predict_through_delay(v) if cfg.latency_compensation else (0.0, 0.0, 0.0, v)
        c, s = math.cos(ph), math.sin(ph)
        d = local - (px, py)
        pts = np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))
        steer = self._steer(pts, pv)
        throttle = self._throttle(pts, pv)
        self.target = self._last_target_world(xr, yr, psi, px, py, ph)
        return np.array([steer / veh.max_steer, throttle])

    def _predict_through_delay(self, v: float) -> tuple[float, float, float, float]:
        """Car-frame rear-axle pose (x, y, psi) and speed after the delay, from the pipeline.

        A command sent ``j`` control periods ago acts from ``delay - j * control_dt`` from now
        on; the kinematic bicycle is stepped at 10 ms through the delay.
        """
        cfg, veh = self.config, self.vehicle
        steps = int(round(cfg.delay / 0.01))
        x = y = h = 0.0
        cmds = self._commands
        dt = 0.01
        for i in range(steps):
            tau = i * dt
            j = max(1, math.ceil((cfg.delay - tau) / cfg.control_dt - 1e-9))
            steer, thr = cmds[-j] if j <= len(cmds) else (0.0, 0.0)
            delta = steer * veh.max_steer
            x += v * math.cos(h) * dt
            y += v * math.sin(h) * dt
            h += v * math.tan(delta) / veh.wheelbase * dt
            accel = (veh.max_drive_accel * thr if thr >= 0 else veh.max_brake_accel * thr)
            accel -= veh.drag_coefficient * v * v + (veh.rolling_resistance if v > 0.1 else 0.0)
            v = max(v + accel * dt, 0.0)
        return x, y, h, v

    def _steer(self, pts: np.ndarray, v: float) -> float:
        """Pure-pursuit steering angle (rad) towards the lookahead point of ``pts`` (car frame)."""
        cfg, veh = self.config, self.vehicle
        ld = min(max(cfg.lookahead_gain * v + cfg.lookahead_min, cfg.lookahead_min), cfg.lookahead_max)
        dist = np.hypot(pts[:, 0], pts[:, 1])
        ahead = np.flatnonzero((dist >= ld) & (pts[:, 0] > 0))
        if len(ahead) == 0:
            target = pts[-1]
        else:
            k = int(ahead[0])
            if k == 0:
                target = pts[0]
            else:  # interpolate the crossing of the lookahead circle on segment k-1 -> k
                a, b = pts[k - 1], pts[k]
                da, db = dist[k - 1], dist[k]
                t = 0.0 if db == da else min(max((ld - da) / (db - da), 0.0), 1.0)
                target = a + t * (b - a)
        self._target_local = target
        ld_actual = max(float(np.hypot(*target)), 1e-3)
        alpha = math.atan2(target[1], target[0])
        kappa = 2.0 * math.sin(alpha) / ld_actual
        delta = math.atan(veh.wheelbase * kappa)
        if cfg.slip_compensation:
            # Steady state at lateral acceleration a_y = v^2 kappa: the rear axle drifts outwards by
            # its slip angle m lf a_y / (L C_r), and the front needs the understeer angle K a_y.
            a_y = v * v * kappa
            beta_r = veh.mass * veh.lf * a_y / (veh.wheelbase * veh.cornering_stiffness_rear)
            alpha_c = alpha + beta_r
            kappa = 2.0 * math.sin(alpha_c) / ld_actual
            understeer = veh.mass / veh.wheelbase * (veh.lr / veh.cornering_stiffness_front
                                                     - veh.lf / veh.cornering_stiffness_rear)
            delta = math.atan(veh.wheelbase * kappa) + understeer * v * v * kappa
        return float(np.clip(delta, -veh.max_steer, veh.max_steer))

    def speed_limits(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length (m) along ``pts`` and the profile's speed limit there (m/s)."""
        cfg = self.config
        seg = np.diff(pts, axis=0)
        ds = np.hypot(seg[:, 0], seg[:, 1])
        s = np.concatenate(([0.0], np.cumsum(ds)))
        kappa = np.abs(polyline_curvature(pts))
        # Smooth lightly: 5 m waypoints make single-point curvature spikes.
        if len(kappa) >= 3:
            kappa = np.maximum(kappa, np.convolve(kappa, [1 / 3, 1 / 3, 1 / 3], mode="same"))
        v = np.minimum(cfg.v_max, np.sqrt(cfg.a_lat / np.maximum(kappa, 1e-9)))
        v[-1] = min(v[-1], cfg.v_horizon_end)
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * cfg.a_brake * ds[i]))
        return s, v

    def _throttle(self, pts: np.ndarray, v: float) -> float:
        """Throttle in [-1, 1]: proportional speed loop on the profile, drag feed-forward."""
        cfg, veh = self.config, self.vehicle
        # Arc length of the car's own projection onto the polyline (nearest point).
        s, vlim = self.speed_limits(pts)
        i0 = int(np.argmin(np.hypot(pts[:, 0], pts[:, 1])))
        s_here = s[i0] if pts[i0, 0] <= 0 else max(s[i0] - pts[i0, 0], 0.0)
        v_target = float(np.interp(s_here + v * cfg.preview_time, s, vlim))
        ff = (veh.drag_coefficient * v * v + veh.rolling_resistance) / veh.max_drive_accel
        err = v_target - v
        if err >= 0:
            return float(np.clip(ff + cfg.speed_gain * err, -1.0, 1.0))
        # Braking: command the deceleration that removes the error, normalised by max braking.
        return float(np.clip(ff + cfg.speed_gain * err * veh.max_drive_accel / veh.max_brake_accel, -1.0, 1.0))

    def _last_target_world(self, xr: float, yr: float, psi: float, px: float, py: float, ph: float) -> np.ndarray:
        t = getattr(self, "_target_local", np.zeros(2))
        # predicted frame -> car frame -> world
        cx = px + math.cos(ph) * t[0] - math.sin(ph) * t[1]
        cy = py + math.sin(ph) * t[0] + math.cos(ph) * t[1]
        return np.array((xr + math.cos(psi) * cx - math.sin(psi) * cy, yr + math.sin(psi) * cx + math.cos(psi) * cy))
