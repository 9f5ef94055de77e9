"""The contouring MPC's optimal control problem: progress along a reference line, built once.

The condensed least-squares form of :mod:`agents.mpc_model` (so the same code-generated
Gauss-Newton SQP solves it), with Liniger's contouring formulation (Liniger, Domahidi and
Morari, "Optimization-based autonomous racing of 1:43 scale RC cars", 2015):

* **states** (car frame at the solve's start, rear axle, as the MPC): ``x, y, psi, v`` of the
  MPC's kinematic model with the dynamic plant's tyre slip (:func:`agents.mpc_model.model_step_function`)
  and the **progress** ``theta`` (m along the reference line) with ``theta' = v_theta``;
* **inputs** per stage: normalised steering and throttle, and the progress speed ``v_theta``
  (m/s, a virtual input);
* **errors** of the pose point from the reference at ``theta``: the *contouring* error ``e_c``
  (across the line, positive left) and the *lag* error ``e_l`` (along it). The line near stage
  ``k`` is its second-order expansion about the progress ``theta_hat_k`` the stage is expected at
  (a parameter: point, heading, curvature), as Liniger linearises about the previous solution;
* **objective** (every term a square times its weight): contouring and lag errors, progress speed
  below a target (``v_theta - v_target``: the progress reward in least-squares form), heading
  error to the line (small, damping), steering, and the rates of all three inputs;
* **constraints**, softened with a quadratic slack penalty so every QP is feasible: the track
  edges ``-right_k <= e_c <= left_k`` (the edges less half the car and a margin, measured from the
  line), the tyres' friction ellipse ``sqrt(a_x^2 + a_y^2) <= grip_scale mu g`` with the model's
  longitudinal acceleration and ``a_y = v^2 tan(delta) / L``, and a speed cap ``v <= v_cap_k``
  (the quasi-steady-state speed of the line at ``theta_hat_k``: what the car can still brake from
  beyond the horizon), and a floor ``v >= 0`` (the model's brakes would drive it backwards
  through zero, the plant's stop there); inputs are boxed.

Units: metres, seconds, radians, m/s. Parameter layout: :class:`ContouringLayout`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from mpc_gym.vehicle import VehicleParams

from .mpc_model import Problem, _ops, longitudinal_model, model_step_function, slip_model

__all__ = ["ContouringLayout", "STAGE_FIELDS", "build_contouring_problem", "NX", "NU"]

NX = 5
"""State dimension: x, y, psi, v (the MPC's model) and the progress theta."""
NU = 3
"""Inputs per stage: normalised steering, throttle and the progress speed v_theta (m/s)."""
STAGE_FIELDS = ("xr", "yr", "psir", "kappa", "theta_hat", "left", "right", "v_cap", "v_target", "kappa_car")
"""Per-stage parameters: reference point (m) and heading (rad) at ``theta_hat``, its curvature (1/m),
``theta_hat`` (m), room to the left and right of the line (m), the speed cap and the progress
target (m/s), and the curvature the car is expected to drive there (1/m, the line's: the tyre-slip
correction's lateral acceleration ``v^2 kappa_car``)."""


@dataclass(frozen=True)
class ContouringLayout:
    """Offsets of the parameter vector for horizon ``n``: the initial state (x, y, psi, v, theta),
    the last inputs sent (3), then each of :data:`STAGE_FIELDS` as a block of ``n``."""

    n: int

    @property
    def x0(self) -> slice:
        return slice(0, NX)

    @property
    def u_prev(self) -> slice:
        return slice(NX, NX + NU)

    def field(self, name: str) -> slice:
        """The block of stage parameter ``name`` (one of :data:`STAGE_FIELDS`)."""
        start = NX + NU + STAGE_FIELDS.index(name) * self.n
        return slice(start, start + self.n)

    @property
    def size(self) -> int:
        return NX + NU + len(STAGE_FIELDS) * self.n


def _soft_excess(value: Any, limit: Any, width: float) -> Any:
    """The slack of a softened upper bound, ``max(0, value - limit)`` with its kink rounded over
    ``width`` (units of ``value``): ``0.5 (e + sqrt(e^2 + width^2))``, ``e = value - limit``.

    Rounded so that Gauss-Newton does not cycle across the kink when the car rides a bound (the
    speed cap, the grip limit). It is positive and rises monotonically: about ``width^2 / (4 |e|)``
    well inside the bound, ``width / 2`` on it, ``e`` beyond, so its square only ever pushes away
    from the bound. (Shifted down by ``width / 2`` to be zero on the bound, it was ``-width / 2``
    inside: its square then pulled the plan *onto* every bound, the car rode the soft edge on the
    straights and the v >= 0 floor braked.)
    """
    e = value - limit
    return 0.5 * (e + ca.sqrt(e * e + width * width))


def build_contouring_problem(cfg: Any, vehicle: VehicleParams) -> Problem:
    """The condensed contouring problem for an ``MPCCConfig`` ``cfg`` (see the module docstring)."""
    n = cfg.N
    lay = ContouringLayout(n)
    u = ca.SX.sym("u", NU * n)
    p = ca.SX.sym("p", lay.size)
    step = model_step_function(cfg, vehicle)
    ops = _ops(cfg.small_angle, cfg.throttle_smoothing)
    slip = slip_model(vehicle) if cfg.tyre_slip else None
    w = cfg.contouring_weights
    sq = ca.sqrt
    stage = {name: p[lay.field(name)] for name in STAGE_FIELDS}
    x = p[lay.x0]
    prev = p[lay.u_prev]
    v_start = x[3]
    rate_scale = ca.fmax(1.0, (v_start / cfg.steer_rate_speed) ** 2) if cfg.steer_rate_speed > 0 else 1.0
    states, res = [x], []
    for k in range(n):
        uk = u[NU * k: NU * (k + 1)]
        kap = stage["kappa"][k]
        kap_car = stage["kappa_car"][k]
        car = step(x[:4], uk[:2], kap_car)
        theta = x[4] + cfg.dt * uk[2]
        # The pose point and its errors from the line's second-order expansion about theta_hat.
        px = car[0] + cfg.pose_offset * ca.cos(car[2])
        py = car[1] + cfg.pose_offset * ca.sin(car[2])
        psir = stage["psir"][k]
        tx, ty = ca.cos(psir), ca.sin(psir)
        d = theta - stage["theta_hat"][k]
        rx = stage["xr"][k] + tx * d - 0.5 * kap * d * d * ty
        ry = stage["yr"][k] + ty * d + 0.5 * kap * d * d * tx
        ex, ey = px - rx, py - ry
        head = psir + kap * d  # the line's heading at theta
        ch, sh = ca.cos(head), ca.sin(head)
        e_lag = ch * ex + sh * ey
        e_con = -sh * ex + ch * ey
        e_psi = car[2] - head
        if slip is not None:  # the direction of travel of the pose point, not the body's heading
            e_psi = e_psi + slip.rear_slip(car[3] ** 2 * kap_car) + cfg.pose_offset * kap_car
        delta = uk[0] * vehicle.max_steer
        a_x = longitudinal_model(cfg, vehicle, x[3], uk[1], ops)
        a_y = x[3] ** 2 * ca.tan(delta) / vehicle.wheelbase
        a_tot = ca.sqrt(a_x * a_x + a_y * a_y + 1e-6)
        res += [
            sq(w.contour) * e_con,
            sq(w.lag) * e_lag,
            sq(w.heading) * e_psi,
            sq(w.progress) * (uk[2] - stage["v_target"][k]),
            sq(w.steer) * delta,
            sq(w.steer_rate) * rate_scale * (uk[0] - prev[0]) * vehicle.max_steer,
            sq(w.throttle_rate) * (uk[1] - prev[1]),
            sq(w.progress_rate) * (uk[2] - prev[2]),
            sq(w.edge) * _soft_excess(e_con, stage["left"][k], 0.1),
            sq(w.edge) * _soft_excess(-e_con, stage["right"][k], 0.1),
            sq(w.tyre) * _soft_excess(a_tot, cfg.grip_scale * vehicle.max_lateral_accel, 0.5),
            sq(w.speed_cap) * _soft_excess(car[3], stage["v_cap"][k], 0.5),
            # The model brakes through zero into reverse (the plant stops): a floor at 0 m/s keeps
            # the plan out of that branch, and gives the throttle a gradient when the car stands.
            sq(w.speed_cap) * _soft_excess(-car[3], 0.0, 0.5),
        ]
        x = ca.vertcat(car, theta)
        prev = uk
        states.append(x)
    residual = ca.vertcat(*res)
    sb, tb = cfg.steer_bound, cfg.throttle_bounds
    gauss_newton = ca.Function("mpcc_gauss_newton", [u, p], [residual, ca.jacobian(residual, u)], ["u", "p"],
                               ["residual", "jacobian"])
    return Problem(u=u, p=p, residual=residual, lbu=[-sb, tb[0], 0.0] * n, ubu=[sb, tb[1], cfg.v_theta_max] * n,
                   states=ca.horzcat(*states), layout=lay, gauss_newton=gauss_newton, nu=NU)
