"""The pure-pursuit baseline: laps on the dynamic plant with delay, bounds, configuration errors."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import mpc_gym  # noqa: F401
from agents.evaluation import run_episode
from agents.geometry import polyline_curvature, rear_axle_offset, to_world_frame
from agents.pure_pursuit import PurePursuitAgent, PurePursuitConfig


def _env(track: str = "circle", plant: str = "dynamic", delay: float = 0.1, laps: int = 1, **kwargs):
    return gym.make("mpc_gym/TrackFollow-v0", track=track, plant=plant, delay=delay, laps=laps, **kwargs)


def test_completes_a_lap_of_circle_on_dynamic_plant_with_delay():
    env = _env()
    agent = PurePursuitAgent.for_env(env)
    record, _ = run_episode(agent, env, seed=0)
    assert record["laps_completed"] == 1
    assert not record["off_track"]
    assert record["max_abs_cte"] < 2.0
    # The circle's grip-limited lap is 2 pi R / sqrt(mu g R) = 14.2 s; the baseline is slower but not crawling.
    assert 14.0 < record["best_lap_time"] < 25.0


def test_completes_a_lap_of_lakeside_with_delay():
    env = _env("lakeside")
    record, _ = run_episode(PurePursuitAgent.for_env(env), env, seed=1)
    assert record["laps_completed"] == 1 and not record["off_track"]


def test_configured_from_env():
    env = _env(delay=0.2)
    agent = PurePursuitAgent.for_env(env)
    assert agent.task is env.unwrapped.task and agent.task.delay == pytest.approx(0.2)
    assert rear_axle_offset(agent.task) == pytest.approx(env.unwrapped.vehicle.lr)
    kin = PurePursuitAgent.for_env(_env(plant="kinematic"))
    assert rear_axle_offset(kin.task) == 0.0
    with pytest.raises(ValueError, match="TaskSpec"):
        PurePursuitAgent(task=env.unwrapped.vehicle)


def test_actions_in_bounds_and_batched_shape():
    env = _env()
    agent = PurePursuitAgent.for_env(env)
    obs, _ = env.reset(seed=0)
    action, state = agent.predict(obs)
    assert action.shape == (2,) and action.dtype == np.float32
    assert np.all(np.abs(action) <= 1.0)
    batched = {k: np.asarray(v)[None] for k, v in obs.items()}
    action_b, _ = agent.predict(batched, episode_start=np.array([True]))
    assert action_b.shape == (1, 2)


def test_degenerate_observation_brakes_instead_of_raising():
    agent = PurePursuitAgent()
    obs = {"waypoints": np.full((20, 2), np.nan), "pose": np.zeros(3), "speed": np.array([10.0]),
           "steering": np.zeros(1), "throttle": np.zeros(1)}
    action, _ = agent.predict(obs)
    assert np.all(np.isfinite(action)) and action[1] < 0


def test_straight_line_ahead_steers_straight_and_accelerates():
    agent = PurePursuitAgent()
    wps = np.column_stack((np.arange(20) * 5.0, np.zeros(20)))
    obs = {"waypoints": wps, "pose": np.zeros(3), "speed": np.array([5.0]),
           "steering": np.zeros(1), "throttle": np.zeros(1)}
    action, _ = agent.predict(obs)
    assert abs(action[0]) < 1e-6 and action[1] > 0.5


def test_curvature_of_a_circle_polyline():
    r = 40.0
    t = np.linspace(0, 1.0, 20)
    pts = np.column_stack((r * np.cos(t), r * np.sin(t)))
    assert np.allclose(polyline_curvature(pts, ends=True), 1.0 / r, rtol=1e-2)
    assert polyline_curvature(np.stack([pts, -pts])).shape == (2, 18)  # a batch of polylines


@pytest.mark.parametrize("bad", [{"lookahead_min": 0.0}, {"a_lat": -1.0}, {"lookahead_max": 1.0},
                                 {"speed_gain": math.nan}])
def test_bad_config_raises(bad):
    with pytest.raises(ValueError):
        PurePursuitConfig(**bad)


def test_batch_of_n_observations_gives_n_actions_or_raises():
    env = _env()
    obs, _ = env.reset(seed=0)
    batch = {k: np.stack([np.asarray(v)] * 3) for k, v in obs.items()}
    with pytest.raises(ValueError, match="batch=3"):
        PurePursuitAgent.for_env(env).predict(batch)
    agent = PurePursuitAgent.from_task(env.unwrapped.task, batch=3)
    actions, _ = agent.predict(batch, episode_start=np.array([True, False, True]))
    single, _ = PurePursuitAgent.for_env(env).predict(obs)
    assert actions.shape == (3, 2)
    np.testing.assert_allclose(actions, np.tile(single, (3, 1)), atol=1e-6)  # one law, batch of one


def test_split_delays_prediction_matches_the_env_after_the_delay():
    """Steering 0.15 s, throttle 0.05 s, kinematic plant: after driving a while, the agent's
    prediction of the rear axle at the end of the longer delay is where the env puts the car when
    the command then sent equals the last one (the prediction holds it past the shorter delay)."""
    env = _env("kidney", plant="kinematic", steer_delay=0.15, throttle_delay=0.05)
    task = env.unwrapped.task
    agent = PurePursuitAgent.for_env(env)
    obs, _ = env.reset(seed=0)
    for _ in range(120):
        action, _ = agent.predict(obs)
        obs, *_ = env.step(action)
    from mpc_gym.pipeline import predict_through_delay

    x, y, psi = obs["pose"]
    now = np.array([[0.0, 0.0, 0.0, float(obs["speed"][0])]])
    pred = predict_through_delay(now, agent.history.commands, task)[0]
    want_xy = to_world_frame(pred[None, :2], x, y, psi)[0]
    hold = agent.history.last[0].astype(np.float32)
    for _ in range(task.steer_steps // task.substeps):  # 0.15 s = 3 control periods
        obs, *_ = env.step(hold)
    np.testing.assert_allclose(obs["pose"][:2], want_xy, atol=1e-6)
    assert float(obs["pose"][2]) == pytest.approx(psi + pred[2], abs=1e-9)
    assert float(obs["speed"][0]) == pytest.approx(pred[3], abs=1e-9)


def test_split_delays_lap_on_the_dynamic_plant():
    env = _env("oval", steer_delay=0.15, throttle_delay=0.05)
    agent = PurePursuitAgent.for_env(env)
    assert agent.task.steer_steps == 15 and agent.task.throttle_steps == 5
    record, _ = run_episode(agent, env, seed=0)
    assert record["laps_completed"] == 1 and not record["off_track"]
    assert record["max_abs_cte"] < 3.0
