"""The MPC's optimal control problem, built symbolically once from :mod:`mpc_gym.vehicle`.

The problem is *condensed*: the only decision variables are the N normalised controls
``u_k = (steer_k, throttle_k)`` in [-1, 1]^2; the predicted states are explicit functions of the
controls (a forward simulation of the vehicle model). The objective is a sum of squares
``0.5 |r(u, p)|^2`` (so Gauss-Newton applies) and the only constraints are the control bounds:
the optional grip limits (``v^2 |kappa| <= a_lat_max`` on the target path's curvature, or the friction circle
``sqrt(a_x^2 + a_y^2) <= a_lat_max``) are stiff soft constraints ``w max(0, excess)^2``, so every
QP is feasible.

All quantities are in the *car frame* at the time the solve starts: origin at the rear axle,
x forward, y left, heading 0. Units: metres, seconds, radians, m/s.

Parameter vector ``p`` (see :class:`ProblemLayout`)::

    x0 (4)        initial state (x, y, psi, v) after latency compensation
    u_prev (2)    last normalised command sent (for the rate penalty)
    poly (4)      cubic y = c0 + c1 x + c2 x^2 + c3 x^3 (target "poly3")
    xr, yr, psir  per-stage target points and headings (target "path"), N each
    vref (N)      per-stage target speeds, m/s
    vmax (N)      per-stage speed limits from the lateral-acceleration limit, m/s
    kappa (N)     per-stage target-path curvature (signed, 1/m) for the tyre-slip correction
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import casadi as ca

from mpc_gym.vehicle import CASADI_OPS, VehicleParams, kinematic_rhs, longitudinal_accel, rk2_step

__all__ = ["ProblemLayout", "Problem", "build_problem", "model_step_function"]

NX = 4
"""Kinematic model state dimension: x, y, psi, v."""


def state_size(cfg: Any) -> int:
    """State dimension of the model (the kinematic bicycle: x, y, psi, v)."""
    return NX


NU = 2
"""Control dimension: normalised steering, throttle."""


@dataclass(frozen=True)
class ProblemLayout:
    """Offsets of the parameter vector for horizon ``n``."""

    n: int
    nx: int = 4

    @property
    def x0(self) -> slice:
        return slice(0, self.nx)

    @property
    def u_prev(self) -> slice:
        return slice(self.nx, self.nx + 2)

    @property
    def poly(self) -> slice:
        return slice(self.nx + 2, self.nx + 6)

    def _block(self, i: int) -> slice:
        start = self.nx + 6 + i * self.n
        return slice(start, start + self.n)

    @property
    def xr(self) -> slice:
        return self._block(0)

    @property
    def yr(self) -> slice:
        return self._block(1)

    @property
    def psir(self) -> slice:
        return self._block(2)

    @property
    def vref(self) -> slice:
        return self._block(3)

    @property
    def vmax(self) -> slice:
        return self._block(4)

    @property
    def kappa(self) -> slice:
        return self._block(5)

    @property
    def size(self) -> int:
        return self.nx + 6 + 6 * self.n


@dataclass
class Problem:
    """Symbolic pieces of the condensed problem (CasADi SX).

    ``u`` (``nu`` N) decision variables, ``p`` parameters, ``residual`` r(u, p) with objective
    ``0.5 |r|^2``, ``states`` the predicted trajectory (4, N+1), and the control bounds
    ``lbu``/``ubu`` (2N lists), the problem's only constraints; ``gauss_newton`` the residual and
    its Jacobian as a function ``(u, p) -> (residual, jacobian)`` (MX, linear in N, see
    :func:`_gauss_newton_function`).
    """

    u: ca.SX
    p: ca.SX
    residual: ca.SX
    lbu: list[float]
    ubu: list[float]
    states: ca.SX
    layout: Any
    gauss_newton: ca.Function
    nu: int = NU
    """Decision variables per stage (the MPC's steering and throttle; the contouring MPC adds its
    progress speed)."""


def _ops(small_angle: bool, smoothing: float = 0.0) -> Any:
    """CasADi math namespace for the model.

    ``small_angle`` replaces tan(delta) by delta (the classic model). ``smoothing`` > 0 replaces
    ``fmax``/``fmin`` (the kink of the throttle map at zero, where driving turns into braking) by
    ``0.5 (a + b +- sqrt((a - b)^2 + smoothing^2))``: at most ``smoothing / 2`` of throttle away
    from the plant's map, and twice differentiable, so SQP and IPOPT converge to the same point.
    """
    if not small_angle and smoothing <= 0:
        return CASADI_OPS
    names = ("sin", "cos", "tan", "atan", "atan2", "sqrt", "tanh", "fabs", "fmax", "fmin")
    ns = SimpleNamespace(**{k: getattr(CASADI_OPS, k) for k in names})
    if small_angle:
        ns.tan = lambda a: a
    if smoothing > 0:
        eps2 = float(smoothing) ** 2
        ns.fmax = lambda a, b: 0.5 * (a + b + ca.sqrt((a - b) ** 2 + eps2))
        ns.fmin = lambda a, b: 0.5 * (a + b - ca.sqrt((a - b) ** 2 + eps2))
    return ns


def model_step_function(cfg: Any, vehicle: VehicleParams) -> ca.Function:
    """One model step ``(state, u normalised (2), kappa) -> state`` over ``cfg.dt`` seconds (SX).

    ``kappa`` is the target path's curvature (1/m) the tyre-slip correction uses (ignored without it).

    Kinematic bicycle at the rear axle from :func:`mpc_gym.vehicle.kinematic_rhs`, integrated with
    the plant's own :func:`~mpc_gym.vehicle.rk2_step` (``cfg.substeps`` steps). With
    ``cfg.longitudinal == "throttle_map"`` the speed follows the environment's throttle map
    (:func:`~mpc_gym.vehicle.longitudinal_accel`); with ``"classic"`` it is ``v' = accel_gain *
    throttle`` as in the lake-track controller.
    """
    ops = _ops(cfg.small_angle, cfg.throttle_smoothing)
    x = ca.SX.sym("x", state_size(cfg))
    u = ca.SX.sym("u", NU)
    delta = u[0] * vehicle.max_steer
    throttle = u[1]
    h = cfg.dt / cfg.substeps
    kappa = ca.SX.sym("kappa")
    rhs = make_rhs(cfg, vehicle, kappa)
    state = tuple(x[i] for i in range(NX))
    for _ in range(cfg.substeps):
        state = rk2_step(rhs, state, delta, throttle, h, vehicle, ops)
    return ca.Function("model_step", [x, u, kappa], [ca.vertcat(*state)], ["x", "u", "kappa"], ["x_next"])


@dataclass(frozen=True)
class SlipModel:
    """Steady-state tyre slip of the dynamic plant as odd polynomials of the lateral acceleration.

    Computed once from :func:`mpc_gym.vehicle.dynamic_rhs` (steady cornering: lateral and yaw
    accelerations zero) on a grid of lateral accelerations ``a_y`` (m/s^2), then fitted:

    * ``understeer(a_y)``: steering angle beyond the kinematic ``atan(L kappa)``, rad;
    * ``rear_slip(a_y)``: angle of the rear axle's velocity to the body heading, rad (negative
      when turning left: the tail steps out, the nose points into the corner).

    Coefficients are for odd powers a_y, a_y^3, ...; valid for |a_y| <= ``a_max``.
    """

    understeer_coeffs: tuple[float, ...]
    rear_slip_coeffs: tuple[float, ...]
    a_max: float

    @staticmethod
    def _eval(coeffs: tuple[float, ...], a: Any) -> Any:
        a2 = a * a
        acc = 0.0 * a
        for c in reversed(coeffs):
            acc = acc * a2 + c
        return acc * a

    def understeer(self, a_y: Any) -> Any:
        """Extra steering needed at lateral acceleration ``a_y``, rad (any math namespace)."""
        return self._eval(self.understeer_coeffs, a_y)

    def rear_slip(self, a_y: Any) -> Any:
        """Rear-axle slip angle at lateral acceleration ``a_y``, rad (any math namespace)."""
        return self._eval(self.rear_slip_coeffs, a_y)


_SLIP_CACHE: dict[VehicleParams, SlipModel] = {}


def slip_model(vehicle: VehicleParams, degree: int = 4) -> SlipModel:
    """Fit :class:`SlipModel` to steady-state cornering of the dynamic plant (cached)."""
    if vehicle in _SLIP_CACHE:
        return _SLIP_CACHE[vehicle]
    import numpy as np
    from scipy.optimize import fsolve

    from mpc_gym.vehicle import SCALAR_OPS, dynamic_rhs

    L = vehicle.wheelbase
    v = 20.0
    a_max = 0.97 * vehicle.max_lateral_accel
    grid = np.linspace(0.05, a_max, 40)
    thr = (vehicle.drag_coefficient * v * v + vehicle.rolling_resistance) / vehicle.max_drive_accel
    under, slip = [], []
    guess = np.array([0.0, 0.0])
    for a in grid:
        r = a / v

        def residual(z: np.ndarray) -> list[float]:
            out = dynamic_rhs((0.0, 0.0, 0.0, v, z[1], r), z[0], thr, vehicle, SCALAR_OPS)
            return [out[4], out[5]]

        guess = fsolve(residual, guess + (r * L / v, 0.0) if not under else guess, xtol=1e-12)
        delta, vy = guess
        under.append(delta - np.arctan(L * r / v))
        slip.append(np.arctan2(vy - vehicle.lr * r, v))
    grid_all = np.concatenate((-grid[::-1], grid))
    under_all = np.concatenate((-np.array(under)[::-1], under))
    slip_all = np.concatenate((-np.array(slip)[::-1], slip))
    powers = np.column_stack([grid_all ** (2 * i + 1) for i in range(degree)])
    cu = np.linalg.lstsq(powers, under_all, rcond=None)[0]
    cs = np.linalg.lstsq(powers, slip_all, rcond=None)[0]
    model = SlipModel(tuple(float(c) for c in cu), tuple(float(c) for c in cs), float(a_max))
    _SLIP_CACHE[vehicle] = model
    return model


def make_rhs(cfg: Any, vehicle: VehicleParams, kappa: Any = 0.0) -> Any:
    """Model right-hand side ``(state (x, y, psi, v), delta, throttle, params, ops) -> derivative``.

    :func:`mpc_gym.vehicle.kinematic_rhs` with, per configuration: the classic ``v' = accel_gain *
    throttle``; and with ``cfg.tyre_slip`` the rear axle moving at the steady-state slip angle of
    the dynamic plant (the kinematic function evaluated at heading ``psi + rear_slip(a_y)`` for the
    velocity, ``a_y = v^2 kappa`` on the target path's curvature ``kappa``, 1/m: a feedforward that
    keeps the problem nearly linear in the steering). ``delta`` is the kinematic steering, rad.
    """
    slip = slip_model(vehicle) if cfg.tyre_slip else None

    def rhs(state, d, thr, p, o):
        x, y, psi, v = state
        if slip is not None:
            psi = psi + slip.rear_slip(v * v * kappa)
        out = kinematic_rhs((x, y, psi, v), d, thr, p, o)
        if cfg.longitudinal == "classic":
            return out[:3] + (cfg.accel_gain * thr,)
        return out

    return rhs


def longitudinal_model(cfg: Any, vehicle: VehicleParams, v: Any, throttle: Any, ops: Any) -> Any:
    """Model acceleration, m/s^2, for speed ``v`` and normalised ``throttle`` (any namespace)."""
    if cfg.longitudinal == "classic":
        return cfg.accel_gain * throttle
    return longitudinal_accel(v, throttle, vehicle, ops)


CARRY = NX + NU + 1
"""What one stage hands to the next: the state (4), the control just applied (2) and the classic
controller's heading error (1, used by ``target="poly3"``)."""

