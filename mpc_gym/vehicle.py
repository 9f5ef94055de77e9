"""Vehicle models of mpc-gym, written once for NumPy, plain floats and CasADi.

Every model is a function of (state, controls, params, ops) where ``ops`` is a small math
namespace (:data:`SCALAR_OPS` for Python floats, :data:`NUMPY_OPS` for arrays,
:data:`CASADI_OPS` for symbolic expressions). The environment integrates the very same
functions the MPC agent differentiates, so the two can never drift apart.

Units are SI throughout: metres, seconds, radians, m/s, m/s^2, newtons, kilograms.

Two plants:

* **kinematic**: the classic bicycle of the lake-track controller, referenced at the rear axle,
  state ``(x, y, psi, v)``::

      x' = v cos(psi)      y' = v sin(psi)      psi' = v tan(delta) / L      v' = a(v, throttle)

  (the classic controller writes ``v/L * delta``, the small-angle form of the same model; with
  ``tan`` the constant-steering path is a circle of radius ``L / tan(delta)`` exactly.)
* **dynamic**: a single-track (bicycle) model at the centre of gravity with lateral tyre forces
  from a simplified Pacejka magic formula saturating at ``mu * Fz`` (reduced by the longitudinal
  acceleration in use, a friction ellipse), state ``(x, y, psi, vx, vy, r)``. Below
  ``blend_speed_high`` the lateral states relax towards their kinematic values so the model is
  well posed at standstill.

The longitudinal map is shared: throttle in [0, 1] gives up to ``max_drive_accel``, throttle in
[-1, 0) brakes with up to ``max_brake_accel``; an effective drag ``drag_coefficient * v |v|`` plus
rolling resistance make full throttle top out at ``top_speed`` (44.7 m/s, 100 mph).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property
from types import SimpleNamespace
from typing import Any, Callable, Sequence

import numpy as np

__all__ = [
    "VehicleParams",
    "SCALAR_OPS",
    "NUMPY_OPS",
    "CASADI_OPS",
    "ELLIPSE_CAP",
    "lateral_grip_share",
    "longitudinal_accel",
    "kinematic_rhs",
    "kinematic_steering",
    "dynamic_rhs",
    "rk2_step",
    "kinematic_step",
    "dynamic_step",
    "PLANTS",
]


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of a full-size passenger car (about a 1.5 t compact sedan).

    Sources: wheelbase 2.67 m is the ``Lf`` of the lake-track MPC controller; mass, yaw inertia
    and axle cornering stiffnesses are typical of a compact sedan (Rajamani, *Vehicle Dynamics
    and Control*, 2nd ed., ch. 2; Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., ch. 4);
    ``mu = 1.0`` is dry asphalt. The longitudinal map is an effective one (drive limited so that
    0-100 km/h takes about 6 s, drag sized so that full throttle tops out at 100 mph).
    """

    wheelbase: float = 2.67
    """L, front to rear axle, m."""
    lf: float = 1.20
    """Centre of gravity to front axle, m (rear: ``lr = wheelbase - lf``)."""
    mass: float = 1500.0
    """Vehicle mass, kg."""
    yaw_inertia: float = 2250.0
    """Yaw moment of inertia about the centre of gravity, kg m^2."""
    mu: float = 1.0
    """Tyre-road friction coefficient, dimensionless."""
    gravity: float = 9.81
    """Gravitational acceleration, m/s^2."""
    max_steer: float = 0.436332
    """Steering angle at action 1.0, rad (25 degrees). Positive turns left."""
    max_drive_accel: float = 5.0
    """Traction acceleration at full throttle before drag, m/s^2."""
    max_brake_accel: float = 8.0
    """Braking deceleration at full brake (throttle -1), m/s^2."""
    top_speed: float = 44.7
    """Speed at which full throttle balances drag and rolling resistance, m/s (100 mph)."""
    rolling_resistance: float = 0.15
    """Constant rolling-resistance deceleration while moving, m/s^2."""
    cornering_stiffness_front: float = 90_000.0
    """Front axle cornering stiffness (both tyres), N/rad."""
    cornering_stiffness_rear: float = 110_000.0
    """Rear axle cornering stiffness (both tyres), N/rad."""
    pacejka_shape: float = 1.3
    """Magic-formula shape factor C (sliding force = sin(C pi/2) of the peak), dimensionless."""
    blend_speed_low: float = 1.5
    """Below this speed the dynamic model's lateral states are fully kinematic, m/s."""
    blend_speed_high: float = 4.0
    """Above this speed the dynamic model is fully dynamic, m/s."""
    length: float = 4.6
    """Body length, m (rendering only)."""
    width: float = 1.8
    """Body width, m (rendering only)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"VehicleParams.{f.name} must be a finite number, got {value!r}")
            if value <= 0.0:
                raise ValueError(f"VehicleParams.{f.name} must be positive, got {value!r}")
        if not self.lf < self.wheelbase:
            raise ValueError(
                f"VehicleParams.lf ({self.lf} m) must be less than the wheelbase ({self.wheelbase} m)"
            )
        if not self.blend_speed_low < self.blend_speed_high:
            raise ValueError("VehicleParams.blend_speed_low must be below blend_speed_high")
        if self.rolling_resistance >= self.max_drive_accel:
            raise ValueError("rolling_resistance must be below max_drive_accel or the car never moves")

    # Derived values (cached: the models read them at every step) -------------------------------------------------------------------------
    @cached_property
    def lr(self) -> float:
        """Centre of gravity to rear axle, m."""
        return self.wheelbase - self.lf

    @cached_property
    def drag_coefficient(self) -> float:
        """Effective drag ``k`` in ``a_drag = k v|v|``, 1/m; full throttle balances at top speed."""
        return (self.max_drive_accel - self.rolling_resistance) / self.top_speed**2

    @cached_property
    def max_lateral_accel(self) -> float:
        """Grip limit ``mu g``, m/s^2."""
        return self.mu * self.gravity

    @cached_property
    def normal_load_front(self) -> float:
        """Static front axle load, N."""
        return self.mass * self.gravity * self.lr / self.wheelbase

    @cached_property
    def normal_load_rear(self) -> float:
        """Static rear axle load, N."""
        return self.mass * self.gravity * self.lf / self.wheelbase

    def as_dict(self) -> dict[str, float]:
        """All parameters and derived values, SI units (for results files)."""
        out = {f.name: float(getattr(self, f.name)) for f in fields(self)}
        out.update(
            lr=self.lr,
            drag_coefficient=self.drag_coefficient,
            max_lateral_accel=self.max_lateral_accel,
            max_accel=self.max_drive_accel,
            max_brake=self.max_brake_accel,
        )
        return out


# Math namespaces ---------------------------------------------------------------------------
def _scalar_ops() -> SimpleNamespace:
    return SimpleNamespace(
        sin=math.sin, cos=math.cos, tan=math.tan, atan=math.atan, atan2=math.atan2,
        sqrt=math.sqrt, tanh=math.tanh, fabs=abs, fmax=max, fmin=min,
    )


def _numpy_ops() -> SimpleNamespace:
    return SimpleNamespace(
        sin=np.sin, cos=np.cos, tan=np.tan, atan=np.arctan, atan2=np.arctan2,
        sqrt=np.sqrt, tanh=np.tanh, fabs=np.abs, fmax=np.maximum, fmin=np.minimum,
    )


class _LazyCasadiOps:
    """CasADi's functions, imported on first use so the environment does not pay for it."""

    _ns: SimpleNamespace | None = None

    def __getattr__(self, name: str) -> Callable[..., Any]:
        if _LazyCasadiOps._ns is None:
            import casadi as ca

            _LazyCasadiOps._ns = SimpleNamespace(
                sin=ca.sin, cos=ca.cos, tan=ca.tan, atan=ca.atan, atan2=ca.atan2,
                sqrt=ca.sqrt, tanh=ca.tanh, fabs=ca.fabs, fmax=ca.fmax, fmin=ca.fmin,
            )
        return getattr(_LazyCasadiOps._ns, name)


