"""The pure-pursuit baseline: laps on the dynamic plant with delay, bounds, configuration errors."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import mpc_gym  # noqa: F401
from agents.evaluation import run_episode
from agents.pure_pursuit import PurePursuitAgent, PurePursuitConfig, polyline_curvature


def _env(track: str = "circle", plant: str = "dynamic", delay: float = 0.1, laps: int = 1):
    return gym.make("mpc_gym/TrackFollow-v0", track=track, plant=plant, delay=delay, laps=laps)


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
    assert agent.config.delay == pytest.approx(0.2)
    assert agent.config.reference_point_offset == pytest.approx(env.unwrapped.vehicle.lr)
    kin = PurePursuitAgent.for_env(_env(plant="kinematic"))
    assert kin.config.reference_point_offset == 0.0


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
    assert np.allclose(polyline_curvature(pts), 1.0 / r, rtol=1e-2)


@pytest.mark.parametrize("bad", [{"lookahead_min": 0.0}, {"a_lat": -1.0}, {"lookahead_max": 1.0},
                                 {"speed_gain": math.nan}])
def test_bad_config_raises(bad):
    with pytest.raises(ValueError):
        PurePursuitConfig(**bad)
