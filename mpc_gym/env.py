"""TrackFollowEnv: follow a closed track with a delayed actuator, timed per lap."""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .checks import finite_number, real_array, whole_number
from .delay import PHYSICS_DT, DelayLine, VariableDelayLine, compute_steps, resolve_timing
from .geometry import wrap_angle
from .laps import LapTimer, arc_step
from .randomization import add_sensor_noise
from .rewards import RewardWeights, reward_terms
from .scenarios import Scenario, get_scenario
from .task import CONTROL_DT, DEFAULT_DELAY, WAYPOINT_COUNT, WAYPOINT_SPACING, TaskSpec, check_episode_timing
from .track import Track
from .track_library import make_track
from .vehicle import PLANTS, SCALAR_OPS, VehicleParams

__all__ = ["TrackFollowEnv", "PHYSICS_DT", "wrap_angle", "is_off_track", "edge_margin", "random_starts", "default_max_time",
           "episode_truncated", "observation_space", "action_space", "speed_bound", "START_OPTIONS",
           "reset_overrides", "check_start_on_track", "EpisodeArgs", "check_episode_args"]

START_HEADING = 0.1
"""Random starts: heading within +- this of the track's, rad."""
START_SPEED = 20.0
"""Random starts: speed drawn from [0, this), m/s."""
RECOVERY_OFFSET = 0.9
"""Recovery starts (`random_starts`): lateral offset within +- this share of the half width."""
RECOVERY_HEADING = 0.3
"""Recovery starts: heading within +- this of the track's, rad (the car can still turn away
from the edge at full lock: a 5.8 m radius drifts R (1 - cos 0.3) = 0.26 m outward)."""
RECOVERY_SPEED = 5.0
"""Recovery starts: speed drawn from [0, this), m/s."""


def is_off_track(track: Track, s: float | np.ndarray, n: float | np.ndarray) -> bool | np.ndarray:
    """True where the point at arc length ``s`` (m), lateral offset ``n`` (m, positive left) is off ``track``."""
    if type(n) is float:  # the single env: plain floats, fast
        return bool(n > track.width_left(s)) if n >= 0.0 else bool(-n > track.width_right(s))
    return np.where(n >= 0.0, n > track.width_left(s), -n > track.width_right(s))


def edge_margin(track: Track, s: float | np.ndarray, n: float | np.ndarray,
                half_width: float) -> float | np.ndarray:
    """Distance from the car body to the nearer track edge, m: negative when part of the car is over it.

    ``s`` (m) the car's station, ``n`` (m, positive left) its reference point's lateral offset,
    ``half_width`` (m) half the body width (``VehicleParams.width / 2``): the body spans
    ``n +- half_width`` across the road. Floats in, a float out; arrays in, an array out.
    """
    if type(n) is float:  # the single env: plain floats, fast
        return min(track.width_left(s) - n, track.width_right(s) + n) - half_width
    margin = np.minimum(track.width_left(s) - n, track.width_right(s) + n) - half_width
    return float(margin) if np.ndim(margin) == 0 else margin


