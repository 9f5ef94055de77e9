"""Robustness scenarios: named, frozen ways in which the plant differs from what the agent is told.

The nominal comparison assumes the agent knows the delay and the car exactly, sees perfectly
and thinks for free. A :class:`Scenario` breaks one of those assumptions; `TrackFollowEnv`
takes it as ``scenario=`` (a name of :data:`SCENARIOS` or a `Scenario`). The agent keeps being
built from ``env.unwrapped.task`` (`mpc_gym.task.TaskSpec`), which always describes the
*nominal* task: the delay it is told and the nominal car. What the scenario changes is the
plant, the observation or the clock:

============  ==================================================================================
name          what changes (units)
============  ==================================================================================
nominal       nothing
jitter        every command's delay is the nominal one plus an extra drawn per command,
              uniformly from {0, 1, ..., 4} physics steps (0-40 ms, mean 20 ms); commands never
              overtake each other (`mpc_gym.delay.VariableDelayLine`)
mismatch      the plant's delay is 50 ms longer than the delay the agent is told (both channels)
wet           the plant's tyre-road friction ``mu`` is 0.7 instead of 1.0 (agents keep mu = 1)
puddle        a patch of ``mu`` = 0.5 over 10 % of the lap (from 45 % to 55 % of the track
              length), dry elsewhere
heavy         the plant's mass and yaw inertia are 20 % higher (agents keep the nominal car)
noise         Gaussian sensor noise on the observation: x and y 0.1 m each, heading 0.01 rad,
              speed 0.1 m/s, each waypoint coordinate 0.05 m (std, independent per step)
realtime      an evaluation mode: each step's measured agent compute time (wall clock, rounded
              UP to physics steps) is added to that command's delay
              (`agents.evaluation.run_episode(..., realtime=True)`, `TrackFollowEnv.add_compute_time`)
============  ==================================================================================

Randomness (jitter draws, noise) comes from the environment's ``np_random``, so a scenario run
is reproducible from ``reset(seed=...)``. The metrics in ``info`` (``s``, ``cte``, ``speed``) are
the truth, never the noisy observation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from .checks import finite_number
from .delay import PHYSICS_DT, delay_steps
from .vehicle import VehicleParams

__all__ = ["SensorNoise", "GripPatch", "Scenario", "SCENARIOS", "ROBUSTNESS_SCENARIOS", "get_scenario",
           "scenario_names"]


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of zero-mean Gaussian noise added to the observation (0: none)."""

    position: float = 0.0
    """On ``pose`` x and y, each, m."""
    heading: float = 0.0
    """On ``pose`` psi, rad (the result wrapped to [-pi, pi))."""
    speed: float = 0.0
    """On ``speed``, m/s (the result clipped to the observation's bounds, so near 0 m/s the
    spread is smaller)."""
    waypoints: float = 0.0
    """On each coordinate of each waypoint, m."""

    def __post_init__(self) -> None:
        for name in ("position", "heading", "speed", "waypoints"):
            finite_number(getattr(self, name), f"SensorNoise.{name}", non_negative=True)

    @property
    def active(self) -> bool:
        """True when any standard deviation is above zero."""
        return max(self.position, self.heading, self.speed, self.waypoints) > 0.0


@dataclass(frozen=True)
class GripPatch:
    """A stretch of the lap with its own friction coefficient (a puddle, a painted line)."""

    start: float
    """Where it begins, as a fraction of the track length in [0, 1)."""
    length: float
    """How long it is, as a fraction of the track length in (0, 1]."""
    mu: float
    """Tyre-road friction on it, dimensionless (> 0)."""

    def __post_init__(self) -> None:
        if not 0.0 <= finite_number(self.start, "GripPatch.start") < 1.0:
            raise ValueError(f"GripPatch.start must be a fraction of the lap in [0, 1), got {self.start!r}")
        if not 0.0 < finite_number(self.length, "GripPatch.length") <= 1.0:
            raise ValueError(f"GripPatch.length must be a fraction of the lap in (0, 1], got {self.length!r}")
        finite_number(self.mu, "GripPatch.mu", positive=True)

    def contains(self, s: float, track_length: float) -> bool:
        """True when arc length ``s`` (m) on a track of ``track_length`` m lies on the patch."""
        return ((s / track_length - self.start) % 1.0) < self.length


