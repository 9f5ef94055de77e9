"""The batched simulation: many cars in NumPy, the same physics as the single environment.

`BatchedTrackSim` steps ``num_envs`` independent cars at once with the very functions of
`mpc_gym.vehicle`, the same delay line semantics, projection, rewards and episode ends as
`TrackFollowEnv`. Observations are the single environment's dictionary with a leading batch axis.
Cars may drive different tracks (a pool); a car draws a new track from the pool at each reset
when ``resample_tracks`` is on.

Where the time goes, and why it does not grow with the pool: every track's spline tables are
stacked in one `mpc_gym.track.pool.TrackPool` (one row of track constants per car, `CarTables`),
and the numeric part of a step (a control period's physics substeps, generated from the vehicle
model; the projection, widths and waypoints, generated from `mpc_gym.track.spline`'s functions; the
progress, off-track test, edge margin, heading error and reward terms, generated from the single env's
own functions) is one compiled call, `mpc_gym.kernels.StepKernel`, writing one new block of outputs.
Both channels' delay lines are one `CommandLine`. What remains in Python is a few dozen array
operations per step (action checks, the delay line, lap timing, the time limit, the observation and
info dictionaries) whatever the number of tracks, and a reset of a few cars costs a few cars' work
(positions and waypoints from compiled loops too). At 256 cars about a third of a step+reset is the
compiled call (physics about a third of that); the rest is those array operations, about half of it
the partial resets. A pool of long circuits costs more than one short track mostly through memory
(their tables do not stay in cache; the compiled loops prefetch) and through the global search of
cars out on their wide parts. ``compiled=False`` (or no C compiler) runs the same functions in NumPy,
equal to rounding.

The actuation delay is one value for every car or per car: ``delay`` may be a sequence of
``num_envs`` values, and with ``delay_choices`` each car draws its delay from those values (from
the simulation's rng) at each of its resets, for training on randomised latency. ``delays`` holds
the per-car values (s), ``delay`` the largest delay a car can have.

Domain randomisation for training (``randomization=``, a `mpc_gym.randomization.Randomization`): each
car draws its friction, mass, a low-grip patch, its plant's delay offset, its delay jitter and its sensor
noise at each reset from the simulation's rng; the agent keeps being told the nominal task (``task``,
``delays``), the truth is in ``mu``, ``mass_scale``, ``grip_patches``, ``plant_delays``, ``jitter`` and
``noise_scale``. The kernels then take each car's friction and mass scale as inputs
(`mpc_gym.kernels.CarParams`); jittered commands ride a `JitterCommandLine`. Without it nothing is drawn,
the nominal kernels run and the random stream is the nominal one.

Lap timing is the single env's `mpc_gym.laps.LapTimer` (``lap_timer``), and the shared episode
rules (off-track test, random starts, time limit, angle wrapping) are `mpc_gym.env`'s functions.
Seeding follows Gymnasium: the ``seed`` at construction or ``reset(seed=)`` seeds `rng` once and
later resets continue its stream.

Resetting is explicit (`reset(mask)`); the Stable-Baselines3 `VecEnv` adapter in
`mpc_gym.sb3_vec_env` adds the auto-reset and the terminal observations SB3 expects, and
`mpc_gym.vector_env.TrackFollowVectorEnv` is the `gymnasium.vector.VectorEnv` over it.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from .checks import finite_number, real_array, whole_number
from .delay import PHYSICS_DT, BatchDelayLine, delay_steps, resolve_timing
from .env import (START_OPTIONS, check_episode_args, check_start_on_track, default_max_time, episode_truncated,
                  edge_margin, is_off_track, random_starts, reset_overrides, speed_bound, wrap_angle)
from .kernels import PhysicsKernel, StepKernel, nominal_car
from .laps import LapTimer, arc_step
from .randomization import GripPatches, Randomization, add_sensor_noise
from .rewards import RewardWeights, reward_terms
from .task import CONTROL_DT, DEFAULT_DELAY, WAYPOINT_COUNT, WAYPOINT_SPACING, TaskSpec, check_episode_timing
from .track import Track
from .track.pool import PROJECT_ITERATIONS, CarTables, TrackPool
from .track_library import make_track
from .vehicle import STATE_NAMES, VehicleParams

__all__ = ["BatchedTrackSim", "CommandLine", "JitterCommandLine"]


class CommandLine:
    """The steering and throttle delay lines of ``num_envs`` cars as one `BatchDelayLine` of ``2 num_envs``
    channels (rows ``[0, n)`` steering, ``[n, 2n)`` throttle): one feed per step instead of two.

    ``steer_steps``/``throttle_steps`` are lags in physics steps, one int each or per-car int arrays
    (with ``capacity`` the largest lag any car may get, as `BatchDelayLine`'s).
    """

    def __init__(self, steer_steps: int | np.ndarray, throttle_steps: int | np.ndarray, num_envs: int,
                 capacity: int | None = None) -> None:
        self.num_envs = n = int(num_envs)
        if np.ndim(steer_steps) == 0 and np.ndim(throttle_steps) == 0 and steer_steps == throttle_steps:
            self.line = BatchDelayLine(int(steer_steps), 2 * n, capacity=capacity)
        else:  # per channel and car: the line's per-car lags
            lags = np.concatenate([np.broadcast_to(steer_steps, (n,)), np.broadcast_to(throttle_steps, (n,))])
            self.line = BatchDelayLine(lags, 2 * n, capacity=int(lags.max()) if capacity is None else capacity)
        self._both = np.arange(2 * n).reshape(2, n)

    def feed(self, actions: np.ndarray, repeat: int) -> np.ndarray:
        """Issue ``actions`` (n, 2) for ``repeat`` physics steps: the applied commands (repeat, 2 n), steering
        of car i in column i, throttle in column n + i."""
        return self.line.feed(actions.T.reshape(-1), repeat)

    def set_steps(self, lags: np.ndarray, rows: np.ndarray) -> None:
        """Both channels of the cars ``rows`` (indices) get the lags ``lags`` (physics steps)."""
        self.line.set_steps(np.concatenate([lags, lags]), self._both[:, rows].reshape(-1))

    def reset(self, rows: np.ndarray) -> None:
        """Refill both channels of the cars ``rows`` (indices) with the neutral command."""
        self.line.reset(self._both[:, rows].reshape(-1))

    @property
    def pending(self) -> np.ndarray:
        """`BatchDelayLine.pending` of the 2 n channels (steering rows first)."""
        return self.line.pending

    @property
    def lags(self) -> np.ndarray:
        """Each car's lag, physics steps (num_envs,) (the steering channel's)."""
        return np.broadcast_to(self.line.steps, (2 * self.num_envs,))[:self.num_envs]


class JitterCommandLine:
    """Both channels of ``num_envs`` cars when every command has an extra delay of its own: the semantics of
    `mpc_gym.delay.VariableDelayLine` (the jitter scenario's line), batched, one extra per car and command for
    both channels (they travel together, as in the single env).

    A command fed now with ``extra`` steps on top of its car's lag arrives ``lag + extra`` physics steps from
    now, but never before the previous command's arrival (so commands never overtake; a held-back one arrives
    with its predecessor and replaces it), and acts from its arrival until the next one arrives. The line keeps
    what will act over the next ``horizon`` physics steps (``capacity + max_extra + repeat``, enough for any
    arrival) if no further command came: feeding overwrites it from the new arrival on, and the first
    ``repeat`` values are the ones applied. ``lags`` (num_envs,) physics steps, each <= ``capacity``.
    """

    def __init__(self, lags: np.ndarray, num_envs: int, capacity: int, max_extra: int, repeat: int) -> None:
        self.num_envs = n = int(num_envs)
        self.capacity, self.max_extra = int(capacity), int(max_extra)
        self.horizon = self.capacity + self.max_extra + int(repeat)
        self.steps = np.broadcast_to(np.asarray(lags, dtype=np.int64), (n,)).copy()
        self._check(self.steps)
        self._future = np.zeros((2 * n, self.horizon))
        """(2 n, horizon): what acts at each of the next physics steps, steering rows first."""
        self._last = np.zeros(n, dtype=np.int64)
        """Each car's last arrival, physics steps from now (<= 0 once it has arrived)."""
        self._cols = np.arange(self.horizon)
        self._both = np.arange(2 * n).reshape(2, n)

    def _check(self, lags: np.ndarray) -> None:
        if lags.size and (lags.min() < 0 or lags.max() > self.capacity):
            raise ValueError(f"per-car delay steps must lie in [0, {self.capacity}], got {lags}")

    def feed(self, actions: np.ndarray, repeat: int, extra: np.ndarray) -> np.ndarray:
        """Issue ``actions`` (n, 2) with ``extra`` (n,) physics steps each (0..``max_extra``) for ``repeat`` steps:
        the applied commands (repeat, 2 n), steering of car i in column i, throttle in column n + i."""
        if repeat > self.horizon - self.capacity - self.max_extra:
            raise ValueError(f"JitterCommandLine was built for {self.horizon - self.capacity - self.max_extra} "
                             f"physics steps per command, got {repeat}")
        arrival = np.maximum(self.steps + extra, self._last)
        at = np.concatenate([arrival, arrival])
        future = np.where(self._cols[None, :] >= at[:, None], actions.T.reshape(-1)[:, None], self._future)
        shifted = np.empty_like(future)
        shifted[:, :-repeat] = future[:, repeat:]
        shifted[:, -repeat:] = future[:, -1:]  # the last command keeps acting
        self._future = shifted
        self._last = arrival - repeat
        return future[:, :repeat].T

    def set_steps(self, lags: np.ndarray, rows: np.ndarray) -> None:
        """The cars ``rows`` (indices) get the lags ``lags`` (physics steps)."""
        lags = np.asarray(lags, dtype=np.int64)
        self._check(lags)
        self.steps[rows] = lags

    def reset(self, rows: np.ndarray) -> None:
        """Forget the commands of the cars ``rows`` (indices): the neutral command acts, nothing is on its way."""
        self._future[self._both[:, rows].reshape(-1)] = 0.0
        self._last[rows] = 0

    @property
    def pending(self) -> np.ndarray:
        """What acts over the next ``capacity`` physics steps if no command followed (2 n, capacity), steering
        rows first (with every lag at ``capacity`` and no extras: the fixed line's pending commands)."""
        return self._future[:, :self.capacity].copy()

    @property
    def lags(self) -> np.ndarray:
        """Each car's lag before its extras, physics steps (num_envs,)."""
        return self.steps


