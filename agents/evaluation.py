"""The one evaluation loop for every agent, and its one record schema.

Batched is the general case: :func:`drive` steps a batch of cars that start together until each
car's episode ends, and :class:`EpisodeBook` keeps the per-car bookkeeping (laps and lap times,
|cte| mean/rms/max, off track, stall, distance, time) in arrays. Both evaluations are thin
callers of these two:

* :func:`run_episode` drives one agent on one Gymnasium-style env (``TrackFollowEnv``, or any
  env exposing ``unwrapped.task``, ``unwrapped.track.length`` and ``unwrapped.laps`` and our
  ``info`` keys, such as the highway-env adapter) as a batch of one, through the agent's
  stable-baselines3 ``predict(obs, state, episode_start, deterministic)`` (the MPC, PPO and
  pure-pursuit agents of this package, or an SB3 model), and returns the per-step trace too;
* :func:`evaluate_batched` / :func:`run_batch` drive a batched policy (``obs -> (n, 2)``) on a
  :class:`mpc_gym.vector.BatchedTrackSim`, one car per track.

The loop reads the metrics from the environment's ``info`` only (``s``, ``cte``, ``speed``,
``lap``, ``last_lap_time`` or ``lap_times``, ``time``), so every agent is measured the same way,
and both return :class:`EpisodeRecord`\\ s: plain Python values, JSON-ready. Units: metres,
seconds, m/s.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any, Callable, Mapping, Sequence, TypedDict

import numpy as np

from mpc_gym.stall import StallWatch
from mpc_gym.task import DEFAULT_DELAY

__all__ = [
    "EpisodeRecord",
    "RECORD_FIELDS",
    "TRACE_FIELDS",
    "STALL_TIME",
    "EpisodeBook",
    "drive",
    "run_episode",
    "run_batch",
    "evaluate_batched",
    "start_options",
    "solve_summary",
    "stop_reason",
]

STALL_TIME = 30.0
"""Default stall window, s: an episode ends when the car gained less than 1 m along the track in
this long (``stalled``)."""

TRACE_FIELDS = ("t", "s", "distance", "cte", "speed", "x", "y", "psi", "steering", "throttle")
"""Per-step trace columns: time (s), arc length (m), unwrapped distance along the centre line
(m), signed cross-track error (m), speed (m/s), pose x, y (m), psi (rad), and the actuators
acting (normalised)."""


class EpisodeRecord(TypedDict):
    """One episode of one car, measured from the environment's ``info`` (JSON-ready values).

    Averages are over the control steps of the episode (the state at reset excluded).
    """

    track: str
    """The track: the spec it was built from (batched) or the track's name (single env)."""
    laps_completed: int
    """Laps completed (timed laps: from the first start-line crossing)."""
    lap_times: list[float]
    """Each completed lap's time, s, crossing interpolated within the step."""
    best_lap_time: float | None
    """The shortest lap, s (None without a completed lap)."""
    mean_speed: float
    """Time-averaged speed, m/s."""
    mean_abs_cte: float
    """Mean absolute cross-track error, m."""
    rms_cte: float
    """Root mean square cross-track error, m."""
    max_abs_cte: float
    """Largest absolute cross-track error, m."""
    off_track: bool
    """The episode terminated: the car left the track."""
    track_limit_time: float | None
    """Time with part of the car body over a track edge (``info["edge_margin"] < 0``), s: control
    steps so counted times the control period (None when the env's ``info`` has no ``edge_margin``)."""
    min_edge_margin: float | None
    """Smallest ``info["edge_margin"]`` of the episode, m: from the car body to the nearer edge,
    negative when over it (None without ``edge_margin`` in ``info``)."""
    stalled: bool
    """The episode ended because the car gained < 1 m along the track in the stall window."""
    completion: float
    """Distance driven over the distance of the laps asked for, clipped to [0, 1]."""
    distance: float
    """Distance driven along the centre line, m (unwrapped; negative when driven backwards)."""
    sim_time: float
    """Simulated time at the end of the episode, s."""
    steps: int
    """Control steps of the episode."""
    wall_time: float
    """Wall-clock time of the drive, s (of the whole batch for a batched evaluation)."""
    solve_ms: dict[str, float | None] | None
    """The agent's solve times ``{"median", "p99", "max"}``, ms (None without a solver)."""
    failures: int
    """Solver fallbacks and failed solves (0 without a solver)."""
    solver: dict[str, Any] | None
    """The agent's raw solver statistics (None without a solver)."""
    added_delay: dict[str, float] | None
    """Under a jitter or realtime scenario (`mpc_gym.scenarios`): the extra delay the commands got,
    ``{"mean_ms", "max_ms"}`` (from ``info["added_delay"]``), and in realtime mode the agent's
    measured compute time per step, ``"compute_mean_ms"``, ``"compute_max_ms"``, and the steps it
    added, ``"compute_mean_steps"``; None otherwise."""