STAGE_PARAMS = 6
"""Per-stage parameters: target point x, y and heading, reference speed, speed limit, curvature."""

GLOBAL_PARAMS = 5
"""Parameters every stage reads: the speed when the plan starts (m/s, for the steering-rate scale)
and the cubic's four coefficients."""


def stage_function(cfg: Any, vehicle: VehicleParams) -> ca.Function:
    """One stage of the horizon, ``(carry, u, stage params, globals) -> (carry_next, residual)`` (SX).

    The single definition of the objective: :func:`build_problem` chains it N times (expanded, SX)
    and differentiates it stage by stage for the SQP's Jacobian (:func:`_gauss_newton_function`).

    Residual terms (each times the square root of its weight): lateral error (m), heading error
    (rad), speed error (m/s), steering (rad), throttle (normalised), steering rate (rad per step),
    throttle rate (per step), and with ``cfg.lateral_accel_limit`` the excess over the grip limit.
    """
    carry = ca.SX.sym("carry", CARRY)
    uk = ca.SX.sym("u", NU)
    sp = ca.SX.sym("stage", STAGE_PARAMS)
    gp = ca.SX.sym("globals", GLOBAL_PARAMS)
    step = model_step_function(cfg, vehicle)
    w = cfg.weights
    L = vehicle.wheelbase
    ops = _ops(cfg.small_angle, cfg.throttle_smoothing)
    slip = slip_model(vehicle) if cfg.tyre_slip else None
    xk, prev, epsi = carry[:NX], carry[NX:NX + NU], carry[NX + NU]
    xr, yr, psir, vref, vmax, kap = (sp[i] for i in range(STAGE_PARAMS))
    v_start, c = gp[0], gp[1:5]
    off = cfg.pose_offset
    sq = ca.sqrt
    delta = uk[0] * vehicle.max_steer
    x_next = step(xk, uk, kap)
    if cfg.target == "poly3":
        # The lake-track controller's error states: cte from the previous stage's heading error.
        v_ = xk[3]
        e_lat = (_poly(c, xk[0]) - xk[1]) + v_ * ca.sin(epsi) * cfg.dt
        epsi_next = (xk[2] - ca.atan(_dpoly(c, xk[0]))) + v_ / L * delta * cfg.dt
        e_psi = epsi_next
    else:
        px = x_next[0] + off * ca.cos(x_next[2])
        py = x_next[1] + off * ca.sin(x_next[2])
        e_lat = -(px - xr) * ca.sin(psir) + (py - yr) * ca.cos(psir)
        e_psi = x_next[2] - psir
        if cfg.tyre_slip:
            # Direction of travel of the pose point rather than the body heading.
            e_psi = e_psi + slip.rear_slip(x_next[3] ** 2 * kap) + off * kap
        epsi_next = epsi
    # Steering-rate weight grows with speed squared above steer_rate_speed (a lateral-jerk-like
    # penalty: the same steering change yields v^2/L times the lateral acceleration change).
    v_rate = cfg.steer_rate_speed
    rate_scale = ca.fmax(1.0, (v_start / v_rate) ** 2) if v_rate > 0 else 1.0
    res = [
        sq(w.cte) * e_lat,
        sq(w.epsi) * e_psi,
        sq(w.v) * (x_next[3] - vref),
        sq(w.steer) * delta,
        sq(w.throttle) * uk[1],
        sq(w.steer_rate) * rate_scale * (uk[0] - prev[0]) * vehicle.max_steer,
        sq(w.throttle_rate) * (uk[1] - prev[1]),
    ]
    if cfg.lateral_accel_limit:
        if cfg.friction_circle:
            # Combined grip: sqrt(a_x^2 + a_y^2) <= a_lat_max with a_y = v^2 kappa_ref and a_x
            # the model's longitudinal acceleration (drag included, as in the plant's ellipse).
            a_x = longitudinal_model(cfg, vehicle, xk[3], uk[1], ops)
            a_y = xk[3] ** 2 * kap
            total = ca.sqrt(a_x * a_x + a_y * a_y + 1e-6)
            res.append(sq(w.speed_limit) * ca.fmax(total - cfg.a_lat_max, 0.0))
        else:
            res.append(sq(w.speed_limit) * ca.fmax(x_next[3] - vmax, 0.0))
    carry_next = ca.vertcat(x_next, uk, epsi_next)
    return ca.Function("mpc_stage", [carry, uk, sp, gp], [carry_next, ca.vertcat(*res)],
                       ["carry", "u", "stage", "globals"], ["carry_next", "residual"])


