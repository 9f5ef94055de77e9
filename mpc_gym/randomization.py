"""Training-time domain randomisation of the batched simulation: each car's plant drawn at its resets.

A :class:`Randomization` describes the draws once (frozen, validated where it is built);
`mpc_gym.vector.BatchedTrackSim` takes it as ``randomization=`` and draws every car's values at
each of its resets from the simulation's own ``rng``, after the draws it makes anyway (track,
start, delay choice), so a run is reproducible from its seed. Only what varies is drawn: the
default ``Randomization()`` draws nothing, and the simulation is then exactly the nominal one,
random stream included.

Each part is one of the robustness scenarios of `mpc_gym.scenarios` (which the single env runs),
made a per-car draw:

==================  ==============================================================  ============
field               each car, at each reset                                         scenario
==================  ==============================================================  ============
``mu``              tyre-road friction ~ U(lo, hi), dimensionless (None: the car's)  wet
``mass_scale``      mass and yaw inertia times ~ U(lo, hi)                           heavy
``patch_share``     with this probability a low-grip patch on its lap: start         puddle
                    ~ U(``patch_start``) of the lap (default [0, 1)), length ~ U(``patch_length``) of the lap,
                    friction on it ~ U(``patch_mu``) (replacing the car's ``mu``
                    there; the grip of the station a control period starts at)
``delay_offsets``   the plant's delay minus the delay the agent is told, s, one of   mismatch
                    these (uniform; multiples of the physics step); the plant's
                    delay is never below 0
``noise``           Gaussian sensor noise (`mpc_gym.scenarios.SensorNoise`, std)     noise
``noise_scale``     ... times ~ U(lo, hi) for this car
``jitter``          the car's largest extra delay per command, s, one of these       jitter
                    (uniform); each command's extra ~ uniform on {0, 1, ...,
                    jitter / 0.01 s} physics steps, drawn at every step, commands
                    never overtaking (`mpc_gym.vector.JitterCommandLine`)
==================  ==============================================================  ============

What the agent is told stays nominal, as under a scenario: the simulation's ``task``,
``vehicle`` and ``delays`` (the told delay, which the policy's delay feature shows); the truth of
each car is in ``BatchedTrackSim.mu``, ``mass_scale``, ``plant_delays``, ``grip_patches``, ``jitter`` and
``noise_scale``. The observation's ``steering``/``throttle`` are what acts on the plant (the
plant's delay line), as in the single env's mismatch scenario; the metrics in ``info`` are the
truth, never the noisy observation.

From a config (``run.randomization`` of ``agents/configs/ppo.yaml``)::

    Randomization.from_config({"mu": [0.6, 1.0], "mass_scale": [1.0, 1.25],
                               "delay_offsets": [-0.05, 0.0, 0.05, 0.1]})

From a named scenario, every car under it (to evaluate many tracks at once under, e.g., ``wet``)::

    Randomization.from_scenario("puddle")
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any, Mapping, NamedTuple

import numpy as np

from .checks import finite_number
from .delay import PHYSICS_DT, delay_steps
from .geometry import wrap_angle
from .scenarios import GripPatch, Scenario, SensorNoise, get_scenario

__all__ = ["Randomization", "CarDraws", "GripPatches", "add_sensor_noise"]


def _pair(value: Any, name: str, unit: str, *, positive: bool = False, upper: float | None = None) -> tuple[float, float]:
    """``value`` as a checked range ``(lo, hi)``: two finite numbers, lo <= hi (>= 0, or > 0 when ``positive``;
    <= ``upper`` when given)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"Randomization.{name} must be a range [lo, hi] of two numbers ({unit}), got {value!r}")
    lo, hi = (finite_number(v, f"Randomization.{name}", unit, positive=positive, non_negative=not positive)
              for v in value)
    if lo > hi:
        raise ValueError(f"Randomization.{name} must be a range [lo, hi] with lo <= hi, got {value!r}")
    if upper is not None and hi > upper:
        raise ValueError(f"Randomization.{name} must lie within [0, {upper:g}] ({unit}), got {value!r}")
    return lo, hi


