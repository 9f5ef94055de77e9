"""The online grip estimate (agents.adaptation.ModelGripEstimator) and the MPC's friction-circle throttle."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agents.adaptation import ModelGripEstimator
from mpc_gym.task import TaskSpec
from mpc_gym.vehicle import SCALAR_OPS, VehicleParams, dynamic_step


def _steady_circle(mu: float, v: float, steering: float, seconds: float = 6.0, run_in: float = 2.0,
                   heading_noise: float = 0.0, seed: int = 0) -> list[tuple[float, float, float, float]]:
    """Observations (psi, speed, steering, throttle) of the dynamic plant with friction ``mu`` driven
    straight for ``run_in`` s, then at a constant steering (normalised) for ``seconds``, at the
    throttle that holds ``v`` m/s against drag; ``heading_noise`` rad (std) of Gaussian noise on the
    observed heading, seeded. (A car drives straight before it corners: the estimator learns its
    sensor's noise there.)"""
    task = TaskSpec()
    car = replace(task.vehicle, mu=mu)
    throttle = (car.drag_coefficient * v * v + car.rolling_resistance) / car.max_drive_accel
    rng = np.random.default_rng(seed)
    state = (0.0, 0.0, 0.0, v, 0.0, 0.0)
    out = [(0.0, v, 0.0, throttle)]
    n_in = int(round(run_in / task.control_dt))
    for i in range(n_in + int(round(seconds / task.control_dt))):
        steer = 0.0 if i < n_in else steering
        for _ in range(task.substeps):
            state = dynamic_step(state, steer * car.max_steer, throttle, task.physics_dt, car, SCALAR_OPS)
        out.append((state[2] + heading_noise * rng.standard_normal(), state[3], steer, throttle))
    return out


def _estimate(observations: list[tuple[float, float, float, float]]) -> ModelGripEstimator:
    est = ModelGripEstimator(TaskSpec())
    for obs in observations:
        est.observe(*obs)
    return est


@pytest.mark.parametrize("mu", [0.6, 0.7])
def test_steady_circle_beyond_the_grip_reads_the_plants_mu(mu: float) -> None:
    # 20 m/s at 0.25 of the lock (6.25 degrees) after a straight: the kinematic circle asks
    # v^2 tan(delta) / L = 400 * 0.1095 / 2.67 = 16 m/s^2, far more than mu g (5.9 and 6.9 m/s^2):
    # the front tyres saturate and only the candidate with the plant's grip predicts the heading.
    est = _estimate(_steady_circle(mu, 20.0, 0.25))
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


def test_noise_level_is_learned_on_the_straight() -> None:
    # Heading noise of 0.01 rad (std) per observation: over a span of 5 periods the per-period
    # innovation carries the noise of two headings, sqrt(2) * 0.01 / 5 = 0.0028 rad. The agent is
    # not told it; it measures it where every candidate predicts the same (the straight), and
    # without noise it measures (nearly) none.
    noisy = ModelGripEstimator(TaskSpec())
    for obs in _steady_circle(1.0, 20.0, 0.0, seconds=20.0, heading_noise=0.01, seed=3):
        noisy.observe(*obs)
    assert noisy.noise == pytest.approx(math.sqrt(2) * 0.01 / noisy.span, rel=0.2)
    assert noisy.sigma_eff == pytest.approx(math.hypot(noisy.sigma, noisy.noise))
    clean = _estimate(_steady_circle(1.0, 20.0, 0.0, seconds=20.0))
    assert clean.noise < 1e-4 and clean.sigma_eff == pytest.approx(clean.sigma, rel=0.01)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heading_noise_on_the_dry_car_is_not_lost_grip(seed: int) -> None:
    # The dry car (the nominal grip) on the 0.25 circle corners at about 7.6 m/s^2, 77 % of its
    # grip, where the low-grip candidates predict less yaw; 0.01 rad of heading noise per
    # observation (14 times the 0.002 rad the model is trusted to) must not read as lost grip:
    # over 20 s (400 periods) the estimate stays at the nominal grip, within the grid's 0.05.
    est = ModelGripEstimator(TaskSpec())
    lowest = 1.0
    for obs in _steady_circle(1.0, 20.0, 0.25, seconds=20.0, heading_noise=0.01, seed=seed):
        est.observe(*obs)
        lowest = min(lowest, est.mu)
    assert lowest >= 0.95 - 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lost_grip_is_still_found_under_heading_noise(seed: int) -> None:
    # mu = 0.7 on the same circle: beyond its grip the car makes less yaw than the dry candidates
    # predict, by far more than the noise; the estimate falls to the plant's grip (within the grid's
    # spacing and the noise: 0.6 to 0.75) within 1.5 s of turning in.
    est = ModelGripEstimator(TaskSpec())
    obs = _steady_circle(0.7, 20.0, 0.25, seconds=6.0, heading_noise=0.01, seed=seed)
    turn_in = int(round(2.0 / TaskSpec().control_dt))
    for i, o in enumerate(obs):
        est.observe(*o)
        if i == turn_in + 30:
            assert est.mu <= 0.75 + 1e-9
    assert 0.6 - 1e-9 <= est.mu <= 0.75 + 1e-9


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
    with pytest.raises(ValueError, match="span"):
        ModelGripEstimator(TaskSpec(), span=0)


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
    # Steering at the lock asks more than the circle: no drive beyond the drag; braking is limited
    # by the road's 8 m/s^2 alone (what is left of the circle, 3.74 m/s^2, more than 0.3 R = 2.65).
    assert agent._ellipse_throttle(1.0, 1.0) == pytest.approx(drag / veh.max_drive_accel)
    assert agent._ellipse_throttle(1.0, -1.0) == pytest.approx((drag - left) / veh.max_brake_accel)
    # A road bending more than the circle allows: braking keeps 0.3 R.
    agent._kappa_apply = 1 / 30.0
    assert agent._ellipse_throttle(0.0, -1.0) == pytest.approx((drag - 0.3 * 0.9 * veh.max_lateral_accel)
                                                               / veh.max_brake_accel)
    # On a straight, a steering spike (sensor noise) takes no brakes away: full braking.
    agent._kappa_apply = 0.0
    assert agent._ellipse_throttle(1.0, -1.0) == -1.0
    assert agent._ellipse_throttle(1.0, 1.0) == pytest.approx(drag / veh.max_drive_accel)
    # A car yawing at 0.4 rad/s on a straight road with the wheels straight (its tail sliding out):
    # v r = 8 m/s^2 of its grip in use, so the drive is limited as in the 50 m corner.
    dt = agent.task.control_dt
    for k in range(3):
        agent._headings.append(0.4 * dt * k)
    assert agent._yaw_rate() == pytest.approx(0.4)
    assert agent._ellipse_throttle(0.0, 1.0) == pytest.approx((drag + left) / veh.max_drive_accel)
    assert agent._ellipse_throttle(0.0, -1.0) == -1.0  # braking: the road's straight, so not limited
    agent.reset()
    assert agent._yaw_rate() == 0.0 and agent._ellipse_throttle(0.0, 1.0) == 1.0
    # Planned at 0.6 of the grip where the command acts (the grip map's prior) with the estimate at
    # the nominal grip: the drive keeps to the small circle, braking has the estimated one.
    agent._v_apply, agent._kappa_apply, agent._scale_here = 20.0, 1 / 50.0, 0.6
    assert agent._ellipse_throttle(0.0, 1.0) == pytest.approx(drag / veh.max_drive_accel)  # 8 > 0.6 * 8.83
    assert agent._ellipse_throttle(0.0, -1.0) == pytest.approx((drag - left) / veh.max_brake_accel)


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
