"""A CasADi model predictive controller for ``mpc_gym/TrackFollow-v0``.

It descends from the classic "MPC around the lake track" controller (kinematic bicycle, cubic fit
of the waypoints in the car frame, latency compensated by predicting the car forward), kept as
the preset :meth:`MPCConfig.udacity`. The default configuration (:meth:`MPCConfig.default`)
adds, each behind its own switch:

* ``reference="path"``: per-stage reference points and headings sampled along the waypoint
  polyline at the predicted progress, instead of a cubic ``y(x)`` (hairpins, long horizons);
* ``speed_profile=True``: a curvature-aware reference speed ``min(ref_v, sqrt(a_lat/|kappa|))``
  with a braking backward pass along the visible waypoints;
* ``lateral_accel_limit=True``: the friction limit ``v^2 |kappa| <= a_lat_max`` on the curvature
  of the reference at every stage (a stiff soft constraint, weight ``weights.speed_limit``);
* ``longitudinal="throttle_map"``: the environment's own throttle/brake/drag map
  (:func:`mpc_gym.vehicle.longitudinal_accel`) instead of ``v' = throttle``;
* ``small_angle=False``: ``psi' = v tan(delta) / L`` exactly as the plant;
* the pose is converted to the rear axle the kinematic model is written for
  (``reference_point_offset``, set from the plant by :meth:`MPCAgent.for_env`).

The solver (``solver="sqp_c"``) is a condensed Gauss-Newton SQP generated as C and compiled once
(see :mod:`agents.mpc_solvers`); IPOPT is the reference and fallback.

Usage::

    env = gymnasium.make("mpc_gym/TrackFollow-v0", track="lakeside")
    agent = MPCAgent.for_env(env)
    obs, info = env.reset(seed=0)
    action, _ = agent.predict(obs)
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from mpc_gym.vehicle import SCALAR_OPS, VehicleParams, rk2_step

from .mpc_model import NU, build_problem, make_rhs, slip_model
from .mpc_solvers import IpoptSolver, SQPSolver, SolveResult, make_solver
from .waypoints import Path, fit_poly3, speed_profile, to_car_frame, to_world_frame

__all__ = ["MPCWeights", "MPCConfig", "MPCAgent"]

MPH = 0.44704
"""One mile per hour in m/s."""


@dataclass(frozen=True)
class MPCWeights:
    """Cost weights (each multiplies a squared term summed over the horizon).

    The field defaults are the classic lake-track controller's common practice (errors in the
    thousands, the steering rate in the hundreds, the rest small), used by
    :meth:`MPCConfig.udacity`. On the dynamic plant with 100 ms delay those weights start a weave
    at 20 m/s that grows into a spin; :meth:`tuned` lowers the lateral gain and raises the
    steering-rate weight, which removes it up to top speed.
    """

    cte: float = 2000.0
    """Lateral (cross-track) error, per m^2."""
    epsi: float = 2000.0
    """Heading error, per rad^2."""
    v: float = 1.0
    """Speed error, per (m/s)^2."""
    steer: float = 5.0
    """Steering angle, per rad^2."""
    throttle: float = 5.0
    """Throttle (normalised), per unit^2."""
    steer_rate: float = 200.0
    """Steering change between stages, per rad^2."""
    throttle_rate: float = 10.0
    """Throttle change between stages, per unit^2."""
    speed_limit: float = 1000.0
    """Excess over the lateral-acceleration speed limit, per (m/s)^2 (soft constraint)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"MPCWeights.{f.name} must be a finite number >= 0, got {value!r}")

    @classmethod
    def tuned(cls) -> "MPCWeights":
        """The default configuration's weights: the classic ones with cte = 500 and steer_rate =
        20,000 (scaled further with speed by ``MPCConfig.steer_rate_speed``)."""
        return cls(cte=500.0, steer_rate=20_000.0)