class GripPatches(NamedTuple):
    """Every car's low-grip patch, arrays (n,): a `mpc_gym.scenarios.GripPatch` per car (length 0: none)."""

    start: np.ndarray
    """Where it begins, fraction of the lap in [0, 1)."""
    length: np.ndarray
    """How long it is, fraction of the lap (0: no patch)."""
    mu: np.ndarray
    """Friction on it, dimensionless."""

    def contains(self, s: np.ndarray, track_length: np.ndarray) -> np.ndarray:
        """Where each car's arc length ``s`` (m) on its track of ``track_length`` m lies on its patch: the
        puddle scenario's own test (`GripPatch.contains`), on arrays."""
        return GripPatch.contains(self, s, track_length)  # type: ignore[arg-type]


class CarDraws(NamedTuple):
    """One reset's draws for ``k`` cars (arrays of shape (k,)), see :class:`Randomization`."""

    mu: np.ndarray
    """Tyre-road friction, dimensionless."""
    mass_scale: np.ndarray
    """Mass and yaw-inertia factor."""
    patch_start: np.ndarray
    """Start of the low-grip patch, fraction of the lap in [0, 1)."""
    patch_length: np.ndarray
    """Length of the patch, fraction of the lap (0: no patch)."""
    patch_mu: np.ndarray
    """Friction on the patch, dimensionless."""
    delay_offset: np.ndarray
    """The plant's delay minus the told delay, physics steps (int)."""
    jitter: np.ndarray
    """The largest extra delay of a command, physics steps (int)."""
    noise_scale: np.ndarray
    """Factor on every standard deviation of ``Randomization.noise``."""


