"""What the benchmark runs: runs, suites, the default and quick suites, track labels.

A :class:`RunSpec` is one episode: (agent, track, plant, delay, seed, laps). A :class:`Suite` is
the grid the command line asks for (agents x tracks x delays x seeds on one plant), plus an
optional delay sweep on one track. Everything here is pure data: no environment is built.
Units: seconds (delays), laps as counts.
"""

from __future__ import annotations

import os
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from agents.registry import agent_names
from mpc_gym.delay import PHYSICS_DT, delay_steps
from mpc_gym.scenarios import ROBUSTNESS_SCENARIOS, SCENARIOS
from mpc_gym.track_library import track_name

__all__ = [
    "RunSpec",
    "Suite",
    "SuiteError",
    "check_tracks",
    "track_label",
    "comma_names",
    "default_suite",
    "quick_suite",
    "robustness_suite",
    "SWEEP_AGENTS",
    "SWEEP_DELAYS",
    "REAL_TRACKS",
]

REAL_TRACKS = ("lake", "Spielberg", "BrandsHatch")
"""Real circuits of the default suite, shipped in the package (:func:`mpc_gym.list_tracks`): the
Udacity lake-track waypoints and two TUM circuits. In results they are labelled by their file
stems: ``lake_track_waypoints``, ``Spielberg``, ``BrandsHatch``."""

SWEEP_AGENTS = ("mpc", "mpc_nocomp", "ppo", "ppo_bc")
"""Agents of the delay sweep: MPC with and without latency compensation, and PPO."""

SWEEP_DELAYS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
"""Delays of the sweep, s (multiples of the 0.01 s physics step)."""


class SuiteError(ValueError):
    """An option of the benchmark is invalid (raised before any run starts; the CLI exits 2)."""


def _is_csv(spec: str) -> bool:
    return spec.lower().endswith(".csv") or Path(spec).is_file()


def _track_key(spec: str) -> str:
    """What makes two track specs the same track: a CSV's real path, otherwise its name (any case)."""
    return os.path.realpath(spec) if _is_csv(spec) else track_name(spec).lower()


def comma_names(text: str) -> tuple[str, ...]:
    """The names of a comma-separated command-line list (``"lake, Spielberg,"`` -> ``("lake", "Spielberg")``)."""
    return tuple(v.strip() for v in text.split(",") if v.strip())


def track_labels(specs: tuple[str, ...]) -> dict[str, str]:
    """The name of each track spec in results, distinct across ``specs``.

    A track's name is :func:`track_label`; CSV files whose names collide (``a/loop.csv`` and
    ``b/loop.csv``, or a ``circle.csv`` beside the built-in ``circle``) are told apart by as many
    parent folders as needed: ``"a/loop"`` and ``"b/loop"``.
    """
    labels = {spec: track_label(spec) for spec in specs}
    groups: dict[str, list[str]] = defaultdict(list)
    for spec, label in labels.items():
        groups[label].append(spec)
    for label, same in groups.items():
        csvs = [s for s in same if _is_csv(s)]
        if len(same) < 2 or not csvs:
            continue
        taken = {label} if len(csvs) < len(same) else set()  # a built-in keeps the plain name
        parts = {s: Path(os.path.realpath(s)).with_suffix("").parts for s in csvs}
        for depth in range(2, max(len(p) for p in parts.values()) + 1):
            named = {s: "/".join(p[-depth:]) for s, p in parts.items()}
            if len(set(named.values())) == len(csvs) and not taken & set(named.values()):
                break
        labels.update(named)
    return labels


def track_label(spec: str) -> str:
    """The name a track goes by in results: the name of the track the spec builds.

    A built-in's name, a shipped circuit's or a CSV path's file stem (``"lake"`` is
    ``"lake_track_waypoints"``), otherwise the spec itself (``"random:7"``); see
    :func:`mpc_gym.track_library.track_name`.
    """
    return track_name(spec)