RECORD_FIELDS: tuple[str, ...] = tuple(EpisodeRecord.__annotations__)
"""The keys of an :class:`EpisodeRecord`, in order."""


def start_options(seed: int, lateral: float = 0.5, heading: float = 0.03) -> dict[str, float]:
    """Reproducible start perturbation for ``env.reset(options=...)`` from ``seed``.

    On the start line at rest, offset sideways uniformly within ``+-lateral`` m and turned within
    ``+-heading`` rad. Seed 0 starts exactly on the centre line.
    """
    if seed == 0:
        return {"s": 0.0, "n": 0.0, "heading": 0.0, "speed": 0.0}
    rng = np.random.default_rng(seed)
    return {"s": 0.0, "n": float(rng.uniform(-lateral, lateral)),
            "heading": float(rng.uniform(-heading, heading)), "speed": 0.0}


def solve_summary(agent: Any) -> tuple[dict[str, float | None] | None, int, dict[str, Any] | None]:
    """``(solve_ms, failures, raw)`` from an agent's ``solve_stats()`` if it has a solver.

    ``solve_ms`` is ``{"median", "p99", "max"}`` in ms (None for agents without a solver);
    ``failures`` counts the solver fallbacks (shifted plan or safe braking) plus solves that
    reported failure; ``raw`` is the agent's full summary (or None).
    """
    stats_fn = getattr(agent, "solve_stats", None)  # an optional agent capability, not a task attribute
    if stats_fn is None:
        return None, 0, None
    raw = stats_fn()
    if not raw or not raw.get("solves"):
        return None, 0, _plain(raw)

    def ms(key: str) -> float | None:
        value = raw.get(key)
        return None if value is None or not math.isfinite(value) else float(value)

    solve_ms = {"median": ms("median_ms"), "p99": ms("p99_ms"), "max": ms("max_ms")}
    fallbacks = int(raw.get("fallbacks", 0)) + int(raw.get("brakes", 0))
    failures = max(fallbacks, int(raw.get("failures", 0)))
    return solve_ms, failures, _plain(raw)


def stop_reason(agent: Any) -> str | None:
    """Why ``agent`` can no longer act, or None while it can.

    An optional agent capability, like ``solve_stats``: an agent that drives something outside
    this process (an external controller over the Udacity simulator's protocol,
    :class:`mpc_gym.udacity.RemoteController`) sets ``stop_reason`` when that something is gone
    (disconnected, garbage, timeout). :func:`run_episode` ends the episode at that step; the
    record keeps what was driven.
    """
    reason = getattr(agent, "stop_reason", None)
    return None if reason is None else str(reason)


