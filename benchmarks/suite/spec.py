"""What the benchmark runs: runs, suites, the default and quick suites, track labels.

A :class:`RunSpec` is one episode: (agent, track, plant, delay, seed, laps). A :class:`Suite` is
the grid the command line asks for (agents x tracks x delays x seeds on one plant), plus an
optional delay sweep on one track. Everything here is pure data: no environment is built.
Units: seconds (delays), laps as counts.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "RunSpec",
    "Suite",
    "track_label",
    "optional_tracks",
    "default_suite",
    "quick_suite",
    "SWEEP_AGENTS",
    "SWEEP_DELAYS",
    "SHARED_TRACKS",
]

SHARED_TRACKS = Path(os.environ.get("MPC_GYM_SHARED_TRACKS", Path(__file__).resolve().parents[3] / "shared" / "tracks"))
"""Folder of real tracks used when present (lake-track waypoints, TUM racetrack database)."""

SWEEP_AGENTS = ("mpc", "mpc_nocomp", "ppo")
"""Agents of the delay sweep: MPC with and without latency compensation, and PPO."""

SWEEP_DELAYS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
"""Delays of the sweep, s (multiples of the 0.01 s physics step)."""


def track_label(spec: str) -> str:
    """The name a track goes by in results: a CSV path's file stem, otherwise the spec itself."""
    text = str(spec)
    if text.lower().endswith(".csv"):
        return Path(text).stem
    return text


@dataclass(frozen=True)
class RunSpec:
    """One episode of the benchmark."""

    agent: str
    """Registered agent name (see :mod:`agents.registry`)."""
    track: str
    """Track spec for the environment: built-in name, "random:<seed>" or CSV path."""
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
        """The track's name in results (CSV stem or built-in name)."""
        return track_label(self.track)

    @property
    def run_id(self) -> str:
        """A file-name-safe unique id of the run."""
        safe = self.label.replace(":", "-").replace("/", "-")
        return f"{self.agent}__{safe}__{self.plant}__d{int(round(self.delay * 1000)):03d}ms__s{self.seed}__{self.kind}"


def optional_tracks(root: Path = SHARED_TRACKS) -> list[str]:
    """The real tracks of the default suite that exist on this machine (CSV paths).

    The lake-track waypoints and two real circuits of the TUM racetrack database (Spielberg,
    Brands Hatch) when their files exist; an empty list otherwise. The project never needs them.
    """
    wanted = [root / "udacity" / "lake_track_waypoints.csv",
              root / "tumftm" / "Spielberg.csv",
              root / "tumftm" / "BrandsHatch.csv"]
    return [str(p) for p in wanted if p.is_file()]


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


ALL_AGENTS = ("mpc", "mpc_udacity", "mpc_nocomp", "ppo", "pure_pursuit")


def default_suite(agents: tuple[str, ...] = ALL_AGENTS) -> Suite:
    """The default: every agent, 3 laps, dynamic plant, 100 ms and 200 ms, on lakeside, technical,
    sweeper, oval and the real tracks of :func:`optional_tracks` when present, with the delay
    sweep on lakeside (2 laps per point), the highway-env check and the MPC GIF."""
    real = optional_tracks()
    notes = () if real else (f"optional real tracks not found under {SHARED_TRACKS}; skipped",)
    return Suite(agents=tuple(agents), tracks=("lakeside", "technical", "sweeper", "oval", *real),
                 delays=(0.1, 0.2), sweep=True, gif=True, name="default", notes=notes)


def quick_suite(agents: tuple[str, ...] = ALL_AGENTS) -> Suite:
    """A smoke run under a minute: every agent, one lap of "circle", no sweep, a short check."""
    return Suite(agents=tuple(agents), tracks=("circle",), laps=1, sweep=False,
                 highway_seconds=8.0, gif=False, name="quick")