@dataclass(frozen=True)
class Scenario:
    """One named robustness scenario (see the module docstring); every field's default is nominal."""

    name: str = "nominal"
    """How results and tables call it."""
    description: str = "the agent knows the delay and the car, sees perfectly, thinks for free"
    """A few words for tables."""
    jitter: float = 0.0
    """Largest extra delay of a command, s (a multiple of the physics step): each command's extra
    is drawn uniformly from {0, 1, ..., jitter / physics_dt} physics steps, mean ``jitter / 2``."""
    delay_error: float = 0.0
    """The plant's delay minus the delay the agent is told, s (a multiple of the physics step, on
    both channels; negative shortens the plant's delay, not below 0)."""
    mu: float | None = None
    """The plant's friction coefficient (None: the nominal car's)."""
    mass_scale: float = 1.0
    """The plant's mass and yaw inertia are the nominal car's times this."""
    grip_patch: GripPatch | None = None
    """A stretch of the lap with its own friction (None: none)."""
    noise: SensorNoise = field(default_factory=SensorNoise)
    """Sensor noise on the observation."""
    realtime: bool = False
    """Each command's delay grows by the agent's compute time for it, rounded up to physics steps."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"Scenario.name must be a non-empty string, got {self.name!r}")
        delay_steps(self.jitter, PHYSICS_DT, "Scenario.jitter")
        error = finite_number(self.delay_error, "Scenario.delay_error", "s")
        delay_steps(abs(error), PHYSICS_DT, "Scenario.delay_error")
        if self.mu is not None:
            finite_number(self.mu, "Scenario.mu", positive=True)
        finite_number(self.mass_scale, "Scenario.mass_scale", positive=True)
        if self.grip_patch is not None and not isinstance(self.grip_patch, GripPatch):
            raise ValueError(f"Scenario.grip_patch must be a GripPatch or None, got {type(self.grip_patch).__name__}")
        if not isinstance(self.noise, SensorNoise):
            raise ValueError(f"Scenario.noise must be a SensorNoise, got {type(self.noise).__name__}")
        if not isinstance(self.realtime, bool):
            raise ValueError(f"Scenario.realtime must be True or False, got {self.realtime!r}")

    @property
    def jitter_steps(self) -> int:
        """The largest extra delay of a command, physics steps."""
        return delay_steps(self.jitter, PHYSICS_DT, "Scenario.jitter")

    @property
    def variable_delay(self) -> bool:
        """True when commands may have delays of their own (jitter or realtime)."""
        return self.jitter > 0.0 or self.realtime

    def plant_delay(self, told: float) -> float:
        """The plant's delay, s, for a channel the agent is told has ``told`` s; ValueError when negative."""
        value = round((told + self.delay_error) / PHYSICS_DT) * PHYSICS_DT
        if value < -1e-12:
            raise ValueError(f"scenario {self.name!r}: the plant's delay {told:g} + {self.delay_error:g} s "
                             "would be negative; use a longer delay or a smaller delay_error")
        return max(value, 0.0)

    def plant_vehicle(self, nominal: VehicleParams) -> VehicleParams:
        """The plant's car: ``nominal`` with this scenario's friction and mass."""
        changes: dict[str, float] = {}
        if self.mu is not None:
            changes["mu"] = float(self.mu)
        if self.mass_scale != 1.0:
            changes.update(mass=nominal.mass * self.mass_scale, yaw_inertia=nominal.yaw_inertia * self.mass_scale)
        return replace(nominal, **changes) if changes else nominal

    def patch_vehicle(self, plant: VehicleParams) -> VehicleParams | None:
        """The plant's car on the grip patch (None without a patch)."""
        return None if self.grip_patch is None else replace(plant, mu=float(self.grip_patch.mu))

    def params(self) -> dict[str, Any]:
        """Every field but the name and description, JSON-ready (for results files)."""
        out = asdict(self)
        del out["name"], out["description"]
        return out


def _steps(n: int) -> float:
    return round(n * PHYSICS_DT, 10)


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario(),
    Scenario("jitter", "each command's delay + uniform 0-40 ms (mean 20 ms), in order", jitter=_steps(4)),
    Scenario("mismatch", "the plant's delay is 50 ms longer than the agent is told", delay_error=_steps(5)),
    Scenario("wet", "plant mu 0.7 (agents keep mu 1.0)", mu=0.7),
    Scenario("puddle", "mu 0.5 on 10 % of the lap (45-55 %), dry elsewhere", grip_patch=GripPatch(0.45, 0.10, 0.5)),
    Scenario("heavy", "plant mass and yaw inertia +20 % (agents keep the nominal car)", mass_scale=1.2),
    Scenario("noise", "sensor noise: x, y 0.1 m, heading 0.01 rad, speed 0.1 m/s, waypoints 0.05 m (std)",
             noise=SensorNoise(position=0.1, heading=0.01, speed=0.1, waypoints=0.05)),
    Scenario("realtime", "each command's delay + the agent's compute time, rounded up to 10 ms", realtime=True),
)}
"""The named scenarios (see the module docstring)."""

ROBUSTNESS_SCENARIOS: tuple[str, ...] = ("nominal", "jitter", "mismatch", "wet", "puddle", "heavy", "noise",
                                         "realtime")
"""The scenarios of the benchmark's ``robustness`` suite, in table order: every named one."""


def scenario_names() -> list[str]:
    """The names of :data:`SCENARIOS`, in table order."""
    return list(SCENARIOS)


def get_scenario(scenario: str | Scenario | None) -> Scenario:
    """The `Scenario` ``scenario`` names (None: nominal); ValueError listing the names otherwise."""
    if scenario is None:
        return SCENARIOS["nominal"]
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str) and scenario in SCENARIOS:
        return SCENARIOS[scenario]
    raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)} "
                     "or pass a mpc_gym.scenarios.Scenario")