class BatchedTrackSim:
    """``num_envs`` cars on a pool of tracks, stepped together.

    Arguments mirror `TrackFollowEnv`; ``tracks`` is one track spec or a sequence of them (each
    car starts on ``tracks[i % len(tracks)]``), ``randomize_start`` draws start states as the
    single env's ``reset(options={"randomize": True})`` does, and ``recovery_starts`` (a share in
    [0, 1]) makes that share of them slow starts anywhere across the road
    (`mpc_gym.env.random_starts`: training a policy to drive away from an edge); ``profile_starts`` draws each random
    start's speed as a uniform share of the reference lap's speed at its place (`mpc_gym.reference.speed_profile`
    of that track, computed once per track) instead of from [0, 20) m/s. Arguments are checked as the single
    env's are (numbers are numbers, the control period and every delay, per-car and
    ``delay_choices`` included, fit in the shortest car's episode). ``randomization`` (a
    `mpc_gym.randomization.Randomization`, None: none) draws each car's plant at its resets.
    ``observe_widths`` adds the single env's ``widths`` entry (left and right widths at the waypoints, m) to
    the observation; off by default, as it costs one width lookup per waypoint and car (policies with
    edge features ask for it, `mpc_gym.sb3_vec_env`). ``compiled=False`` runs the
    physics in NumPy instead of the compiled kernel (`mpc_gym.kernels.PhysicsKernel`; the same
    model, equal to rounding); without a working C compiler that is what runs.
    """

    def __init__(
        self,
        num_envs: int,
        tracks: str | Track | Sequence[str | Track] = "lakeside",
        plant: str = "dynamic",
        delay: float | Sequence[float] = DEFAULT_DELAY,
        laps: int = 3,
        *,
        control_dt: float = CONTROL_DT,
        steer_delay: float | None = None,
        throttle_delay: float | None = None,
        vehicle: VehicleParams | None = None,
        reward_weights: RewardWeights | None = None,
        max_time: float | None = None,
        waypoint_count: int = WAYPOINT_COUNT,
        waypoint_spacing: float = WAYPOINT_SPACING,
        randomize_start: bool = True,
        resample_tracks: bool = False,
        seed: int | None = None,
        delay_choices: Sequence[float] | None = None,
        recovery_starts: float = 0.0,
        profile_starts: bool = False,
        randomization: Randomization | None = None,
        observe_widths: bool = False,
        compiled: bool = True,
    ) -> None:
        self.num_envs = whole_number(num_envs, "num_envs", 1)
        if randomization is None:
            randomization = Randomization()
        if not isinstance(randomization, Randomization):
            raise ValueError("randomization must be a mpc_gym.randomization.Randomization (or None); build one "
                             f"from a mapping with Randomization.from_config, got {type(randomization).__name__}")
        self.observe_widths = bool(observe_widths)
        """Whether the observation has ``widths`` (m, left and right at each waypoint)."""
        self.randomization = randomization
        """What each car draws at its resets (`mpc_gym.randomization`); the default draws nothing."""
        offsets = randomization.offset_steps
        args = check_episode_args(plant, laps, max_time, waypoint_count, waypoint_spacing, vehicle, reward_weights)
        self.laps, max_time = args.laps, args.max_time
        self.waypoint_count, self.waypoint_spacing = args.waypoint_count, args.waypoint_spacing
        self.vehicle, self.reward_weights = args.vehicle, args.reward_weights
        specs = [tracks] if isinstance(tracks, (str, Track)) else list(tracks)
        if not specs:
            raise ValueError("tracks must name at least one track")
        self._pool = TrackPool([make_track(t) for t in specs], compiled=compiled)
        self.tracks: list[Track] = self._pool.tracks
        """The pool's tracks (slot k: `replace_track`); their tables are stacked in one `TrackPool`."""
        self.plant = plant
        self._max_time_arg = max_time
        self.physics_dt = PHYSICS_DT
        self.per_car_delay = (np.ndim(delay) > 0 or delay_choices is not None or randomization.shifts_delay
                              or randomization.jitters)
        if not self.per_car_delay:
            timing = resolve_timing(control_dt, delay, steer_delay, throttle_delay, PHYSICS_DT)
            self._check_episode_timing(timing.control_dt, {"delay": timing.delay, "steer_delay": timing.steer_delay,
                                                           "throttle_delay": timing.throttle_delay}, self.tracks)
            self.control_dt, self.substeps = timing.control_dt, timing.substeps
            self.delay, self.steer_delay, self.throttle_delay = timing.delay, timing.steer_delay, timing.throttle_delay
            self._line = CommandLine(timing.steer_steps, timing.throttle_steps, num_envs)
            self.delay_choices: np.ndarray | None = None
            self._delay_steps = np.full(num_envs, timing.steer_steps if timing.steer_steps == timing.throttle_steps else -1)
            self._longest_delay = max(self.delay, self.steer_delay, self.throttle_delay)
        else:
            if steer_delay is not None or throttle_delay is not None:
                raise ValueError("per-car delays (a delay sequence, delay_choices or randomised delay offsets) act on "
                                 "both channels; steer_delay and throttle_delay must be None")
            if delay_choices is not None:
                values = list(delay_choices)
                if not values:
                    raise ValueError("delay_choices must hold at least one delay")
            elif np.ndim(delay) == 0:  # one told delay; only the randomised offsets make the plant's per car
                values = [delay] * num_envs
            else:
                values = list(real_array(delay, "delay").reshape(-1))
                if len(values) != num_envs:
                    raise ValueError(f"a per-car delay needs {num_envs} values, got {len(values)}")
            steps = [resolve_timing(control_dt, d, None, None, PHYSICS_DT) for d in values]
            timing = steps[0]
            cars = np.full(num_envs, timing.delay) if delay_choices is not None else np.array([t.delay for t in steps])
            self.control_dt, self.substeps = timing.control_dt, timing.substeps
            self.delay_choices = None if delay_choices is None else np.array([t.delay for t in steps])
            self._choice_steps = np.array([t.steer_steps for t in steps], dtype=np.int64)
            told = int(self._choice_steps.max())
            # The plant's line holds the longest plant delay: the longest told one plus the largest offset.
            capacity = told + max(int(offsets.max()), 0)
            jitter = int(randomization.jitter_steps.max())
            self._longest_delay = (capacity + jitter) * PHYSICS_DT
            self._check_episode_timing(timing.control_dt, {"delay": self._longest_delay}, self.tracks)
            self.delay = self.steer_delay = self.throttle_delay = told * PHYSICS_DT
            lags = np.array([delay_steps(d, PHYSICS_DT) for d in cars], dtype=np.int64)
            if jitter:
                self._line: CommandLine | JitterCommandLine = JitterCommandLine(lags, num_envs, capacity, jitter,
                                                                                self.substeps)
            else:
                self._line = CommandLine(lags, lags, num_envs, capacity=capacity)
            self._delay_steps = lags.copy()
        self.randomize_start = bool(randomize_start)
        self.recovery_starts = finite_number(recovery_starts, "recovery_starts")
        if not 0.0 <= self.recovery_starts <= 1.0:
            raise ValueError(f"recovery_starts is the share of random starts that are recovery starts, "
                             f"a number in [0, 1]; got {recovery_starts!r}")
        if not isinstance(profile_starts, (bool, np.bool_)):
            raise ValueError(f"profile_starts must be True or False, got {profile_starts!r}")
        self.profile_starts = bool(profile_starts)
        self._speed_profiles: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        """Slot -> the reference speed profile (s m, v m/s) of its track, filled on first use."""
        self.resample_tracks = bool(resample_tracks)
        self.rng = np.random.default_rng(seed)
        """Every random draw (starts, delays, track draws); seeded once, by ``seed`` or ``reset(seed=)``."""
        per_car = randomization.varies_car  # else the nominal kernels (the car folded in)
        self.physics = PhysicsKernel(plant, self.vehicle, PHYSICS_DT, compiled=compiled, per_car=per_car)
        """The physics of every car over a control period (`mpc_gym.kernels`, generated from the vehicle model)."""
        fused = (StepKernel(plant, self.vehicle, PHYSICS_DT, per_car=per_car, weights=self.reward_weights)
                 if compiled and self._pool._kernel is not None else None)
        self._step_kernel = fused if fused is not None and fused.available else None
        """Physics, projection, widths and waypoints in one compiled call (None: the kernels one by one, or NumPy)."""
        # With per-car delays the contract carries the largest one; `delays` holds each car's.
        self.task = TaskSpec(plant=plant, vehicle=self.vehicle, control_dt=self.control_dt,
                             steer_delay=self.steer_delay, throttle_delay=self.throttle_delay,
                             waypoint_count=self.waypoint_count, waypoint_spacing=self.waypoint_spacing,
                             physics_dt=self.physics_dt)
        n = self.num_envs
        # Each car's plant (drawn at its resets under randomisation): the kernels' inputs and the patch.
        self._car = nominal_car(self.vehicle, n)
        """(2, n): each car's friction and mass scale (`mpc_gym.kernels.CAR_INPUTS`), C-contiguous."""
        self._car_address = self._car.ctypes.data
        self._step_car = self._car.copy()
        """The friction and mass scale of the current step (the patch's friction where a car is on it)."""
        self._step_car_address = self._step_car.ctypes.data
        self._patch = GripPatches(np.zeros(n), np.zeros(n), np.ones(n))
        """Each car's low-grip patch (length 0: none)."""
        self._noise_scale = np.ones(n)
        self._jitter = np.zeros(n, dtype=np.int64)
        """Each car's largest extra delay per command, physics steps."""
        self._added_delay = np.zeros(n)
        self.track_index = np.arange(n) % len(self.tracks)
        self._set_state(np.zeros((len(STATE_NAMES[plant]), n)))
        self.s = np.zeros(n)
        self.cte = np.zeros(n)
        self.track_heading = np.zeros(n)
        self.time = np.zeros(n)
        self.command = np.zeros((n, 2))
        self.applied = np.zeros((n, 2))
        self._delta_cmd = np.zeros((n, 2))
        """Each car's change of command in the last step (the action-rate term's), read by the step kernel."""
        self._delta_cmd_address = self._delta_cmd.ctypes.data
        self._last_waypoints: np.ndarray | None = None
        self._last_widths: np.ndarray | None = None
        self._addresses: tuple[tuple[np.ndarray, ...], tuple[int, ...]] | None = None
        self._last_noisy: dict[str, np.ndarray] | None = None
        self._refresh_track_arrays()
        self.lap_timer = LapTimer(self.track_length, n)
        """Every car's lap count and times (`mpc_gym.laps.LapTimer`, the single env's timer)."""

    # Track bookkeeping -------------------------------------------------------------------------
    def replace_track(self, k: int, track: str | Track) -> None:
        """Put ``track`` in slot ``k`` of the pool (e.g. a fresh procedural track).

        The cars on slot ``k`` keep their state until they are reset: reset them (the SB3 adapter
        truncates them) before reading their projection on the new track.
        """
        if not 0 <= k < len(self.tracks):
            raise ValueError(f"track slot must be in [0, {len(self.tracks) - 1}], got {k}")
        new = make_track(track)
        self._check_episode_timing(self.control_dt, {"delay": self._longest_delay}, [new])
        self._pool.replace(k, new)
        self._speed_profiles.pop(k, None)
        self._refresh_track_arrays()

    def reference_speed(self, slots: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The reference lap's speed (m/s) at arc length ``s`` (m) on each car's track slot ``slots``.

        `mpc_gym.reference.speed_profile` of each track with this sim's car, computed on first use
        (a Python sweep, tens of ms for a few km) and kept until the slot's track is replaced.
        """
        from .reference import speed_profile

        out = np.empty(len(s))
        for k in np.unique(slots):
            if k not in self._speed_profiles:
                self._speed_profiles[k] = speed_profile(self.tracks[k], self.vehicle)
            grid, v = self._speed_profiles[k]
            sel = slots == k
            out[sel] = np.interp(s[sel], grid, v, period=self.tracks[k].length)
        return out

    def _check_episode_timing(self, control_dt: float, delays: dict[str, float], tracks: Sequence[Track]) -> None:
        """`check_episode_timing` against the shortest episode any car can have on ``tracks`` (s)."""
        if self._max_time_arg is not None:
            shortest = float(self._max_time_arg)
        else:
            shortest = float(default_max_time(self.laps, min(t.length for t in tracks)))
        check_episode_timing(control_dt, delays, shortest)

    def _refresh_track_arrays(self, rows: np.ndarray | None = None) -> CarTables | None:
        """The per-car track constants (tables, length, time limit) after ``track_index`` changed for ``rows``;
        returns the `CarTables` of ``rows`` (a copy) when given."""
        if rows is None:
            self._cars = self._pool.cars(self.track_index)
            self.track_length = self._cars.length.copy()
            # Each slot's time limit, for the resets that move cars between slots.
            self._slot_max_time = default_max_time(self.laps, np.array([t.length for t in self.tracks]))
            if self._max_time_arg is not None:
                self.max_time = np.full(self.num_envs, float(self._max_time_arg))
            else:
                self.max_time = default_max_time(self.laps, self.track_length)
            return None
        slots = self.track_index[rows]
        fresh = self._pool.cars(slots)
        self._cars.table[rows] = fresh.table
        self.track_length[rows] = fresh.length
        if self._max_time_arg is None:
            self.max_time[rows] = self._slot_max_time[slots]
        return fresh

    def _set_state(self, state: np.ndarray) -> None:
        """Adopt ``state`` (d, num_envs) as every car's state; `state` is the tuple of its rows."""
        self._state = state
        self.state: tuple[np.ndarray, ...] = tuple(state)
        """Every car's vehicle state, one array per component (`mpc_gym.vehicle.STATE_NAMES`), SI units."""

    # API ---------------------------------------------------------------------------------------
    def reset(self, mask: np.ndarray | None = None, options: dict[str, Any] | None = None, *,
              seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset the cars in ``mask`` (bool (num_envs,), all when None); return the full observation.

        ``options`` as `TrackFollowEnv.reset`: "s", "n", "heading", "speed" (scalars or arrays of
        the masked size) override the start; without them starts are random when
        ``randomize_start`` (or the option "randomize" for this reset) else on the start line at
        rest. ``seed`` re-seeds `rng` once, as Gymnasium's ``reset(seed=)``: later resets without a
        seed continue the stream (so they do not replay the same starts).

        Options are checked as the single env's (`mpc_gym.env.reset_overrides`, a start off the
        road is an error); a rejected reset changes nothing (track draws and rng included).
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        n = self.num_envs
        idx = np.arange(n) if mask is None else np.flatnonzero(mask)
        if idx.size == 0:
            return self.observation()
        k = idx.size
        if options is None:  # the training loop's resets: nothing to check
            randomize, overrides = None, {}
        else:
            randomize, overrides = reset_overrides(options, k, speed_bound(self.vehicle))
        # Drawn and default starts lie on the road by construction; only a given s or n is checked
        # (and for that check, the state a rejected reset must restore is kept).
        given_place = "s" in overrides or "n" in overrides
        if given_place:
            rng_state, track_index = self.rng.bit_generator.state, self.track_index.copy()
        if self.resample_tracks and len(self.tracks) > 1:
            self.track_index[idx] = self.rng.integers(0, len(self.tracks), size=idx.size)
            cars = self._refresh_track_arrays(idx)
        else:
            cars = self._cars.subset(idx)
        length = cars.length
        if self.randomize_start if randomize is None else randomize:
            cap = (lambda s: self.reference_speed(self.track_index[idx], s)) if self.profile_starts else None
            drawn = random_starts(self.rng, length, lambda s: self._pool.half_width(cars, s), self.recovery_starts,
                                  speed_cap=cap)
        else:
            drawn = (np.zeros(k), np.zeros(k), np.zeros(k), np.zeros(k))
        s0, n0, h0, v0 = (overrides.get(key, default) for key, default in zip(START_OPTIONS, drawn))
        s0 = s0 % length
        if given_place:
            try:
                for track, sel in self._split(idx):
                    check_start_on_track(track, s0[sel], n0[sel])
            except ValueError:
                self.rng.bit_generator.state, self.track_index = rng_state, track_index
                self._refresh_track_arrays()
                raise
        if self.delay_choices is not None:
            lags = self._choice_steps[self.rng.integers(0, len(self._choice_steps), size=k)]
            self._delay_steps[idx] = lags
            self._line.set_steps(lags, idx)
        if self.randomization.active:
            self._draw_plants(idx)
        x0, y0, heading0 = self._pool.position(cars, s0, n0)
        # Every step makes a new state array (observations hold copies), so writing in place is safe.
        state = self._state
        state[:4, idx] = (x0, y0, wrap_angle(heading0 + h0), v0)
        state[4:, idx] = 0.0
        # The start is on the line's normal at s0: its projection is known exactly.
        self.s[idx], self.cte[idx], self.track_heading[idx] = s0, n0, heading0
        self._line.reset(idx)
        self.command[idx] = 0.0
        self.applied[idx] = 0.0
        self.time[idx] = 0.0
        self._added_delay[idx] = 0.0
        # The requested start, as the single env: projection round-off must not skip the line.
        self.lap_timer.reset(s0, 0.0, rows=idx, track_length=length)
        return self.observation(rows=idx)

    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Step every car by one control period; returns (obs, reward, terminated, truncated, info).

        ``actions`` (num_envs, 2) normalised [steering, throttle], clipped to [-1, 1]; NaN/inf or a
        wrong shape raise ValueError. ``info`` holds arrays: s, cte, epsi, speed, lap, last_lap_time,
        off_track, time and one ``reward_<term>`` per named term.
        """
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("actions must be finite (no NaN/inf)")
        a = np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip for finite values, without its wrapper
        if self.randomization.has_patches:  # the grip of the station the step starts at, as the single env's puddle
            self._step_car[0] = np.where(self._patch.contains(self.s, self.track_length), self._patch.mu, self._car[0])
            car = self._step_car
        else:
            car = self._car if self.randomization.varies_car else None
        delta_cmd = np.subtract(a, self.command, out=self._delta_cmd)
        self.command = a
        if self.randomization.jitters:  # one extra per car and command, both channels, as the single env's jitter scenario
            extra = self.rng.integers(0, self._jitter + 1)
            self._added_delay = extra * PHYSICS_DT
            commands = self._line.feed(a, self.substeps, extra)
        else:
            commands = self._line.feed(a, self.substeps)
        steers, throttles = commands[:, :self.num_envs], commands[:, self.num_envs:]
        applied = np.empty((self.num_envs, 2))
        applied[:, 0], applied[:, 1] = steers[-1], throttles[-1]
        self.applied = applied
        s_prev = self.s
        rules = None
        if self._step_kernel is not None:
            view, rules = self._fused_step(commands, s_prev, car)
        else:
            self._set_state(self.physics(self._state, steers, throttles, car))
            # Guess where the car went along the line: Newton then converges in one or two steps.
            self.s, self.cte, self.track_heading = self._pool.project(self._cars, self._state[:2],
                                                                      s_prev + self._state[3] * self.control_dt)
            view = self._pool.view(self._cars)  # one width lookup per step for the off-track test and the edge margin
        t_prev = self.time
        self.time = t_prev + self.control_dt
        if rules is None:
            ds = arc_step(s_prev, self.s, self.track_length)
            off_track = is_off_track(view, self.s, self.cte)
            margin = edge_margin(view, self.s, self.cte, 0.5 * self.vehicle.width)  # the limits term's and info's
            rewards = reward_terms(ds, self.cte, delta_cmd[:, 0], delta_cmd[:, 1], off_track, self.reward_weights,
                                   margin)
            reward = sum(rewards.values())
            epsi = None
        else:  # the kernel's rows: the same functions, generated (`mpc_gym.kernels.RULE_ROWS`)
            ds, margin, epsi, reward = rules[0], rules[2], rules[3], rules[-1]
            off_track = rules[1] != 0.0
            rewards = dict(zip(self._step_kernel.reward_names, rules[4:-1]))
        self.lap_timer.advance(ds, t_prev, self.time)
        terminated = off_track
        truncated = episode_truncated(self.lap_timer.laps, self.laps, self.time, self.max_time)
        obs = self.observation(fresh=self._step_kernel is not None)  # the kernel computed the waypoints
        return obs, reward, terminated, truncated, self.info(off_track, rewards, view, margin, epsi)

    def info(self, off_track: np.ndarray | None = None, rewards: dict[str, np.ndarray] | None = None,
             view: Any = None, margin: np.ndarray | None = None, epsi: np.ndarray | None = None,
             ) -> dict[str, np.ndarray]:
        """The metrics of every car as arrays (num_envs,): s (m), cte (m), epsi (rad), speed (m/s), lap,
        last_lap_time (s, NaN before the first lap), off_track, time (s), edge_margin (m, the car body
        to the nearer edge, negative over it: `mpc_gym.env.edge_margin`), added_delay (s, the last command's
        randomised jitter; 0 without it: the realtime scenario is the single env's), one ``reward_<term>`` per term.

        Without ``off_track``/``rewards`` (just after a reset) they are computed from the state as
        the single env's reset info does: no progress and no change of command yet. ``margin`` and ``epsi``,
        when given, are the edge margin and heading error already computed (by the step kernel).
        """
        view = self._pool.view(self._cars) if view is None else view  # the step's, when it has one
        if off_track is None:
            off_track = is_off_track(view, self.s, self.cte)
        if rewards is None:
            zero = np.zeros(self.num_envs)
            rewards = reward_terms(zero, self.cte, zero, zero, off_track, self.reward_weights)
        timer = self.lap_timer
        return {
            "s": self.s.copy(), "cte": self.cte.copy(),
            "epsi": wrap_angle(self.state[2] - self.track_heading) if epsi is None else epsi,
            "speed": self.state[3].copy(), "lap": timer.laps.copy(), "last_lap_time": timer.last_lap_time.copy(),
            "off_track": off_track, "time": self.time.copy(),
            "edge_margin": edge_margin(view, self.s, self.cte, 0.5 * self.vehicle.width) if margin is None else margin,
            # The extra delay of the last command (jitter), as the single env's (which adds compute time too).
            "added_delay": self._added_delay.copy(),
            **{f"reward_{name}": np.asarray(value, dtype=float) for name, value in rewards.items()},
        }

    def observation(self, rows: np.ndarray | None = None, *, fresh: bool = False) -> dict[str, np.ndarray]:
        """The single env's observation dictionary with a leading batch axis.

        With ``rows`` (indices), only those cars' waypoints (and widths) are recomputed and the others are
        taken from the last observation: a reset of a few cars then costs a few cars' work.
        ``fresh``: the last waypoints were computed at the current s (by the step kernel) and are used as they are.
        """
        st = self.state
        waypoints = self._last_waypoints if fresh else self._ahead(self._pool.waypoints_ahead, self._last_waypoints, rows)
        self._last_waypoints = waypoints
        if self.observe_widths:
            self._last_widths = self._ahead(self._pool.widths_ahead, self._last_widths, rows)
        obs = {
            "waypoints": waypoints,
            **({"widths": self._last_widths} if self.observe_widths else {}),
            "pose": self._state[:3].T.copy(),
            "speed": st[3][:, None].copy(),
            "steering": self.applied[:, :1].copy(),
            "throttle": self.applied[:, 1:].copy(),
        }
        if self.randomization.has_noise:
            obs = self._noisy_observation(obs, rows)
        return obs

    def _ahead(self, lookup: Callable[[CarTables, np.ndarray, int, float], np.ndarray], last: np.ndarray | None,
               rows: np.ndarray | None) -> np.ndarray:
        """``lookup(cars, s, waypoint_count, waypoint_spacing)`` (the pool's waypoints or widths ahead, (K, M, 2))
        for every car; with ``rows`` only those cars', the others kept from ``last``."""
        count, spacing = self.waypoint_count, self.waypoint_spacing
        if rows is None or last is None:
            return lookup(self._cars, self.s, count, spacing)
        out = last.copy()
        out[rows] = lookup(self._cars.subset(rows), self.s[rows], count, spacing)
        return out

    def _noisy_observation(self, obs: dict[str, np.ndarray], rows: np.ndarray | None) -> dict[str, np.ndarray]:
        """``obs`` with each car's sensor noise (`add_sensor_noise`, from `rng`; the kept waypoints stay exact).
        With ``rows`` only those cars get a new reading: the others keep the last noisy observation's (their
        state has not changed since), so a reset of a few cars draws a few cars' noise."""
        noise, bound = self.randomization.noise, speed_bound(self.vehicle)
        last = self._last_noisy
        if rows is None or last is None:
            add_sensor_noise(obs, noise, self.rng, self._noise_scale, bound)
            self._last_noisy = obs
            return obs
        part = {key: value[rows] for key, value in obs.items()}
        add_sensor_noise(part, noise, self.rng, self._noise_scale[rows], bound)
        out = {key: value.copy() for key, value in last.items()}
        for key, value in part.items():
            out[key][rows] = value
        self._last_noisy = out
        return out

    @property
    def lap(self) -> np.ndarray:
        """Completed, timed laps of every car (num_envs,)."""
        return self.lap_timer.laps

    @property
    def lap_times(self) -> list[list[float]]:
        """Every car's completed lap times since its last reset, s."""
        return self.lap_timer.lap_times

    @property
    def distance(self) -> np.ndarray:
        """Unwrapped arc length driven since each car's start, from its start's s, m (num_envs,)."""
        return self.lap_timer.distance

    @property
    def delays(self) -> np.ndarray:
        """Each car's actuation delay, s, (num_envs,) (NaN when steering and throttle delays differ)."""
        return np.where(self._delay_steps >= 0, self._delay_steps * PHYSICS_DT, np.nan)

    @property
    def plant_delays(self) -> np.ndarray:
        """Each car's actuation delay on the plant, s (num_envs,): `delays` plus its randomised offset (never
        below 0; `mpc_gym.randomization`), else `delays`."""
        if not self.randomization.shifts_delay:
            return self.delays
        return self._line.lags * PHYSICS_DT

    @property
    def mu(self) -> np.ndarray:
        """Each car's tyre-road friction off its patch (num_envs,), dimensionless."""
        return self._car[0].copy()

    @property
    def mass_scale(self) -> np.ndarray:
        """Each car's factor on the nominal mass and yaw inertia (num_envs,)."""
        return self._car[1].copy()

    @property
    def grip_patches(self) -> GripPatches:
        """Each car's low-grip patch (copies; length 0: none)."""
        return GripPatches(*(a.copy() for a in self._patch))

    @property
    def jitter(self) -> np.ndarray:
        """Each car's largest extra delay per command, s (num_envs,): each command's extra is uniform on
        {0, ..., jitter / physics_dt} physics steps (`info["added_delay"]` the last one's)."""
        return self._jitter * PHYSICS_DT

    @property
    def noise_scale(self) -> np.ndarray:
        """Each car's factor on the standard deviations of ``randomization.noise`` (num_envs,)."""
        return self._noise_scale.copy()

    @property
    def pending_commands(self) -> np.ndarray:
        """Commands issued but not applied yet (num_envs, steps, 2), oldest first (equal delays only).

        ``steps`` is the delay in physics steps; with per-car delays it is the largest delay's and
        car i's pending commands are its last ``delays[i] / physics_dt`` rows, the older rows
        left-padded with the neutral command (0, 0).
        """
        pending = self._line.pending
        return np.stack([pending[:self.num_envs], pending[self.num_envs:]], axis=2)

    # Internals ---------------------------------------------------------------------------------
    def _fused_step(self, commands: np.ndarray, s_prev: np.ndarray, car: np.ndarray | None) -> tuple[Any, Any]:
        """Physics, projection, widths, waypoints and the episode rules of the step in one compiled call
        (`StepKernel`), each car with the friction and mass scale ``car`` (2, n: `_car` or `_step_car`; None: the
        nominal kernel); sets the state, s, cte, track heading and the step's waypoints, returns the widths' view
        for the rules and the kernel's rule rows (`mpc_gym.kernels.RULE_ROWS`; None when some cars needed the
        global search: the rules are then the caller's to compute)."""
        pool = self._pool
        car_address = self._car_address if car is not self._step_car else self._step_car_address  # None: unread
        coef, cars, wtable = self._table_addresses()
        bad, state, proj, widths, waypoints, rules = self._step_kernel(
            self._state, commands, car_address, coef, cars, wtable, s_prev, self.control_dt, PROJECT_ITERATIONS,
            self.waypoint_count, self.waypoint_spacing, self._delta_cmd_address)
        if bad < 0:
            raise ValueError("cannot project non-finite points onto the track")
        self._set_state(state)
        self.s, self.cte, self.track_heading = proj[0], proj[1], proj[2]
        if bad > 0:  # cars far from their guess (off the road, a shortcut): the global search, then their rest
            rows = np.flatnonzero(proj[3])
            pool.project_globally(self._cars, state[:2], proj[3] != 0.0, proj[0], proj[1], proj[2])
            cars = self._cars.subset(rows)
            waypoints[rows] = pool.waypoints_ahead(cars, self.s[rows], self.waypoint_count, self.waypoint_spacing)
            if not pool.constant_widths:
                widths[0, rows], widths[1, rows] = pool.widths(cars, self.s[rows])
            rules = None
        self._last_waypoints = waypoints
        if pool.constant_widths:
            return pool.view(self._cars), rules
        return pool.view(self._cars, self.s, (widths[0], widths[1])), rules

    def _table_addresses(self) -> tuple[int, int, int]:
        """The addresses of the pool's stacked segment table, the cars' track rows and the width table (kept
        while those arrays are the same objects: ``ndarray.ctypes`` costs microseconds)."""
        pool = self._pool
        key = (pool.coef, self._cars.table, pool.width_table)
        kept = self._addresses
        if kept is None or any(a is not b for a, b in zip(kept[0], key)):
            for a in key:
                if a.dtype != np.float64 or not a.flags.c_contiguous:
                    raise ValueError("the step kernel needs C-contiguous float64 track tables")
            kept = self._addresses = (key, tuple(a.ctypes.data for a in key))
        return kept[1]

    def _draw_plants(self, rows: np.ndarray) -> None:
        """Draw the plants of the cars ``rows`` (`Randomization.draw`, from `rng`): friction, mass scale, patch,
        delay offset (on top of each car's told delay, the plant's never below 0) and noise scale."""
        d = self.randomization.draw(self.rng, rows.size, self.vehicle.mu)
        self._car[0, rows], self._car[1, rows] = d.mu, d.mass_scale
        self._step_car[1, rows] = d.mass_scale
        self._patch.start[rows], self._patch.length[rows], self._patch.mu[rows] = d.patch_start, d.patch_length, d.patch_mu
        self._noise_scale[rows] = d.noise_scale
        if self.randomization.shifts_delay:
            self._line.set_steps(np.maximum(self._delay_steps[rows] + d.delay_offset, 0), rows)
        self._jitter[rows] = d.jitter

    def _split(self, rows: np.ndarray) -> list[tuple[Track, Any]]:
        """(track, selector into ``rows``) for each track the cars ``rows`` drive on."""
        if len(self.tracks) == 1:
            return [(self.tracks[0], slice(None))]
        on = self.track_index[rows]
        return [(self.tracks[t], on == t) for t in np.unique(on)]