@dataclass(frozen=True)
class Randomization:
    """Per-car draws of the plant at each reset (see the module docstring); every default is nominal."""

    mu: tuple[float, float] | None = None
    """Range of each car's tyre-road friction, dimensionless, > 0 (None: the simulation's ``vehicle.mu``)."""
    mass_scale: tuple[float, float] = (1.0, 1.0)
    """Range of the factor on each car's mass and yaw inertia, > 0 (1: the nominal car)."""
    patch_share: float = 0.0
    """Probability that a car's lap has a low-grip patch, in [0, 1]."""
    patch_start: tuple[float, float] = (0.0, 1.0)
    """Range of where the patch begins, fraction of the lap in [0, 1] (the default: anywhere)."""
    patch_length: tuple[float, float] = (0.1, 0.1)
    """Range of the patch's length, fraction of the lap in (0, 1]."""
    patch_mu: tuple[float, float] = (0.5, 0.5)
    """Range of the friction on the patch, dimensionless, > 0."""
    delay_offsets: tuple[float, ...] = (0.0,)
    """The plant's delay minus the told delay, s: each car draws one of these (uniformly; list a value twice
    for twice the weight). Multiples of the physics step (0.01 s); negative shortens it, never below 0."""
    noise: SensorNoise = field(default_factory=SensorNoise)
    """Sensor noise on the observation (standard deviations, `mpc_gym.scenarios.SensorNoise`)."""
    noise_scale: tuple[float, float] = (1.0, 1.0)
    """Range of each car's factor on every standard deviation of ``noise``, >= 0."""
    jitter: tuple[float, ...] = (0.0,)
    """Each car's largest extra delay per command, s, one of these (uniformly; multiples of the physics step,
    >= 0): every command's extra is drawn uniformly from {0, ..., jitter / 0.01 s} physics steps (the jitter
    scenario is 0.04: mean 20 ms)."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: store the normalised values
        if self.mu is not None:
            set_(self, "mu", _pair(self.mu, "mu", "dimensionless", positive=True))
        set_(self, "mass_scale", _pair(self.mass_scale, "mass_scale", "factor", positive=True))
        share = finite_number(self.patch_share, "Randomization.patch_share", "probability")
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"Randomization.patch_share is a probability in [0, 1], got {self.patch_share!r}")
        set_(self, "patch_share", share)
        set_(self, "patch_start", _pair(self.patch_start, "patch_start", "fraction of the lap", upper=1.0))
        length = _pair(self.patch_length, "patch_length", "fraction of the lap", positive=True, upper=1.0)
        set_(self, "patch_length", length)
        set_(self, "patch_mu", _pair(self.patch_mu, "patch_mu", "dimensionless", positive=True))
        values = self._delays(self.delay_offsets, "delay_offsets", "[-0.05, 0, 0.05, 0.1]")
        for v in values:
            delay_steps(abs(v), PHYSICS_DT, "each of Randomization.delay_offsets (its size)")
        set_(self, "delay_offsets", values)
        if not isinstance(self.noise, SensorNoise):
            raise ValueError(f"Randomization.noise must be a mpc_gym.scenarios.SensorNoise, got "
                             f"{type(self.noise).__name__}")
        set_(self, "noise_scale", _pair(self.noise_scale, "noise_scale", "factor"))
        set_(self, "jitter", self._delays(self.jitter, "jitter", "[0, 0.02, 0.04]"))
        for v in self.jitter:
            delay_steps(v, PHYSICS_DT, "each of Randomization.jitter")

    @staticmethod
    def _delays(value: Any, name: str, example: str) -> tuple[float, ...]:
        """``value`` as a non-empty tuple of finite numbers (s); ValueError otherwise."""
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) == 0:
            raise ValueError(f"Randomization.{name} must be a non-empty list of delays in s (multiples of the "
                             f"physics step {PHYSICS_DT} s, e.g. {example}), got {value!r}")
        return tuple(finite_number(v, f"Randomization.{name}", "s") for v in value)

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> "Randomization":
        """A `Randomization` from a plain mapping (YAML), e.g. ``{"mu": [0.6, 1.0]}``; None: nominal.

        ``noise`` may be a mapping of `SensorNoise` fields. ValueError for an unknown key, naming the known ones.
        """
        if config is None:
            return cls()
        if isinstance(config, Randomization):
            return config
        if not isinstance(config, Mapping):
            raise ValueError(f"randomization must be a mapping of {[f.name for f in fields(cls)]} (or null), "
                             f"got {config!r}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(map(str, config)) - set(known))
        if unknown:
            raise ValueError(f"unknown randomization keys {unknown}; known: {known}")
        kwargs = dict(config)
        noise = kwargs.get("noise")
        if isinstance(noise, Mapping):
            names = [f.name for f in fields(SensorNoise)]
            bad = sorted(set(map(str, noise)) - set(names))
            if bad:
                raise ValueError(f"unknown randomization.noise keys {bad}; known: {names}")
            kwargs["noise"] = SensorNoise(**noise)
        elif noise is None:
            kwargs.pop("noise", None)
        return cls(**kwargs)

    @classmethod
    def from_scenario(cls, scenario: "str | Scenario") -> "Randomization":
        """Every car under the named `mpc_gym.scenarios` scenario (or a `Scenario`): one-value ranges.

        ValueError for a ``realtime`` scenario: its delay comes from an agent's measured compute time, which a
        batched policy does not have per car (run it on the single env).
        """
        sc = get_scenario(scenario)
        if sc.realtime:
            raise ValueError(f"scenario {sc.name!r} adds each agent's measured compute time to its delay; the "
                             "batched simulation cannot: evaluate it on the single env (run_benchmark --scenarios)")
        p = sc.grip_patch
        patch = {} if p is None else dict(patch_share=1.0, patch_start=(p.start, p.start),
                                          patch_length=(p.length, p.length), patch_mu=(p.mu, p.mu))
        return cls(mu=None if sc.mu is None else (sc.mu, sc.mu), mass_scale=(sc.mass_scale, sc.mass_scale),
                   delay_offsets=(sc.delay_error,), noise=sc.noise, jitter=(sc.jitter,), **patch)

    # What varies (derived once: a simulation asks at every reset) ----------------------------------
    @cached_property
    def varies_car(self) -> bool:
        """True when a car's friction or mass may differ from the nominal car's (the kernels take them per car)."""
        return self.mu is not None or self.mass_scale != (1.0, 1.0) or self.has_patches

    @cached_property
    def has_patches(self) -> bool:
        """True when some car may get a low-grip patch."""
        return self.patch_share > 0.0

    @cached_property
    def offset_steps(self) -> np.ndarray:
        """``delay_offsets`` in physics steps (int array, signed)."""
        return np.array([round(v / PHYSICS_DT) for v in self.delay_offsets], dtype=np.int64)

    @cached_property
    def shifts_delay(self) -> bool:
        """True when the plant's delay may differ from the told one."""
        return bool(np.any(self.offset_steps != 0))

    @cached_property
    def jitter_steps(self) -> np.ndarray:
        """``jitter`` in physics steps (int array)."""
        return np.array([round(v / PHYSICS_DT) for v in self.jitter], dtype=np.int64)

    @cached_property
    def jitters(self) -> bool:
        """True when some car's commands get extra delays."""
        return bool(self.jitter_steps.max() > 0)

    @cached_property
    def has_noise(self) -> bool:
        """True when the observation is noisy."""
        return self.noise.active and self.noise_scale[1] > 0.0

    @cached_property
    def active(self) -> bool:
        """True when anything differs from the nominal simulation."""
        return self.varies_car or self.shifts_delay or self.has_noise or self.jitters

    def params(self) -> dict[str, Any]:
        """Every field, JSON-ready (for results and config files)."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        out["noise"] = {f.name: getattr(self.noise, f.name) for f in fields(SensorNoise)}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    # Draws -----------------------------------------------------------------------------------
    def draw(self, rng: np.random.Generator, k: int, nominal_mu: float) -> CarDraws:
        """The draws of ``k`` cars from ``rng``, in this order and only for what varies: mu, mass scale,
        patch (coin flip, start, length, friction), delay offset, noise scale, jitter. ``nominal_mu``: the friction
        when ``mu`` is None."""
        def uniform(lo_hi: tuple[float, float]) -> np.ndarray:
            lo, hi = lo_hi
            return rng.uniform(lo, hi, k) if hi > lo else np.full(k, lo)

        def choice(steps: np.ndarray) -> np.ndarray:
            return steps[rng.integers(0, len(steps), size=k)] if steps.min() < steps.max() else np.full(k, steps[0])

        mu = np.full(k, float(nominal_mu)) if self.mu is None else uniform(self.mu)
        mass_scale = uniform(self.mass_scale)
        if self.has_patches:
            on = rng.uniform(0.0, 1.0, k) < self.patch_share if self.patch_share < 1.0 else np.ones(k, dtype=bool)
            start = uniform(self.patch_start) % 1.0  # the default's draws as before: rng.uniform(0, 1, k)
            length = np.where(on, uniform(self.patch_length), 0.0)
            patch_mu = uniform(self.patch_mu)
        else:
            start, length, patch_mu = np.zeros(k), np.zeros(k), np.ones(k)
        offset = choice(self.offset_steps)
        noise_scale = uniform(self.noise_scale) if self.has_noise else np.ones(k)
        return CarDraws(mu=mu, mass_scale=mass_scale, patch_start=start, patch_length=length, patch_mu=patch_mu,
                        delay_offset=offset, noise_scale=noise_scale, jitter=choice(self.jitter_steps))


def add_sensor_noise(obs: dict[str, np.ndarray], noise: SensorNoise, rng: np.random.Generator, scale: np.ndarray,
                     max_speed: float) -> None:
    """Zero-mean Gaussian sensor noise on a batched observation ``obs`` (n cars), in place: the standard
    deviations of ``noise`` times each car's ``scale`` (n,), drawn from ``rng`` in the order x and y (n, 2),
    heading (n,), speed (n, 1), waypoints (n, M, 2) -- the draws of the single env's noise scenario
    (`mpc_gym.env.TrackFollowEnv`) for n = 1 and scale 1, so the stream and the numbers are its. The heading
    is wrapped to [-pi, pi), the speed clipped to [0, ``max_speed``] m/s (the observation's bounds);
    ``obs["waypoints"]`` and ``obs["speed"]`` are replaced (not written into), ``obs["pose"]`` is written."""
    n = scale.shape[0]
    pose = obs["pose"]
    pose[:, :2] += rng.normal(0.0, 1.0, (n, 2)) * (noise.position * scale)[:, None]
    pose[:, 2] = wrap_angle(pose[:, 2] + rng.normal(0.0, 1.0, n) * (noise.heading * scale))
    speed = obs["speed"] + rng.normal(0.0, 1.0, (n, 1)) * (noise.speed * scale)[:, None]
    obs["speed"] = np.clip(speed, 0.0, max_speed)
    waypoints = obs["waypoints"]
    obs["waypoints"] = waypoints + rng.normal(0.0, 1.0, waypoints.shape) * (noise.waypoints * scale)[:, None, None]
