"""The stall rule (mpc_gym.stall) and its use in training (BatchedSB3VecEnv's stall_time)."""

import numpy as np
import pytest

from mpc_gym.rewards import RewardWeights
from mpc_gym.sb3_vec_env import BatchedSB3VecEnv
from mpc_gym.stall import StallWatch


def test_stall_watch_flags_a_car_only_after_a_full_window_without_a_metre():
    watch = StallWatch(2, window_steps=3)
    # car 0 drives 0.4 m per step (1.2 m per window: never stalled); car 1 stands still
    flags = [watch.update(np.array([0.4 * k, 0.0])) for k in range(1, 6)]
    assert [f[0] for f in flags] == [False] * 5
    assert [f[1] for f in flags] == [False, False, True, True, True]  # from the 3rd step on


def test_stall_watch_compares_with_the_distance_one_window_ago():
    watch = StallWatch(1, window_steps=2)
    got = [bool(watch.update(np.array([d]))[0]) for d in (0.6, 1.2, 1.5, 1.9, 3.0)]
    # windows: 0->1.2 (1.2 m), 0.6->1.5 (0.9 m: stalled), 1.2->1.9 (0.7: stalled), 1.5->3.0 (1.5)
    assert got == [False, False, True, True, False]


def test_stall_watch_reset_restarts_the_window_of_the_cars_asked():
    watch = StallWatch(2, window_steps=2)
    watch.update(np.zeros(2))
    watch.reset(np.array([True, False]))
    assert watch.update(np.zeros(2)).tolist() == [False, True]


def test_stall_watch_refuses_an_empty_window():
    with pytest.raises(ValueError, match="window_steps"):
        StallWatch(1, 0)


def _standing_cars(stall_time):
    env = BatchedSB3VecEnv(2, ["oval"], stall_time=stall_time, reward_weights=RewardWeights(off_track=7.0),
                           randomize_start=False)
    env.reset()
    return env


def test_training_env_ends_a_standing_car_with_the_off_track_penalty():
    env = _standing_cars(stall_time=0.5)  # 10 control steps of 50 ms
    brake = np.array([[0.0, -1.0], [0.0, -1.0]])
    for step in range(1, 11):
        env.step_async(brake)
        _, reward, done, infos = env.step_wait()
        if step < 10:
            assert not done.any()
    assert done.all()
    assert all(info.get("stalled") and not info["TimeLimit.truncated"] for info in infos)
    np.testing.assert_allclose(reward, -7.0, atol=1e-6)  # standing: no other term


def test_training_env_without_stall_time_lets_a_car_stand():
    env = _standing_cars(stall_time=None)
    for _ in range(40):
        env.step_async(np.array([[0.0, -1.0], [0.0, -1.0]]))
        _, _, done, _ = env.step_wait()
        assert not done.any()


def test_stall_time_is_checked():
    with pytest.raises(ValueError, match="stall_time"):
        BatchedSB3VecEnv(2, ["oval"], stall_time=-1.0)