def _plain(value: Any) -> Any:
    """NumPy scalars and containers to plain Python (for JSON)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# The bookkeeping, written once -------------------------------------------------------------------
class EpisodeBook:
    """Per-car bookkeeping of ``n`` episodes that start together and end one by one.

    Feed it every step's ``info`` with :meth:`update`; a car's episode ends when it terminates
    (off track), truncates, or stalls, after which its steps are ignored. :meth:`records` turns
    the books into :class:`EpisodeRecord`\\ s. Per step only what decides the end of an episode
    is computed (distance, stall, termination); the rest is kept and reduced at the end.

    Arguments: ``s0`` start arc lengths (m, (n,)), ``track_length`` (m, scalar or (n,)), ``laps``
    asked for (for ``completion``), ``control_dt`` (s), ``stall_time`` (s; None or 0: no stall
    check). The distance is unwrapped from successive arc lengths, as the environment does.
    """

    def __init__(self, s0: np.ndarray, track_length: float | np.ndarray, laps: int, control_dt: float,
                 stall_time: float | None = STALL_TIME) -> None:
        s0 = np.asarray(s0, dtype=float).reshape(-1)
        self.n = int(s0.size)
        if self.n < 1:
            raise ValueError("EpisodeBook needs at least one car (s0 is empty)")
        self.length = np.broadcast_to(np.asarray(track_length, dtype=float), (self.n,)).copy()
        if not np.all(self.length > 0):
            raise ValueError(f"track_length must be > 0 m, got {track_length!r}")
        if int(laps) < 1:
            raise ValueError(f"laps must be >= 1, got {laps!r}")
        if stall_time is not None and stall_time < 0:
            raise ValueError(f"stall_time must be >= 0 s or None (no stall check), got {stall_time!r}")
        self.laps = int(laps)
        self.control_dt = float(control_dt)
        self._unmeasured = math.nan if self.n == 1 else np.full(self.n, math.nan)  # info without edge_margin
        self.alive = np.ones(self.n, dtype=bool)
        """Cars whose episode is still running."""
        self.off_track = np.zeros(self.n, dtype=bool)
        self.stalled = np.zeros(self.n, dtype=bool)
        self.distance = np.zeros(self.n)
        """Distance driven along the centre line so far, m."""
        self._half = 0.5 * self.length
        self._s = s0.copy()
        self._stall = StallWatch.for_time(self.n, stall_time, control_dt) if stall_time else None
        self._steps: list[tuple[Any, ...]] = []  # per step: (live, cte, speed, lap, last lap time, time, edge margin)

    def update(self, info: Mapping[str, Any], terminated: Any, truncated: Any) -> np.ndarray:
        """Book one step for the cars still driving; return the mask of cars still driving after it.

        ``info`` holds ``s``, ``cte`` (m), ``speed`` (m/s), ``lap`` (completed laps), ``time`` (s)
        and the last lap's time ``last_lap_time`` (s, batched sim) or the list ``lap_times``
        (single env): (n,) arrays, or scalars for a batch of one. A lap lasts far longer than a
        step, so at most one lap completes per step.
        """
        live = self.alive
        s = np.asarray(info["s"], dtype=float)
        ds = (s - self._s + self._half) % self.length - self._half
        self._s = s
        self.distance = self.distance + ds * live  # + 0 for the cars whose episode has ended
        if "last_lap_time" in info:
            last = info["last_lap_time"]
        else:  # the single env's info: the list of lap times so far
            last = info["lap_times"][-1] if info["lap_times"] else math.nan
        self._steps.append((live, info["cte"], info["speed"], info["lap"], last, info["time"],
                            info.get("edge_margin", self._unmeasured)))
        terminated, truncated = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
        self.off_track = self.off_track | (live & terminated)
        if self._stall is not None:
            self.stalled = self.stalled | (live & self._stall.update(self.distance))
        self.alive = live & ~(terminated | truncated | self.stalled)
        return self.alive

    def records(self, tracks: Sequence[str], wall_time: float,
                solver: tuple[dict[str, float | None] | None, int, dict[str, Any] | None] = (None, 0, None),
                ) -> list[EpisodeRecord]:
        """One :class:`EpisodeRecord` per car; ``tracks`` labels them, ``solver`` is
        :func:`solve_summary`'s triple (shared by the batch)."""
        if len(tracks) != self.n:
            raise ValueError(f"records needs one track label per car ({self.n}), got {len(tracks)}")
        solve_ms, failures, raw = solver
        k, n = len(self._steps), self.n
        cols = list(zip(*self._steps)) if k else [()] * 7
        live, cte, speed, lap, last, now, margin = (np.array(c, dtype=t).reshape(k, n) for c, t in
                                                    zip(cols, (bool, float, float, np.int64, float, float, float)))
        out: list[EpisodeRecord] = []
        for i in range(n):
            rows = live[:, i]
            c, v = np.abs(cte[rows, i]), speed[rows, i]
            if c.size == 0:
                c, v = np.full(1, math.nan), np.full(1, math.nan)
            laps_done = np.concatenate(([0], lap[rows, i]))
            laps = [float(t) for t in last[rows, i][np.diff(laps_done) > 0]]
            m = margin[rows, i]
            measured = m.size > 0 and bool(np.all(np.isfinite(m)))
            out.append(EpisodeRecord(
                track=str(tracks[i]),
                laps_completed=int(laps_done[-1]),
                lap_times=laps,
                best_lap_time=min(laps) if laps else None,
                mean_speed=float(np.mean(v)),
                mean_abs_cte=float(np.mean(c)),
                rms_cte=float(np.sqrt(np.mean(c**2))),
                max_abs_cte=float(np.max(c)),
                off_track=bool(self.off_track[i]),
                track_limit_time=float(np.count_nonzero(m < 0.0) * self.control_dt) if measured else None,
                min_edge_margin=float(np.min(m)) if measured else None,
                stalled=bool(self.stalled[i]),
                completion=float(min(max(self.distance[i] / (self.laps * self.length[i]), 0.0), 1.0)),
                distance=float(self.distance[i]),
                sim_time=float(now[rows, i][-1]) if rows.any() else 0.0,
                steps=int(np.count_nonzero(rows)),
                wall_time=float(wall_time),
                solve_ms=solve_ms,
                failures=int(failures),
                solver=raw,
                added_delay=None,
            ))
        return out


