"""What the benchmark runs: runs, suites, the default and quick suites, track labels.

A :class:`RunSpec` is one episode: (agent, track, plant, delay, seed, laps). A :class:`Suite` is
the grid the command line asks for (agents x tracks x delays x seeds on one plant), plus an
optional delay sweep on one track. Everything here is pure data: no environment is built.
Units: seconds (delays), laps as counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mpc_gym.track_library import track_name

__all__ = [
    "RunSpec",
    "Suite",
    "track_label",
    "default_suite",
    "quick_suite",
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

    @property
    def label(self) -> str:
        """The track's name in results (see :func:`track_label`)."""
        return track_label(self.track)

    @property
    def run_id(self) -> str:
        """A file-name-safe unique id of the run."""
        safe = self.label.replace(":", "-").replace("/", "-")
        return f"{self.agent}__{safe}__{self.plant}__d{int(round(self.delay * 1000)):03d}ms__s{self.seed}__{self.kind}"


@dataclass(frozen=True)
class Suite:
    """A benchmark: the grid of main runs and an optional delay sweep."""

    agents: tuple[str, ...]
    tracks: tuple[str, ...]
    plant: str = "dynamic"
    delays: tuple[float, ...] = (0.1,)
    laps: int = 3
    seeds: int = 1
    sweep: bool = False
    """Add the delay sweep (:data:`SWEEP_DELAYS` for :data:`SWEEP_AGENTS` on ``sweep_track``)."""
    sweep_track: str = "lakeside"
    sweep_laps: int = 2
    sweep_agents: tuple[str, ...] = SWEEP_AGENTS
    sweep_delays: tuple[float, ...] = SWEEP_DELAYS
    highway_check: bool = True
    """Run the external check on highway-env's racetrack-v0."""
    highway_seconds: float = 60.0
    """Simulated time of the external check, s."""
    gif: bool = False
    """Render a GIF of one MPC lap."""
    name: str = "custom"
    notes: tuple[str, ...] = field(default_factory=tuple)
    """Remarks for the report (e.g. optional tracks that were skipped)."""

    def __post_init__(self) -> None:
        if self.plant not in ("dynamic", "kinematic"):
            raise ValueError(f"plant must be 'dynamic' or 'kinematic', got {self.plant!r}")
        if not self.agents:
            raise ValueError("at least one agent is needed")
        if not self.tracks:
            raise ValueError("at least one track is needed")
        if self.laps < 1 or self.seeds < 1 or self.sweep_laps < 1:
            raise ValueError("laps, seeds and sweep_laps must be >= 1")
        for d in (*self.delays, *self.sweep_delays):
            if d < 0:
                raise ValueError(f"delays must be >= 0 s, got {d}")

    def runs(self) -> list[RunSpec]:
        """Every run of the suite: the main grid, then the delay sweep."""
        out = [RunSpec(a, t, self.plant, float(d), s, self.laps, "main")
               for d in self.delays for t in self.tracks for a in self.agents for s in range(self.seeds)]
        if self.sweep:
            out += [RunSpec(a, self.sweep_track, self.plant, float(d), s, self.sweep_laps, "sweep")
                    for a in self.sweep_agents for d in self.sweep_delays for s in range(self.seeds)]
        return out


ALL_AGENTS = ("mpc", "mpc_udacity", "mpc_nocomp", "ppo", "ppo_bc", "pure_pursuit")


def default_suite(agents: tuple[str, ...] = ALL_AGENTS) -> Suite:
    """The default: every agent, 3 laps, dynamic plant, 100 ms and 200 ms, on lakeside, technical,
    sweeper, oval and the shipped real circuits of :data:`REAL_TRACKS`, with the delay sweep on
    lakeside (2 laps per point), the highway-env check and the MPC GIF."""
    return Suite(agents=tuple(agents), tracks=("lakeside", "technical", "sweeper", "oval", *REAL_TRACKS),
                 delays=(0.1, 0.2), sweep=True, gif=True, name="default")


def quick_suite(agents: tuple[str, ...] = ALL_AGENTS) -> Suite:
    """A smoke run under a minute: every agent, one lap of "circle", no sweep, a short check."""
    return Suite(agents=tuple(agents), tracks=("circle",), laps=1, sweep=False,
                 highway_seconds=8.0, gif=False, name="quick")
