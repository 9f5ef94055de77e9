"""The task contract: everything an agent may know about the task it drives, in one frozen object.

`TaskSpec` is what the environment (`TrackFollowEnv.task`), the batched simulation
(`BatchedTrackSim.task`) and any adapter (the highway-env wrapper) expose, and what agents are
built from: the plant and its `VehicleParams`, the control and physics periods, the steering and
throttle delays, and the layout of the waypoints in the observation. The track itself is not in
it: agents see the track only through the observation's waypoints.

The default clock and observation layout live here and nowhere else::

    >>> TaskSpec().control_dt, TaskSpec().physics_dt, TaskSpec().delay
    (0.05, 0.01, 0.1)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .delay import PHYSICS_DT, delay_steps, resolve_timing
from .vehicle import PLANTS, VehicleParams

__all__ = [
    "TaskSpec",
    "pending_slots",
    "CONTROL_DT",
    "DEFAULT_DELAY",
    "WAYPOINT_COUNT",
    "WAYPOINT_SPACING",
    "PHYSICS_DT",
]

CONTROL_DT = 0.05
"""Default control period, s (20 Hz)."""
DEFAULT_DELAY = 0.1
"""Default actuation delay, s (the lake-track controllers' 100 ms)."""
WAYPOINT_COUNT = 20
"""Default number of centre-line waypoints in the observation."""
WAYPOINT_SPACING = 5.0
"""Default spacing of the observation's waypoints along the centre line, m."""


def pending_slots(delay: float, control_dt: float) -> int:
    """Number of past commands still (at least partly) in the pipeline: ceil(delay / control_dt).

    ``delay`` and ``control_dt`` in s; 0.1 s at 20 Hz gives 2.
    """
    if control_dt <= 0 or delay < 0:
        raise ValueError(f"need control_dt > 0 s and delay >= 0 s, got {control_dt!r}, {delay!r}")
    return int(math.ceil(delay / control_dt - 1e-9))


@dataclass(frozen=True)
class TaskSpec:
    """What an agent may know about its task (all times in s, lengths in m).

    Construct it directly for an agent that drives something other than this package's env
    (a simulator bridge, a replay); otherwise read it from ``env.unwrapped.task``. Validated on
    construction: the periods and delays must be multiples of the physics step.
    """

    plant: str = "dynamic"
    """The plant model, a key of `mpc_gym.vehicle.PLANTS` ("dynamic" or "kinematic")."""
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    """The car's parameters."""
    control_dt: float = CONTROL_DT
    """Control period: one action acts for this long, s."""
    steer_delay: float = DEFAULT_DELAY
    """Actuation delay of the steering, s."""
    throttle_delay: float = DEFAULT_DELAY
    """Actuation delay of the throttle, s."""
    waypoint_count: int = WAYPOINT_COUNT
    """Centre-line points ahead in the observation."""
    waypoint_spacing: float = WAYPOINT_SPACING
    """Their spacing along the centre line, m."""
    physics_dt: float = PHYSICS_DT
    """Physics (integration and delay-line) step, s."""

    def __post_init__(self) -> None:
        if self.plant not in PLANTS:
            raise ValueError(f"TaskSpec.plant must be one of {sorted(PLANTS)}, got {self.plant!r}")
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError(f"TaskSpec.vehicle must be a VehicleParams, got {type(self.vehicle).__name__}")
        if not (isinstance(self.physics_dt, (int, float)) and math.isfinite(self.physics_dt) and self.physics_dt > 0):
            raise ValueError(f"TaskSpec.physics_dt must be a positive number of seconds, got {self.physics_dt!r}")
        resolve_timing(self.control_dt, self.steer_delay, self.steer_delay, self.throttle_delay, self.physics_dt)
        if int(self.waypoint_count) != self.waypoint_count or self.waypoint_count < 4:
            raise ValueError(f"TaskSpec.waypoint_count must be an integer >= 4, got {self.waypoint_count!r}")
        if not self.waypoint_spacing > 0:
            raise ValueError(f"TaskSpec.waypoint_spacing must be > 0 m, got {self.waypoint_spacing!r}")

    @classmethod
    def from_delay(cls, delay: float = DEFAULT_DELAY, **fields_: object) -> "TaskSpec":
        """The spec with one ``delay`` (s) on both channels; other fields as keywords."""
        return cls(steer_delay=delay, throttle_delay=delay, **fields_)  # type: ignore[arg-type]

    @property
    def delay(self) -> float:
        """The longer of the two delays, s (the nominal delay when they are equal)."""
        return max(self.steer_delay, self.throttle_delay)

    @property
    def equal_delays(self) -> bool:
        """True when steering and throttle have the same delay."""
        return self.steer_steps == self.throttle_steps

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return delay_steps(self.control_dt, self.physics_dt, "control_dt")

    @property
    def steer_steps(self) -> int:
        """Steering delay in physics steps."""
        return delay_steps(self.steer_delay, self.physics_dt, "steer_delay")

    @property
    def throttle_steps(self) -> int:
        """Throttle delay in physics steps."""
        return delay_steps(self.throttle_delay, self.physics_dt, "throttle_delay")

    @property
    def pending_slots(self) -> int:
        """Past commands still (at least partly) in the pipeline: ceil(delay / control_dt)."""
        return pending_slots(self.delay, self.control_dt)

    @property
    def horizon(self) -> float:
        """How far ahead the observation's waypoints reach, m."""
        return (self.waypoint_count - 1) * self.waypoint_spacing