# The loop, written once ---------------------------------------------------------------------------
def drive(
    policy: Callable[[Any, bool], Any],
    step: Callable[[np.ndarray], tuple[Any, Any, Any, Mapping[str, Any]]],
    obs: Any,
    book: EpisodeBook,
    *,
    max_steps: int | None = None,
    after_step: Callable[[Any, Mapping[str, Any]], None] | None = None,
) -> float:
    """Step a batch until every car's episode has ended; return the wall time of the loop, s.

    ``policy(obs, first)`` gives the actions (``book.n`` x 2, or (2,) for one car; anything else
    raises), ``first`` true on the episode's first step; cars whose episode has ended get the
    neutral action (0, 0). ``step(actions (n, 2))`` returns ``(obs, terminated, truncated, info)``;
    ``book.update`` books it, then ``after_step(obs, info)`` runs. At most ``max_steps`` steps.
    """
    t0 = time.perf_counter()
    first = True
    for _ in itertools.count() if max_steps is None else range(max_steps):
        actions = np.asarray(policy(obs, first), dtype=float)
        if actions.size != 2 * book.n:
            raise ValueError(f"the policy returned actions of shape {actions.shape} for {book.n} car(s); "
                             f"expected ({book.n}, 2)")
        first = False
        obs, terminated, truncated, info = step(np.where(book.alive[:, None], actions.reshape(book.n, 2), 0.0))
        book.update(info, terminated, truncated)
        if after_step is not None:
            after_step(obs, info)
        if not book.alive.any():
            break
    return time.perf_counter() - t0


