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

from .checks import finite_number, whole_number
from .delay import PHYSICS_DT, delay_steps, resolve_timing
from .vehicle import PLANTS, VehicleParams

__all__ = [
    "TaskSpec",
    "pending_slots",
    "check_episode_timing",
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


def check_episode_timing(control_dt: float, delays: dict[str, float], max_time: float) -> None:
    """ValueError unless the control period (s) fits in the episode and every delay (s) is shorter.

    ``delays`` maps argument names (``"delay"``, ``"steer_delay"``, ...) to seconds; ``max_time``
    is the episode's time limit, s. Checked before anything is allocated: a 1e6 s delay would
    need a delay line of 1e8 physics steps, a 1e6 s control period 1e8 physics steps per
    ``step()``; a delay as long as the episode would mean no command ever acts.
    """
    if control_dt > max_time:
        raise ValueError(f"control_dt = {control_dt:g} s is longer than the episode (max_time = {max_time:g} s); "
                         "use a control period of at most max_time (default 0.05 s) or raise max_time")
    for name, value in delays.items():
        if value >= max_time:
            raise ValueError(f"{name} = {value:g} s is not shorter than the episode (max_time = {max_time:g} s): "
                             "no command would act before it ends; use a shorter delay or raise max_time")


@dataclass(frozen=True)
class TaskSpec:
    """What an agent may know about its task (all times in s, lengths in m).

    Construct it directly for an agent that drives something other than this package's env
    (a simulator bridge, a replay); otherwise read it from ``env.unwrapped.task``. Validated on
    construction: the periods and delays must be multiples of the physics step, every number a
    real number (a bool or a string is a ``ValueError``, see `mpc_gym.checks`), the waypoint
    spacing finite and positive, the waypoint count an integer >= 4.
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
        finite_number(self.physics_dt, "TaskSpec.physics_dt", "s", positive=True)
        resolve_timing(self.control_dt, self.steer_delay, self.steer_delay, self.throttle_delay, self.physics_dt)
        whole_number(self.waypoint_count, "TaskSpec.waypoint_count", 4)
        finite_number(self.waypoint_spacing, "TaskSpec.waypoint_spacing", "m", positive=True)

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
