"""External check: our agents on highway-env's own ``racetrack-v0``, with a 100 ms delay.

Not our environment: highway-env's road, car model (a 5 m kinematic bicycle referenced at its
centre, no tyre model, speed clipped at 40 m/s) and termination (off the road). Three pieces
make our agents drive it unchanged:

* :class:`DelayedAction`, a ``gymnasium.Wrapper`` around *their* env that holds every action
  back by ``delay`` seconds (a FIFO of whole policy steps; the neutral action at reset);
* :class:`LaneGeometry`, highway-env's lane objects of one lane walked round the loop: the
  followed lane's centre points ahead, arc length, lateral offset (their ``local_coordinates``);
* :class:`HighwayRacetrackAdapter`, which turns their Kinematics observation (absolute x, y,
  vx, vy, cos h, sin h of the ego car) and that geometry into our observation dict, and exposes
  the attributes ``for_env`` constructors read (delay, control period, vehicle, plant).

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

__all__ = ["DelayedAction", "LaneGeometry", "HighwayRacetrackAdapter", "highway_check", "make_racetrack"]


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
    """highway-env's racetrack seen through our observation and action conventions.

    Our action [steering, throttle] in [-1, 1] becomes theirs [acceleration, steering] (same
    normalisation: their steering range is +-45 degrees, acceleration +-5 m/s^2) and passes
    through :class:`DelayedAction`. ``unwrapped`` is the adapter itself, so ``MPCAgent.for_env``
    and ``PurePursuitAgent.for_env`` configure themselves from it.
    """

    plant = "kinematic"
    physics_dt = 0.01

    def __init__(self, delay: float = 0.1, seconds: float = 60.0, control_dt: float = 0.05,
                 waypoint_count: int = 20, waypoint_spacing: float = 5.0) -> None:
        from mpc_gym.vehicle import VehicleParams

        freq = int(round(1.0 / control_dt))
        self.env = DelayedAction(make_racetrack(seconds, policy_frequency=freq, simulation_frequency=freq),
                                 delay, 1.0 / freq)
        self.delay = float(delay)
        self.steer_delay = self.throttle_delay = self.delay
        self.control_dt = 1.0 / freq
        base = self.env.unwrapped
        self.car_length = 5.0
        steer_range = math.pi / 4
        # Their car as our parameters: wheelbase = their length, no drag to speak of, symmetric +-5 m/s^2.
        self.vehicle = VehicleParams(wheelbase=self.car_length, lf=self.car_length / 2, max_steer=steer_range,
                                     max_drive_accel=5.0, max_brake_accel=5.0, top_speed=400.0,
                                     rolling_resistance=0.01)
        self.waypoint_count = waypoint_count
        self.waypoint_spacing = waypoint_spacing
        self.laps = 1
        self._base = base
        self.lane: LaneGeometry | None = None

    @property
    def unwrapped(self) -> "HighwayRacetrackAdapter":
        return self

    def _observe(self, their_obs: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        x, y, vx, vy, ch, sh = (float(v) for v in np.asarray(their_obs, dtype=float).reshape(-1, 6)[0])
        psi = math.atan2(sh, ch)
        centre = np.array((x, y))
        applied = self.env.applied  # theirs: [acceleration, steering]
        delta = float(applied[1]) * self.vehicle.max_steer
        beta = math.atan(0.5 * math.tan(delta))
        speed = math.hypot(vx, vy) * math.cos(beta)  # the rear axle's speed
        rear = centre - 0.5 * self.car_length * np.array((math.cos(psi), math.sin(psi)))
        assert self.lane is not None
        s_centre, lateral = self.lane.locate(centre)
        s_rear = s_centre - 0.5 * self.car_length
        obs = {
            "waypoints": self.lane.points(s_rear, self.waypoint_count, self.waypoint_spacing),
            "pose": np.array((rear[0], rear[1], psi)),
            "speed": np.array((speed,)),
            "steering": np.array((float(applied[1]),)),
            "throttle": np.array((float(applied[0]),)),
        }
        return obs, {"s": s_centre, "lane_error": lateral, "speed": math.hypot(vx, vy)}

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        their_obs, _ = self.env.reset(seed=seed)
        vehicle = self._base.vehicle
        a, b, lane_id = vehicle.lane_index
        self.lane = LaneGeometry(self._base.road.network, (a, b), int(lane_id))
        return self._observe(their_obs)

    def step(self, action: np.ndarray):
        a = np.asarray(action, dtype=np.float32).reshape(2)
        their_obs, reward, terminated, truncated, info = self.env.step(np.array([a[1], a[0]], dtype=np.float32))
        obs, extra = self._observe(their_obs)
        extra["on_road"] = bool(self._base.vehicle.on_road)
        extra["crashed"] = bool(self._base.vehicle.crashed)
        return obs, reward, terminated, truncated, extra

    def close(self) -> None:
        self.env.close()


def highway_check(agent: str = "mpc", seconds: float = 60.0, seed: int = 0, delay: float = 0.1,
                  make_agent: Any = None) -> dict[str, Any]:
    """Drive ``agent`` on highway-env's racetrack for ``seconds`` s; return the check's record.

    Fields: ``agent``, ``delay`` (s), ``seed``, ``lane`` (followed lane id), ``lane_length`` (m),
    ``mean_abs_lane_error``, ``rms_lane_error``, ``max_abs_lane_error`` (m, their
    ``local_coordinates`` lateral offset at the car's centre), ``progress`` (m along the lane),
    ``laps`` (progress over the lane's loop length), ``lap_times`` (s), ``mean_speed`` (m/s),
    ``off_road`` (their termination), ``sim_time`` (s), ``steps``, ``wall_time`` (s),
    ``solve_ms``, ``failures``, ``error`` (None).
    """
    from agents.evaluation import solve_summary
    from agents.registry import make_agent as default_make_agent

    factory = make_agent or default_make_agent
    adapter = HighwayRacetrackAdapter(delay=delay, seconds=seconds)
    t0 = time.perf_counter()
    try:
        obs, info = adapter.reset(seed=seed)
        policy = factory(agent, adapter)
        if hasattr(policy, "reset"):
            policy.reset()
        assert adapter.lane is not None
        s0 = info["s"]
        s_prev, progress = s0, 0.0
        errors, speeds, crossings = [], [], []
        steps, terminated, truncated = 0, False, False
        episode_start = np.array([True])
        length = adapter.lane.length
        while not (terminated or truncated):
            action, _ = policy.predict(obs, state=None, episode_start=episode_start, deterministic=True)
            episode_start = np.array([False])
            obs, _, terminated, truncated, info = adapter.step(np.asarray(action, dtype=np.float32).reshape(2))
            steps += 1
            ds = (info["s"] - s_prev + 0.5 * length) % length - 0.5 * length
            before = progress
            progress += ds
            s_prev = info["s"]
            if math.floor(progress / length) > math.floor(before / length) and ds > 0:
                frac = (math.floor(progress / length) * length - before) / ds
                crossings.append((steps - 1 + frac) * adapter.control_dt)
            errors.append(info["lane_error"])
            speeds.append(info["speed"])
        solve_ms, failures, _ = solve_summary(policy)
        err = np.abs(np.asarray(errors))
        lap_times = list(np.diff(crossings))  # full laps between start-line crossings
        return {
            "agent": agent, "delay": float(delay), "seed": int(seed), "lane": adapter.lane.lane_id,
            "lane_length": float(length),
            "mean_abs_lane_error": float(err.mean()), "rms_lane_error": float(np.sqrt(np.mean(err**2))),
            "max_abs_lane_error": float(err.max()), "progress": float(progress), "laps": float(progress / length),
            "lap_times": [float(t) for t in lap_times],
            "mean_speed": float(np.mean(speeds)), "off_road": bool(terminated),
            "sim_time": float(steps * adapter.control_dt), "steps": steps,
            "wall_time": float(time.perf_counter() - t0), "solve_ms": solve_ms, "failures": failures,
            "error": None,
        }
    finally:
        adapter.close()