# The single env: a batch of one ------------------------------------------------------------------
def run_episode(
    agent: Any,
    env: Any,
    *,
    seed: int = 0,
    options: dict[str, Any] | None = None,
    on_step: Callable[[Any, Any, dict, dict], None] | None = None,
    stall_time: float | None = STALL_TIME,
    realtime: bool | None = None,
) -> tuple[EpisodeRecord, dict[str, np.ndarray]]:
    """Drive ``agent`` on ``env`` for one episode; return ``(record, trace)``.

    ``realtime`` (None: as the env's scenario says, ``env.unwrapped.scenario.realtime``) measures
    the wall-clock time of each ``agent.predict`` and adds it to that command's delay
    (``env.unwrapped.add_compute_time``, rounded up to physics steps); the record's
    ``added_delay`` says what it cost.

    ``agent.reset()`` and ``agent.reset_stats()`` when it has them, then
    ``env.reset(seed=seed, options=options or start_options(seed))``, then ``agent.predict``
    (``episode_start`` true on the first step) until the episode terminates, truncates or stalls
    (see :class:`EpisodeBook`; ``stall_time`` s, None for no stall check), or the agent can no
    longer act (:func:`stop_reason`). ``on_step(env, agent,
    obs, info)`` is called after every step (rendering, overlays). The trace has
    :data:`TRACE_FIELDS`, one row per step plus the state at reset.
    """
    base = env.unwrapped
    scenario = getattr(base, "scenario", None)
    if realtime is None:
        realtime = bool(scenario is not None and scenario.realtime)
    if realtime and not (scenario is not None and scenario.realtime):
        raise ValueError("run_episode(realtime=True) needs an env built with a realtime scenario "
                         "(gymnasium.make(..., scenario='realtime'))")
    compute: list[float] = []  # s per step, realtime mode
    added: list[float] = []  # s per step, info["added_delay"]
    if hasattr(agent, "reset"):
        agent.reset()
    if hasattr(agent, "reset_stats"):
        agent.reset_stats()
    obs, info = env.reset(seed=seed, options=options if options is not None else start_options(seed))
    book = EpisodeBook(np.array([float(info["s"])]), float(base.track.length), int(base.laps),
                       float(base.task.control_dt), stall_time)
    rows: list[tuple[float, ...]] = []

    def record_row(o: dict, inf: Mapping[str, Any]) -> None:
        pose = np.asarray(o["pose"], dtype=float).ravel()
        rows.append((float(inf["time"]), float(inf["s"]), float(book.distance[0]), float(inf["cte"]),
                     float(inf["speed"]), pose[0], pose[1], pose[2], float(np.asarray(o["steering"]).ravel()[0]),
                     float(np.asarray(o["throttle"]).ravel()[0])))

    def policy(o: Any, first: bool) -> np.ndarray:
        t0 = time.perf_counter()
        action, _ = agent.predict(o, state=None, episode_start=np.array([first]), deterministic=True)
        if realtime:
            spent = time.perf_counter() - t0
            compute.append(spent)
            base.add_compute_time(spent)
        return np.asarray(action)

    def step(actions: np.ndarray) -> tuple[Any, bool, bool, dict]:
        o, _, terminated, truncated, inf = env.step(np.asarray(actions[0], dtype=np.float32))
        return o, terminated, truncated or stop_reason(agent) is not None, inf

    def after_step(o: Any, inf: Mapping[str, Any]) -> None:
        added.append(float(inf.get("added_delay", 0.0)))
        record_row(o, inf)
        if on_step is not None:
            on_step(env, agent, o, inf)

    record_row(obs, info)
    wall = drive(policy, step, obs, book, after_step=after_step)
    name = base.track.name
    (record,) = book.records([name], wall, solve_summary(agent))
    if scenario is not None and scenario.variable_delay and added:
        record["added_delay"] = _added_delay_summary(added, compute, base.physics_dt)
    trace = {field: np.asarray(col, dtype=float) for field, col in zip(TRACE_FIELDS, zip(*rows))}
    return record, trace


def _added_delay_summary(added: Sequence[float], compute: Sequence[float], physics_dt: float) -> dict[str, float]:
    """The record's ``added_delay``: extra delays (s) and compute times (s) per step, in ms."""
    out = {"mean_ms": 1e3 * float(np.mean(added)), "max_ms": 1e3 * float(np.max(added))}
    if compute:
        from mpc_gym.delay import compute_steps

        out.update(compute_mean_ms=1e3 * float(np.mean(compute)), compute_max_ms=1e3 * float(np.max(compute)),
                   compute_mean_steps=float(np.mean([compute_steps(t, physics_dt) for t in compute])))
    return out