def random_starts(rng: np.random.Generator, length: np.ndarray, half_width: Callable[[np.ndarray], np.ndarray],
                  recovery_share: float = 0.0, speed_cap: Callable[[np.ndarray], np.ndarray] | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Draw random starts for ``len(length)`` cars: (s m, n m, heading rad relative to the track, speed m/s).

    Anywhere along the track (``length`` m per car), within a third of the half width at ``s``
    (``half_width(s)``, m) of the centre line, +-`START_HEADING`, speed in [0, `START_SPEED`).
    With ``recovery_share`` in (0, 1], that share of the cars (each car a coin flip) instead
    starts slowly anywhere across the road: within `RECOVERY_OFFSET` of the half width,
    +-`RECOVERY_HEADING`, speed in [0, `RECOVERY_SPEED`) -- the states a learner reaches after
    braking hard near an edge, and must learn to drive away from. With 0 the draws (and the
    generator's stream) are exactly those without the argument.

    ``speed_cap(s)`` (m/s per car, e.g. the reference lap's speed at ``s``,
    `mpc_gym.reference.speed_profile`) replaces the default speed draw by a uniform share of it,
    ``U(0, 1) * speed_cap(s)``: starts over the whole speed range the car can hold there, so a
    learner meets high speeds (and the braking they need) before it can reach them itself.
    Recovery starts keep their own slow draw.
    """
    k = length.shape[0]
    s = rng.uniform(0.0, 1.0, k) * length
    road = half_width(s)
    n = rng.uniform(-1.0, 1.0, k) * road / 3.0
    heading = rng.uniform(-START_HEADING, START_HEADING, k)
    if speed_cap is None:
        speed = rng.uniform(0.0, START_SPEED, k)
    else:
        speed = rng.uniform(0.0, 1.0, k) * speed_cap(s)
    if recovery_share > 0.0:
        wide = rng.uniform(0.0, 1.0, k) < recovery_share
        m = int(wide.sum())
        n[wide] = rng.uniform(-1.0, 1.0, m) * road[wide] * RECOVERY_OFFSET
        heading[wide] = rng.uniform(-RECOVERY_HEADING, RECOVERY_HEADING, m)
        speed[wide] = rng.uniform(0.0, RECOVERY_SPEED, m)
    return s, n, heading, speed


START_OPTIONS: tuple[str, ...] = ("s", "n", "heading", "speed")
"""The start-state keys of ``reset(options=...)``: s (m), n (m, positive left), heading (rad,
relative to the track), speed (m/s); besides them only ``"randomize"`` (a bool)."""


def speed_bound(vehicle: VehicleParams) -> float:
    """The upper bound of the observation's ``speed``: twice the car's top speed, m/s.

    Full throttle tops out at ``top_speed``, so a car never drives past it; a start faster
    than this bound is refused at reset (it would leave the observation space).
    """
    return 2.0 * vehicle.top_speed


def reset_overrides(options: Mapping[str, Any] | None, count: int | None,
                    max_speed: float) -> tuple[bool | None, dict[str, np.ndarray]]:
    """Check ``reset(options=...)``: ``(randomize or None if not given, {key: float array (count,)})``.

    The one check of reset options for the single env (``count=None``: every value a real
    number) and the batched simulation (``count`` cars: a real number or an array of ``count``).
    Values must be finite; ``speed`` in [0, ``max_speed``] m/s; ``randomize`` a bool; no other
    keys. Whether the start is on the road is `check_start_on_track`'s to tell (it needs s).
    """
    if options is None:
        options = {}
    if not isinstance(options, Mapping):
        raise ValueError(f"reset options must be a dict (or None), got {type(options).__name__}: {options!r}")
    unknown = set(options) - {*START_OPTIONS, "randomize"}
    if unknown:
        raise ValueError(f"unknown reset options {sorted(map(str, unknown))}; "
                         f"allowed: {list(START_OPTIONS)} and 'randomize'")
    randomize = options.get("randomize")
    if randomize is not None and not isinstance(randomize, (bool, np.bool_)):
        raise ValueError(f"reset option 'randomize' must be True or False, got {randomize!r}")
    out: dict[str, np.ndarray] = {}
    for key in START_OPTIONS:
        if key not in options:
            continue
        value = options[key]
        name = f"reset option {key!r}"
        if count is None:
            arr = np.array([finite_number(value, name)])
        else:
            arr = real_array(value, name)
            if arr.ndim > 1 or arr.size not in (1, count):
                raise ValueError(f"{name} must be a number or {count} values (one per car reset), "
                                 f"got shape {arr.shape}")
            arr = np.broadcast_to(arr.reshape(-1), (count,))
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite (no NaN/inf), got {value!r}")
        out[key] = arr
    speed = out.get("speed")
    if speed is not None and (np.any(speed < 0.0) or np.any(speed > max_speed)):
        bad = float(speed[(speed < 0.0) | (speed > max_speed)][0])
        raise ValueError(f"reset option 'speed' must lie in [0, {max_speed:g}] m/s (the observation's bounds, "
                         f"twice the top speed), got {bad:g}")
    return (None if randomize is None else bool(randomize)), out


def check_start_on_track(track: Track, s: np.ndarray, n: np.ndarray) -> None:
    """ValueError if a start at arc length ``s`` (m), lateral offset ``n`` (m) is off ``track``.

    The same test as the episode end (`is_off_track`): on the edge is still on the road.
    """
    off = np.atleast_1d(is_off_track(track, np.asarray(s, dtype=float), np.asarray(n, dtype=float)))
    if off.any():
        i = int(np.flatnonzero(off)[0])
        s_i, n_i = float(np.ravel(s)[i]), float(np.ravel(n)[i])
        raise ValueError(
            f"reset option 'n' = {n_i:g} m puts the car off the track {track.name!r} at s = {s_i:.2f} m, "
            f"where the road spans n in [-{float(track.width_right(s_i)):g}, {float(track.width_left(s_i)):g}] m; "
            "choose n inside it"
        )


class EpisodeArgs(NamedTuple):
    """The arguments the single env and the batched simulation share, checked (:func:`check_episode_args`)."""

    laps: int
    max_time: float | None
    """s, or None for the default (:func:`default_max_time`)."""
    waypoint_count: int
    waypoint_spacing: float
    """m."""
    vehicle: VehicleParams
    reward_weights: RewardWeights


def check_episode_args(plant: str, laps: Any, max_time: Any, waypoint_count: Any, waypoint_spacing: Any,
                       vehicle: VehicleParams | None, reward_weights: RewardWeights | None) -> EpisodeArgs:
    """The arguments `TrackFollowEnv` and `BatchedTrackSim` share, checked before anything is built.

    ``plant`` one of `PLANTS`; ``laps`` an integer >= 1; ``max_time`` finite and positive (s) or
    None; ``waypoint_count`` an integer >= 4; ``waypoint_spacing`` finite and positive (m);
    ``vehicle``/``reward_weights`` their classes or None (the defaults). ValueError naming the
    argument otherwise.
    """
    if plant not in PLANTS:
        raise ValueError(f"plant must be one of {sorted(PLANTS)}, got {plant!r}")
    if vehicle is None:
        vehicle = VehicleParams()
    if reward_weights is None:
        reward_weights = RewardWeights()
    if not isinstance(vehicle, VehicleParams):
        raise ValueError(f"vehicle must be a mpc_gym.VehicleParams (or None), got {type(vehicle).__name__}")
    if not isinstance(reward_weights, RewardWeights):
        raise ValueError(f"reward_weights must be a mpc_gym.RewardWeights (or None), got {type(reward_weights).__name__}")
    return EpisodeArgs(
        laps=whole_number(laps, "laps", 1),
        max_time=None if max_time is None else finite_number(max_time, "max_time", "s", positive=True),
        waypoint_count=whole_number(waypoint_count, "waypoint_count", 4),
        waypoint_spacing=finite_number(waypoint_spacing, "waypoint_spacing", "m", positive=True),
        vehicle=vehicle,
        reward_weights=reward_weights,
    )


def default_max_time(laps: int, track_length: float | np.ndarray) -> float | np.ndarray:
    """The default episode time limit: 60 s plus 1 s per 8 m of the laps to drive, s."""
    return 60.0 + laps * track_length / 8.0


def episode_truncated(laps_done: int | np.ndarray, laps: int, time: float | np.ndarray,
                      max_time: float | np.ndarray) -> bool | np.ndarray:
    """True where the episode is cut: ``laps`` laps completed or the time limit (s) reached."""
    return (laps_done >= laps) | (time >= max_time - 1e-9)


def action_space() -> spaces.Box:
    """The action space: normalised [steering, throttle] in [-1, 1], float32."""
    return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def observation_space(task: TaskSpec) -> spaces.Dict:
    """The observation space of one car on ``task`` (see `TrackFollowEnv`, Observation Space)."""
    big = 1e6
    return spaces.Dict(
        {
            "waypoints": spaces.Box(-big, big, shape=(task.waypoint_count, 2), dtype=np.float64),
            "widths": spaces.Box(0.0, big, shape=(task.waypoint_count, 2), dtype=np.float64),
            "pose": spaces.Box(-big, big, shape=(3,), dtype=np.float64),
            "speed": spaces.Box(0.0, speed_bound(task.vehicle), shape=(1,), dtype=np.float64),
            "steering": spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64),
            "throttle": spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64),
        }
    )


class TrackFollowEnv(gym.Env):
    """
    ## Description
    A full-size car follows the centre line of a closed track. Every command reaches the wheels
    only after an actuation delay (100 ms by default), as on a real car: the lake-track MPC
    controllers had to predict the car forward through that latency. Episodes are timed per lap
    and scored by cross-track error, so model predictive controllers and learned policies can be
    compared on lap time and tracking on the same car, track and delay.

    ## Action Space
    `Box(-1, 1, (2,), float32)`:

    | Num | Action   | -1                    | 1                         |
    |-----|----------|-----------------------|---------------------------|
    | 0   | steering | 25 deg right (-0.4363 rad) | 25 deg left (+0.4363 rad) |
    | 1   | throttle | full brake            | full throttle             |

    Out-of-range values are clipped to [-1, 1]. A NaN/inf or an action of the wrong shape raises
    `ValueError`. Positive steering turns left (counter-clockwise).

    ## Observation Space
    A `Dict`, in SI units and the world frame, mirroring what the lake-track simulator sent its
    controller:

    | Key         | Shape  | Meaning                                                         |
    |-------------|--------|-----------------------------------------------------------------|
    | `waypoints` | (M, 2) | centre-line points ahead, from the car's projection, m          |
    | `widths`    | (M, 2) | left and right widths at those points (centre line to edge), m  |
    | `pose`      | (3,)   | x (m), y (m), psi (rad, heading, counter-clockwise from +x)     |
    | `speed`     | (1,)   | longitudinal speed, m/s                                         |
    | `steering`  | (1,)   | steering acting on the car now (after the delay), normalised    |
    | `throttle`  | (1,)   | throttle acting on the car now (after the delay), normalised    |

    M = `waypoint_count` (20) spaced `waypoint_spacing` (5 m), i.e. 95 m ahead: more than 2 s at
    the 44.7 m/s top speed. The pose is the model's reference point: rear axle for the kinematic
    plant, centre of gravity for the dynamic one. The widths are the track map a racing controller
    has (the `mpcc` agent's edges); they are exact under the `noise` scenario, as the map is.

    ## Actuation Delay
    Commands pass through a FIFO at the physics resolution (`PHYSICS_DT`, 0.01 s): a command issued
    at time t acts from t + `delay` on (separately for steering and throttle when `steer_delay` /
    `throttle_delay` are given). At reset the line holds the neutral command (0, 0). The
    observation's `steering`/`throttle` show what acts now, so the commands still in the pipeline
    are known only to the agent that sent them.

    ## Scenarios
    `scenario` (a name of `mpc_gym.scenarios.SCENARIOS` or a `Scenario`; default "nominal") breaks
    one assumption of the nominal task while `task` (what agents are built from) stays nominal:
    "jitter" adds to each command's delay a draw of {0, ..., 4} physics steps (0-40 ms, mean
    20 ms; commands never overtake each other); "mismatch" makes the plant's delay 50 ms longer
    than `task`'s; "wet" sets the plant's `mu` to 0.7, "puddle" to 0.5 on 45-55 % of the lap,
    "heavy" raises its mass and yaw inertia by 20 %; "noise" adds Gaussian noise to the
    observation (std: x, y 0.1 m each, heading 0.01 rad, speed 0.1 m/s, each waypoint coordinate
    0.05 m); "realtime" adds the agent's compute time, given through `add_compute_time` before
    each `step()` (rounded up to physics steps), to that command's delay. Draws come from
    `self.np_random`. `vehicle`, `delay`, `steer_delay`, `throttle_delay` are the plant's (the
    truth); `info` reports the truth, never the noisy observation.

    ## Rewards
    Named terms in `info["rewards"]` with weights from `RewardWeights`: `progress` (per metre along
    the centre line), `cte` (minus the squared cross-track error), `tracking` (a bounded share of
    the progress taken back at large cross-track error), `offset` (the same bounded shape per
    step, whatever the speed), `action_rate` (minus the squared change of the command) and
    `off_track` (a one-off penalty). The reward is their sum (`mpc_gym.rewards`).

    ## Starting State
    On the start line (s = 0) at rest, on the centre line, heading along the track. `reset(options=
    {"s": m, "n": m, "heading": rad (relative to the track), "speed": m/s})` sets any of these;
    `options={"randomize": True}` draws them from `self.np_random` (anywhere on the track, within
    a third of the half width, +-0.1 rad, 0-20 m/s). The values must be finite numbers, `n` on the
    road at `s` (within its width on that side), `speed` in [0, 2 `top_speed`] (the observation's
    bounds), `randomize` a bool; anything else is a `ValueError` (see `reset_overrides`).
    `step()` or `render()` before the first `reset()` raises `gymnasium.error.ResetNeeded`.

    ## Episode End
    Terminated when the car's reference point leaves the track (|cte| beyond the half width at
    s). Truncated after `laps` completed laps, or at the time limit `max_time` (default
    60 s + 1 s per 8 m of the laps to drive).

    ## Info
    `s` (m), `cte` (m, positive left), `epsi` (rad), `speed` (m/s), `lap` (completed laps),
    `lap_times` (s, from the first start-line crossing, interpolated within the step),
    `off_track` (bool), `edge_margin` (m, from the car body, half its width either side of the
    reference point, to the nearer track edge; negative when part of the car is over it: see
    `edge_margin`), `time` (s), `added_delay` (s, the extra delay of this step's command under
    jitter/realtime, else 0), `rewards` (dict).

    ## Arguments
    `track` (built-in name, CSV path, "random:<seed>" or `Track`; default "lakeside"),
    `plant` ("dynamic" or "kinematic"), `delay` (s, default 0.1), `laps` (3), `render_mode`
    (None, "human", "rgb_array"), `control_dt` (s, `mpc_gym.task.CONTROL_DT` = 0.05),
    `steer_delay`/`throttle_delay` (s, default `delay`), `vehicle` (`VehicleParams`),
    `reward_weights` (`RewardWeights`), `max_time` (s), `waypoint_count`, `waypoint_spacing` (m), `render_size` (px), `camera`, `render_hud`
    (True, "compact" for small frames such as GIFs, or False; see `mpc_gym.render.TrackRenderer`),
    `scenario` (see Scenarios).

    Numbers must be numbers (a bool or a string is a `ValueError`, see `mpc_gym.checks`):
    `max_time` and `waypoint_spacing` finite and positive, `laps` and `waypoint_count` integers,
    the control period at most `max_time` and every delay shorter than it (so a huge delay or
    period is refused before its delay line is allocated or its step run).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        track: str | Track = "lakeside",
        plant: str = "dynamic",
        delay: float = DEFAULT_DELAY,
        laps: int = 3,
        render_mode: str | None = None,
        *,
        control_dt: float = CONTROL_DT,
        steer_delay: float | None = None,
        throttle_delay: float | None = None,
        vehicle: VehicleParams | None = None,
        reward_weights: RewardWeights | None = None,
        max_time: float | None = None,
        waypoint_count: int = WAYPOINT_COUNT,
        waypoint_spacing: float = WAYPOINT_SPACING,
        render_size: tuple[int, int] = (800, 600),
        camera: str = "follow",
        render_hud: bool | str = True,
        scenario: str | Scenario | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        # Every argument is checked before anything is built (the delay lines last: their size
        # is bounded by the episode).
        args = check_episode_args(plant, laps, max_time, waypoint_count, waypoint_spacing, vehicle, reward_weights)
        self.laps, max_time = args.laps, args.max_time
        self.waypoint_count, self.waypoint_spacing = args.waypoint_count, args.waypoint_spacing
        self.vehicle, self.reward_weights = args.vehicle, args.reward_weights
        self.physics_dt = PHYSICS_DT
        timing = resolve_timing(control_dt, delay, steer_delay, throttle_delay, PHYSICS_DT)
        self.scenario: Scenario = get_scenario(scenario)
        """The robustness scenario (`mpc_gym.scenarios`): how the plant differs from ``task``."""
        sc = self.scenario
        nominal_vehicle = self.vehicle
        self.vehicle = sc.plant_vehicle(nominal_vehicle)
        self._patch_vehicle = sc.patch_vehicle(self.vehicle)
        plant_timing = resolve_timing(control_dt, sc.plant_delay(timing.delay), sc.plant_delay(timing.steer_delay),
                                      sc.plant_delay(timing.throttle_delay), PHYSICS_DT)

        self.track: Track = make_track(track)
        self.plant = plant
        self.max_time = float(max_time if max_time is not None else default_max_time(self.laps, self.track.length))
        check_episode_timing(timing.control_dt, {"delay": plant_timing.delay, "steer_delay": plant_timing.steer_delay,
                                                 "throttle_delay": plant_timing.throttle_delay}, self.max_time)
        self.control_dt, self.substeps = timing.control_dt, timing.substeps
        # The plant's delays (the truth); the agent is told ``task``'s (they differ under "mismatch").
        self.delay, self.steer_delay = plant_timing.delay, plant_timing.steer_delay
        self.throttle_delay = plant_timing.throttle_delay
        line = VariableDelayLine if sc.variable_delay else DelayLine
        self._steer_line = line(plant_timing.steer_steps)
        self._throttle_line = line(plant_timing.throttle_steps)
        self._compute_steps = 0
        self._added_delay = 0.0
        self.render_mode = render_mode
        self._render_size = tuple(render_size)
        self._camera = camera
        from .render import HUD_STYLES  # pygame is imported only when a renderer is built

        if render_hud not in HUD_STYLES:
            raise ValueError(f"render_hud must be one of {HUD_STYLES}, got {render_hud!r}")
        self._render_hud = render_hud
        self._renderer: Any = None
        self._step_fn = PLANTS[plant]
        self.task = TaskSpec(plant=plant, vehicle=nominal_vehicle, control_dt=self.control_dt,
                             steer_delay=timing.steer_delay, throttle_delay=timing.throttle_delay,
                             waypoint_count=self.waypoint_count, waypoint_spacing=self.waypoint_spacing,
                             physics_dt=self.physics_dt)
        """What an agent may know about this task (`mpc_gym.task.TaskSpec`); agents are built from it.
        Always the nominal task: the car and delays a scenario changes are the plant's (``vehicle``, ``delay``)."""

        self.action_space = action_space()
        self.observation_space = observation_space(self.task)
        self._overlays: dict[str, tuple[np.ndarray, tuple[int, int, int]]] = {}
        self._trail: list[tuple[float, float]] = []
        self._lap_timer = LapTimer(self.track.length)
        self._state: tuple = ()
        self._s = 0.0
        self._n = 0.0
        self._track_heading = 0.0
        self._time = 0.0
        self._command = (0.0, 0.0)
        self._applied = (0.0, 0.0)

    # Gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        randomize, overrides = reset_overrides(options, None, speed_bound(self.vehicle))
        track = self.track
        if randomize:
            drawn = random_starts(self.np_random, np.array([track.length]),
                                  lambda s: np.minimum(track.width_left(s), track.width_right(s)))
            defaults = dict(zip(START_OPTIONS, (float(v[0]) for v in drawn)))
        else:
            defaults = dict.fromkeys(START_OPTIONS, 0.0)
        start = {**defaults, **{k: float(v[0]) for k, v in overrides.items()}}
        s0 = start["s"] % track.length
        check_start_on_track(track, np.array([s0]), np.array([start["n"]]))
        x, y = (float(c) for c in track.position(s0, start["n"]))
        psi = wrap_angle(float(track.heading(s0)) + start["heading"])
        v = start["speed"]
        self._state = (x, y, psi, v) if self.plant == "kinematic" else (x, y, psi, v, 0.0, 0.0)
        self._steer_line.reset()
        self._throttle_line.reset()
        self._compute_steps = 0
        self._added_delay = 0.0
        self._command = (0.0, 0.0)
        self._applied = (0.0, 0.0)
        self._time = 0.0
        self._s, self._n, self._track_heading = track.project(x, y, s0)
        self._lap_timer.reset(s0)  # the requested start: projection round-off must not skip the line
        self._trail = [(x, y)]
        self._overlays.clear()
        zero_rewards = reward_terms(0.0, self._n, 0.0, 0.0, False, self.reward_weights)
        return self._observation(), self._info(False, zero_rewards)

    def step(self, action):
        if not self._state:
            raise gym.error.ResetNeeded("call reset() before step(): the car has no state yet")
        steer_cmd, throttle_cmd = self._validate_action(action)
        d_steer = steer_cmd - self._command[0]
        d_throttle = throttle_cmd - self._command[1]
        self._command = (steer_cmd, throttle_cmd)

        if self.scenario.variable_delay:
            # One draw per command: steering and throttle travel together.
            extra = self._compute_steps
            if self.scenario.jitter_steps:
                extra += int(self.np_random.integers(0, self.scenario.jitter_steps + 1))
            self._compute_steps = 0
            self._added_delay = extra * self.physics_dt
            steers = self._steer_line.feed(steer_cmd, self.substeps, extra)
            throttles = self._throttle_line.feed(throttle_cmd, self.substeps, extra)
        else:
            steers = self._steer_line.feed(steer_cmd, self.substeps)
            throttles = self._throttle_line.feed(throttle_cmd, self.substeps)
        state = self._state
        step_fn, p, dt, max_steer = self._step_fn, self.vehicle, self.physics_dt, self.vehicle.max_steer
        patch = self.scenario.grip_patch
        if patch is not None and patch.contains(self._s, self.track.length):
            p = self._patch_vehicle  # the grip of the station the step starts at (0.05 s: metres)
        for steer, throttle in zip(steers, throttles):
            state = step_fn(state, steer * max_steer, throttle, dt, p, SCALAR_OPS)
        self._state = state
        self._applied = (steers[-1], throttles[-1])

        t_prev = self._time
        self._time = t_prev + self.control_dt
        s_prev = self._s
        track = self.track
        self._s, self._n, self._track_heading = track.project(state[0], state[1], s_prev + state[3] * self.control_dt)
        ds = arc_step(s_prev, self._s, track.length)
        self._lap_timer.advance(ds, t_prev, self._time)
        self._trail.append((state[0], state[1]))
        if len(self._trail) > 400:
            del self._trail[:100]

        off_track = self._is_off_track()
        margin = edge_margin(track, self._s, self._n, 0.5 * self.vehicle.width)  # the limits term's and info's
        rewards = reward_terms(ds, self._n, d_steer, d_throttle, off_track, self.reward_weights, margin)
        reward = float(sum(rewards.values()))
        terminated = off_track
        truncated = episode_truncated(int(self._lap_timer.laps[0]), self.laps, self._time, self.max_time)
        obs = self._observation()
        info = self._info(off_track, rewards, margin)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'.")
            return None
        if not self._state:
            raise gym.error.ResetNeeded("call reset() before render(): there is no car to draw yet")
        if self._renderer is None:
            from .render import TrackRenderer

            self._renderer = TrackRenderer(
                self.track, self.vehicle, self.render_mode, size=self._render_size,
                fps=self.metadata["render_fps"], camera=self._camera, hud=self._render_hud,
            )
        return self._renderer.render(self._render_view())

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # Realtime evaluation ---------------------------------------------------------------------
    def add_compute_time(self, seconds: float) -> int:
        """Add an agent's compute time for the next command (s, wall clock) to that command's delay.

        The time is rounded UP to physics steps (`mpc_gym.delay.compute_steps`: 3 ms -> 10 ms) and
        acts on the next ``step()`` only; returns the steps added. Only under a realtime scenario
        (``scenario="realtime"``, or any `Scenario` with ``realtime=True``): ValueError otherwise,
        so a compute time is never silently dropped.
        """
        if not self.scenario.realtime:
            raise ValueError(f"add_compute_time needs a realtime scenario (scenario='realtime'); this env runs "
                             f"{self.scenario.name!r}")
        self._compute_steps += compute_steps(seconds, self.physics_dt)
        return self._compute_steps

    # Overlays for agents ---------------------------------------------------------------------
    def set_overlay(self, name: str, points: np.ndarray, color: tuple[int, int, int] | None = None) -> None:
        """Draw a world-frame path (P, 2) m on the next frames, e.g. an MPC's predicted path
        (``color`` RGB, default `mpc_gym.render.PREDICTION_COLOUR`, green)."""
        if color is None:
            from .render import PREDICTION_COLOUR  # render.py imports pygame only when drawing

            color = PREDICTION_COLOUR
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"overlay points must have shape (P, 2), got {pts.shape}")
        self._overlays[name] = (pts, tuple(int(c) for c in color))

    def clear_overlays(self) -> None:
        """Remove every overlay."""
        self._overlays.clear()

    # Read-only views -------------------------------------------------------------------------
    @property
    def state(self) -> tuple:
        """The plant state (see `mpc_gym.vehicle.STATE_NAMES`), SI units."""
        return self._state

    @property
    def speed(self) -> float:
        """Longitudinal speed, m/s."""
        return self._state[3]

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""
        return self._time

    @property
    def lap_times(self) -> list[float]:
        """Completed lap times, s."""
        return list(self._lap_timer.lap_times[0])

    # Internals -------------------------------------------------------------------------------
    def _validate_action(self, action) -> tuple[float, float]:
        if type(action) is np.ndarray and action.shape == (2,):  # the common case, fast
            a0, a1 = float(action[0]), float(action[1])
        else:
            if np.ndim(action) != 1 or np.size(action) != 2:
                raise ValueError(
                    f"action must have shape (2,) = [steering, throttle], got {action!r} of shape {np.shape(action)}"
                )
            try:
                a0, a1 = (float(v) for v in action)
            except (TypeError, ValueError):
                raise ValueError(f"action must be 2 numbers [steering, throttle], got {action!r}") from None
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite (no NaN/inf), got {action!r}")
        return min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0)

    def _is_off_track(self) -> bool:
        return bool(is_off_track(self.track, self._s, self._n))

    def _observation(self) -> dict[str, np.ndarray]:
        x, y, psi = self._state[0], self._state[1], self._state[2]
        obs = {
            "waypoints": self.track.waypoints_ahead(self._s, self.waypoint_count, self.waypoint_spacing),
            "widths": self.track.widths_ahead(self._s, self.waypoint_count, self.waypoint_spacing),
            "pose": np.array((x, y, psi)),
            "speed": np.array((self._state[3],)),
            "steering": np.array((self._applied[0],)),
            "throttle": np.array((self._applied[1],)),
        }
        noise = self.scenario.noise
        if noise.active:  # the batched simulation's noise, on a batch of one car
            batch = {key: obs[key][None] for key in ("pose", "speed", "waypoints")}
            add_sensor_noise(batch, noise, self.np_random, np.ones(1), speed_bound(self.task.vehicle))
            obs.update({key: value[0] for key, value in batch.items()})
        return obs

    def _info(self, off_track: bool, rewards: dict[str, float], margin: float | None = None) -> dict[str, Any]:
        """The step's info; ``margin`` the edge margin (m) when the step already measured it."""
        if margin is None:
            margin = edge_margin(self.track, self._s, self._n, 0.5 * self.vehicle.width)
        return {
            "s": self._s,
            "cte": self._n,
            "epsi": wrap_angle(self._state[2] - self._track_heading),
            "speed": self._state[3],
            "lap": int(self._lap_timer.laps[0]),
            "lap_times": list(self._lap_timer.lap_times[0]),
            "off_track": off_track,
            "edge_margin": margin,
            "time": self._time,
            "added_delay": self._added_delay,
            "rewards": rewards,
        }

    def _render_view(self):
        from .render import RenderView

        x, y, psi = self._state[0], self._state[1], self._state[2]
        timer = self._lap_timer
        laps = timer.lap_times[0]
        return RenderView(
            x=x, y=y, psi=psi, speed=self._state[3],
            steering=self._applied[0], throttle=self._applied[1],
            lap=int(timer.laps[0]), laps=self.laps, lap_time=float(timer.current_lap_time(self._time)[0]),
            last_lap_time=laps[-1] if laps else None, best_lap_time=min(laps) if laps else None,
            cte=self._n, time=self._time, off_track=self._is_off_track(),
            trail=np.asarray(self._trail),
            centre_line_ahead=self.track.waypoints_ahead(self._s, self.waypoint_count, self.waypoint_spacing),
            overlays=dict(self._overlays),
        )