SCALAR_OPS = _scalar_ops()
"""Math namespace for Python floats (the single environment's fast path)."""
NUMPY_OPS = _numpy_ops()
"""Math namespace for NumPy arrays (the batched simulation)."""
CASADI_OPS: Any = _LazyCasadiOps()
"""Math namespace for CasADi SX/MX expressions (the MPC)."""


# Models --------------------------------------------------------------------------------------
def longitudinal_accel(v: Any, throttle: Any, p: VehicleParams, ops: Any) -> Any:
    """Longitudinal acceleration from the throttle map, m/s^2.

    ``throttle`` is normalised: (0, 1] drives with up to ``max_drive_accel``, [-1, 0) brakes with
    up to ``max_brake_accel``. Drag ``k v|v|`` and rolling resistance always oppose motion (the
    integrators clamp speed at zero, so braking never reverses the car).
    """
    drive = p.max_drive_accel * ops.fmax(throttle, 0.0)
    brake = p.max_brake_accel * ops.fmin(throttle, 0.0)
    return drive + brake - p.drag_coefficient * v * ops.fabs(v) - p.rolling_resistance


def kinematic_rhs(state: Sequence[Any], delta: Any, throttle: Any, p: VehicleParams, ops: Any) -> tuple:
    """Time derivative of the kinematic bicycle state ``(x, y, psi, v)``.

    ``delta`` is the steering angle in rad (positive left), ``throttle`` normalised in [-1, 1].
    """
    _, _, psi, v = state
    return (
        v * ops.cos(psi),
        v * ops.sin(psi),
        v * ops.tan(delta) / p.wheelbase,
        longitudinal_accel(v, throttle, p, ops),
    )


