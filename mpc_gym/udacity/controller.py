"""The controller's side: any agent of this package answering the simulator's telemetry.

:class:`ControllerSession` turns one :class:`~mpc_gym.udacity.telemetry.Telemetry` into the
observation an agent of this package reads (world frame, SI, the task's waypoint layout: see
:class:`mpc_gym.task.TaskSpec`), asks the agent (stable-baselines3's ``predict``), and turns its
action into a :class:`~mpc_gym.udacity.telemetry.SteerCommand` in the simulator's conventions,
with the paths the simulator draws: the reference it was given (yellow, ``next_x/next_y``) and,
for an agent that predicts one (the MPC's ``predicted_path``), its predicted path (green,
``mpc_x/mpc_y``), both in the car frame. The agent keeps its own pending-command history, as it
does on the environment; a session starts an episode (``episode_start``) on its first telemetry
and again after the car was driven by hand.

The websocket server around it is :mod:`mpc_gym.udacity.server`. Units: see
:mod:`mpc_gym.udacity.conventions`.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from ..task import TaskSpec
from .conventions import car_frame_lists, mph_to_ms, steer_angle_from_sim, steer_to_sim
from .telemetry import SteerCommand, Telemetry
from .waypoints import WaypointMemory, resample_ahead

__all__ = ["ControllerSession", "LOGGER"]

LOGGER = logging.getLogger("mpc_gym.udacity")
"""Where the bridge logs skipped frames, connections and errors."""

_AHEAD_MARGIN = 60.0
"""Waypoints are chained this far past the observation's reach, m (the car may be ahead of the first)."""


class ControllerSession:
    """One agent driving the simulator, one telemetry at a time.

    ``agent`` has stable-baselines3's ``predict(obs, state, episode_start, deterministic)`` and
    drives one car on ``task`` (its control period, delays and waypoint layout). ``memory``
    (default on) remembers the waypoints sent and chains them (:class:`WaypointMemory`);
    without it each observation is resampled from the six waypoints of its own telemetry.
    ``known_waypoints`` (K, 2) m, a closed loop in the direction of travel (e.g. the lake track's
    file, :class:`~mpc_gym.udacity.waypoints.SimulatorWaypoints`), are remembered before the first
    telemetry, so the first lap sees as far ahead as the others wherever the simulator's waypoints
    coincide with them (to the cm); where they do not, nothing changes.
    """

    def __init__(self, agent: Any, task: TaskSpec, memory: bool = True,
                 known_waypoints: np.ndarray | None = None) -> None:
        if not isinstance(task, TaskSpec):
            raise ValueError(f"task must be a mpc_gym.task.TaskSpec, got {type(task).__name__}")
        if not callable(getattr(agent, "predict", None)):
            raise ValueError(f"agent must have stable-baselines3's predict(), got {type(agent).__name__}")
        self.agent = agent
        self.task = task
        self.memory = WaypointMemory() if memory or known_waypoints is not None else None
        self.known_waypoints = None if known_waypoints is None else np.asarray(known_waypoints, dtype=float).reshape(-1, 2)
        self.steps = 0
        """Telemetries answered with a command since :meth:`reset`."""
        self.manual = 0
        """Telemetries of a car driven by hand (answered ``manual``) since :meth:`reset`."""
        self.compute_ms: list[float] = []
        """Wall time of each answer (conversion and the agent), ms."""
        self._episode_start = True

    def reset(self) -> None:
        """A new connection: the next telemetry starts an episode; the waypoint memory is cleared."""
        self._episode_start = True
        self.steps = 0
        self.manual = 0
        self.compute_ms = []
        if self.memory is not None:
            self.memory.clear()
            if self.known_waypoints is not None and len(self.known_waypoints):
                self.memory.remember(np.vstack((self.known_waypoints, self.known_waypoints[:1])))

    def driven_by_hand(self) -> None:
        """The simulator reported manual driving: the agent's command history no longer holds."""
        self.manual += 1
        self._episode_start = True

    def observation(self, t: Telemetry) -> dict[str, np.ndarray]:
        """The agent's observation of telemetry ``t`` (see :class:`mpc_gym.env.TrackFollowEnv`)."""
        task = self.task
        pts = np.column_stack((t.ptsx, t.ptsy)) if t.ptsx else np.zeros((0, 2))
        if self.memory is not None and len(pts):
            self.memory.remember(pts)
            pts = self.memory.chain(pts, task.horizon + _AHEAD_MARGIN + math.hypot(t.x - pts[0, 0], t.y - pts[0, 1]))
        wps = resample_ahead(pts, t.x, t.y, t.psi, task.waypoint_count, task.waypoint_spacing)
        return {
            "waypoints": wps,
            "pose": np.array((t.x, t.y, t.psi)),
            "speed": np.array((max(mph_to_ms(t.speed), 0.0),)),
            "steering": np.array((steer_angle_from_sim(t.steering_angle, task.vehicle.max_steer),)),
            "throttle": np.array((min(max(t.throttle, -1.0), 1.0),)),
        }

    def answer(self, t: Telemetry) -> SteerCommand:
        """The command for telemetry ``t``, in the simulator's conventions, with the paths it draws."""
        t0 = time.perf_counter()
        obs = self.observation(t)
        action, _ = self.agent.predict(obs, state=None, episode_start=np.array([self._episode_start]),
                                       deterministic=True)
        self._episode_start = False
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.size != 2 or not np.all(np.isfinite(a)):
            LOGGER.warning("agent returned %r; sending a braking command instead", action)
            a = np.array([0.0, -1.0])
        next_x, next_y = car_frame_lists(obs["waypoints"], t.x, t.y, t.psi)
        predicted = getattr(self.agent, "predicted_path", None)  # an agent that plans (the MPC) draws its plan
        mpc_x, mpc_y = car_frame_lists(predicted, t.x, t.y, t.psi) if predicted is not None else ([], [])
        command = SteerCommand(steering_angle=steer_to_sim(a[0], self.task.vehicle.max_steer),
                               throttle=min(max(float(a[1]), -1.0), 1.0), mpc_x=tuple(mpc_x), mpc_y=tuple(mpc_y),
                               next_x=tuple(next_x), next_y=tuple(next_y))
        self.steps += 1
        self.compute_ms.append(1e3 * (time.perf_counter() - t0))
        return command