# The batched simulation ----------------------------------------------------------------------------
def run_batch(
    act: Callable[[dict[str, np.ndarray]], np.ndarray],
    sim: Any,
    *,
    reset: Callable[[], None] | None = None,
    labels: Sequence[str] | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    stall_time: float | None = STALL_TIME,
) -> list[EpisodeRecord]:
    """Reset every car of ``sim`` (a :class:`mpc_gym.vector.BatchedTrackSim`) and drive them with
    ``act`` (batched observation dict -> actions (n, 2)) until each episode has ended.

    ``reset()`` clears the policy's memory first (e.g. ``PPOAgent.reset``); ``options`` go to
    ``sim.reset``; ``labels`` name the cars' tracks (default: the tracks' names). Without
    ``max_steps``, the longest time limit of the batch bounds the loop.
    """
    if reset is not None:
        reset()
    obs = sim.reset(options=options)
    n = sim.num_envs
    if labels is None:
        labels = [sim.tracks[k].name for k in sim.track_index]
    book = EpisodeBook(sim.s.copy(), sim.track_length, sim.laps, sim.task.control_dt, stall_time)
    if max_steps is None:
        max_steps = int(math.ceil(float(np.max(sim.max_time)) / sim.task.control_dt)) + 1

    parked = np.zeros(n, dtype=bool)

    def step(actions: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray, dict]:
        # A car whose episode has ended would coast on across the map, costing a global projection
        # every step: park it at rest on its start line (the book no longer reads it).
        ended = ~book.alive & ~parked
        if ended.any():
            sim.reset(ended)
            parked[ended] = True
        o, _, terminated, truncated, info = sim.step(actions)
        return o, terminated, truncated, info

    wall = drive(lambda o, first: act(o), step, obs, book, max_steps=max_steps)
    if len(labels) != n:
        raise ValueError(f"labels must name {n} cars, got {len(labels)}")
    return book.records(list(labels), wall)


def evaluate_batched(
    act: Callable[[dict[str, np.ndarray]], np.ndarray],
    reset: Callable[[], None],
    tracks: Sequence[Any],
    *,
    plant: str = "dynamic",
    delay: float | Sequence[float] = DEFAULT_DELAY,
    laps: int = 3,
    max_steps: int | None = None,
    reward_weights: Any = None,
    stall_time: float | None = STALL_TIME,
    scenario: str | None = None,
    seed: int = 0,
) -> list[EpisodeRecord]:
    """Drive one car per track from the start line at rest until ``laps`` laps, off track, a stall
    or the time limit, all at once on the batched simulation (the single env's physics).

    ``act`` maps a batched observation dict to actions (n, 2) (e.g. ``PPOAgent.act_batch``),
    ``reset`` clears its history; ``delay`` (s) is one value or one per track. ``scenario``: every
    car under this named robustness scenario (`mpc_gym.randomization.Randomization.from_scenario`;
    None: nominal; not ``realtime``), its noise and jitter drawn from ``seed``. Returns one
    :class:`EpisodeRecord` per track, ``track`` the spec as given (``str(tracks[i])``).
    """
    from mpc_gym.randomization import Randomization
    from mpc_gym.vector import BatchedTrackSim

    tracks = list(tracks)
    if not tracks:
        raise ValueError("evaluate_batched needs at least one track")
    # The widths too: the single env's whole observation, whatever features the driver reads.
    sim = BatchedTrackSim(len(tracks), tracks, plant=plant, delay=delay, laps=laps, randomize_start=False,
                          resample_tracks=False, reward_weights=reward_weights, observe_widths=True, seed=seed,
                          randomization=None if scenario is None else Randomization.from_scenario(scenario))
    return run_batch(act, sim, reset=reset, labels=[str(t) for t in tracks], max_steps=max_steps,
                     stall_time=stall_time)