def kinematic_steering(curvature: Any, wheelbase: float) -> Any:
    """Steering angle, rad, of the kinematic bicycle's steady turn of ``curvature`` (1/m, of the rear
    axle's path, positive left): ``atan(wheelbase * curvature)``, the inverse of `kinematic_rhs`'s yaw
    rate ``v tan(delta) / L`` (floats or NumPy arrays)."""
    return np.arctan(wheelbase * np.asarray(curvature, dtype=float))


def _magic_formula(alpha: Any, stiffness: float, peak: Any, p: VehicleParams, ops: Any) -> Any:
    """Simplified Pacejka lateral force, N: ``D sin(C atan(B alpha))`` with ``B C D = stiffness``."""
    c = p.pacejka_shape
    b = (stiffness / c) / peak
    return peak * ops.sin(c * ops.atan(b * alpha))


ELLIPSE_CAP = 0.95
"""The most of a tyre's lateral grip that braking or driving takes (``(a_x / mu g)^2`` is capped at it
in :func:`dynamic_body_accel`): the tyre keeps ``sqrt(1 - ELLIPSE_CAP)`` of its grip however hard the car
brakes or drives."""


def lateral_grip_share(ax: Any, p: VehicleParams, ops: Any) -> Any:
    """The share of the tyres' lateral grip left while the car accelerates at ``ax`` (m/s^2, along
    the body): the friction ellipse ``sqrt(1 - min((ax / mu g)^2, ELLIPSE_CAP))``, dimensionless."""
    ratio = ax * (1.0 / p.max_lateral_accel)
    return ops.sqrt(1.0 - ops.fmin(ratio * ratio, ELLIPSE_CAP))


def dynamic_body_accel(vx: Any, vy: Any, r: Any, delta: Any, cos_delta: Any, sin_delta: Any,
                       throttle: Any, p: VehicleParams, ops: Any) -> tuple:
    """Body-frame accelerations ``(vx', vy', r')`` of the single-track model, m/s^2 and rad/s^2.

    Lateral tyre forces saturate at ``mu Fz`` scaled by ``sqrt(1 - (ax / mu g)^2)`` (a friction
    ellipse: braking or driving hard leaves less grip for cornering). ``cos_delta``/``sin_delta``
    are passed in so a step evaluates the steering trigonometry once.
    """
    ax = longitudinal_accel(vx, throttle, p, ops)
    # Slip angles; a floor on vx keeps them finite at standstill (the blend takes over there).
    vx_safe = ops.fmax(vx, 1.0)
    alpha_f = delta - ops.atan((vy + p.lf * r) / vx_safe)
    alpha_r = ops.atan((p.lr * r - vy) / vx_safe)
    grip = lateral_grip_share(ax, p, ops)
    fyf = _magic_formula(alpha_f, p.cornering_stiffness_front, (p.mu * p.normal_load_front) * grip, p, ops)
    fyr = _magic_formula(alpha_r, p.cornering_stiffness_rear, (p.mu * p.normal_load_rear) * grip, p, ops)
    fyf_cos = fyf * cos_delta
    return (
        ax - fyf * sin_delta * (1.0 / p.mass) + vy * r,
        (fyf_cos + fyr) * (1.0 / p.mass) - vx * r,
        (p.lf * fyf_cos - p.lr * fyr) * (1.0 / p.yaw_inertia),
    )


