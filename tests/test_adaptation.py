"""The online grip estimate (agents.adaptation.ModelGripEstimator) and the MPC's friction-circle throttle."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agents.adaptation import ModelGripEstimator
from mpc_gym.task import TaskSpec
from mpc_gym.vehicle import SCALAR_OPS, VehicleParams, dynamic_step


def _steady_circle(mu: float, v: float, steering: float, seconds: float = 6.0) -> list[tuple[float, float, float, float]]:
    """Observations (psi, speed, steering, throttle) of the dynamic plant with friction ``mu`` driven
    at a constant steering (normalised) and the throttle that holds ``v`` m/s against drag."""
    task = TaskSpec()
    car = replace(task.vehicle, mu=mu)
    throttle = (car.drag_coefficient * v * v + car.rolling_resistance) / car.max_drive_accel
    r0 = v * math.tan(steering * car.max_steer) / car.wheelbase
    state = (0.0, 0.0, 0.0, v, car.lr * r0, r0)
    out = [(0.0, v, steering, throttle)]
    for _ in range(int(round(seconds / task.control_dt))):
        for _ in range(task.substeps):
            state = dynamic_step(state, steering * car.max_steer, throttle, task.physics_dt, car, SCALAR_OPS)
        out.append((state[2], state[3], steering, throttle))
    return out


def _estimate(observations: list[tuple[float, float, float, float]]) -> ModelGripEstimator:
    est = ModelGripEstimator(TaskSpec())
    for obs in observations:
        est.observe(*obs)
    return est


@pytest.mark.parametrize("mu", [0.6, 0.7])
def test_steady_circle_beyond_the_grip_reads_the_plants_mu(mu: float) -> None:
    # 20 m/s at 0.15 of the lock (3.75 degrees): the kinematic circle asks
    # v^2 tan(delta) / L = 400 * 0.0655 / 2.67 = 9.8 m/s^2, more than mu g (5.9 and 6.9 m/s^2):
    # the front tyres saturate and only the candidate with the plant's grip predicts the heading.
    est = _estimate(_steady_circle(mu, 20.0, 0.15))
    assert est.mu == pytest.approx(mu, abs=0.051)
    assert est.scale == pytest.approx((est.mu - est.margin) / 1.0)


def test_dry_circle_and_gentle_wet_circle_keep_the_nominal_grip() -> None:
    # The same circle on the dry car settles near 5.8 m/s^2, 59 % of its grip: every candidate at
    # or above that predicts the same, so the estimate stays nominal (scale 1).
    assert _estimate(_steady_circle(1.0, 20.0, 0.15)).scale == 1.0
    # On mu = 0.6 at about 2 m/s^2 (a third of its grip) the tyres are linear: the grip is
    # unobservable, and the estimate must not move on no evidence.
    gentle = 2.0 * 2.67 / 400.0 / VehicleParams().max_steer  # normalised steering for 2 m/s^2
    assert _estimate(_steady_circle(0.6, 20.0, gentle)).scale == 1.0


def test_estimate_ignores_bad_input_and_resets() -> None:
    est = _estimate(_steady_circle(0.6, 20.0, 0.15))
    low = est.mu
    assert est.observe(float("nan"), 20.0, 0.1, 0.2) == est.scale and est.mu == low
    est.reset()
    assert est.mu == 1.0 and est.scale == 1.0
    with pytest.raises(ValueError, match="forget"):
        ModelGripEstimator(TaskSpec(), forget=1.0)
    with pytest.raises(ValueError, match="grid"):
        ModelGripEstimator(TaskSpec(), grid=(0.0, 1.0))


def test_ellipse_throttle_leaves_the_lateral_grip() -> None:
    from agents.mpc import MPCAgent, MPCConfig

    agent = MPCAgent.from_task(TaskSpec(), MPCConfig.default(grip_estimator="model", grip_ellipse=True))
    veh = agent.vehicle
    agent._v_apply, agent._kappa_apply = 20.0, 0.0
    assert agent._ellipse_throttle(0.0, 1.0) == 1.0  # straight: the whole circle is free to drive with
    # Lateral demand 20^2 / 50 = 8 m/s^2 in a circle of 0.9 * 9.81 = 8.83: sqrt(8.83^2 - 8^2) = 3.74
    # m/s^2 is left, plus the drag at 20 m/s, over the 5 m/s^2 of full throttle.
    agent._kappa_apply = 1 / 50.0
    drag = veh.drag_coefficient * 400.0 + veh.rolling_resistance
    left = math.sqrt((0.9 * veh.max_lateral_accel) ** 2 - 64.0)
    assert agent._ellipse_throttle(0.0, 1.0) == pytest.approx((drag + left) / veh.max_drive_accel)
    # Steering at the lock asks more than the circle: no drive beyond the drag, braking at 0.3 R.
    assert agent._ellipse_throttle(1.0, 1.0) == pytest.approx(drag / veh.max_drive_accel)
    assert agent._ellipse_throttle(1.0, -1.0) == pytest.approx((drag - 0.3 * 0.9 * veh.max_lateral_accel)
                                                               / veh.max_brake_accel)


def test_grip_agent_drives_a_wet_episode_without_raising() -> None:
    from agents.evaluation import run_episode
    from agents.mpc import MPCAgent, MPCConfig
    from benchmarks.suite.robustness import ABLATION_VARIANTS
    from mpc_gym.env import TrackFollowEnv

    env = TrackFollowEnv("circle", scenario="wet", laps=1, max_time=15.0)
    agent = MPCAgent.for_env(env, MPCConfig.default(**ABLATION_VARIANTS["grip_model"]))
    assert agent.vehicle.mu == 1.0  # the agent is built from the task: the nominal car, never the plant's
    record, trace = run_episode(agent, env, seed=0)
    stats = agent.solve_stats()
    assert stats["estimate_errors"] == 0 and stats["solves"] > 100
    assert np.all(np.isfinite(trace["steering"])) and np.all(np.isfinite(trace["throttle"]))
    assert agent.grip_estimate.mu <= 1.0
