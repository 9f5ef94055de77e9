"""A CasADi model predictive controller for ``mpc_gym/TrackFollow-v0``.

It descends from the classic "MPC around the lake track" controller (kinematic bicycle, cubic fit
of the waypoints in the car frame, latency compensated by predicting the car forward), kept as
the preset :meth:`MPCConfig.udacity`. The default configuration (:meth:`MPCConfig.default`)
adds, each behind its own switch:

* ``target="path"``: per-stage target points and headings sampled along the waypoint
  polyline at the predicted progress, instead of a cubic ``y(x)`` (hairpins, long horizons);
* ``speed_profile=True``: a curvature-aware reference speed ``min(ref_v, sqrt(a_lat/|kappa|))``
  with a braking backward pass along the visible waypoints;
* ``lateral_accel_limit=True``: the friction limit ``v^2 |kappa| <= a_lat_max`` on the curvature
  of the target path at every stage (a stiff soft constraint, weight ``weights.speed_limit``);
* ``longitudinal="throttle_map"``: the environment's own throttle/brake/drag map
  (:func:`mpc_gym.vehicle.longitudinal_accel`) instead of ``v' = throttle``;
* ``small_angle=False``: ``psi' = v tan(delta) / L`` exactly as the plant;
* the pose is converted to the rear axle the kinematic model is written for
  (``pose_offset``, set from the plant by :meth:`MPCAgent.from_task`);
* ``adapt_delay=True``: the delay predicted through is learned online from the commands seen
  acting (:class:`agents.adaptation.DelayEstimator`; the told delay while it explains them);
* ``adapt_grip=True``, ``grip_estimator="model"``: the grip limits (``a_lat_ref``, ``a_brake_ref``,
  ``a_lat_max``) are scaled by a grip estimate learned online from the heading change each
  candidate friction coefficient predicts through the plant's single-track model, with the
  sensor's noise learned too (:class:`agents.adaptation.ModelGripEstimator`; 1 on the nominal car);
* ``grip_ellipse=True``: the throttle leaves the lateral acceleration inside the friction circle
  of that grip (:meth:`MPCAgent._ellipse_throttle`);
* ``grip_map=True``: a map of the road driven (:class:`agents.grip_map.GripMap`): road not yet
  driven in the episode is planned at ``grip_prior`` (0.6) of the nominal grip, road driven before
  at the least grip estimated there and at most ``grip_explore`` (0.2) more per earlier visit, so
  the first lap is slower (about 20%), the second a little, and a puddle or a wet road is met at a
  pace its grip allows (the ablation: ``python -m benchmarks.suite.robustness``).

The agent is built from the task contract (:class:`mpc_gym.task.TaskSpec`: vehicle, plant,
control and physics periods, steering and throttle delays): ``MPCAgent.from_task(task)``, or
``MPCAgent.for_env(env)`` for ``env.unwrapped.task``. Latency compensation predicts the car
through the delay with :func:`mpc_gym.pipeline.predict_through_delay`.

The solver (``solver="sqp_c"``) is a condensed Gauss-Newton SQP generated as C and compiled once
(see :mod:`agents.mpc_solvers`); IPOPT is the accuracy baseline and fallback.

Usage::

    env = gymnasium.make("mpc_gym/TrackFollow-v0", track="lakeside")
    agent = MPCAgent.for_env(env)
    obs, info = env.reset(seed=0)
    action, _ = agent.predict(obs)
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from mpc_gym.geometry import wrap_angle
from mpc_gym.pipeline import predict_through_delay
from mpc_gym.render import PREDICTION_COLOUR, TARGET_COLOUR
from mpc_gym.task import TaskSpec
from mpc_gym.vehicle import ELLIPSE_CAP, SCALAR_OPS, VehicleParams, lateral_grip_share, longitudinal_accel
from mpc_gym.wrappers import CommandHistory

from .adaptation import DelayEstimator, GripEstimator, ModelGripEstimator
from .geometry import (Path, along_heading, braking_speed_profile, clean_polyline, fit_poly3, rear_axle_offset, to_car_frame,
                       to_world_frame)
from .grip_map import GripMap
from .mpc_model import NU, build_problem, make_rhs, slip_model
from .mpc_plan import shift_plan, stages_elapsed
from .mpc_solvers import IpoptSolver, SQPSolver, SolveResult, make_solver

__all__ = ["MPCWeights", "MPCConfig", "MPCAgent", "BadObservation", "read_observation"]

MPH = 0.44704
"""One mile per hour in m/s."""

ELLIPSE_FLOOR = math.sqrt(1.0 - ELLIPSE_CAP)
"""The share of its lateral grip a tyre of the plant keeps however hard the car brakes or drives
(:data:`mpc_gym.vehicle.ELLIPSE_CAP`)."""
STEADY_GRIP: dict[str, Any] = {"grip_estimator": "steady", "grip_ellipse": False, "grip_map": False,
                               "grip_explore": None}
"""The grip handling the MPC first shipped with (the steady-state understeer estimate, no friction-circle
throttle, no road map): the Udacity preset's, the contouring MPC's and the robustness ablation's ``adaptive``."""
YAW_SPAN = 2
"""Control periods over which the friction-circle throttle measures the car's yaw rate from its
headings (longer: less noise, later)."""