@dataclass(frozen=True)
class RunSpec:
    """One episode of the benchmark."""

    agent: str
    """Registered agent name (see :mod:`agents.registry`)."""
    track: str
    """Track spec for the environment: a name of :func:`mpc_gym.list_tracks`, "random:<seed>" or a CSV path."""
    plant: str = "dynamic"
    """"dynamic" or "kinematic"."""
    delay: float = 0.1
    """Actuation delay, s."""
    seed: int = 0
    """Seed of the environment and of the start perturbation."""
    laps: int = 3
    """Laps to drive (the episode is truncated after them)."""
    kind: str = "main"
    """"main" (the table grid) or "sweep" (the delay sweep)."""
    name: str | None = None
    """The track's name in results when the suite had to tell two tracks apart (see :func:`track_labels`)."""
    scenario: str = "nominal"
    """The robustness scenario, a name of :data:`mpc_gym.scenarios.SCENARIOS`."""

    @property
    def label(self) -> str:
        """The track's name in results: ``name`` if set, else :func:`track_label` of the spec."""
        return self.name or track_label(self.track)

    @property
    def run_id(self) -> str:
        """A file-name-safe unique id of the run."""
        safe = self.label.replace(":", "-").replace("/", "-")
        agent = re.sub(r"[^A-Za-z0-9_.-]+", "-", self.agent)  # external=ws://host:port names too
        scenario = "" if self.scenario == "nominal" else f"__{self.scenario}"  # nominal ids as before: --resume
        return (f"{agent}__{safe}__{self.plant}__d{int(round(self.delay * 1000)):03d}ms__s{self.seed}__{self.kind}"
                f"{scenario}")


@dataclass(frozen=True)
class Suite:
    """A benchmark: the grid of main runs and an optional delay sweep."""

    agents: tuple[str, ...]
    tracks: tuple[str, ...]
    plant: str = "dynamic"
    plants: tuple[str, ...] = ()
    """Plants of the main grid when there are several (a sweep file's ``plants``); empty: ``plant``
    alone. The delay sweep runs on ``plant``."""
    delays: tuple[float, ...] = (0.1,)
    laps: int = 3
    seeds: int = 1
    sweep: bool = False
    """Add the delay sweep (:data:`SWEEP_DELAYS` for :data:`SWEEP_AGENTS` on ``sweep_track``)."""
    sweep_track: str = "lakeside"
    sweep_laps: int = 2
    sweep_agents: tuple[str, ...] = SWEEP_AGENTS
    sweep_delays: tuple[float, ...] = SWEEP_DELAYS
    highway_check: bool = False
    """Run the external check on highway-env's racetrack-v0 (on in the default suite)."""
    highway_seconds: float = 60.0
    """Simulated time of the external check, s."""
    gif: bool = False
    """Render a GIF of one lap of the MPC (else the first agent) on the first track of the suite."""
    scenarios: tuple[str, ...] = ("nominal",)
    """Robustness scenarios of the main grid (:data:`mpc_gym.scenarios.SCENARIOS`); the sweep is nominal."""
    name: str = "custom"
    """How the suite was asked for: "default", "quick", "robustness", or "custom: <the options given>"."""
    notes: tuple[str, ...] = field(default_factory=tuple)
    """Remarks for the report (e.g. optional tracks that were skipped)."""

    def __post_init__(self) -> None:
        """Check everything that needs no file: a :class:`SuiteError` (a ``ValueError``) names the problem."""
        for plant in (self.plant, *self.plants):
            if plant not in ("dynamic", "kinematic"):
                raise SuiteError(f"plant must be 'dynamic' or 'kinematic', got {plant!r}")
        _no_duplicates("plant", self.plants, str)
        for what, values in (("agent", self.agents), ("track", self.tracks), ("delay", self.delays),
                             ("scenario", self.scenarios)):
            if not values:
                raise SuiteError(f"at least one {what} is needed")
        if self.laps < 1 or self.seeds < 1 or self.sweep_laps < 1:
            raise SuiteError("laps, seeds and sweep_laps must be >= 1")
        for d in (*self.delays, *self.sweep_delays):
            try:
                delay_steps(d, PHYSICS_DT)
            except ValueError as exc:
                raise SuiteError(str(exc)) from None
        unknown = [s for s in self.scenarios if s not in SCENARIOS]
        if unknown:
            raise SuiteError(f"unknown scenario(s) {', '.join(map(str, unknown))}; choose from {', '.join(SCENARIOS)}")
        _no_duplicates("scenario", self.scenarios, str)
        _no_duplicates("agent", self.agents, str)
        _no_duplicates("track", self.tracks, _track_key)
        _no_duplicates("delay", self.delays, lambda d: delay_steps(d, PHYSICS_DT))
        if self.sweep:
            _no_duplicates("sweep agent", self.sweep_agents, str)
            _no_duplicates("sweep delay", self.sweep_delays, lambda d: delay_steps(d, PHYSICS_DT))
        ids = [r.run_id for r in self.runs()]
        if len(set(ids)) != len(ids):  # the checks above should make this impossible
            raise SuiteError(f"two runs share the id {next(i for i in ids if ids.count(i) > 1)!r}")

    @property
    def all_tracks(self) -> tuple[str, ...]:
        """The track specs the suite drives: its tracks, then the sweep track if it is a new one."""
        extra = (self.sweep_track,) if self.sweep and _track_key(self.sweep_track) not in {
            _track_key(t) for t in self.tracks} else ()
        return (*self.tracks, *extra)

    def runs(self) -> list[RunSpec]:
        """Every run of the suite: the main grid, then the delay sweep."""
        labels = track_labels(self.all_tracks)
        keys = {_track_key(t): t for t in self.all_tracks}
        sweep_track = keys.get(_track_key(self.sweep_track), self.sweep_track)

        def name(track: str) -> str | None:
            return labels[track] if labels[track] != track_label(track) else None

        out = [RunSpec(a, t, p, float(d), s, self.laps, "main", name(t), scenario=sc)
               for sc in self.scenarios for p in (self.plants or (self.plant,)) for d in self.delays
               for t in self.tracks for a in self.agents for s in range(self.seeds)]
        if self.sweep:
            out += [RunSpec(a, sweep_track, self.plant, float(d), s, self.sweep_laps, "sweep", name(sweep_track))
                    for a in self.sweep_agents for d in self.sweep_delays for s in range(self.seeds)]
        return out


