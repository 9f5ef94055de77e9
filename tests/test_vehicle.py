"""Analytic checks of the vehicle models (mpc_gym.vehicle)."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from mpc_gym.vehicle import (
    CASADI_OPS, ELLIPSE_CAP, NUMPY_OPS, SCALAR_OPS, VehicleParams, dynamic_step, kinematic_rhs, kinematic_step,
    kinematic_steering, lateral_grip_share, longitudinal_accel,
)

P = VehicleParams()
DT = 0.01


def drive(step, state, delta, throttle, seconds, p=P):
    for _ in range(round(seconds / DT)):
        state = step(state, delta, throttle, DT, p, SCALAR_OPS)
    return state


def test_straight_line_distance_at_constant_speed():
    # Zero net acceleration: throttle that exactly balances drag + rolling resistance at 20 m/s.
    v = 20.0
    balance = (P.drag_coefficient * v * v + P.rolling_resistance) / P.max_drive_accel
    x, y, psi, v_end = drive(kinematic_step, (0.0, 0.0, 0.0, v), 0.0, balance, 2.0)
    assert x == pytest.approx(40.0, abs=1e-6)
    assert y == pytest.approx(0.0, abs=1e-12)
    assert v_end == pytest.approx(20.0, abs=1e-9)


def test_kinematic_circle_radius_is_wheelbase_over_tan_delta():
    delta = 0.2
    v = 10.0
    balance = (P.drag_coefficient * v * v + P.rolling_resistance) / P.max_drive_accel
    radius = P.wheelbase / math.tan(delta)
    period = 2 * math.pi * radius / v
    xs, ys = [], []
    state = (0.0, 0.0, 0.0, v)
    for _ in range(round(period / DT)):
        state = kinematic_step(state, delta, balance, DT, P, SCALAR_OPS)
        xs.append(state[0])
        ys.append(state[1])
    # Centre of the circle is at (0, R) for a car starting at the origin heading +x, turning left.
    r = np.hypot(np.array(xs), np.array(ys) - radius)
    assert np.max(np.abs(r - radius)) < 1e-4 * radius
    assert max(ys) == pytest.approx(2 * radius, rel=1e-3)


def test_full_throttle_tops_out_at_top_speed():
    state = drive(kinematic_step, (0.0, 0.0, 0.0, 0.0), 0.0, 1.0, 200.0)
    assert state[3] == pytest.approx(P.top_speed, abs=1e-3)


def test_braking_stops_without_reversing():
    state = drive(kinematic_step, (0.0, 0.0, 0.0, 10.0), 0.0, -1.0, 5.0)
    assert state[3] == 0.0
    # Stopping distance close to v^2 / (2 a) with drag helping a little.
    assert state[0] < 10.0**2 / (2 * P.max_brake_accel) + 0.2


def test_kinematic_and_dynamic_agree_at_low_speed_and_steering():
    delta, v, seconds = 0.03, 5.0, 4.0
    balance = (P.drag_coefficient * v * v + P.rolling_resistance) / P.max_drive_accel
    kin = drive(kinematic_step, (0.0, 0.0, 0.0, v), delta, balance, seconds)
    # The dynamic model is referenced at the centre of gravity; the kinematic at the rear axle.
    dyn = drive(dynamic_step, (P.lr, 0.0, 0.0, v, 0.0, 0.0), delta, balance, seconds)
    rear_x = dyn[0] - P.lr * math.cos(dyn[2])
    rear_y = dyn[1] - P.lr * math.sin(dyn[2])
    travelled = v * seconds
    assert math.hypot(rear_x - kin[0], rear_y - kin[1]) < 0.02 * travelled
    assert dyn[3] == pytest.approx(kin[3], abs=0.05)
    # Steady-state yaw rate of the linear single-track model: r = v delta / (L + K v^2), with the
    # understeer gradient K = m / L (lr / Cf - lf / Cr).
    understeer = P.mass / P.wheelbase * (P.lr / P.cornering_stiffness_front - P.lf / P.cornering_stiffness_rear)
    assert dyn[5] == pytest.approx(v * delta / (P.wheelbase + understeer * v * v), rel=0.01)
    assert kin[2] / seconds == pytest.approx(v * math.tan(delta) / P.wheelbase, rel=1e-9)


def test_dynamic_lateral_acceleration_saturates_at_grip():
    # Full lock at 30 m/s asks for far more than mu g; the tyres cannot deliver it.
    state = (0.0, 0.0, 0.0, 30.0, 0.0, 0.0)
    kinematic_demand = 30.0**2 * math.tan(P.max_steer) / P.wheelbase
    assert kinematic_demand > 10 * P.max_lateral_accel
    peak = 0.0
    for _ in range(200):
        new = dynamic_step(state, P.max_steer, 0.0, DT, P, SCALAR_OPS)
        # Lateral acceleration in the body frame: vy' + vx r.
        lateral = (new[4] - state[4]) / DT + new[3] * new[5]
        peak = max(peak, abs(lateral))
        state = new
    assert peak < 1.02 * P.max_lateral_accel
    assert peak > 0.5 * P.max_lateral_accel


def test_dynamic_starts_from_standstill():
    state = drive(dynamic_step, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.3, 0.5, 3.0)
    assert all(math.isfinite(c) for c in state)
    assert state[3] > 5.0


@pytest.mark.parametrize("step,n", [(kinematic_step, 4), (dynamic_step, 6)])
def test_one_definition_for_floats_numpy_and_casadi(step, n):
    rng = np.random.default_rng(0)
    states = rng.uniform([-5, -5, -1, 2, -0.5, -0.3][:n], [5, 5, 1, 40, 0.5, 0.3][:n], size=(16, n))
    deltas = rng.uniform(-0.4, 0.4, 16)
    throttles = rng.uniform(-1, 1, 16)
    batch = step(tuple(states.T), deltas, throttles, DT, P, NUMPY_OPS)
    sym_x = ca.SX.sym("x", n)
    sym_u = ca.SX.sym("u", 2)
    out = step(tuple(sym_x[i] for i in range(n)), sym_u[0], sym_u[1], DT, P, CASADI_OPS)
    f = ca.Function("f", [sym_x, sym_u], [ca.vertcat(*out)])
    for i in range(16):
        scalar = step(tuple(states[i]), deltas[i], throttles[i], DT, P, SCALAR_OPS)
        symbolic = np.array(f(states[i], [deltas[i], throttles[i]])).ravel()
        np.testing.assert_allclose([b[i] for b in batch], scalar, rtol=0, atol=1e-12)
        np.testing.assert_allclose(symbolic, scalar, rtol=0, atol=1e-10)


def test_longitudinal_map_signs():
    assert longitudinal_accel(0.0, 1.0, P, SCALAR_OPS) == pytest.approx(P.max_drive_accel - P.rolling_resistance)
    assert longitudinal_accel(0.0, -1.0, P, SCALAR_OPS) == pytest.approx(-P.max_brake_accel - P.rolling_resistance)


@pytest.mark.parametrize("field,value", [("mass", -1.0), ("mu", 0.0), ("lf", 3.0), ("top_speed", float("nan"))])
def test_bad_params_rejected(field, value):
    with pytest.raises(ValueError, match=field if field != "lf" else "lf"):
        dataclasses.replace(P, **{field: value})


def test_kinematic_steering_inverts_the_kinematic_yaw_rate():
    p = VehicleParams()
    kappa = np.array([-0.05, 0.0, 0.01, 0.1])           # 1/m: radii 20 m right, straight, 100 m and 10 m left
    delta = kinematic_steering(kappa, p.wheelbase)
    v = 12.0
    yaw_rate = kinematic_rhs((0.0, 0.0, 0.0, v), delta, 0.0, p, NUMPY_OPS)[2]
    np.testing.assert_allclose(yaw_rate, v * kappa, rtol=1e-12)  # a steady turn of that curvature
    assert float(kinematic_steering(0.1, 2.67)) == pytest.approx(np.arctan(0.267), rel=1e-12)


def test_lateral_grip_share_is_the_friction_ellipse_in_every_backend():
    g = P.max_lateral_accel   # mu g, m/s^2
    assert lateral_grip_share(0.0, P, SCALAR_OPS) == 1.0
    assert lateral_grip_share(-0.6 * g, P, SCALAR_OPS) == pytest.approx(0.8)   # 3-4-5: braking at 0.6 mu g
    assert lateral_grip_share(2.0 * g, P, SCALAR_OPS) == pytest.approx(math.sqrt(1.0 - ELLIPSE_CAP))
    ax = np.array([-1.5, -0.6, 0.0, 0.3]) * g
    expected = [lateral_grip_share(float(a), P, SCALAR_OPS) for a in ax]
    np.testing.assert_allclose(lateral_grip_share(ax, P, NUMPY_OPS), expected, rtol=1e-12)
    sym = ca.SX.sym("ax")
    f = ca.Function("share", [sym], [lateral_grip_share(sym, P, CASADI_OPS)])
    np.testing.assert_allclose([float(f(a)) for a in ax], expected, rtol=1e-12)
