"""``mpcc``: a progress-maximising contouring MPC that races along the racing line.

Where :class:`agents.mpc.MPCAgent` tracks the centre line at a reference speed, this agent
maximises progress along the track's racing line (:func:`mpc_gym.racing_line`) within the
track edges and the tyres' grip: Liniger's contouring formulation (:mod:`agents.mpcc_model`),
condensed and solved by the same code-generated Gauss-Newton SQP as the MPC
(:mod:`agents.mpc_solvers`), with the latency compensated through the same pipeline
(:func:`mpc_gym.pipeline.predict_through_delay`), the same fallbacks (the previous plan shifted,
then braking in lane; counted, never NaN) and the same tyre-slip feedforward. It *is* an
:class:`~agents.mpc.MPCAgent` with another problem and another target: everything else is
inherited.

**What it knows.** Besides the task contract (:class:`mpc_gym.task.TaskSpec`) it is given the
track map, the :class:`mpc_gym.Track` (centre line and widths), as racing MPCCs are: it computes
the racing line once, its quasi-steady-state speed profile (the speed cap that lets a short
horizon brake in time for what lies beyond it), and localises the observed pose on the line at
every step. ``MPCCAgent.for_env(env)`` reads the map from ``env.unwrapped.track``.

Usage::

    env = gymnasium.make("mpc_gym/TrackFollow-v0", track="Spielberg")
    agent = MPCCAgent.for_env(env)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from mpc_gym.checks import finite_number
from mpc_gym.geometry import wrap_angle
from mpc_gym.raceline import racing_line
from mpc_gym.reference import speed_profile
from mpc_gym.render import RACING_LINE_COLOUR
from mpc_gym.task import TaskSpec
from mpc_gym.track import Track

from .geometry import Path, along_heading, rear_axle_offset, to_car_frame
from .mpc import MPCAgent, MPCConfig
from .mpc_plan import shift_plan, stages_elapsed
from .mpcc_model import NU, build_contouring_problem

__all__ = ["ContouringWeights", "MPCCConfig", "MPCCAgent"]


@dataclass(frozen=True)
class ContouringWeights:
    """Weights of the contouring MPC's squared terms (summed over the horizon)."""

    contour: float = 2000.0
    """Contouring error (across the racing line), per m^2: the pull to the line. At 20 the car
    drifted 1-2 m wide of the line on corner entry (the plant's yaw response lags the kinematic
    model's) and over the edge on Spielberg and the oval. It rises with ``progress`` (see there)."""
    lag: float = 200.0
    """Lag error (along the line), per m^2: keeps the progress at the car."""
    heading: float = 20.0
    """Heading error to the line, per rad^2 (damping)."""
    progress: float = 100.0
    """Progress speed short of its target, per (m/s)^2: the progress reward. Against ``speed_cap``'s
    penalty it sets how close to the cap the plan drives: at 1 (with ``contour`` 200) it sat 1-2 m/s
    under it (0.94-0.95 of the cap on lakeside and Spielberg, flying laps); at 100 (``contour`` 2000),
    0.98, and 27 of 27 tracks stay clean (best lap 0.984 of the centre-line reference, median; it was
    1.026, 26 of 27). ``contour`` must rise with it or the car runs wide (progress 20 with contour 200:
    2.5 s over the edges on Spielberg)."""
    steer: float = 5.0
    """Steering angle, per rad^2."""
    steer_rate: float = 20_000.0
    """Steering change between stages, per rad^2 (scaled with speed as the MPC's)."""
    throttle_rate: float = 10.0
    """Throttle change between stages, per unit^2."""
    progress_rate: float = 0.1
    """Progress-speed change between stages, per (m/s)^2."""
    edge: float = 2000.0
    """Slack over a track edge, per m^2 (soft constraint)."""
    tyre: float = 200.0
    """Slack over the friction ellipse, per (m/s^2)^2 (soft constraint)."""
    speed_cap: float = 2000.0
    """Slack over the speed cap, per (m/s)^2 (soft constraint), rounded over 0.5 m/s
    (:func:`agents.mpcc_model._soft_excess`); how close to the cap the plan drives is its balance
    with ``progress``."""

    def __post_init__(self) -> None:
        for f in fields(self):
            finite_number(getattr(self, f.name), f"ContouringWeights.{f.name}", non_negative=True)


