"""Bad input to the environment fails where it enters: constructor, reset options, call order.

Each check here has a counterpart for valid input (the edge value is still accepted), so the
tests would notice a check that rejects too much as well as one that rejects too little.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from mpc_gym import RewardWeights, TaskSpec, VehicleParams
from mpc_gym.checks import finite_number, is_real, whole_number
from mpc_gym.env import TrackFollowEnv
from mpc_gym.vector import BatchedTrackSim

TRACK = "circle"  # 314.2 m, 10 m wide: cheap to build; default max_time 60 + 3 * 314.2 / 8 = 177.8 s


def default_episode(laps: int = 3) -> float:
    """The default time limit on ``TRACK``, s."""
    return 60.0 + laps * 314.159 / 8.0


# The shared number checks --------------------------------------------------------------------
@pytest.mark.parametrize("value", [True, False, np.bool_(True), "0.1", None, 1j, [0.1], np.array(0.1)])
def test_is_real_refuses_what_is_not_a_number(value):
    assert not is_real(value)
    with pytest.raises(ValueError, match="x must be a finite number"):
        finite_number(value, "x")


@pytest.mark.parametrize("value", [0, 3, 0.5, np.float32(0.25), np.float64(2.0), np.int64(7)])
def test_is_real_accepts_numbers(value):
    assert is_real(value)
    assert finite_number(value, "x", positive=value > 0, non_negative=True) == float(value)


def test_whole_number():
    assert whole_number(np.int64(3), "laps", 1) == 3
    for bad in (True, 2.0, "3", 0):
        with pytest.raises(ValueError, match="laps must be an integer >= 1"):
            whole_number(bad, "laps", 1)


# Constructor -------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"delay": True}, "delay"),
    ({"delay": "0.1"}, "delay"),
    ({"control_dt": True}, "control_dt"),
    ({"steer_delay": False}, "steer_delay"),
    ({"throttle_delay": "0"}, "throttle_delay"),
    ({"laps": True}, "laps"),
    ({"laps": 2.0}, "laps"),
    ({"max_time": True}, "max_time"),
    ({"max_time": "100"}, "max_time"),
    ({"waypoint_spacing": True}, "waypoint_spacing"),
    ({"waypoint_count": True}, "waypoint_count"),
    ({"waypoint_count": 20.5}, "waypoint_count"),
])
def test_bools_and_strings_are_not_numbers(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrackFollowEnv(TRACK, **kwargs)


@pytest.mark.parametrize("max_time", [float("nan"), float("inf"), -1.0, 0.0])
def test_max_time_must_be_finite_and_positive(max_time):
    with pytest.raises(ValueError, match="max_time must be a positive number"):
        TrackFollowEnv(TRACK, max_time=max_time)


@pytest.mark.parametrize("spacing", [float("nan"), float("inf"), 0.0, -5.0])
def test_waypoint_spacing_must_be_finite_and_positive(spacing):
    with pytest.raises(ValueError, match="waypoint_spacing must be a positive number"):
        TrackFollowEnv(TRACK, waypoint_spacing=spacing)
    with pytest.raises(ValueError, match="waypoint_spacing must be a positive number"):
        TaskSpec(waypoint_spacing=spacing)


def test_delay_is_bounded_by_the_episode():
    # A 1e6 s delay would allocate a 1e8-entry delay line (gigabytes): refused before it is built.
    with pytest.raises(ValueError, match=r"delay .* max_time"):
        TrackFollowEnv(TRACK, delay=1e6)
    with pytest.raises(ValueError, match=r"steer_delay .* max_time"):
        TrackFollowEnv(TRACK, steer_delay=200.0, max_time=100.0)
    with pytest.raises(ValueError, match=r"delay .* max_time"):
        TrackFollowEnv(TRACK, delay=100.0, max_time=100.0)  # no command would ever act
    env = TrackFollowEnv(TRACK, delay=99.99, max_time=100.0)  # just inside: valid
    assert env.delay == pytest.approx(99.99)


def test_control_period_is_bounded_by_the_episode():
    # A 1e6 s control period would run 1e8 physics steps in one step() (hours): refused.
    with pytest.raises(ValueError, match=r"control_dt .* max_time"):
        TrackFollowEnv(TRACK, control_dt=1e6)
    env = TrackFollowEnv(TRACK, control_dt=1.0, max_time=1.0, delay=0.0)  # one step = the episode
    env.reset(seed=0)
    *_, truncated, info = env.step(np.zeros(2))
    assert truncated and info["time"] == pytest.approx(1.0)


def test_default_episode_bound_follows_the_track_length():
    limit = default_episode()
    ok = round(limit - 1.0, 2)
    assert TrackFollowEnv(TRACK, delay=ok).delay == pytest.approx(ok)
    with pytest.raises(ValueError, match="max_time"):
        TrackFollowEnv(TRACK, delay=round(limit + 1.0, 2))


@pytest.mark.parametrize("field", ["progress", "cte", "action_rate", "off_track", "tracking", "tracking_scale", "offset"])
@pytest.mark.parametrize("bad", [float("inf"), float("nan"), True, "1"])
def test_reward_weights_must_be_finite_numbers(field, bad):
    with pytest.raises(ValueError, match=f"RewardWeights.{field}"):
        RewardWeights(**{field: bad})


def test_reward_weights_and_vehicle_types_are_checked():
    with pytest.raises(ValueError, match="reward_weights"):
        TrackFollowEnv(TRACK, reward_weights={"progress": 1.0})
    with pytest.raises(ValueError, match="vehicle"):
        TrackFollowEnv(TRACK, vehicle={"mass": 1.0})


def test_task_spec_refuses_bools():
    with pytest.raises(ValueError, match="control_dt"):
        TaskSpec(control_dt=True)
    with pytest.raises(ValueError, match="physics_dt"):
        TaskSpec(physics_dt=True)
    with pytest.raises(ValueError, match="waypoint_count"):
        TaskSpec(waypoint_count=20.0)


# reset options -----------------------------------------------------------------------------------
@pytest.mark.parametrize("options, match", [
    ({"s": float("nan")}, "option 's'"),
    ({"n": float("inf")}, "option 'n'"),
    ({"heading": float("nan")}, "option 'heading'"),
    ({"speed": float("nan")}, "option 'speed'"),
    ({"speed": -1.0}, "option 'speed'"),
    ({"s": True}, "option 's'"),
    ({"n": "1.0"}, "option 'n'"),
    ({"speed": None}, "option 'speed'"),
    ({"randomize": "yes"}, "option 'randomize'"),
    ({"randomize": 1}, "option 'randomize'"),
])
def test_reset_option_values_are_finite_numbers(options, match):
    env = TrackFollowEnv(TRACK)
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


def test_reset_lateral_offset_beyond_the_edge_is_an_error():
    env = TrackFollowEnv(TRACK)  # 5 m either side
    for n in (5.5, -5.5, 1e3):
        with pytest.raises(ValueError, match="off the track"):
            env.reset(seed=0, options={"s": 10.0, "n": n})
    _, info = env.reset(seed=0, options={"s": 10.0, "n": 5.0})  # on the edge: still on the road
    assert not info["off_track"] and info["cte"] == pytest.approx(5.0, abs=1e-6)
    _, info = env.reset(seed=0, options={"s": 10.0, "n": -4.9})
    assert not info["off_track"]


def test_reset_speed_past_the_observation_bound_is_refused():
    env = TrackFollowEnv(TRACK)
    high = float(env.observation_space["speed"].high[0])
    assert high == pytest.approx(2.0 * VehicleParams().top_speed)
    with pytest.raises(ValueError, match="speed"):
        env.reset(seed=0, options={"speed": high + 0.1})
    obs, _ = env.reset(seed=0, options={"speed": high})
    assert env.observation_space.contains(obs)


def test_reset_options_must_be_a_mapping():
    env = TrackFollowEnv(TRACK)
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options=[("s", 1.0)])


def test_step_and_render_before_reset_are_clear_errors():
    env = TrackFollowEnv(TRACK, render_mode="rgb_array")
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(2))
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.render()
    env.reset(seed=0)
    env.step(np.zeros(2))
    env.close()


# The batched simulation shares the checks --------------------------------------------------------
@pytest.mark.parametrize("options, match", [
    ({"s": np.array([0.0, np.nan])}, "option 's'"),
    ({"n": np.array([0.0, 6.0])}, "off the track"),
    ({"n": np.array([True, False])}, "option 'n'"),
    ({"speed": np.array([1.0, -1.0])}, "option 'speed'"),
    ({"speed": 1e3}, "option 'speed'"),
    ({"heading": ["a", "b"]}, "option 'heading'"),
    ({"s": np.zeros(3)}, "option 's'"),
    ({"randomize": "no"}, "option 'randomize'"),
])
def test_batched_reset_options_follow_the_same_rules(options, match):
    sim = BatchedTrackSim(2, TRACK, randomize_start=False)
    with pytest.raises(ValueError, match=match):
        sim.reset(options=options)
    sim.reset(options={"s": np.array([1.0, 2.0]), "n": np.array([5.0, -5.0]), "speed": 3.0})
    np.testing.assert_allclose(sim.cte, [5.0, -5.0])


def test_a_rejected_batched_reset_changes_nothing():
    sim = BatchedTrackSim(2, ["circle", "oval"], resample_tracks=True, seed=3)
    sim.reset(options={"s": np.array([10.0, 20.0])})
    before = (sim.track_index.copy(), sim.s.copy(), sim.rng.bit_generator.state)
    with pytest.raises(ValueError, match="off the track"):
        sim.reset(options={"n": 6.5})  # beyond both roads (circle 5 m, oval 6 m either side)
    assert np.array_equal(sim.track_index, before[0]) and np.array_equal(sim.s, before[1])
    assert sim.rng.bit_generator.state == before[2]


@pytest.mark.parametrize("kwargs, match", [
    ({"delay": 1e6}, "max_time"),
    ({"control_dt": 1e6}, "max_time"),
    ({"delay_choices": [0.0, 500.0]}, "max_time"),
    ({"max_time": float("inf")}, "max_time"),
    ({"waypoint_spacing": float("nan")}, "waypoint_spacing"),
    ({"laps": True}, "laps"),
    ({"delay": True}, "delay"),
])
def test_batched_constructor_checks(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BatchedTrackSim(2, TRACK, **kwargs)


def test_batched_num_envs_must_be_an_integer():
    for bad in (True, 2.0, 0):
        with pytest.raises(ValueError, match="num_envs"):
            BatchedTrackSim(bad, TRACK)