def _poly(c: Any, x: Any) -> Any:
    """The cubic ``c0 + c1 x + c2 x^2 + c3 x^3``."""
    return c[0] + x * (c[1] + x * (c[2] + x * c[3]))


def _dpoly(c: Any, x: Any) -> Any:
    """Its slope ``dy/dx``."""
    return c[1] + x * (2.0 * c[2] + x * 3.0 * c[3])


def _split_parameters(p: Any, lay: ProblemLayout) -> tuple[Any, Any, Any]:
    """``(initial carry, stage params (6, N), globals (5,))`` from the parameter vector ``p``."""
    x0, u_prev, c = p[lay.x0], p[lay.u_prev], p[lay.poly]
    epsi0 = x0[2] - ca.atan(_dpoly(c, x0[0]))
    stage = ca.reshape(p[lay.xr.start: lay.kappa.stop], lay.n, STAGE_PARAMS).T
    return ca.vertcat(x0, u_prev, epsi0), stage, ca.vertcat(x0[3], c)


def build_problem(cfg: Any, vehicle: VehicleParams) -> Problem:
    """Build the condensed least-squares problem for configuration ``cfg`` (an ``MPCConfig``).

    :func:`stage_function` chained over the N stages (state k+1 from control k); the rates of the
    first control are taken against ``u_prev``, the last command sent.
    """
    n = cfg.N
    lay = ProblemLayout(n, state_size(cfg))
    u = ca.SX.sym("u", NU * n)
    p = ca.SX.sym("p", lay.size)
    stage = stage_function(cfg, vehicle)
    carry, sp, gp = _split_parameters(p, lay)
    states, res = [p[lay.x0]], []
    for k in range(n):
        carry, r = stage(carry, u[NU * k: NU * (k + 1)], sp[:, k], gp)
        res.append(r)
        states.append(carry[:NX])
    sb, tb = cfg.steer_bound, cfg.throttle_bounds
    return Problem(
        u=u,
        p=p,
        residual=ca.vertcat(*res),
        lbu=[-sb, tb[0]] * n,
        ubu=[sb, tb[1]] * n,
        states=ca.horzcat(*states),
        layout=lay,
        gauss_newton=_gauss_newton_function(stage, lay),
    )