@dataclass(frozen=True)
class MPCCConfig(MPCConfig):
    """Configuration of :class:`MPCCAgent`: the MPC's (model, solver, horizon, fallbacks) plus the
    contouring fields below. Override with :func:`dataclasses.replace`."""

    N: int = 10
    """Horizon length, stages."""
    max_iter: int = 6
    """SQP iterations at most per solve: warm-started from the previous plan, a few Gauss-Newton
    steps track the optimum as it moves (a real-time-iteration scheme), and the bound caps the
    solve time (its p99)."""
    accept_tol: float = 1e3
    """Every SQP iterate is a plan within the input bounds (the only hard constraints; edges,
    grip and speed cap are soft), so the last iterate is used even when its step is not below
    ``tol`` (counted as "not_converged"); only a non-finite solve falls back."""
    contouring_weights: ContouringWeights = field(default_factory=ContouringWeights)
    """Weights of the contouring objective."""
    grip_scale: float = 0.88
    """Fraction of the tyres' grip ``mu g`` the agent plans with: the friction ellipse of the model
    and the speed cap (the racing line's quasi-steady-state speed for ``mu * grip_scale``) both use
    it; the rest is the margin for the delay and the model's errors. 0.85 before ``slip_ellipse``
    (at 0.9 without it: Spielberg 0.80 s over the edges); with it, 0.88 (and ``brake_scale`` 1):
    27 of 27 tracks clean with no time over the limits at 0.1 s and at 0.2 s, best lap 0.971 of the
    centre-line and 1.067 of the racing-line reference at 0.1 s (medians; 0.984 and 1.081 with 0.85
    and 0.6), 0.975 and 1.069 at 0.2 s (``benchmarks/mpcc_quality.py``)."""
    v_theta_max: float = 60.0
    """Upper bound of the progress speed, m/s."""
    line_margin: float = 1.0
    """Clearance of the car's body from the edges on the racing line it follows, m."""
    edge_clearance: float = 0.3
    """Clearance of the car's body from the edges in the soft edge constraint, m."""
    cap_scale: float = 1.0
    """Speed cap: this times the racing line's quasi-steady-state speed, dimensionless (below 1 it
    lowers the straights' top speed too; ``grip_scale`` lowers only what grip limits)."""
    brake_scale: float = 1.0
    """Braking deceleration of the speed cap's profile: this times the car's ``max_brake_accel``,
    dimensionless in (0, 1]. Below 1 the cap asks the car to brake earlier and less hard, so that
    less of the tyres' grip is spent braking when the corner starts (the plant's lateral grip
    shrinks as it brakes). It was 0.6; the cap's own profile already trades braking for cornering
    on the friction ellipse, and 1 was as clean and faster (Spielberg 1.063 -> 1.059, Budapest
    1.087 -> 1.085 of the racing-line reference, six tracks clean); with ``slip_ellipse`` the
    feedforward knows what braking takes from the tyres' lateral grip."""
    progress_boost: float = 1.0
    """Progress target above the speed cap, m/s (the push: the cap and the grip decide)."""
    grip_estimator: str = "steady"
    """The tracking MPC's grip handling as it was before its road map (:data:`agents.mpc.STEADY_GRIP`, these
    four fields): the contouring MPC keeps its own margin (``grip_scale``) and was tuned without the
    friction-circle throttle or the map."""
    grip_ellipse: bool = False
    grip_map: bool = False
    grip_explore: float | None = None
    slip_ellipse: bool = True
    """The understeer feedforward on the grip the planned throttle leaves for cornering
    (:attr:`agents.mpc.MPCConfig.slip_ellipse`): braking into a corner with the steady-state
    feedforward, the car ran 1-1.5 m wide of the line at the limit (Spielberg, Brands Hatch at
    ``grip_scale`` 0.9: 0.80 s over the edges on Spielberg, 0.03 m the least margin on Brands Hatch);
    with it, at the shipped grip, the least margin rose from 0.44/0.46/0.33 m to 0.63/0.61/0.48 m
    (Spielberg, lakeside, Brands Hatch), and at ``grip_scale`` 0.9 the three stay clean (0.26/0.60/0.30 m)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.contouring_weights, ContouringWeights):
            raise ValueError(f"MPCCConfig.contouring_weights must be a ContouringWeights, got {self.contouring_weights!r}")
        if finite_number(self.grip_scale, "MPCCConfig.grip_scale", positive=True) > 1:
            raise ValueError(f"MPCCConfig.grip_scale must be in (0, 1], got {self.grip_scale!r}")
        for name in ("v_theta_max", "cap_scale"):
            finite_number(getattr(self, name), f"MPCCConfig.{name}", positive=True)
        if finite_number(self.brake_scale, "MPCCConfig.brake_scale", positive=True) > 1:
            raise ValueError(f"MPCCConfig.brake_scale must be in (0, 1], got {self.brake_scale!r}")
        for name in ("line_margin", "edge_clearance", "progress_boost"):
            finite_number(getattr(self, name), f"MPCCConfig.{name}", non_negative=True)
        if self.target != "path":
            raise ValueError("MPCCConfig.target must be 'path': the contouring MPC follows its reference line")


class MPCCAgent(MPCAgent):
    """Contouring MPC with stable-baselines3's ``predict``; built from the task and the track map."""

    problem_builder = staticmethod(build_contouring_problem)

    def __init__(self, config: MPCCConfig | None = None, task: TaskSpec | None = None,
                 track: Track | None = None) -> None:
        cfg = config if config is not None else MPCCConfig()
        if not isinstance(cfg, MPCCConfig):
            raise ValueError(f"config must be an MPCCConfig, got {type(cfg).__name__}")
        if not isinstance(track, Track):
            raise ValueError("MPCCAgent needs the track map (a mpc_gym.Track, e.g. env.unwrapped.track): "
                             f"it races along the track's racing line; got {type(track).__name__}")
        self.track = track
        super().__init__(cfg, task)
        self.line: Track = racing_line(track, self.vehicle, margin=cfg.line_margin)
        """The racing line the agent follows (a Track whose widths reach the real edges)."""
        s, v = speed_profile(self.line, replace(self.vehicle, mu=self.vehicle.mu * cfg.grip_scale,
                                                max_brake_accel=self.vehicle.max_brake_accel * cfg.brake_scale))
        self._cap_s = np.append(s, self.line.length)
        self._cap_v = np.append(v, v[0])

    @classmethod
    def from_task(cls, task: TaskSpec, config: MPCCConfig | None = None, track: Track | None = None) -> "MPCCAgent":
        """An agent for ``task`` on ``track`` (the map): the plant's pose offset, and no tyre-slip
        correction on the kinematic plant."""
        cfg = config if config is not None else MPCCConfig()
        cfg = replace(cfg, pose_offset=rear_axle_offset(task))
        if task.plant != "dynamic" and cfg.tyre_slip:
            cfg = replace(cfg, tyre_slip=False)
        return cls(cfg, task, track)

    @classmethod
    def for_env(cls, env: Any, config: MPCCConfig | None = None) -> "MPCCAgent":
        """:meth:`from_task` for ``env.unwrapped.task`` on ``env.unwrapped.track``; feeds the
        overlays when the environment renders (the racing line ahead as the target)."""
        agent = cls.from_task(env.unwrapped.task, config, env.unwrapped.track)
        agent._env = env.unwrapped
        return agent

    def reset(self) -> None:
        """Forget the episode (as :meth:`MPCAgent.reset`) and the progress along the line."""
        super().reset()
        self._theta: float | None = None
        self._v_theta = 0.0
        self._line_ahead: tuple[float, float] | None = None  # (progress m, speed m/s) of the last solve

    def _plan_from(self, u: np.ndarray) -> np.ndarray:
        """The plan kept: steering and throttle within [-1, 1], the progress speed not below 0."""
        return np.column_stack([np.clip(u[:, :NU - 1], -1.0, 1.0), np.clip(u[:, NU - 1], 0.0, None)])

    def overlays(self) -> dict[str, tuple[np.ndarray, tuple[int, int, int]]]:
        """The MPC's overlays (prediction, the racing line the plan tracks) and the racing line
        ahead of the car over the next few seconds (:data:`mpc_gym.render.RACING_LINE_COLOUR`)."""
        out = super().overlays()
        if self._line_ahead is not None:
            theta0, v = self._line_ahead
            out["racing_line"] = (self.line.position(theta0 + np.linspace(0.0, max(60.0, 4.0 * v), 60)),
                                  RACING_LINE_COLOUR)
        return out

    def _cap(self, theta: np.ndarray) -> np.ndarray:
        """Speed cap at arc lengths ``theta`` of the line (m), m/s."""
        return self.config.cap_scale * np.interp(np.mod(theta, self.line.length), self._cap_s, self._cap_v)

    def _act(self, pose: tuple[float, float, float], v: float, wps: np.ndarray) -> np.ndarray:
        """Solve on a checked observation (pose m/rad, speed m/s; the waypoints are not needed:
        the agent localises on its map)."""
        cfg, lay, line = self.config, self.layout, self.line
        x, y, psi = pose
        v = max(v, 0.0)
        xr, yr = along_heading(x, y, psi, -cfg.pose_offset)
        s_now, _, _ = line.project(x, y, self._theta)
        x0 = self._latency_state(v, float(line.curvature(s_now)))
        # Where the pose point will be when this command acts, on the line.
        c, s_ = math.cos(psi), math.sin(psi)
        ax, ay = along_heading(x0[0], x0[1], x0[2], cfg.pose_offset)
        theta0, _, _ = line.project(xr + c * ax - s_ * ay, yr + s_ * ax + c * ay, s_now)
        self._theta = s_now
        shift = stages_elapsed(self.task.control_dt, self._plan_age, cfg.dt)
        speeds = np.full(cfg.N, max(x0[3], 1.0))
        if self._plan is not None:
            speeds = np.maximum(shift_plan(self._plan[:, 2], shift), 1.0)
        theta_hat = np.cumsum(speeds * cfg.dt)  # relative to theta0, m
        s_abs = theta0 + theta_hat
        ref = to_car_frame(line.position(s_abs), xr, yr, psi)
        p = self._p
        p[:] = 0.0
        p[lay.x0] = (*x0, 0.0)
        p[lay.u_prev] = (*self.history.last[0], self._v_theta)
        p[lay.field("xr")], p[lay.field("yr")] = ref[:, 0], ref[:, 1]
        # Relative to the car, within (-pi, pi] at the first stage: the observed heading keeps the
        # turns it made (it grows by 2 pi a lap), the line's does not.
        rel = np.unwrap(np.asarray(line.heading(s_abs)) - psi)
        p[lay.field("psir")] = rel - (rel[0] - wrap_angle(rel[0]))
        kappa = np.asarray(line.curvature(s_abs), dtype=float)
        p[lay.field("kappa")] = kappa
        p[lay.field("theta_hat")] = theta_hat
        room = 0.5 * self.vehicle.width + cfg.edge_clearance
        p[lay.field("left")] = np.asarray(line.width_left(s_abs)) - room
        p[lay.field("right")] = np.asarray(line.width_right(s_abs)) - room
        cap = self._cap(s_abs)
        p[lay.field("v_cap")] = cap
        p[lay.field("v_target")] = cap + cfg.progress_boost
        # The tyre slip and the understeer feedforward on the line's curvature, as the MPC takes
        # its target path's: taken from the plan's own steering they fed back on themselves (the
        # feedforward adds steering in proportion to the steering planned), a weave that grew above
        # 30 m/s on the straights of the oval and the lake track.
        p[lay.field("kappa_car")] = kappa
        self._v_apply = float(x0[3])
        failed = self._solve(p)
        if failed:
            return self._fallback(failed)
        self._v_theta = float(self._plan[0, 2])
        self._kappa_apply = float(line.curvature(theta0))  # where the command acts
        ahead = np.vstack([to_car_frame(line.position(theta0 + np.arange(0.0, 1.0, 0.5)), xr, yr, psi), ref])
        self._update_overlays(self._plan_states, Path(ahead), ahead, xr, yr, psi)
        self._line_ahead = (theta0, x0[3])
        env = self._env
        if env is not None and env.render_mode:
            for name, (points, colour) in self.overlays().items():
                env.set_overlay(name, points, colour)
        return self._plan[0, :NU - 1].copy()
