"""External check: our agents on highway-env's own ``racetrack-v0``, with a 100 ms delay.

Not our environment: highway-env's road, car model (a 5 m kinematic bicycle referenced at its
centre, no tyre model, speed clipped at 40 m/s) and termination (off the road). Three pieces
make our agents drive it unchanged:

* :class:`DelayedAction`, a ``gymnasium.Wrapper`` around *their* env that holds every action
  back by ``delay`` seconds (a FIFO of whole policy steps; the neutral action at reset);
* :class:`LaneGeometry`, highway-env's lane objects of one lane walked round the loop: the
  followed lane's centre points ahead, arc length, lateral offset (their ``local_coordinates``);
* :class:`HighwayRacetrackAdapter`, which turns their Kinematics observation (absolute x, y,
  vx, vy, cos h, sin h of the ego car) and that geometry into our observation dict and ``info``,
  and exposes the task as our env does (``unwrapped.task``, a :class:`~mpc_gym.task.TaskSpec`),
  so agents are built from it unchanged and :func:`agents.evaluation.run_episode` drives it.

Their bicycle at its centre with ``beta = atan(tan(delta) / 2)`` is exactly a kinematic bicycle
whose rear axle, half a length behind the centre, moves along the heading; so the adapter
reports the rear-axle pose and the "kinematic" plant, as our environment does. The lane-centre
error is measured where highway-env measures it: at the car's centre. Units: m, s, m/s, rad.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_gym.laps import LapTimer
from mpc_gym.task import CONTROL_DT, DEFAULT_DELAY, WAYPOINT_COUNT, WAYPOINT_SPACING, TaskSpec
from mpc_gym.vehicle import VehicleParams

__all__ = ["DelayedAction", "LaneGeometry", "HighwayRacetrackAdapter", "highway_check", "make_racetrack"]

CAR_LENGTH = 5.0
"""highway-env's car length, m (their bicycle's wheelbase, referenced at its centre)."""


def make_racetrack(seconds: float = 60.0, policy_frequency: int = 20, simulation_frequency: int = 20) -> gym.Env:
    """highway-env's ``racetrack-v0`` with continuous steering and throttle, no other vehicles,
    an absolute Kinematics observation of the ego car and an episode of ``seconds`` s."""
    import highway_env  # noqa: F401  (registers racetrack-v0)

    config = {
        "other_vehicles": 0,
        "simulation_frequency": simulation_frequency,
        "policy_frequency": policy_frequency,
        "duration": seconds,
        "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True},
        "observation": {"type": "Kinematics", "features": ["x", "y", "vx", "vy", "cos_h", "sin_h"],
                        "absolute": True, "normalize": False, "vehicles_count": 1},
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make("racetrack-v0", config=config)


class DelayedAction(gym.Wrapper):
    """Delay every action by ``delay`` s: the action sent at step k acts at step k + delay/dt.

    ``dt`` is the wrapped env's policy period (``1 / policy_frequency``); ``delay`` must be a
    whole number of periods. At reset the line holds ``neutral``. :attr:`applied` is the action
    acting now.
    """

    def __init__(self, env: gym.Env, delay: float, dt: float, neutral: np.ndarray | None = None) -> None:
        super().__init__(env)
        steps = delay / dt
        if delay < 0 or abs(steps - round(steps)) > 1e-9:
            raise ValueError(f"delay must be a non-negative multiple of the policy period {dt} s, got {delay}")
        self.delay_steps = int(round(steps))
        self.neutral = np.zeros(env.action_space.shape, dtype=np.float32) if neutral is None else neutral
        self._line: deque[np.ndarray] = deque()
        self.applied = self.neutral.copy()

    def reset(self, **kwargs: Any):
        self._line = deque(self.neutral.copy() for _ in range(self.delay_steps))
        self.applied = self.neutral.copy()
        return self.env.reset(**kwargs)

    def step(self, action):
        self._line.append(np.asarray(action, dtype=np.float32).copy())
        self.applied = self._line.popleft()
        return self.env.step(self.applied)


class LaneGeometry:
    """One lane of highway-env's road network walked round the loop (their lane objects)."""

    def __init__(self, network: Any, start: tuple[str, str], lane_id: int) -> None:
        self.lane_id = int(lane_id)
        self.edges: list[tuple[str, str]] = []
        a, b = start
        while True:
            self.edges.append((a, b))
            nxt = list(network.graph[b].keys())
            if not nxt:
                raise ValueError(f"highway-env road does not loop: no edge leaves {b!r}")
            a, b = b, nxt[0]
            if (a, b) == start or len(self.edges) > 200:
                break
        self.lanes = [network.graph[e[0]][e[1]][min(lane_id, len(network.graph[e[0]][e[1]]) - 1)]
                      for e in self.edges]
        self.lengths = np.array([float(lane.length) for lane in self.lanes])
        self.starts = np.concatenate(([0.0], np.cumsum(self.lengths)[:-1]))
        self.length = float(np.sum(self.lengths))
        self.name = f"racetrack-v0 lane {self.lane_id}"
        self.edge = 0

    def locate(self, position: np.ndarray) -> tuple[float, float]:
        """(arc length round the loop m, lateral offset m, positive to the lane's left-hand side)
        of ``position``. Candidates are the current edge and its neighbours (two ahead, one
        back); the one the point lies within (0 <= s <= length), nearest the lane, wins, and
        becomes the current edge."""
        n = len(self.lanes)
        best = None
        for step in (0, 1, 2, -1):
            i = (self.edge + step) % n
            s, lat = self.lanes[i].local_coordinates(position)
            outside = max(-s, s - self.lengths[i], 0.0)
            score = abs(lat) + 2.0 * outside + 0.01 * abs(step)
            if best is None or score < best[0]:
                best = (score, i, float(np.clip(s, 0.0, self.lengths[i])) if outside > 0 else float(s), float(lat))
        _, self.edge, s, lat = best
        return float(self.starts[self.edge] + s), lat

    def points(self, s: float, count: int, spacing: float) -> np.ndarray:
        """``(count, 2)`` lane-centre points at ``s + k spacing`` (m, highway-env's frame)."""
        out = np.empty((count, 2))
        for k in range(count):
            q = (s + k * spacing) % self.length
            i = int(np.searchsorted(self.starts, q, side="right") - 1)
            out[k] = self.lanes[i].position(q - self.starts[i], 0.0)
        return out


