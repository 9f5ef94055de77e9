"""Observation wrappers for learning agents: car-frame features plus the delay pipeline.

A policy that only sees the environment's ``Dict`` observation does not know the commands it
issued in the last ``delay`` seconds, which will still reach the wheels: the delayed problem is
not Markov. :func:`policy_features` turns the observation *and the agent's own last commands*
into one flat ``float32`` vector, so the policy sees nothing the MPC agent could not see (the MPC
keeps the same history to predict through the latency).

Feature vector (``feature_size(M, K, delay_feature, edge_feature, motion_feature, predicted_feature)``
= 5 + 2 M + (M - 2) + 2 K (+ 1) (+ 2 M) (+ 3) (+ 3) entries, in this order):

==============  =========  ==================================================================
name            entries    meaning (scaled so values are of order one)
==============  =========  ==================================================================
speed           1          speed / 44.7 m/s (the car's top speed)
cte             1          signed cross-track error / 5 m, positive when the car is left of
                           the centre line, across the tangent at the first waypoint
epsi            1          heading error psi - tangent heading at the first waypoint, rad
                           (tangent: first chord less half the turn to the second chord)
points          2 M        the M waypoints in the car frame (x forward, y left) / 50 m
curvature       M - 2      discrete curvature of the waypoint polyline, 1/m, times 10
actuators       2          steering and throttle acting now (from the observation)
pending         2 K        the last K commands sent (clipped to [-1, 1]), oldest first: the
                           commands still in the delay pipeline, K = ceil(delay / control_dt)
delay           0 or 1     only with ``delay_feature``: the car's actuation delay / 0.1 s
widths          0 or 2 M   only with ``edge_feature``: the left and right track widths at the M
                           waypoints (the observation's ``widths``), / 5 m: the track map a
                           racing controller has
motion          0 or 3     only with ``motion_feature``: how the speed, cte and epsi entries
                           changed since the previous observation, per second (speed's as
                           acceleration / 10 m/s^2, cte's / 5 m/s, epsi's in rad/s); zero at
                           an episode's first observation. The car's own response to what
                           it was told (the MPC's grip estimate reads the same headings): a
                           car sliding on a wet road shows as a heading error that grows
                           while the steering asks it to shrink
after_delay     0 or 3     only with ``predicted_feature``: the speed, cte and epsi entries
                           (same scales) of the car predicted to the end of its delay with
                           the pending commands, on the nominal kinematic bicycle
                           (:func:`mpc_gym.pipeline.observed_after_delay`, the MPC's latency
                           compensation), the errors against the waypoints read as arcs
                           (:func:`mpc_gym.geometry.polyline_errors`): where the car will be
                           when the command now computed starts to act
==============  =========  ==================================================================

One policy for many delays (``delay_feature``): K is then a fixed number of slots ``max_pending``
(6 = 0.3 s at 0.05 s control), each car's ``ceil(delay / control_dt)`` newest commands are its
pending ones and the older slots read zero (already applied: the "actuators" entries show the one
acting now), and the delay itself is a feature, so the state stays Markov for every delay up to
``max_pending`` control periods.

Actions stay the environment's (normalised steering and throttle); a policy may instead read its
steering action as a lateral-acceleration demand (:func:`steering_for_lateral_accel`, the
``steer_accel`` option of :class:`mpc_gym.sb3_vec_env.BatchedSB3VecEnv` and of
``agents.ppo.PPOAgent``), with or without the centre line's curvature where the command acts as a
feedforward (:func:`path_feedforward_curvature`, ``steer_feedforward``): the commands sent, and so the
pending ones above, are steering commands either way.

One definition serves both worlds: :func:`policy_features` takes a batch (leading axis), the
single-env :class:`DelayFeatureObservation` wrapper calls it with a batch of one, and the
Stable-Baselines3 VecEnv in :mod:`mpc_gym.sb3_vec_env` calls it for all cars at once.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .checks import finite_number
from .geometry import polyline_errors, segment_turns, to_car_frame, turn_curvature, wrap_angle
from .pipeline import observed_after_delay
from .task import CONTROL_DT, TaskSpec, pending_slots
from .vehicle import kinematic_steering

__all__ = [
    "SPEED_SCALE",
    "CTE_SCALE",
    "POINT_SCALE",
    "CURVATURE_SCALE",
    "DELAY_SCALE",
    "mask_pending",
    "pending_slots",
    "feature_size",
    "feature_names",
    "CommandHistory",
    "policy_features",
    "steering_for_lateral_accel",
    "path_curvature_ahead",
    "path_feedforward_curvature",
    "DelayFeatureObservation",
]

SPEED_SCALE = 44.7
"""Speed divisor, m/s (the default car's top speed)."""
CTE_SCALE = 5.0
"""Cross-track error divisor, m (about a half track width)."""
POINT_SCALE = 50.0
"""Car-frame waypoint divisor, m."""
CURVATURE_SCALE = 10.0
"""Curvature multiplier, m (so a 10 m radius reads 1)."""
DELAY_SCALE = 0.1
"""Delay divisor, s (so 100 ms reads 1)."""
MOTION_SCALES = np.array([SPEED_SCALE / 10.0, CTE_SCALE / 5.0, 1.0])
"""Factors from the per-second change of the (speed, cte, epsi) features to the motion features:
acceleration / 10 m/s^2, cte rate / 5 m/s, epsi rate in rad/s (each of order one)."""
MOTION_BASE = 3
"""The motion features are the rates of the first this many features (speed, cte, epsi)."""


def feature_size(waypoint_count: int, slots: int, delay_feature: bool = False, edge_feature: bool = False,
                 motion_feature: bool = False, predicted_feature: bool = False) -> int:
    """Length of the feature vector for ``waypoint_count`` waypoints and ``slots`` pending commands."""
    return (5 + 2 * waypoint_count + (waypoint_count - 2) + 2 * slots + int(bool(delay_feature))
            + 2 * waypoint_count * int(bool(edge_feature)) + MOTION_BASE * int(bool(motion_feature))
            + MOTION_BASE * int(bool(predicted_feature)))  # after-delay: the same three (speed, cte, epsi)


def feature_names(waypoint_count: int, slots: int, delay_feature: bool = False,
                  edge_feature: bool = False, motion_feature: bool = False,
                  predicted_feature: bool = False) -> list[str]:
    """Names of the feature vector's entries, in order (for logs and docs)."""
    names = ["speed", "cte", "epsi"]
    names += [f"point{i}_{ax}" for i in range(waypoint_count) for ax in ("x", "y")]
    names += [f"curvature{i}" for i in range(1, waypoint_count - 1)]
    names += ["steering_now", "throttle_now"]
    names += [f"pending{k}_{a}" for k in range(slots) for a in ("steer", "throttle")]
    if delay_feature:
        names.append("delay")
    if edge_feature:
        names += [f"width{i}_{side}" for i in range(waypoint_count) for side in ("left", "right")]
    if motion_feature:
        names += ["speed_rate", "cte_rate", "epsi_rate"]
    if predicted_feature:
        names += ["speed_after_delay", "cte_after_delay", "epsi_after_delay"]
    return names


def mask_pending(pending: np.ndarray, delay: np.ndarray | float, control_dt: float) -> np.ndarray:
    """``pending`` (n, K, 2) with the slots older than each car's ``ceil(delay / control_dt)`` zeroed."""
    pend = np.asarray(pending, dtype=float)
    n, k = pend.shape[0], pend.shape[1]
    d = np.broadcast_to(np.asarray(delay, dtype=float), (n,))
    need = np.ceil(d / control_dt - 1e-9).astype(np.int64)
    if np.any(need > k):
        raise ValueError(f"a delay of {d.max()} s needs {need.max()} pending slots at {control_dt} s; only {k} held")
    if np.all(need == k):
        return pend
    keep = np.arange(k)[None, :] >= (k - need)[:, None]
    return np.where(keep[:, :, None], pend, 0.0)


class CommandHistory:
    """The last ``slots`` commands of ``batch`` agents, oldest first; neutral (0, 0) after reset.

    This mirrors the environment's delay line at control resolution: right after a step the
    line holds exactly the last ``slots`` commands (the oldest possibly only partly, when the
    delay is not a multiple of the control period). It also keeps each agent's previous
    (speed, cte, epsi) features, ``previous`` (batch, 3), NaN after reset: what the motion
    features (:func:`policy_features` with ``previous``) are the change of.
    """

    def __init__(self, batch: int, slots: int) -> None:
        if batch < 1 or slots < 0:
            raise ValueError(f"need batch >= 1 and slots >= 0, got {batch}, {slots}")
        self.batch = int(batch)
        self.slots = int(slots)
        self.commands = np.zeros((self.batch, self.slots, 2))
        self.previous = np.full((self.batch, MOTION_BASE), np.nan)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Refill the history of the agents in ``mask`` (bool (batch,); all when None) with zeros (and
        forget their previous features)."""
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.commands[rows] = 0.0
        self.previous[rows] = np.nan

    def remember(self, features: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Keep the (speed, cte, epsi) entries of ``features`` (rows, >= 3), the policy features just made for
        the agents ``rows`` (index or bool mask; all when None), as their ``previous``."""
        self.previous[slice(None) if rows is None else rows] = np.asarray(features)[:, :MOTION_BASE]

    def features(self, obs: dict[str, np.ndarray], delay: np.ndarray | float | None = None,
                 control_dt: float = CONTROL_DT, edge_feature: bool = False, motion_feature: bool = False,
                 rows: np.ndarray | None = None, *, predict_on: TaskSpec | None = None) -> np.ndarray:
        """:func:`policy_features` of the agents ``rows`` (index or bool mask; all when None) from their
        pending commands and, with ``motion_feature``, their previous features, which these then become.
        ``obs`` and ``delay`` are those agents' already. ``predict_on``, the agents' task, appends the
        after-delay features: each car predicted through its delay (``delay`` when given, else the
        task's) with its pending commands on that task's nominal car."""
        pending = self.commands if rows is None else self.commands[rows]
        previous = None
        if motion_feature:
            previous = self.previous if rows is None else self.previous[rows]
        predicted = None if predict_on is None else observed_after_delay(obs, pending, predict_on, delay)
        out = policy_features(obs, pending, delay, control_dt, edge_feature, previous, predicted)
        if motion_feature:
            self.remember(out, rows)
        return out

    def push(self, actions: np.ndarray) -> None:
        """Record the commands just sent, (batch, 2), clipped to [-1, 1] as the env applies them."""
        a = np.clip(np.asarray(actions, dtype=float).reshape(self.batch, 2), -1.0, 1.0)
        if self.slots:
            self.commands = np.concatenate([self.commands[:, 1:], a[:, None, :]], axis=1)

    @property
    def last(self) -> np.ndarray:
        """The newest command of every agent, (batch, 2) (neutral after reset or with no slots)."""
        return self.commands[:, -1] if self.slots else np.zeros((self.batch, 2))


def policy_features(obs: dict[str, np.ndarray], pending: np.ndarray, delay: np.ndarray | float | None = None,
                   control_dt: float = CONTROL_DT, edge_feature: bool = False,
                   previous: np.ndarray | None = None, predicted: np.ndarray | None = None) -> np.ndarray:
    """Flat car-frame features of a batch of observations, (n, feature_size) float32.

    ``obs`` is the environment's observation dictionary with a leading batch axis n (waypoints
    (n, M, 2) m, pose (n, 3) m/m/rad, speed/steering/throttle (n, 1)); ``pending`` (n, K, 2) the
    agents' last K commands, oldest first (:class:`CommandHistory`). With ``delay`` (s, a scalar
    or (n,)) the layout is the delay-feature one: slots older than each car's delay zeroed
    (:func:`mask_pending`, ``control_dt`` s) and delay / ``DELAY_SCALE`` appended. ``edge_feature``
    appends the observation's ``widths`` (n, M, 2) / ``CTE_SCALE`` (a clear error when it has none).
    ``previous`` (n, 3), the (speed, cte, epsi) features of each car's previous observation
    (``CommandHistory.previous``, NaN rows: none, the episode's first) appends the motion
    features, their change per second times :data:`MOTION_SCALES` (zero where NaN). ``predicted`` (n, 4), each
    car's kinematic state ``(x, y, psi, v)`` at the end of its delay (:func:`mpc_gym.pipeline.observed_after_delay`),
    appends the after-delay features: its speed, cte and epsi against the waypoints, scaled like the first three.
    See the module docstring.
    """
    wp = np.asarray(obs["waypoints"], dtype=float)
    pose = np.asarray(obs["pose"], dtype=float)
    n = wp.shape[0]
    psi = pose[:, 2:3]
    local = to_car_frame(wp, pose[:, 0], pose[:, 1], pose[:, 2])  # x forward, y left, m
    seg_heading, turn, seg_len = segment_turns(wp)
    # Tangent at the first waypoint (the car's projection on the centre line): the first chord's
    # heading less half the turn to the next chord (exact on a circular arc).
    heading0 = seg_heading[:, 0] - 0.5 * turn[:, 0]
    tx, ty = np.cos(heading0), np.sin(heading0)
    dx0, dy0 = wp[:, 0, 0] - pose[:, 0], wp[:, 0, 1] - pose[:, 1]
    cte = tx * (-dy0) - ty * (-dx0)  # car across the tangent, positive left, m
    epsi = wrap_angle(psi[:, 0] - heading0)
    curvature = turn_curvature(turn, seg_len)
    points = local.reshape(n, -1)
    if delay is not None:
        pending = mask_pending(pending, delay, control_dt)
    pend = np.asarray(pending, dtype=float).reshape(n, -1)
    extra = [] if delay is None else [np.broadcast_to(np.asarray(delay, dtype=float), (n,))[:, None] / DELAY_SCALE]
    if edge_feature:
        if "widths" not in obs:
            raise ValueError("this policy reads the track widths (edge features) but the observation has no 'widths' "
                             "entry; use TrackFollowEnv, or BatchedTrackSim(observe_widths=True)")
        extra.append(np.asarray(obs["widths"], dtype=float).reshape(n, -1) / CTE_SCALE)
    out = np.concatenate(
        [
            np.asarray(obs["speed"], dtype=float).reshape(n, 1) / SPEED_SCALE,
            (cte / CTE_SCALE)[:, None],
            epsi[:, None],
            points / POINT_SCALE,
            curvature * CURVATURE_SCALE,
            np.asarray(obs["steering"], dtype=float).reshape(n, 1),
            np.asarray(obs["throttle"], dtype=float).reshape(n, 1),
            pend,
            *extra,
        ],
        axis=1,
    )
    if previous is not None:
        rates = (out[:, :MOTION_BASE] - np.asarray(previous, dtype=float).reshape(n, MOTION_BASE)) / control_dt
        out = np.concatenate([out, np.nan_to_num(rates * MOTION_SCALES, nan=0.0)], axis=1)
    if predicted is not None:
        ahead = np.asarray(predicted, dtype=float).reshape(n, -1)
        cte_ahead, epsi_ahead = polyline_errors(wp, ahead[:, 0], ahead[:, 1], ahead[:, 2], (seg_heading, turn, seg_len))
        out = np.concatenate([out, np.stack([ahead[:, 3] / SPEED_SCALE, cte_ahead / CTE_SCALE, epsi_ahead], axis=1)],
                             axis=1)
    return out.astype(np.float32)


def path_curvature_ahead(waypoints: np.ndarray, distance: np.ndarray | float) -> np.ndarray:
    """Curvature of each car's waypoint polyline (n, M, 2) at ``distance`` m along it from its first point,
    (n,) 1/m, positive left: the discrete curvature of :func:`mpc_gym.geometry.turn_curvature` at the
    interior points, interpolated linearly in arc length (held at the first and last interior point)."""
    wp = np.asarray(waypoints, dtype=float)
    _, turn, length = segment_turns(wp)
    kappa = turn_curvature(turn, length)  # (n, M-2) at the interior points
    station = np.cumsum(length, axis=1)[:, :-1]  # (n, M-2) m along the polyline to each interior point
    d = np.broadcast_to(np.asarray(distance, dtype=float), (wp.shape[0],))
    j = np.clip(np.sum(station <= d[:, None], axis=1), 1, kappa.shape[1] - 1)[:, None]  # station[j-1] <= d < station[j]
    s0, s1 = np.take_along_axis(station, j - 1, axis=1)[:, 0], np.take_along_axis(station, j, axis=1)[:, 0]
    k0, k1 = np.take_along_axis(kappa, j - 1, axis=1)[:, 0], np.take_along_axis(kappa, j, axis=1)[:, 0]
    t = np.clip((d - s0) / (s1 - s0), 0.0, 1.0)
    return k0 + t * (k1 - k0)


def steering_for_lateral_accel(share: np.ndarray | float, speed: np.ndarray | float, accel: float,
                               wheelbase: float, max_steer: float,
                               curvature: np.ndarray | float = 0.0) -> np.ndarray:
    """The normalised steering command (in [-1, 1]) that asks for ``share * accel`` of lateral
    acceleration (m/s^2, positive left) at ``speed`` (m/s): a policy's steering action read as a
    lateral-acceleration demand instead of an angle.

    On the kinematic bicycle a steady turn at speed v with lateral acceleration a has
    ``tan(delta) = wheelbase * a / v^2``, so a fixed error in an angle command costs lateral
    acceleration in proportion to v^2: the same action noise that is harmless at 5 m/s spins
    the car at 40 m/s. Read as an acceleration, the action's resolution and its exploration
    noise are the same at every speed. Below the speed
    ``v_lock = sqrt(wheelbase * accel / tan(max_steer))`` the demand is taken at ``v_lock`` (the
    map becomes ``tan(delta) = share * tan(max_steer)``), so ``|share| = 1`` is full lock at and
    below it and no speed divides by zero. ``wheelbase`` m, ``max_steer`` rad, ``accel`` m/s^2 > 0.
    ``curvature`` (1/m, scalar or per car) is added to the demanded curvature ``share * accel / v^2``: a
    feedforward (:func:`path_feedforward_curvature`, the path's own bend where the command will act), so
    that the action 0 follows the path and the policy's share is the correction.
    """
    accel = finite_number(accel, "steer_accel", "m/s^2", positive=True)
    v_lock2 = wheelbase * accel / math.tan(max_steer)
    v2 = np.maximum(np.square(np.asarray(speed, dtype=float)), v_lock2)
    demand = accel * np.asarray(share, dtype=float) / v2 + np.asarray(curvature, dtype=float)  # a / v^2 (+ path's)
    return np.clip(kinematic_steering(demand, wheelbase) / max_steer, -1.0, 1.0)


def path_feedforward_curvature(waypoints: np.ndarray, speed: np.ndarray | float, delay: np.ndarray | float,
                               control_dt: float = CONTROL_DT) -> np.ndarray:
    """The path's curvature (n,) 1/m where a command sent now acts: ``speed`` (m/s) times the middle of its
    acting period, ``delay + control_dt / 2`` (s), along each car's waypoints (n, M, 2)
    (:func:`path_curvature_ahead`). The steering feedforward of ``steer_feedforward`` policies."""
    v = np.asarray(speed, dtype=float).reshape(-1)
    return path_curvature_ahead(waypoints, v * (np.asarray(delay, dtype=float) + 0.5 * control_dt))


def features_space(waypoint_count: int, slots: int, delay_feature: bool = False,
                   edge_feature: bool = False, motion_feature: bool = False,
                   predicted_feature: bool = False) -> spaces.Box:
    """The Box of the feature vector, float32 (the scaled features stay far inside +-100)."""
    size = feature_size(waypoint_count, slots, delay_feature, edge_feature, motion_feature, predicted_feature)
    return spaces.Box(-100.0, 100.0, shape=(size,), dtype=np.float32)


class DelayFeatureObservation(gym.Wrapper):
    """Single-env wrapper: flat :func:`policy_features` observation with its own command history.

    ``slots`` defaults to ``ceil(delay / control_dt)`` of the wrapped env. ``delay_feature``
    selects the layout for one policy across delays (see the module docstring; ``slots`` is then
    ``max_pending``, e.g. 6). ``edge_feature`` appends the track widths at the waypoints, ``motion_feature``
    the motion features, ``predicted_feature`` the after-delay ones (see the module docstring). ``reset_options``
    are used when ``reset`` gets none (e.g. ``{"randomize": True}`` for training).
    """

    def __init__(self, env: gym.Env, slots: int | None = None,
                 reset_options: dict[str, Any] | None = None, delay_feature: bool = False,
                 edge_feature: bool = False, motion_feature: bool = False, predicted_feature: bool = False) -> None:
        super().__init__(env)
        task = env.unwrapped.task
        self.task = task
        """The wrapped env's :class:`mpc_gym.task.TaskSpec`."""
        need = task.pending_slots
        self.slots = need if slots is None else int(slots)
        if self.slots < need:
            raise ValueError(f"slots={self.slots} cannot hold the {need} commands of a {task.delay} s delay at "
                             f"{task.control_dt} s control period; use slots >= {need}")
        self.waypoint_count = int(env.observation_space["waypoints"].shape[0])
        self.history = CommandHistory(1, self.slots)
        self.reset_options = dict(reset_options) if reset_options else None
        self.delay_feature = bool(delay_feature)
        if self.delay_feature and not task.equal_delays:
            raise ValueError("delay_feature needs equal steering and throttle delays")
        self.edge_feature = bool(edge_feature)
        self.motion_feature = bool(motion_feature)
        self.predicted_feature = bool(predicted_feature)
        self.observation_space = features_space(self.waypoint_count, self.slots, self.delay_feature,
                                                self.edge_feature, self.motion_feature, self.predicted_feature)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options if options is not None else self.reset_options)
        self.history.reset()
        return self._features(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.history.push(np.asarray(action, dtype=float))
        return self._features(obs), reward, terminated, truncated, info

    def _features(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        batch = {k: np.asarray(v)[None] for k, v in obs.items()}
        delay = self.task.delay if self.delay_feature else None
        return self.history.features(batch, delay, self.task.control_dt, self.edge_feature, self.motion_feature,
                                     predict_on=self.task if self.predicted_feature else None)[0]