def _no_duplicates(what: str, values: tuple, key) -> None:
    """SuiteError if two of ``values`` are the same by ``key``."""
    seen: dict = {}
    for v in values:
        k = key(v)
        if k in seen:
            same = f"{v!r}" if seen[k] == v else f"{seen[k]!r} and {v!r}"
            raise SuiteError(f"duplicate {what} {same}: give each once")
        seen[k] = v


def check_tracks(suite: Suite) -> None:
    """Build every track of ``suite`` once (a few ms each, the sweep track too): a :class:`SuiteError`
    for an unknown name, a missing or unreadable CSV, before any run starts."""
    from mpc_gym.track_library import make_track

    for spec in dict.fromkeys((*suite.all_tracks, suite.sweep_track)):  # the sweep track even when unused
        if _is_csv(spec) and not Path(spec).is_file():
            raise SuiteError(f"track CSV {spec!r} not found (relative to {os.getcwd()})")
        try:
            make_track(spec)
        except Exception as exc:  # noqa: BLE001 - any failure to read a track is the user's option
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise SuiteError(f"track {spec!r}: {first}" if repr(spec) not in first else first) from None


ALL_AGENTS: tuple[str, ...] = tuple(agent_names())
"""Every agent the benchmark knows (:func:`agents.registry.agent_names`, in benchmark order)."""


def default_suite(agents: tuple[str, ...] = ALL_AGENTS) -> Suite:
    """The default: every agent, 3 laps, dynamic plant, 100 ms and 200 ms, on lakeside, technical,
    sweeper, oval and the shipped real circuits of :data:`REAL_TRACKS`, with the delay sweep on
    lakeside (2 laps per point), the highway-env check and the GIF of an MPC lap of lakeside.

    The sweep, the check and the GIF belong to this suite: a suite of other tracks (``--tracks``)
    or the quick one runs them only when asked (``--sweep-delay``, ``--highway``, ``--gif``)."""
    return Suite(agents=tuple(agents), tracks=("lakeside", "technical", "sweeper", "oval", *REAL_TRACKS),
                 delays=(0.1, 0.2), sweep=True, highway_check=True, gif=True, name="default")


def quick_suite(agents: tuple[str, ...] = ALL_AGENTS) -> Suite:
    """A smoke run under a minute: every agent, one lap of "circle" at 0.1 s; no sweep, no
    highway-env check (8 s of it with ``--highway``), no GIF."""
    return Suite(agents=tuple(agents), tracks=("circle",), laps=1, sweep=False, highway_check=False,
                 highway_seconds=8.0, gif=False, name="quick")


def robustness_suite(agents: tuple[str, ...] = ALL_AGENTS) -> Suite:
    """The robustness suite: every agent, 2 laps at 0.1 s on the real circuits of :data:`REAL_TRACKS`
    in every scenario of :data:`mpc_gym.scenarios.ROBUSTNESS_SCENARIOS`; no sweep, check or GIF."""
    return Suite(agents=tuple(agents), tracks=REAL_TRACKS, laps=2, scenarios=ROBUSTNESS_SCENARIOS, sweep=False,
                 highway_check=False, gif=False, name="robustness")