def _gauss_newton_function(stage: ca.Function, lay: ProblemLayout) -> ca.Function:
    """``(u (2N), p) -> (residual, jacobian d residual / d u)`` by forward sensitivities (MX).

    The derivatives of one stage (:func:`stage_function` with respect to its carry and control,
    a small SX function generated once) chained through the horizon with sparse matrix products:
    ``dr_k/du = R_c S_k + R_u E_k`` and ``S_{k+1} = C_c S_k + C_u E_k`` (``S_k`` the carry's
    sensitivity, ``E_k`` selecting control k). The generated code grows linearly with N; the
    expanded SX Jacobian and its ``J'J`` grow as ~N^2.5 (gcc took 48 s and 1.3 GB at N = 30).
    """
    n = lay.n
    carry_s = ca.SX.sym("carry", CARRY)
    u_s = ca.SX.sym("u", NU)
    sp_s = ca.SX.sym("stage", STAGE_PARAMS)
    gp_s = ca.SX.sym("globals", GLOBAL_PARAMS)
    c_next, r = stage(carry_s, u_s, sp_s, gp_s)
    derivs = ca.Function("mpc_stage_derivatives", [carry_s, u_s, sp_s, gp_s],
                         [c_next, r, ca.jacobian(c_next, carry_s), ca.jacobian(c_next, u_s),
                          ca.jacobian(r, carry_s), ca.jacobian(r, u_s)])
    u = ca.MX.sym("u", NU * n)
    p = ca.MX.sym("p", lay.size)
    carry, sp, gp = _split_parameters(p, lay)
    sens = ca.MX(CARRY, NU * n)  # the initial carry does not depend on the controls
    res, rows = [], []
    for k in range(n):
        carry, r_k, c_c, c_u, r_c, r_u = derivs(carry, u[NU * k: NU * (k + 1)], sp[:, k], gp)

        def place(block: ca.MX) -> ca.MX:
            return ca.horzcat(ca.MX(block.size1(), NU * k), block, ca.MX(block.size1(), NU * (n - k - 1)))

        res.append(r_k)
        rows.append(ca.mtimes(r_c, sens) + place(r_u))
        sens = ca.mtimes(c_c, sens) + place(c_u)
    return ca.Function("mpc_gauss_newton", [u, p], [ca.vertcat(*res), ca.vertcat(*rows)],
                       ["u", "p"], ["residual", "jacobian"])