N_MAX = 100
"""Longest horizon :class:`MPCConfig` accepts, stages."""
N_MAX_REASON = ("each SQP iteration solves a dense QP in the 2N controls, whose cost grows as N^3, and the "
                "waypoints the environment sends (20, 5 m apart) cover about 100 m; for a longer look-ahead "
                "raise dt instead of N")
"""Why :data:`N_MAX` (the problem itself builds in time and memory linear in N)."""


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

    Use :meth:`default` (the fast, grip-aware controller) or :meth:`udacity` (the Udacity
    lake-track formulation); delays and periods come from the task (:meth:`MPCAgent.from_task`),
    which also sets ``pose_offset`` and ``tyre_slip`` for the plant.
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
    """Predict the car through the task's delays with the commands still in the pipeline."""
    target: str = "path"
    """"path" (points along the waypoints at the predicted progress) or "poly3" (classic cubic)."""
    tyre_slip: bool = True
    """Correct the kinematic model with the dynamic plant's steady-state tyre slip: the rear axle
    travels at the slip angle, the heading error is measured on the direction of travel, and the
    steering command adds the understeer angle for the planned lateral acceleration
    (:class:`agents.mpc_model.SlipModel`)."""
    slip_ellipse: bool = False
    """With ``tyre_slip``: the understeer feedforward on the grip the planned throttle leaves for
    cornering (the plant's friction ellipse, :meth:`MPCAgent._lateral_share`): braking into a corner
    the tyres slip more for the same lateral acceleration than in steady cornering."""
    poly_fit_distance: float = 40.0
    """With ``target="poly3"``: fit the cubic to the waypoints within this arc length, m (the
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
    pose_offset: float = 0.0
    """Distance from the rear axle forward to the pose point, m (the CoG ``lr`` on the dynamic
    plant, 0 on the kinematic one). Errors are measured at the pose point."""
    steer_rate_speed: float = 20.0
    """Above this speed (m/s) the steering-rate weight grows with ``(v / steer_rate_speed)^2``
    (v the speed when the plan starts); 0 disables. Damps the weave at high speed."""
    brake_fallback: float = -0.5
    """Throttle of the safe braking command used when no plan is available, normalised."""
    min_waypoints: int = 3
    """Fewest distinct waypoints an observation must carry to be solved on; with fewer (or with
    any NaN/inf) the agent does not solve but falls back (shifted plan, then braking)."""
    adapt_delay: bool = True
    """Learn the plant's delay online from the commands seen acting (the observation's steering
    and throttle) and predict through it (:class:`agents.adaptation.DelayEstimator`)."""
    adapt_grip: bool = True
    """Scale the grip limits by a grip estimate learned online from the yaw rate the steering
    achieves (``grip_estimator``)."""
    grip_estimator: str = "model"
    """Which online grip estimate ``adapt_grip`` uses: "steady" (the steady-state understeer of
    hard, steady cornering, :class:`agents.adaptation.GripEstimator`) or "model" (the heading change
    each candidate grip predicts through the plant's single-track model, braking, driving and
    transients included, :class:`agents.adaptation.ModelGripEstimator`)."""
    grip_ellipse: bool = True
    """Limit the command's longitudinal acceleration so that it leaves the lateral acceleration
    the plan corners with inside the friction circle of the (estimated) grip:
    ``|a_x| <= sqrt(R^2 - a_y^2)`` with ``R = grip_ellipse_fraction * grip_scale * mu g`` (the
    plant's tyres lose lateral grip while braking or driving hard; see
    :func:`mpc_gym.vehicle.dynamic_body_accel`). Braking keeps at least ``0.3 R`` (see
    :meth:`MPCAgent._ellipse_throttle`)."""
    grip_ellipse_fraction: float = 0.9
    """The share of the grip ``mu g`` the friction circle of ``grip_ellipse`` allows, in (0, 1]."""
    grip_map: bool = True
    """Remember the road driven and the least grip estimated on it (:class:`agents.grip_map.GripMap`):
    plan with the grip remembered on road driven before (a puddle found on the last lap is slowed
    for this lap) and with at most ``grip_prior`` on road not driven yet in the episode."""
    grip_prior: float = 0.6
    """With ``grip_map``: the grip scale (a factor on the nominal car's grip limits) assumed on road
    not yet driven, in (0, 1]. Low grip is only observable once the car corners on it, so a corner
    met for the first time is driven as if the road were this slippery."""
    grip_explore: float | None = 0.2
    """With ``grip_map``: the rise of the grip scale planned with on road driven before, per earlier
    visit (``grip_prior + grip_explore * visits``, at most 1; :class:`agents.grip_map.GripMap`), so
    a lap that showed nothing (driven at the prior's pace, below the limit of a wet road) is not
    followed by one at full grip; None: road driven before at the least grip estimated there."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ValueError(f"MPCConfig.{name} {why}, got {getattr(self, name)!r}")

        if not isinstance(self.N, int) or self.N < 2:
            bad("N", "must be an integer >= 2")
        if self.N > N_MAX:
            bad("N", f"must be <= {N_MAX}: {N_MAX_REASON}")
        if not isinstance(self.min_waypoints, int) or self.min_waypoints < 2:
            bad("min_waypoints", "must be an integer >= 2 (two points give the direction of the road)")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            bad("substeps", "must be an integer >= 1")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            bad("max_iter", "must be an integer >= 1")
        for name in ("dt", "ref_v", "tol", "accept_tol", "poly_fit_distance", "a_lat_ref", "a_brake_ref",
                     "a_lat_max", "accel_gain"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                bad(name, "must be a finite number > 0")
        for name in ("pose_offset", "steer_rate_speed", "throttle_smoothing"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                bad(name, "must be a finite number >= 0")
        if not isinstance(self.weights, MPCWeights):
            bad("weights", "must be an MPCWeights")
        if not (0 < self.steer_bound <= 1):
            bad("steer_bound", "must be in (0, 1]")
        lo, hi = self.throttle_bounds
        if not (-1 <= lo < hi <= 1):
            bad("throttle_bounds", "must be (min, max) with -1 <= min < max <= 1")
        if not (-1 <= self.brake_fallback <= 0):
            bad("brake_fallback", "must be in [-1, 0]")
        for name in ("grip_ellipse_fraction", "grip_prior"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 1):
                bad(name, "must be in (0, 1]")
        v = self.grip_explore
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            bad("grip_explore", "must be a finite number >= 0 or None")
        choices = {"solver": ("sqp_c", "sqp", "ipopt"), "qp_solver": ("daqp", "qrqp"),
                   "grip_estimator": ("steady", "model"),
                   "target": ("path", "poly3"), "longitudinal": ("throttle_map", "classic")}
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
        """The Udacity lake-track controller ("MPC around the lake track"): cubic fit, ``v/L delta``, ``v' = throttle``,
        constant reference speed, no friction constraint. Its reference speed (35 mph) is the
        one that "just makes all corners" of the lakeside track on the dynamic plant."""
        base = cls(
            target="poly3",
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
            **STEADY_GRIP,
        )
        return replace(base, **overrides)


_RUNTIME_FIELDS = dict(ref_v=1.0, latency_compensation=True, speed_profile=True, a_lat_ref=1.0, a_brake_ref=1.0, brake_fallback=0.0,
                      poly_fit_distance=1.0, min_waypoints=2, adapt_delay=True, adapt_grip=True,
                      grip_estimator="steady", grip_ellipse=False, grip_ellipse_fraction=0.9, grip_map=False,
                      grip_prior=0.6, grip_explore=None, slip_ellipse=False)
"""Configuration fields that only change parameter values, not the compiled problem."""


def _circle_room(radius: float, a_y: float) -> float:
    """The longitudinal acceleration left inside a friction circle of ``radius`` by the lateral
    ``a_y`` (both m/s^2): ``sqrt(radius^2 - a_y^2)``, 0 outside it."""
    return math.sqrt(max(radius * radius - a_y * a_y, 0.0))


_BUILT: dict[tuple[MPCConfig, VehicleParams], tuple[Any, Any]] = {}  # the config's class tells the builders apart


def _build(cfg: MPCConfig, vehicle: VehicleParams, builder: Any = build_problem) -> tuple[Any, IpoptSolver | SQPSolver]:
    """Problem (``builder(cfg, vehicle)``) and solver for ``cfg``, shared between agents with the same structure."""
    key = (replace(cfg, **_RUNTIME_FIELDS), vehicle)
    if key not in _BUILT:
        problem = builder(cfg, vehicle)
        _BUILT[key] = (problem, make_solver(problem, cfg.solver, cfg.qp_solver, cfg.max_iter, cfg.tol,
                                            cfg.accept_tol))
    return _BUILT[key]


class BadObservation(ValueError):
    """An observation the MPC cannot drive on; the message says which key and what was wrong."""


_SINGLE_NDIM = {"pose": 1, "speed": 1, "waypoints": 2}
"""Dimensions of one car's observation arrays (a VecEnv adds a leading batch axis)."""


def _as_floats(obs: Mapping[str, Any], key: str) -> np.ndarray:
    if key not in obs:
        raise BadObservation(f"the observation has no {key!r} (keys: {sorted(obs)})")
    try:
        return np.asarray(obs[key], dtype=float)
    except (TypeError, ValueError):
        raise BadObservation(f"observation[{key!r}] is not numeric: {str(obs[key])[:60]!r}") from None


def read_observation(obs: Mapping[str, Any], min_waypoints: int = 3) -> tuple[tuple[float, float, float], float, np.ndarray]:
    """``((x, y, psi), speed, waypoints)`` of one car's observation (m, rad, m/s; waypoints (M, 2) m).

    Raises :class:`BadObservation` saying what was wrong: a missing or non-numeric key, a pose
    that is not three numbers, a speed that is not one, waypoints that are not (M, 2), any NaN or
    inf, or fewer than ``min_waypoints`` distinct waypoints (one point is not a road).
    """
    pose = _as_floats(obs, "pose").ravel()
    if pose.size != 3:
        raise BadObservation(f"observation['pose'] must be (x, y, psi), got {pose.size} values")
    speed = _as_floats(obs, "speed").ravel()
    if speed.size != 1:
        raise BadObservation(f"observation['speed'] must be one value, got {speed.size}")
    wps = _as_floats(obs, "waypoints")
    if wps.ndim != 2 or wps.shape[1] != 2:
        raise BadObservation(f"observation['waypoints'] must be (M, 2) points, got shape {wps.shape}")
    for key, value in (("pose", pose), ("speed", speed), ("waypoints", wps)):
        if not np.all(np.isfinite(value)):
            raise BadObservation(f"observation[{key!r}] contains NaN or inf")
    distinct = len(clean_polyline(wps))
    if distinct < min_waypoints:
        raise BadObservation(f"{distinct} distinct waypoints, fewer than min_waypoints = {min_waypoints}")
    return (float(pose[0]), float(pose[1]), float(pose[2])), float(speed[0]), wps


def _one_car(observation: Any) -> tuple[Mapping[str, Any], bool]:
    """``(one car's observation, batched)``: a VecEnv's batch of one is unwrapped.

    Batched when every readable key of :data:`_SINGLE_NDIM` has one extra leading axis of the same
    length. ValueError for something that is not an observation dict, or a batch of several cars.
    """
    if not isinstance(observation, Mapping):
        raise ValueError("MPCAgent.predict takes the environment's observation dict (keys 'pose', 'speed', "
                         f"'waypoints'), got {type(observation).__name__}")
    leading = set()
    for key, ndim in _SINGLE_NDIM.items():
        try:
            arr = np.asarray(observation[key], dtype=float)
        except (KeyError, TypeError, ValueError):
            continue
        leading.add(arr.shape[0] if arr.ndim == ndim + 1 else None)
    if len(leading) != 1 or None in leading:
        return observation, False  # one car (or malformed: read_observation says why)
    (count,) = leading
    if count != 1:
        raise ValueError(f"MPCAgent drives one car; got a batch of {count} observations (build one agent per car)")
    return {k: (v[0] if np.ndim(v) >= 1 else v) for k, v in observation.items()}, True


class MPCAgent:
    """Model predictive controller with stable-baselines3's ``predict`` interface.

    Built from a :class:`mpc_gym.task.TaskSpec` (:meth:`from_task`, :meth:`for_env`); it drives
    one car. Attributes for the renderer (world frame, m): :attr:`predicted_path` (N+1, 2), the
    model's predicted positions of the pose point, green overlay; :attr:`target_path` (K, 2), the
    path the MPC tracks (the fitted cubic or the waypoint path), orange overlay.
    :attr:`last_result` is the last :class:`SolveResult`.
    """

    problem_builder = staticmethod(build_problem)
    """``(config, vehicle) -> Problem``: the optimal control problem this agent solves."""

    def __init__(self, config: MPCConfig | None = None, task: TaskSpec | None = None) -> None:
        self.config = config if config is not None else MPCConfig.default()
        if not isinstance(self.config, MPCConfig):
            raise ValueError(f"config must be an MPCConfig, got {type(self.config).__name__}")
        self.task = task if task is not None else TaskSpec()
        if not isinstance(self.task, TaskSpec):
            raise ValueError(f"task must be a mpc_gym.task.TaskSpec (env.unwrapped.task), got {type(self.task).__name__}")
        self.vehicle: VehicleParams = self.task.vehicle
        cfg = self.config
        self.problem, self.solver = _build(cfg, self.vehicle, type(self).problem_builder)
        self.layout = self.problem.layout
        self._p = np.zeros(self.layout.size)
        self._slip = slip_model(self.vehicle) if cfg.tyre_slip else None
        self._v_apply = 0.0
        self._kappa_apply = 0.0
        self._env: Any = None
        self.delay_estimate = DelayEstimator(self.task) if cfg.adapt_delay and self.task.equal_delays else None
        """The online delay estimate (None when ``adapt_delay`` is off or the channels' delays differ)."""
        estimator = ModelGripEstimator if cfg.grip_estimator == "model" else GripEstimator
        self.grip_estimate = estimator(self.task) if cfg.adapt_grip and self.task.plant == "dynamic" else None
        """The online grip estimate (None when ``adapt_grip`` is off or the plant is kinematic: no tyres)."""
        self.grip_map = GripMap(cfg.grip_prior, explore=cfg.grip_explore) if cfg.grip_map else None
        """The road driven and the least grip estimated on it (None without ``grip_map``)."""
        self.reset()

    @classmethod
    def from_task(cls, task: TaskSpec, config: MPCConfig | None = None) -> "MPCAgent":
        """An agent for ``task``: the pose offset of its plant (:func:`agents.geometry.rear_axle_offset`)
        and, on the kinematic plant (which does not slip), no tyre-slip correction."""
        cfg = config if config is not None else MPCConfig.default()
        cfg = replace(cfg, pose_offset=rear_axle_offset(task))
        if task.plant != "dynamic" and cfg.tyre_slip:
            cfg = replace(cfg, tyre_slip=False)  # the kinematic plant does not slip
        return cls(cfg, task)

    @classmethod
    def for_env(cls, env: Any, config: MPCConfig | None = None) -> "MPCAgent":
        """:meth:`from_task` for ``env.unwrapped.task``.

        When the environment renders, the agent feeds its overlays (green prediction, orange
        target path) through ``env.unwrapped.set_overlay`` after every solve.
        """
        agent = cls.from_task(env.unwrapped.task, config)
        agent._env = env.unwrapped
        return agent

    # Episode state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode: command history, warm start, plan; keeps the solve statistics."""
        est = getattr(self, "delay_estimate", None)
        slots = self.task.pending_slots if est is None else est.max_lag + 1  # room for the longest estimate
        self.history = CommandHistory(1, max(slots, 1))
        """Model inputs of the commands sent, oldest first (normalised kinematic steering, throttle);
        equal to the commands themselves unless ``tyre_slip`` adds the understeer angle."""
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self._plan_states: np.ndarray | None = None
        self._overlay_inputs: tuple | None = None
        self.last_result: SolveResult | None = None
        self.last_status = "reset"
        """What the last :meth:`predict` did: the solver's status ("ok", or "max_iter" for a usable
        unconverged solve) when it drove a fresh plan, else "fallback (<why>)"."""
        for estimator in (getattr(self, "delay_estimate", None), getattr(self, "grip_estimate", None),
                          getattr(self, "grip_map", None)):
            if estimator is not None:
                estimator.reset()
        self._clock = 0.0  # episode time of the current observation, s (for the grip map)
        self._scale_here = 1.0  # grip scale planned with where the next command acts
        self._headings: deque[float] = deque(maxlen=YAW_SPAN + 1)  # the last headings observed, rad
        if not hasattr(self, "_times"):
            self.reset_stats()

    def reset_stats(self) -> None:
        """Clear the per-solve statistics."""
        self._times: list[float] = []
        self._iters: list[int] = []
        self._statuses: list[str] = []
        self.fallbacks = 0
        self.brakes = 0
        self.estimate_errors = 0

    # Statistics ------------------------------------------------------------------------------
    def solve_stats(self) -> dict[str, Any]:
        """Summary of all steps since :meth:`reset_stats`: solves, their wall time (ms)
        median/p99/max and iterations; ``failures`` (steps without a usable solve: failed solves,
        ``bad_observations`` rejected by :func:`read_observation` and exceptions), the fallback
        commands sent (``fallbacks``: the shifted plan; ``brakes``: braking in lane), the online
        estimates' updates that raised and were skipped (``estimate_errors``), every
        status counted (``statuses``) and the ``last_status``."""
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
            "bad_observations": statuses.get("bad_observation", 0),
            "fallbacks": self.fallbacks,
            "brakes": self.brakes,
            "estimate_errors": self.estimate_errors,
            "statuses": statuses,
            "last_status": self.last_status,
        }

    # Acting ----------------------------------------------------------------------------------
    def predict(self, observation: Mapping[str, Any], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action for ``observation`` (a single observation dict, or a batch of one from a VecEnv).

        Returns ``(action, state)`` as stable-baselines3 does: action float32 in [-1, 1], shape (2,)
        (or (1, 2) for a batched observation); ``state`` is passed through. ValueError when
        ``observation`` is not a dict or is a batch of more than one car (build one agent per car).
        Otherwise it never raises: on an observation it cannot drive on (a missing or malformed
        key, NaN/inf, fewer than ``min_waypoints`` waypoints; see :func:`read_observation`) or a
        failed solve it falls back (:meth:`_fallback`: the previous plan shifted, then braking in
        lane), says why in :attr:`last_status` and counts it in :meth:`solve_stats`.
        """
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        obs, batched = _one_car(observation)
        self._clock += self.task.control_dt
        try:
            pose, speed, waypoints = read_observation(obs, self.config.min_waypoints)
            if self.config.grip_ellipse:  # the yaw rate its drive limit reads
                self._headings.append(pose[2])
            self._learn(obs, pose, speed)
        except BadObservation as exc:
            self._statuses.append("bad_observation")
            model_u = self._fallback(str(exc))
        else:
            try:
                model_u = self._act(pose, speed, waypoints)
            except Exception as exc:  # noqa: BLE001 - never raise mid-episode; count and fall back
                self._statuses.append("exception")
                model_u = self._fallback(f"{type(exc).__name__}: {exc}")
        model_u = np.clip(np.nan_to_num(np.asarray(model_u, dtype=np.float64), nan=0.0), -1.0, 1.0)
        if self.config.grip_ellipse:
            model_u[1] = self._ellipse_throttle(float(model_u[0]), float(model_u[1]))
        action = model_u.copy()
        if self._slip is not None:
            # Feedforward: the understeer angle for the target path's lateral acceleration, on the
            # grip estimated online (more understeer on less grip) when there is an estimate.
            slip = self._slip if self.grip_estimate is None else self.grip_estimate.slip
            a_y = self._v_apply ** 2 * self._kappa_apply
            share = self._lateral_share(float(model_u[1])) if self.config.slip_ellipse else 1.0
            a_y = max(-slip.a_max, min(slip.a_max, a_y / share))
            action[0] = model_u[0] + share * slip.understeer(a_y) / self.vehicle.max_steer
        action = np.clip(np.nan_to_num(action, nan=0.0), -1.0, 1.0)
        self.history.push(model_u[None, :])
        out = action.astype(np.float32)
        if self.delay_estimate is not None:
            self.delay_estimate.sent(out)
        return (out[None, :] if batched else out), state

    def _learn(self, obs: Mapping[str, Any], pose: tuple[float, float, float], speed: float) -> None:
        """Feed the online estimates the commands seen acting and the car's heading and speed."""
        if self.delay_estimate is None and self.grip_estimate is None:
            return
        try:
            acting = np.array([float(np.ravel(obs["steering"])[0]), float(np.ravel(obs["throttle"])[0])])
        except (KeyError, IndexError, TypeError, ValueError):
            return  # an observation without the actuators: nothing to learn from
        if not np.all(np.isfinite(acting)):
            return
        if self.delay_estimate is not None:
            self.delay_estimate.observe(acting)
        if self.grip_estimate is not None:
            try:
                if isinstance(self.grip_estimate, ModelGripEstimator):
                    self.grip_estimate.observe(pose[2], speed, acting[0], acting[1])
                else:
                    self.grip_estimate.observe(pose[2], speed, acting[0])
            except Exception:  # noqa: BLE001 - an estimate is advice: never raise mid-episode for it
                self.estimate_errors += 1
        if self.grip_map is not None:
            self.grip_map.record(pose[0], pose[1], self.grip_scale, self._clock)

    def _ellipse_throttle(self, steering: float, throttle: float) -> float:
        """``throttle`` limited so that the longitudinal acceleration it gives at the speed the
        command acts at leaves the lateral acceleration asked for inside the friction circle
        ``R = grip_ellipse_fraction * scale * mu g`` (``MPCConfig.grip_ellipse``; ``scale`` the grip
        scale planned with where the command acts: :attr:`grip_scale`, or the grip map's).

        The lateral acceleration that limits driving is the larger of the target path's
        ``v^2 kappa`` and the model's steering ``v^2 tan(delta) / L`` (``steering`` normalised,
        without the understeer feedforward), and the car's own ``v r`` (yaw rate ``r`` measured
        from the headings of the last ``YAW_SPAN`` periods): a car steering harder than the road
        bends (running wide, on less grip than planned for), or turning harder than it steers (its
        tail sliding out on a low-grip patch), gets no drive that would take more of its grip.
        Braking is limited by the path's alone: slowing down is how a car running wide gets back
        to the road, and the steering is the noisiest input there is (it answers every error of
        the heading measured; under sensor noise its spikes would take the brakes away on the
        approach to a corner). And braking's circle is the grip estimated (:attr:`grip_scale`),
        not the grip planned with where the command acts: the grip map's caution on road not yet
        driven (``grip_prior``) belongs in the speed planned, and a circle that small took the
        brakes away at every turn-in (off in lap 1 at Nuerburgring, MexicoCity and Melbourne).

        The throttle map is :func:`mpc_gym.vehicle.longitudinal_accel`: driving gives
        ``max_drive_accel * u - drag(v)``, braking ``max_brake_accel * u - drag(v)``, so the
        bounds on ``u`` for ``|a_x| <= a_x_max`` are ``(drag - a_x_max) / max_brake_accel`` and
        ``(drag + a_x_max) / max_drive_accel``; braking keeps at least ``0.3 R``, and is not limited
        at all while the lateral acceleration asked for is below ``sqrt(0.05) R``: the plant's tyres
        keep that much of their grip however hard the car brakes (the ellipse's floor in
        :func:`mpc_gym.vehicle.dynamic_body_accel`), and braking in a straight line is what the
        plant's brakes give, on any grip.
        """
        veh, cfg = self.vehicle, self.config
        v = max(self._v_apply, 0.0)
        radius = cfg.grip_ellipse_fraction * self._scale_here * veh.max_lateral_accel
        a_road = v * v * abs(self._kappa_apply)
        a_drive = max(a_road, v * v * abs(math.tan(steering * veh.max_steer)) / veh.wheelbase,
                      v * abs(self._yaw_rate()))
        drag = -longitudinal_accel(v, 0.0, veh, SCALAR_OPS)  # drag and rolling resistance at v >= 0
        hi = (drag + _circle_room(radius, a_drive)) / veh.max_drive_accel
        brake_radius = cfg.grip_ellipse_fraction * self.grip_scale * veh.max_lateral_accel
        lo = (-1.0 if a_road <= ELLIPSE_FLOOR * brake_radius
              else (drag - max(_circle_room(brake_radius, a_road), 0.3 * brake_radius)) / veh.max_brake_accel)
        return float(min(max(throttle, min(lo, 0.0)), max(hi, 0.0)))

    def _lateral_share(self, throttle: float) -> float:
        """The share of the tyres' lateral grip that ``throttle`` leaves at the speed the command
        acts at: the plant's friction ellipse (:func:`mpc_gym.vehicle.lateral_grip_share`). The
        plant's tyres keep their cornering stiffness and scale their peak by it, so their slip angles
        at a lateral acceleration ``a_y`` are ``share`` times the full-grip ones at ``a_y / share``:
        the understeer feedforward of ``slip_ellipse``."""
        veh = self.vehicle
        return float(lateral_grip_share(longitudinal_accel(max(self._v_apply, 0.0), throttle, veh, SCALAR_OPS),
                                        veh, SCALAR_OPS))

    def _yaw_rate(self) -> float:
        """The yaw rate measured over the last ``YAW_SPAN`` control periods, rad/s (0 before that)."""
        if len(self._headings) <= YAW_SPAN:
            return 0.0
        return float(wrap_angle(self._headings[-1] - self._headings[0])) / (YAW_SPAN * self.task.control_dt)

    @property
    def grip_scale(self) -> float:
        """The factor on the configured grip limits: the online estimate, or 1 without it."""
        return 1.0 if self.grip_estimate is None else self.grip_estimate.scale

    def _act(self, pose: tuple[float, float, float], v: float, wps: np.ndarray) -> np.ndarray:
        """Solve on a checked observation: pose (x, y, psi) m/rad, speed m/s, waypoints (M, 2) m."""
        cfg, lay = self.config, self.layout
        x, y, psi = pose
        v = max(v, 0.0)
        # Car frame at the rear axle.
        xr, yr = along_heading(x, y, psi, -cfg.pose_offset)
        local = to_car_frame(wps, xr, yr, psi)
        path = Path(local)
        kappa_path = path.curvature()
        self._kappa_apply = 0.0
        x0 = self._latency_state(v, float(np.interp(0.0, path.s, kappa_path)))
        self._v_apply = float(x0[3])
        p = self._p
        p[:] = 0.0
        p[lay.x0] = x0
        p[lay.u_prev] = self.history.last[0]
        s_stage = self._stage_progress(path, x0)
        kappa_stage = np.interp(s_stage, path.s, kappa_path)
        p[lay.kappa] = kappa_stage
        self._kappa_apply = float(np.interp(s_stage[0] - self._v_apply * cfg.dt, path.s, kappa_path))
        if cfg.target == "poly3":
            near = path.points[path.s <= max(cfg.poly_fit_distance, 1.0)]
            p[lay.poly] = fit_poly3(near if len(near) >= 2 else local)
        px, py, ph = path.sample(s_stage)
        p[lay.xr], p[lay.yr], p[lay.psir] = px, py, ph
        scale, scale_stage = self._grip_ahead(path, s_stage, xr, yr, psi)
        if cfg.lateral_accel_limit:
            kappa = np.abs(kappa_stage)
            p[lay.vmax] = np.minimum(np.sqrt(scale_stage * cfg.a_lat_max / np.maximum(kappa, 1e-6)), 1e3)
        if cfg.speed_profile:
            if self.grip_map is not None:
                # The plant brakes as hard on low grip as on high in a straight line; what grip
                # limits is braking while cornering: share the friction circle of the grip planned with.
                a_brake, grip = cfg.a_brake_ref, scale * cfg.a_lat_max
            else:
                a_brake = scale * cfg.a_brake_ref
                grip = scale * cfg.a_lat_max if (cfg.friction_circle and cfg.lateral_accel_limit) else None
            prof = braking_speed_profile(path.s, kappa_path, cfg.ref_v, scale * cfg.a_lat_ref, a_brake, a_grip=grip)
            p[lay.vref] = np.interp(s_stage, path.s, prof)
        else:
            p[lay.vref] = cfg.ref_v
        failed = self._solve(p)
        if failed:
            return self._fallback(failed)
        self._update_overlays(self._plan_states, path, local, xr, yr, psi)
        env = self._env
        if env is not None and env.render_mode:
            for name, (points, colour) in self.overlays().items():
                env.set_overlay(name, points, colour)
        return self._plan[0].copy()

    def _grip_ahead(self, path: Path, s_stage: np.ndarray, xr: float, yr: float, psi: float
                    ) -> tuple[np.ndarray | float, np.ndarray | float]:
        """Grip scales to plan with at the points of ``path`` (car frame at ``(xr, yr, psi)``) and at
        the stages' progress ``s_stage`` (m); also sets where the next command acts (for the
        friction-circle throttle). Without a grip map: :attr:`grip_scale` everywhere (floats)."""
        scale = self.grip_scale  # 1 on the nominal car
        if self.grip_map is None:
            self._scale_here = scale
            return scale, scale
        at = self.grip_map.scale_at(to_world_frame(path.points, xr, yr, psi), scale, self._clock)
        stages = np.interp(s_stage, path.s, at)
        self._scale_here = float(stages[0])
        return at, stages

    def _solve(self, p: np.ndarray) -> str | None:
        """Solve on parameters ``p`` from :meth:`_warm_start`, timed and counted; adopt the plan
        (:meth:`_plan_from`) and return None, or return why it is not usable (for :meth:`_fallback`)."""
        t0 = time.perf_counter()
        result = self.solver.solve(p, self._warm_start())
        self._times.append(time.perf_counter() - t0)
        self._iters.append(result.iterations)
        self._statuses.append(result.status)
        self.last_result = result
        if not result.success or not np.all(np.abs(result.u[:, :NU]) <= 1.0 + 1e-6):
            return f"solver: {result.status}, step {result.step_norm:.3g}"
        self.last_status = result.status
        self._plan = self._plan_from(result.u)
        self._plan_age = 0
        self._plan_states = result.states
        return None

    def _plan_from(self, u: np.ndarray) -> np.ndarray:
        """The plan kept from a usable solve's inputs ``u`` (N, nu): the commands within [-1, 1]."""
        return np.clip(u, -1.0, 1.0)

    def _latency_state(self, v: float, kappa: float = 0.0) -> np.ndarray:
        """Car-frame state (rear axle, (x, y, psi, v)) when the next command takes effect.

        The MPC's own model (:func:`agents.mpc_model.make_rhs`, on the target's curvature
        ``kappa`` 1/m for the tyre slip) rolled through the task's steering and throttle delays
        with the commands still in the pipeline (:func:`mpc_gym.pipeline.predict_through_delay`).
        """
        cfg = self.config
        state = np.array([[0.0, 0.0, 0.0, v]])
        delays = None if self.delay_estimate is None else self.delay_estimate.delay
        if not cfg.latency_compensation or (self.task.delay if delays is None else delays) <= 0:
            return state[0]
        steer_model = (lambda d, ops: ops.atan(d)) if cfg.small_angle else None  # tan(atan(d)) = d: v d / L
        return predict_through_delay(state, self.history.commands, self.task, rhs=make_rhs(cfg, self.vehicle, kappa),
                                     steer_model=steer_model, delays=delays)[0]

    def _stage_progress(self, path: Path, x0: np.ndarray) -> np.ndarray:
        """Arc length along ``path`` of each stage's predicted pose point (N,), m."""
        cfg = self.config
        s0 = path.project(*along_heading(x0[0], x0[1], x0[2], cfg.pose_offset))
        speeds = None
        if self._plan_states is not None:
            speeds = shift_plan(self._plan_states[:, 3], stages_elapsed(self.task.control_dt, self._plan_age, cfg.dt))
        if speeds is None:
            speeds = np.full(cfg.N + 1, x0[3])
        dist = np.cumsum(0.5 * (speeds[:-1] + speeds[1:]) * cfg.dt)
        return s0 + dist

    def _warm_start(self) -> np.ndarray:
        """The previous plan shifted by the time elapsed (one control period), (nu N,)."""
        cfg = self.config
        if self._plan is None:
            return np.zeros(self.problem.nu * cfg.N)
        return shift_plan(self._plan, stages_elapsed(self.task.control_dt, self._plan_age, cfg.dt)).ravel()

    def _fallback(self, reason: str) -> np.ndarray:
        """The command when there is no fresh plan (``reason`` says why, in :attr:`last_status`).

        The previous plan shifted by the time elapsed since it was made, while it lasts (N stages);
        then braking (``brake_fallback``) to a stop with the last steering held, so that the car
        keeps the arc it was driving on (stays in lane) while it slows down.
        """
        cfg = self.config
        self.last_status = f"fallback ({reason})"
        if self._plan is not None:
            self._plan_age += 1
            k = self.task.control_dt * self._plan_age / cfg.dt
            if k <= cfg.N - 1:
                self.fallbacks += 1
                i = min(int(k), cfg.N - 1)
                return self._plan[i, :NU].copy()
        self.brakes += 1
        last_steer = float(self.history.last[0, 0])
        return np.array([last_steer, cfg.brake_fallback])

    def _update_overlays(self, states: np.ndarray, path: Path, local: np.ndarray,
                         xr: float, yr: float, psi: float) -> None:
        # Only keep what the paths are made of: they are built when read (rendering), not every step.
        poly = np.array(self._p[self.layout.poly], dtype=float) if self.config.target == "poly3" else None
        self._overlay_inputs = (states, path, local, xr, yr, psi, poly)

    @property
    def predicted_path(self) -> np.ndarray:
        """The last plan's predicted positions of the pose point, world frame (N+1, 2) m (empty before a solve)."""
        if self._overlay_inputs is None:
            return np.zeros((0, 2))
        states, _, _, xr, yr, psi, _ = self._overlay_inputs
        pts = np.column_stack(along_heading(states[:, 0], states[:, 1], states[:, 2], self.config.pose_offset))
        return to_world_frame(pts, xr, yr, psi)

    @property
    def target_path(self) -> np.ndarray:
        """The path the last plan tracked, world frame (K, 2) m (empty before a solve)."""
        if self._overlay_inputs is None:
            return np.zeros((0, 2))
        _, path, local, xr, yr, psi, c = self._overlay_inputs
        if c is None:
            return to_world_frame(path.points, xr, yr, psi)
        xmax = max(float(np.max(local[:, 0])) if len(local) else 0.0, 1.0)
        xs = np.linspace(0.0, xmax, 25)
        ys = c[0] + xs * (c[1] + xs * (c[2] + xs * c[3]))
        return to_world_frame(np.column_stack((xs, ys)), xr, yr, psi)

    def overlays(self) -> dict[str, tuple[np.ndarray, tuple[int, int, int]]]:
        """Overlays for ``env.unwrapped.set_overlay``: name -> (points (P, 2) world, colour)."""
        return {"mpc_prediction": (self.predicted_path, PREDICTION_COLOUR),
                "mpc_target": (self.target_path, TARGET_COLOUR)}