def dynamic_rhs(state: Sequence[Any], delta: Any, throttle: Any, p: VehicleParams, ops: Any) -> tuple:
    """Time derivative of the single-track state ``(x, y, psi, vx, vy, r)`` at the centre of gravity."""
    _, _, psi, vx, vy, r = state
    dvx, dvy, dr = dynamic_body_accel(vx, vy, r, delta, ops.cos(delta), ops.sin(delta), throttle, p, ops)
    cos_p = ops.cos(psi)
    sin_p = ops.sin(psi)
    return (vx * cos_p - vy * sin_p, vx * sin_p + vy * cos_p, r, dvx, dvy, dr)


def rk2_step(rhs: Callable[..., tuple], state: Sequence[Any], delta: Any, throttle: Any,
             dt: float, p: VehicleParams, ops: Any) -> tuple:
    """One explicit midpoint (RK2) step of ``rhs`` over ``dt`` seconds with inputs held."""
    k1 = rhs(state, delta, throttle, p, ops)
    half = 0.5 * dt
    mid = tuple(s + half * k for s, k in zip(state, k1))
    k2 = rhs(mid, delta, throttle, p, ops)
    return tuple(s + dt * k for s, k in zip(state, k2))


def kinematic_step(state: Sequence[Any], delta: Any, throttle: Any, dt: float,
                   p: VehicleParams, ops: Any) -> tuple:
    """Advance the kinematic state by ``dt`` s (explicit midpoint, RK2, of `kinematic_rhs`).

    Speed is clamped at zero (brakes never reverse). The stages are unrolled rather than going
    through the generic `rk2_step`: this is the single env's hot loop.
    """
    x, y, psi, v = state
    h = 0.5 * dt
    dx, dy, dpsi, dv = kinematic_rhs(state, delta, throttle, p, ops)
    dx, dy, dpsi, dv = kinematic_rhs((x + h * dx, y + h * dy, psi + h * dpsi, v + h * dv), delta, throttle, p, ops)
    return x + dt * dx, y + dt * dy, psi + dt * dpsi, ops.fmax(v + dt * dv, 0.0)


def dynamic_step(state: Sequence[Any], delta: Any, throttle: Any, dt: float,
                 p: VehicleParams, ops: Any) -> tuple:
    """Advance the dynamic state by ``dt`` s (semi-implicit Euler).

    Velocities and yaw rate take an explicit Euler step of `dynamic_body_accel`; the pose then
    moves with the new velocities at the mid-step heading, which keeps constant-speed turns on
    their circle (second order in the pose) at one force evaluation per step: the batched
    simulation's budget is a few hundred nanoseconds per car and step. Speed is clamped at zero
    and, below ``blend_speed_high``, the lateral velocity and yaw rate are blended towards their
    kinematic values (``r = vx tan(delta)/L``, ``vy = lr r``), fully kinematic below
    ``blend_speed_low``: tyre slip is ill-defined at walking pace, and this keeps the model well
    posed from standstill.
    """
    x, y, psi, vx, vy, r = state
    cos_d = ops.cos(delta)
    sin_d = ops.sin(delta)
    dvx, dvy, dr = dynamic_body_accel(vx, vy, r, delta, cos_d, sin_d, throttle, p, ops)
    vx = ops.fmax(vx + dt * dvx, 0.0)
    vy = vy + dt * dvy
    r = r + dt * dr
    span = p.blend_speed_high - p.blend_speed_low
    w = ops.fmin(ops.fmax((vx - p.blend_speed_low) * (1.0 / span), 0.0), 1.0)
    r_kin = vx * (sin_d / cos_d) * (1.0 / p.wheelbase)
    r = r_kin + w * (r - r_kin)
    vy = p.lr * r_kin + w * (vy - p.lr * r_kin)
    psi_mid = psi + (0.5 * dt) * r
    cos_p = ops.cos(psi_mid)
    sin_p = ops.sin(psi_mid)
    return (x + dt * (vx * cos_p - vy * sin_p), y + dt * (vx * sin_p + vy * cos_p), psi + dt * r, vx, vy, r)


PLANTS: dict[str, Callable[..., tuple]] = {"kinematic": kinematic_step, "dynamic": dynamic_step}
"""Plant name -> step function ``(state, delta, throttle, dt, params, ops) -> state``."""

STATE_NAMES: dict[str, tuple[str, ...]] = {
    "kinematic": ("x", "y", "psi", "v"),
    "dynamic": ("x", "y", "psi", "vx", "vy", "r"),
}
"""Plant name -> names of its state components."""