class HighwayRacetrackAdapter:
    """highway-env's racetrack seen through our observation, action, ``info`` and task conventions.

    Our action [steering, throttle] in [-1, 1] becomes theirs [acceleration, steering] (same
    normalisation: their steering range is +-45 degrees, acceleration +-5 m/s^2) and passes
    through :class:`DelayedAction`. ``unwrapped`` is the adapter itself and :attr:`task` the
    :class:`~mpc_gym.task.TaskSpec` of this task (kinematic plant, their car as
    ``VehicleParams``, their policy period as control and physics step, the delay), so agents
    are built from it as from our env (``MPCAgent.for_env(adapter)``).

    ``info`` holds our env's metrics: ``s`` (m along the followed lane from where the car
    started, which is the start line), ``cte`` (m, their lane-centre offset at the car's centre,
    positive left), ``speed`` (m/s, of the car's centre), ``lap``/``lap_times`` (laps of the
    loop from the start, :class:`mpc_gym.laps.LapTimer`), ``off_track`` (not on their road),
    ``crashed`` and ``time`` (s).
    """

    laps = 1
    """Laps the check asks for (for ``completion``); the episode ends at their time limit."""

    def __init__(self, delay: float = DEFAULT_DELAY, seconds: float = 60.0, control_dt: float = CONTROL_DT,
                 waypoint_count: int = WAYPOINT_COUNT, waypoint_spacing: float = WAYPOINT_SPACING) -> None:
        freq = int(round(1.0 / control_dt))
        if freq < 1 or abs(1.0 / freq - control_dt) > 1e-9:
            raise ValueError(f"control_dt must be 1 / (a whole number of Hz) for highway-env's policy_frequency, "
                             f"got {control_dt!r} s")
        step = 1.0 / freq  # their policy period, and (simulation_frequency = policy_frequency) their physics step
        self.env = DelayedAction(make_racetrack(seconds, policy_frequency=freq, simulation_frequency=freq),
                                 delay, step)
        self.car_length = CAR_LENGTH
        # Their car as our parameters: wheelbase = their length, no drag to speak of, symmetric +-5 m/s^2.
        vehicle = VehicleParams(wheelbase=CAR_LENGTH, lf=CAR_LENGTH / 2, max_steer=math.pi / 4,
                                max_drive_accel=5.0, max_brake_accel=5.0, top_speed=400.0,
                                rolling_resistance=0.01)
        self.task = TaskSpec(plant="kinematic", vehicle=vehicle, control_dt=step, steer_delay=float(delay),
                             throttle_delay=float(delay), waypoint_count=int(waypoint_count),
                             waypoint_spacing=float(waypoint_spacing), physics_dt=step)
        """What an agent may know about this task."""
        self._base = self.env.unwrapped
        self.lane: LaneGeometry | None = None
        self._timer: LapTimer | None = None
        self._s0 = 0.0
        self._s = 0.0
        self._steps = 0

    @property
    def unwrapped(self) -> "HighwayRacetrackAdapter":
        return self

    @property
    def track(self) -> LaneGeometry:
        """The followed lane round the loop (``length`` m, ``name``); known after :meth:`reset`."""
        if self.lane is None:
            raise RuntimeError("the lane is known after reset(); call adapter.reset() first")
        return self.lane

    def _observe(self, their_obs: np.ndarray) -> tuple[dict[str, np.ndarray], float, float, float]:
        """Our observation, and the car centre's (arc length m, lane offset m, speed m/s)."""
        x, y, vx, vy, ch, sh = (float(v) for v in np.asarray(their_obs, dtype=float).reshape(-1, 6)[0])
        psi = math.atan2(sh, ch)
        centre = np.array((x, y))
        applied = self.env.applied  # theirs: [acceleration, steering]
        delta = float(applied[1]) * self.task.vehicle.max_steer
        beta = math.atan(0.5 * math.tan(delta))
        speed = math.hypot(vx, vy) * math.cos(beta)  # the rear axle's speed
        rear = centre - 0.5 * self.car_length * np.array((math.cos(psi), math.sin(psi)))
        lane = self.track
        s_centre, lateral = lane.locate(centre)
        s_rear = s_centre - 0.5 * self.car_length
        obs = {
            "waypoints": lane.points(s_rear, self.task.waypoint_count, self.task.waypoint_spacing),
            "pose": np.array((rear[0], rear[1], psi)),
            "speed": np.array((speed,)),
            "steering": np.array((float(applied[1]),)),
            "throttle": np.array((float(applied[0]),)),
        }
        return obs, s_centre, lateral, math.hypot(vx, vy)

    def _info(self, lateral: float, speed: float) -> dict[str, Any]:
        assert self._timer is not None
        vehicle = self._base.vehicle
        return {"s": self._s, "cte": lateral, "speed": speed, "lap": int(self._timer.laps[0]),
                "lap_times": list(self._timer.lap_times[0]), "off_track": not bool(vehicle.on_road),
                "crashed": bool(vehicle.crashed), "time": self._steps * self.task.control_dt}

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Reset their env (``seed``: their start lane and position). ``options`` must be empty:
        highway-env places the car itself."""
        if options:
            raise ValueError(f"highway-env places the car itself; reset options {sorted(options)} are not "
                             "supported (pass options={} or None)")
        their_obs, _ = self.env.reset(seed=seed)
        a, b, lane_id = self._base.vehicle.lane_index
        self.lane = LaneGeometry(self._base.road.network, (a, b), int(lane_id))
        self._timer = LapTimer(self.lane.length)
        self._timer.reset(0.0)
        self._steps = 0
        obs, s_centre, lateral, speed = self._observe(their_obs)
        self._s0, self._s = s_centre, 0.0
        return obs, self._info(lateral, speed)

    def step(self, action: np.ndarray):
        assert self._timer is not None, "call reset() first"
        a = np.asarray(action, dtype=np.float32).reshape(2)
        their_obs, reward, terminated, truncated, _ = self.env.step(np.array([a[1], a[0]], dtype=np.float32))
        obs, s_centre, lateral, speed = self._observe(their_obs)
        length = self.track.length
        t_prev = self._steps * self.task.control_dt
        self._steps += 1
        s_prev, self._s = self._s, (s_centre - self._s0) % length
        ds = (self._s - s_prev + 0.5 * length) % length - 0.5 * length
        self._timer.advance(ds, t_prev, self._steps * self.task.control_dt)
        return obs, reward, terminated, truncated, self._info(lateral, speed)

    def close(self) -> None:
        self.env.close()


def highway_check(agent: str = "mpc", seconds: float = 60.0, seed: int = 0, delay: float = DEFAULT_DELAY,
                  make_agent: Any = None) -> dict[str, Any]:
    """Drive ``agent`` on highway-env's racetrack for ``seconds`` s; return the check's record.

    The episode is :func:`agents.evaluation.run_episode`'s (no stall check: their time limit or
    leaving their road ends it), mapped to the check's fields: ``agent``, ``delay`` (s),
    ``seed``, ``lane`` (followed lane id), ``lane_length`` (m), ``mean_abs_lane_error``,
    ``rms_lane_error``, ``max_abs_lane_error`` (m, their ``local_coordinates`` lateral offset at
    the car's centre), ``progress`` (m along the lane), ``laps`` (progress over the lane's loop
    length), ``lap_times`` (s, full loops from the start point), ``mean_speed`` (m/s),
    ``off_road`` (their termination), ``sim_time`` (s), ``steps``, ``wall_time`` (s),
    ``solve_ms``, ``failures``, ``error`` (None).
    """
    from agents.evaluation import run_episode
    from agents.registry import make_agent as default_make_agent

    factory = make_agent or default_make_agent
    adapter = HighwayRacetrackAdapter(delay=delay, seconds=seconds)
    t0 = time.perf_counter()
    try:
        policy = factory(agent, adapter)
        r, _ = run_episode(policy, adapter, seed=seed, options={}, stall_time=None)
        lane = adapter.track
        return {
            "agent": agent, "delay": float(delay), "seed": int(seed), "lane": lane.lane_id,
            "lane_length": float(lane.length),
            "mean_abs_lane_error": r["mean_abs_cte"], "rms_lane_error": r["rms_cte"],
            "max_abs_lane_error": r["max_abs_cte"], "progress": r["distance"],
            "laps": float(r["distance"] / lane.length), "lap_times": r["lap_times"],
            "mean_speed": r["mean_speed"], "off_road": r["off_track"], "sim_time": r["sim_time"],
            "steps": r["steps"], "wall_time": float(time.perf_counter() - t0), "solve_ms": r["solve_ms"],
            "failures": r["failures"], "error": None,
        }
    finally:
        adapter.close()