@dataclass(frozen=True)
class MPCConfig:
    """Configuration of :class:`MPCAgent`; override fields with :func:`dataclasses.replace`.

    Use :meth:`default` (the fast, grip-aware controller) or :meth:`udacity` (the classic
    lake-track formulation); :meth:`MPCAgent.for_env` fills in delay, control period and the
    reference point from the environment.
    """

    N: int = 10
    """Horizon length, stages."""
    dt: float = 0.1
    """Stage duration, s."""
    substeps: int = 1
    """RK2 steps per stage in the model."""
    ref_v: float = 44.0
    """Reference (maximum) speed, m/s."""
    weights: MPCWeights = field(default_factory=MPCWeights.tuned)
    """Cost weights."""
    steer_bound: float = 1.0
    """Steering bound, normalised (1.0 = the 25 degree lock)."""
    throttle_bounds: tuple[float, float] = (-1.0, 1.0)
    """Throttle bounds (min, max), normalised; negative brakes."""
    solver: str = "sqp_c"
    """"sqp_c" (compiled Gauss-Newton SQP), "sqp" (same, uncompiled) or "ipopt"."""
    qp_solver: str = "daqp"
    """Dense QP solver inside the SQP: "daqp" or "qrqp"."""
    max_iter: int = 20
    """SQP iteration limit."""
    tol: float = 1e-8
    """SQP convergence: inf-norm of the step (normalised controls)."""
    accept_tol: float = 1e-2
    """A solve that hits ``max_iter`` is still used when its last step is below this (counted as
    "not_converged"); above it the agent falls back to the previous plan."""
    latency_compensation: bool = True
    """Predict the car through the delay with the commands still in the pipeline."""
    delay: float = 0.1
    """Actuation delay of steering, s (for the compensation)."""
    throttle_delay: float | None = None
    """Actuation delay of throttle, s; None = ``delay``."""
    control_dt: float = 0.05
    """Control period of the environment, s."""
    physics_dt: float = 0.01
    """Step used to predict through the delay, s."""
    reference: str = "path"
    """"path" (points along the waypoints at the predicted progress) or "poly3" (classic cubic)."""
    tyre_slip: bool = True
    """Correct the kinematic model with the dynamic plant's steady-state tyre slip: the rear axle
    travels at the slip angle, the heading error is measured on the direction of travel, and the
    steering command adds the understeer angle for the planned lateral acceleration
    (:class:`agents.mpc_model.SlipModel`)."""
    poly_fit_distance: float = 40.0
    """With ``reference="poly3"``: fit the cubic to the waypoints within this arc length, m (the
    lake-track simulator sent six waypoints, a few tens of metres)."""
    small_angle: bool = False
    """Model ``psi' = v delta / L`` (classic) instead of ``v tan(delta) / L``."""
    longitudinal: str = "throttle_map"
    """"throttle_map" (the environment's map, drag included) or "classic" (``v' = accel_gain u``)."""
    throttle_smoothing: float = 0.02
    """Width of the smoothed kink of the throttle map at zero in the model, normalised throttle
    (0 = the plant's exact map; see :func:`agents.mpc_model._ops`)."""
    accel_gain: float = 1.0
    """Acceleration per unit throttle of the classic longitudinal model, m/s^2."""
    speed_profile: bool = True
    """Curvature-aware reference speed from the waypoints."""
    a_lat_ref: float = 7.5
    """Lateral acceleration of the reference speed profile, m/s^2."""
    a_brake_ref: float = 6.0
    """Braking deceleration assumed by the profile's backward pass, m/s^2."""
    lateral_accel_limit: bool = True
    """Limit ``v^2 |kappa_ref| <= a_lat_max`` at every stage (soft, ``weights.speed_limit``)."""
    friction_circle: bool = False
    """Make the limit a friction circle ``sqrt(a_x^2 + (v^2 kappa_ref)^2) <= a_lat_max`` (the
    plant's tyres lose lateral grip while driving or braking hard), and let the speed profile's
    braking share that circle with cornering."""
    a_lat_max: float = 8.0
    """Lateral acceleration limit of that constraint, m/s^2."""
    reference_point_offset: float = 0.0
    """Distance from the rear axle forward to the pose point, m (the CoG ``lr`` on the dynamic
    plant, 0 on the kinematic one). Errors are measured at the pose point."""
    steer_rate_speed: float = 20.0
    """Above this speed (m/s) the steering-rate weight grows with ``(v / steer_rate_speed)^2``
    (v the speed when the plan starts); 0 disables. Damps the weave at high speed."""
    brake_fallback: float = -0.5
    """Throttle of the safe braking command used when no plan is available, normalised."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ValueError(f"MPCConfig.{name} {why}, got {getattr(self, name)!r}")

        if not isinstance(self.N, int) or self.N < 2:
            bad("N", "must be an integer >= 2")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            bad("substeps", "must be an integer >= 1")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            bad("max_iter", "must be an integer >= 1")
        for name in ("dt", "ref_v", "control_dt", "physics_dt", "tol", "accept_tol", "poly_fit_distance", "a_lat_ref", "a_brake_ref",
                     "a_lat_max", "accel_gain"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                bad(name, "must be a finite number > 0")
        for name in ("delay", "reference_point_offset", "steer_rate_speed", "throttle_smoothing"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                bad(name, "must be a finite number >= 0")
        if self.throttle_delay is not None and not (math.isfinite(self.throttle_delay) and self.throttle_delay >= 0):
            bad("throttle_delay", "must be None or a finite number >= 0")
        if not isinstance(self.weights, MPCWeights):
            bad("weights", "must be an MPCWeights")
        if not (0 < self.steer_bound <= 1):
            bad("steer_bound", "must be in (0, 1]")
        lo, hi = self.throttle_bounds
        if not (-1 <= lo < hi <= 1):
            bad("throttle_bounds", "must be (min, max) with -1 <= min < max <= 1")
        if not (-1 <= self.brake_fallback <= 0):
            bad("brake_fallback", "must be in [-1, 0]")
        choices = {"solver": ("sqp_c", "sqp", "ipopt"), "qp_solver": ("daqp", "qrqp"),
                   "reference": ("path", "poly3"), "longitudinal": ("throttle_map", "classic")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                bad(name, f"must be one of {allowed}")

    @property
    def horizon_time(self) -> float:
        """Prediction horizon, s."""
        return self.N * self.dt

    @classmethod
    def default(cls, **overrides: Any) -> "MPCConfig":
        """The grip-aware default (see the module docstring)."""
        return replace(cls(), **overrides)

    @classmethod
    def udacity(cls, **overrides: Any) -> "MPCConfig":
        """The classic lake-track controller: cubic fit, ``v/L delta``, ``v' = throttle``,
        constant reference speed, no friction constraint. Its reference speed (35 mph) is the
        one that "just makes all corners" of the lakeside track on the dynamic plant."""
        base = cls(
            reference="poly3",
            small_angle=True,
            longitudinal="classic",
            accel_gain=1.0,
            speed_profile=False,
            lateral_accel_limit=False,
            friction_circle=False,
            tyre_slip=False,
            weights=MPCWeights(),
            steer_rate_speed=0.0,
            ref_v=35 * MPH,
        )
        return replace(base, **overrides)


_RUNTIME_FIELDS = dict(ref_v=1.0, latency_compensation=True, delay=0.0, throttle_delay=None, control_dt=1.0,
                      physics_dt=1.0, speed_profile=True, a_lat_ref=1.0, a_brake_ref=1.0, brake_fallback=0.0,
                      poly_fit_distance=1.0)
"""Configuration fields that only change parameter values, not the compiled problem."""
_BUILT: dict[tuple[MPCConfig, VehicleParams], tuple[Any, Any]] = {}


def _build(cfg: MPCConfig, vehicle: VehicleParams) -> tuple[Any, IpoptSolver | SQPSolver]:
    """Problem and solver for ``cfg`` (shared between agents with the same structure)."""
    key = (replace(cfg, **_RUNTIME_FIELDS), vehicle)
    if key not in _BUILT:
        problem = build_problem(cfg, vehicle)
        _BUILT[key] = (problem, make_solver(problem, cfg.solver, cfg.qp_solver, cfg.max_iter, cfg.tol,
                                            cfg.accept_tol))
    return _BUILT[key]


@dataclass
class _History:
    commands: list[tuple[float, float]] = field(default_factory=list)
    """Model inputs of the commands sent, oldest first (normalised kinematic steering, throttle);
    equal to the commands themselves unless ``tyre_slip`` adds the understeer angle."""


class MPCAgent:
    """Model predictive controller with stable-baselines3's ``predict`` interface.

    Attributes for the renderer (world frame, m): :attr:`predicted_path` (N+1, 2), the model's
    predicted positions of the pose point, green overlay; :attr:`reference_path` (K, 2), the
    fitted reference, yellow overlay. :attr:`last_result` is the last :class:`SolveResult`.
    """

    def __init__(self, config: MPCConfig | None = None, vehicle: VehicleParams | None = None) -> None:
        self.config = config if config is not None else MPCConfig.default()
        if not isinstance(self.config, MPCConfig):
            raise ValueError(f"config must be an MPCConfig, got {type(self.config).__name__}")
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        cfg = self.config
        self.problem, self.solver = _build(cfg, self.vehicle)
        self.layout = self.problem.layout
        self._p = np.zeros(self.layout.size)
        self._slip = slip_model(self.vehicle) if cfg.tyre_slip else None
        self._v_apply = 0.0
        self._kappa_apply = 0.0
        self.reset()

    @classmethod
    def for_env(cls, env: Any, config: MPCConfig | None = None) -> "MPCAgent":
        """An agent configured from ``env`` (delay, control period, vehicle, reference point).

        When the environment renders, the agent feeds its overlays (green prediction, yellow
        reference) through ``env.unwrapped.set_overlay`` after every solve. On the kinematic
        plant (which does not slip) the tyre-slip correction is switched off.
        """
        base = env.unwrapped
        cfg = config if config is not None else MPCConfig.default()
        vehicle: VehicleParams = getattr(base, "vehicle", VehicleParams())
        plant = getattr(base, "plant", "dynamic")
        steer_delay = float(getattr(base, "steer_delay", base.delay))
        throttle_delay = float(getattr(base, "throttle_delay", base.delay))
        cfg = replace(
            cfg,
            delay=steer_delay,
            throttle_delay=throttle_delay,
            control_dt=float(base.control_dt),
            physics_dt=float(getattr(base, "physics_dt", 0.01)),
            reference_point_offset=vehicle.lr if plant == "dynamic" else 0.0,
        )
        if plant != "dynamic" and cfg.tyre_slip:
            cfg = replace(cfg, tyre_slip=False)  # the kinematic plant does not slip
        agent = cls(cfg, vehicle)
        agent._env = base
        return agent

    # Episode state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode: command history, warm start, plan; keeps the solve statistics."""
        self._history = _History()
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self._plan_states: np.ndarray | None = None
        self.predicted_path = np.zeros((0, 2))
        self.reference_path = np.zeros((0, 2))
        self.last_result: SolveResult | None = None
        if not hasattr(self, "_times"):
            self.reset_stats()

    def reset_stats(self) -> None:
        """Clear the per-solve statistics."""
        self._times: list[float] = []
        self._iters: list[int] = []
        self._statuses: list[str] = []
        self.fallbacks = 0
        self.brakes = 0

    # Statistics ------------------------------------------------------------------------------
    def solve_stats(self) -> dict[str, Any]:
        """Summary of all solves since :meth:`reset_stats`: wall time (ms) median/p99/max,
        iterations, failures (solver reported no usable solution), fallbacks to the shifted plan
        and safe-braking commands."""
        t = np.asarray(self._times) * 1e3
        it = np.asarray(self._iters, dtype=float)
        statuses: dict[str, int] = {}
        for s in self._statuses:
            statuses[s] = statuses.get(s, 0) + 1
        return {
            "solver": self.solver.name,
            "solves": int(len(t)),
            "median_ms": float(np.median(t)) if len(t) else math.nan,
            "p99_ms": float(np.percentile(t, 99)) if len(t) else math.nan,
            "max_ms": float(np.max(t)) if len(t) else math.nan,
            "mean_iterations": float(np.mean(it)) if len(it) else math.nan,
            "max_iterations": int(np.max(it)) if len(it) else 0,
            "failures": int(sum(1 for s in self._statuses if s not in ("ok", "max_iter"))),
            "not_converged": statuses.get("max_iter", 0),
            "fallbacks": self.fallbacks,
            "brakes": self.brakes,
            "statuses": statuses,
        }

    # Acting ----------------------------------------------------------------------------------
    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action for ``observation`` (a single observation dict, or a batch of one from a VecEnv).

        Returns ``(action, state)`` as stable-baselines3 does: action float32 in [-1, 1], shape (2,)
        (or (1, 2) for a batched observation); ``state`` is passed through. Never raises on bad
        observations: it falls back to the previous plan or a braking command.
        """
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        pose = np.asarray(observation["pose"], dtype=float)
        batched = pose.ndim == 2
        if batched:
            obs = {k: np.asarray(v)[0] for k, v in observation.items()}
        else:
            obs = observation
        try:
            model_u = self._act(obs)
        except Exception:  # noqa: BLE001 - never raise mid-episode; count and fall back
            self._statuses.append("exception")
            model_u = self._fallback()
        model_u = np.clip(np.nan_to_num(np.asarray(model_u, dtype=np.float64), nan=0.0), -1.0, 1.0)
        action = model_u.copy()
        if self._slip is not None:
            # Feedforward: the understeer angle for the reference's lateral acceleration.
            a_y = self._v_apply ** 2 * self._kappa_apply
            a_y = max(-self._slip.a_max, min(self._slip.a_max, a_y))
            action[0] = model_u[0] + self._slip.understeer(a_y) / self.vehicle.max_steer
        action = np.clip(np.nan_to_num(action, nan=0.0), -1.0, 1.0)
        self._history.commands.append((float(model_u[0]), float(model_u[1])))
        if len(self._history.commands) > 64:
            del self._history.commands[:-32]
        out = action.astype(np.float32)
        return (out[None, :] if batched else out), state

    def _act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cfg, veh, lay = self.config, self.vehicle, self.layout
        x, y, psi = (float(v) for v in np.asarray(obs["pose"], dtype=float).ravel()[:3])
        v = float(np.asarray(obs["speed"], dtype=float).ravel()[0])
        if not all(math.isfinite(q) for q in (x, y, psi, v)):
            self._statuses.append("bad_observation")
            return self._fallback()
        v = max(v, 0.0)
        off = cfg.reference_point_offset
        # Car frame at the rear axle.
        xr, yr = x - off * math.cos(psi), y - off * math.sin(psi)
        wps = np.asarray(obs.get("waypoints", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
        local = to_car_frame(wps, xr, yr, psi) if len(wps) else np.zeros((0, 2))
        path = Path(local)
        kappa_path = path.curvature()
        self._kappa_apply = 0.0
        x0 = self._latency_state(v, float(np.interp(0.0, path.s, kappa_path)))
        self._v_apply = float(x0[3])
        p = self._p
        p[:] = 0.0
        p[lay.x0] = x0
        last = self._history.commands[-1] if self._history.commands else (0.0, 0.0)
        p[lay.u_prev] = last
        s_stage = self._stage_progress(path, x0)
        kappa_stage = np.interp(s_stage, path.s, kappa_path)
        p[lay.kappa] = kappa_stage
        self._kappa_apply = float(np.interp(s_stage[0] - self._v_apply * cfg.dt, path.s, kappa_path))
        if cfg.reference == "poly3":
            near = path.points[path.s <= max(cfg.poly_fit_distance, 1.0)]
            p[lay.poly] = fit_poly3(near if len(near) >= 2 else local)
        px, py, ph = path.sample(s_stage)
        p[lay.xr], p[lay.yr], p[lay.psir] = px, py, ph
        if cfg.lateral_accel_limit:
            kappa = np.abs(kappa_stage)
            p[lay.vmax] = np.minimum(np.sqrt(cfg.a_lat_max / np.maximum(kappa, 1e-6)), 1e3)
        if cfg.speed_profile:
            grip = cfg.a_lat_max if (cfg.friction_circle and cfg.lateral_accel_limit) else None
            prof = speed_profile(path, cfg.ref_v, cfg.a_lat_ref, cfg.a_brake_ref, grip)
            p[lay.vref] = np.interp(s_stage, path.s, prof)
        else:
            p[lay.vref] = cfg.ref_v
        u_init = self._warm_start()
        t0 = time.perf_counter()
        result = self.solver.solve(p, u_init)
        self._times.append(time.perf_counter() - t0)
        self._iters.append(result.iterations)
        self._statuses.append(result.status)
        self.last_result = result
        if not result.success or not np.all(np.abs(result.u) <= 1.0 + 1e-6):
            return self._fallback()
        self._plan = np.clip(result.u, -1.0, 1.0)
        self._plan_age = 0
        self._plan_states = result.states
        self._update_overlays(result.states, path, local, xr, yr, psi)
        env = getattr(self, "_env", None)
        if env is not None and getattr(env, "render_mode", None) and hasattr(env, "set_overlay"):
            for name, (points, colour) in self.overlays().items():
                env.set_overlay(name, points, colour)
        return self._plan[0].copy()

    def _latency_state(self, v: float, kappa: float = 0.0) -> np.ndarray:
        """Car-frame state (rear axle) when the next command takes effect.

        Rolls the model forward through the delay at ``physics_dt`` with the commands still in the
        pipeline: at time tau in [0, delay) the command acting is the last one sent at or before
        tau - delay (the commands sent before now, at multiples of ``control_dt`` in the past).
        """
        cfg = self.config
        state = (0.0, 0.0, 0.0, v)
        t_delay = cfg.throttle_delay if cfg.throttle_delay is not None else cfg.delay
        horizon = max(cfg.delay, t_delay)
        if not cfg.latency_compensation or horizon <= 0:
            return np.array(state)
        veh = self.vehicle
        steps = int(round(horizon / cfg.physics_dt))
        cmds = self._history.commands
        ops = SCALAR_OPS

        def sent_before(tau: float, delay: float, idx: int) -> float:
            # Commands were sent at times -control_dt * j (j = 1 is the last one).
            j = math.ceil((delay - tau) / cfg.control_dt - 1e-9)
            if j < 1:
                j = 1  # the command being computed now: not known, hold the last one
            if j > len(cmds):
                return 0.0  # the line starts with the neutral command
            return cmds[-j][idx]

        rhs = make_rhs(cfg, veh, kappa)
        for i in range(steps):
            tau = i * cfg.physics_dt
            steer = sent_before(tau, cfg.delay, 0) if tau < cfg.delay else (cmds[-1][0] if cmds else 0.0)
            thr = sent_before(tau, t_delay, 1) if tau < t_delay else (cmds[-1][1] if cmds else 0.0)
            delta = steer * veh.max_steer
            if cfg.small_angle:
                delta = math.atan(delta)  # so that tan(delta) in the model gives v delta / L
            state = rk2_step(rhs, state, delta, thr, cfg.physics_dt, veh, ops)
            state = (state[0], state[1], state[2], max(state[3], 0.0))
        return np.array(state)

    def _stage_progress(self, path: Path, x0: np.ndarray) -> np.ndarray:
        """Arc length along ``path`` of each stage's predicted pose point (N,), m."""
        cfg = self.config
        off = cfg.reference_point_offset
        s0 = path.project(x0[0] + off * math.cos(x0[2]), x0[1] + off * math.sin(x0[2]))
        speeds = None
        if self._plan_states is not None:
            prev_v = self._plan_states[:, 3]
            shift = cfg.control_dt * (self._plan_age + 1) / cfg.dt
            grid = np.arange(cfg.N + 1) + shift
            speeds = np.interp(grid, np.arange(len(prev_v)), prev_v)
        if speeds is None:
            speeds = np.full(cfg.N + 1, x0[3])
        dist = np.cumsum(0.5 * (speeds[:-1] + speeds[1:]) * cfg.dt)
        return s0 + dist

    def _warm_start(self) -> np.ndarray:
        """The previous plan shifted by the time elapsed (one control period), (2N,)."""
        cfg = self.config
        if self._plan is None:
            return np.zeros(NU * cfg.N)
        shift = cfg.control_dt * (self._plan_age + 1) / cfg.dt
        grid = np.arange(cfg.N) + shift
        idx = np.arange(cfg.N)
        u = np.column_stack([np.interp(grid, idx, self._plan[:, j]) for j in range(NU)])
        return u.ravel()

    def _fallback(self) -> np.ndarray:
        """Previous plan shifted by the elapsed time, then a safe braking command."""
        cfg = self.config
        if self._plan is not None:
            self._plan_age += 1
            k = cfg.control_dt * self._plan_age / cfg.dt
            if k <= cfg.N - 1:
                self.fallbacks += 1
                i = min(int(k), cfg.N - 1)
                return self._plan[i].copy()
        self.brakes += 1
        last_steer = self._history.commands[-1][0] if self._history.commands else 0.0
        return np.array([last_steer, cfg.brake_fallback])

    def _update_overlays(self, states: np.ndarray, path: Path, local: np.ndarray,
                         xr: float, yr: float, psi: float) -> None:
        off = self.config.reference_point_offset
        pts = np.column_stack((states[:, 0] + off * np.cos(states[:, 2]), states[:, 1] + off * np.sin(states[:, 2])))
        self.predicted_path = to_world_frame(pts, xr, yr, psi)
        if self.config.reference == "poly3":
            c = self._p[self.layout.poly]
            xmax = max(float(np.max(local[:, 0])) if len(local) else 0.0, 1.0)
            xs = np.linspace(0.0, xmax, 25)
            ys = c[0] + xs * (c[1] + xs * (c[2] + xs * c[3]))
            self.reference_path = to_world_frame(np.column_stack((xs, ys)), xr, yr, psi)
        else:
            self.reference_path = to_world_frame(path.points, xr, yr, psi)

    def overlays(self) -> dict[str, tuple[np.ndarray, tuple[int, int, int]]]:
        """Overlays for ``env.unwrapped.set_overlay``: name -> (points (P, 2) world, colour)."""
        return {"mpc_prediction": (self.predicted_path, (0, 200, 0)),
                "mpc_reference": (self.reference_path, (230, 210, 0))}
