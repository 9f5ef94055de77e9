"""TrackFollowVectorEnv: Gymnasium's VectorEnv over the batched simulation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import mpc_gym  # noqa: F401  (registers the environment and its vector entry point)
from mpc_gym.env import TrackFollowEnv
from mpc_gym.vector_env import TrackFollowVectorEnv


def make_vec(num_envs: int = 3, **kwargs) -> TrackFollowVectorEnv:
    kwargs.setdefault("track", "circle")
    envs = gym.make_vec("mpc_gym/TrackFollow-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(envs, TrackFollowVectorEnv)
    return envs


def test_make_vec_builds_it_with_batched_spaces():
    envs = make_vec(4, plant="kinematic", delay=0.2)
    assert envs.num_envs == 4 and envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    single = TrackFollowEnv("circle", plant="kinematic", delay=0.2)
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    assert envs.action_space.shape == (4, 2)
    assert envs.task == single.task
    obs, info = envs.reset(seed=0)
    assert envs.observation_space.contains(obs)
    obs, reward, term, trunc, info = envs.step(envs.action_space.sample())
    assert envs.observation_space.contains(obs)
    assert reward.shape == term.shape == trunc.shape == (4,)
    assert info["lap"].shape == (4,) and info["rewards"]["progress"].shape == (4,)
    with pytest.raises(ValueError, match="render"):
        TrackFollowVectorEnv(2, "circle", render_mode="rgb_array")


def test_info_has_the_keys_of_a_sync_vector_env():
    envs = make_vec(2)
    sync = gym.make_vec("mpc_gym/TrackFollow-v0", num_envs=2, vectorization_mode="sync", track="circle")
    envs.reset(seed=0)
    sync.reset(seed=0)
    action = np.zeros((2, 2), dtype=np.float32)
    info = envs.step(action)[4]
    info_sync = sync.step(action)[4]
    assert set(info) == set(info_sync) | {"last_lap_time", "_last_lap_time"}
    assert set(info["rewards"]) == set(info_sync["rewards"])
    for key in ("s", "cte", "speed", "time"):
        np.testing.assert_allclose(info[key], info_sync[key], rtol=0, atol=1e-9)


def test_seeds_are_reproducible_and_one_shot():
    a, b = make_vec(5, randomize_start=True), make_vec(5, randomize_start=True)
    first, _ = a.reset(seed=7)
    again, _ = b.reset(seed=7)
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    rng = np.random.default_rng(0)
    for _ in range(5):
        act = rng.uniform(-1, 1, (5, 2)).astype(np.float32)
        oa, ob = a.step(act)[0], b.step(act)[0]
        np.testing.assert_array_equal(oa["pose"], ob["pose"])
    later, _ = a.reset()  # no seed: the stream goes on, new starts
    assert not np.allclose(later["pose"], first["pose"])
    replay, _ = a.reset(seed=7)
    np.testing.assert_array_equal(replay["pose"], first["pose"])


def test_a_seeded_random_start_is_the_single_envs():
    """One car seeded s draws the start the single env draws with seed s and options randomize."""
    envs = make_vec(1, track="lakeside", randomize_start=True)
    single = TrackFollowEnv("lakeside")
    obs_v, _ = envs.reset(seed=11)
    obs_s, _ = single.reset(seed=11, options={"randomize": True})
    for key in obs_s:
        np.testing.assert_allclose(obs_v[key][0], obs_s[key], rtol=0, atol=1e-9, err_msg=key)


def test_observations_match_the_single_env_for_the_same_start():
    starts = {"s": np.array([0.0, 80.0, 200.0]), "n": np.array([0.0, 1.0, -1.5]),
              "heading": np.array([0.0, 0.05, -0.05]), "speed": np.array([5.0, 10.0, 14.0])}
    envs = make_vec(3, track="circle")
    singles = [TrackFollowEnv("circle") for _ in range(3)]
    obs_v, _ = envs.reset(options=starts)
    obs_s = [env.reset(options={k: float(v[i]) for k, v in starts.items()})[0] for i, env in enumerate(singles)]
    for k in range(60):
        for i in range(3):
            for key in obs_s[i]:
                np.testing.assert_allclose(obs_v[key][i], obs_s[i][key], rtol=0, atol=1e-9, err_msg=f"{key} step {k}")
        target = obs_v["waypoints"][:, 3]  # steer at a waypoint ahead
        x, y, psi = obs_v["pose"].T
        bearing = (np.arctan2(target[:, 1] - y, target[:, 0] - x) - psi + np.pi) % (2 * np.pi) - np.pi
        actions = np.stack([np.clip(2.0 * bearing, -1, 1), np.full(3, 0.3)], axis=1).astype(np.float32)
        obs_v, rew_v, term_v, trunc_v, _ = envs.step(actions)
        for i, env in enumerate(singles):
            obs_s[i], rew, term, trunc, _ = env.step(actions[i])
            assert rew_v[i] == pytest.approx(rew, abs=1e-9)
            assert not (term or trunc) and not (term_v[i] or trunc_v[i])


def test_next_step_autoreset():
    """max_time 0.2 s = 4 steps: the 4th step truncates, the 5th restarts that car with reward 0."""
    envs = make_vec(2, max_time=0.2, delay=0.0)
    start, _ = envs.reset(seed=0)
    action = np.tile([0.0, 1.0], (2, 1)).astype(np.float32)
    for k in range(4):
        obs, reward, term, trunc, info = envs.step(action)
    assert trunc.all() and not term.any()
    assert info["time"] == pytest.approx([0.2, 0.2])
    obs, reward, term, trunc, info = envs.step(action)
    assert not trunc.any() and not term.any()
    np.testing.assert_array_equal(reward, 0.0)
    np.testing.assert_array_equal(info["time"], 0.0)
    np.testing.assert_allclose(obs["pose"], start["pose"], atol=1e-12)
    assert np.all(obs["speed"] == 0.0)
    obs, reward, *_ = envs.step(action)  # the new episode runs
    assert np.all(obs["speed"] > 0.0) and np.all(reward != 0.0)
