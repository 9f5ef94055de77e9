"""TrackFollowEnv: the Gymnasium contract, delay semantics, timing and physics through the env."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpc_gym  # noqa: F401  (registers the environment)
from mpc_gym import Track, VehicleParams
from mpc_gym.env import TrackFollowEnv, edge_margin


def circle_track(radius: float = 50.0, width: float = 10.0) -> Track:
    angles = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    xy = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
    return Track(xy, width / 2, width / 2, name=f"circle{radius:g}")


def make(**kwargs) -> gym.Env:
    kwargs.setdefault("track", "circle")
    return gym.make("mpc_gym/TrackFollow-v0", **kwargs)


@pytest.mark.parametrize("plant", ["dynamic", "kinematic"])
def test_gymnasium_check_env(plant):
    env = make(plant=plant)
    check_env(env.unwrapped, skip_render_check=True)


def test_sb3_check_env():
    from stable_baselines3.common import env_checker as sb3_env_checker  # the rl extra

    env = TrackFollowEnv(track="circle")
    sb3_env_checker.check_env(env, warn=True)


def test_defaults_and_exposed_attributes():
    env = gym.make("mpc_gym/TrackFollow-v0")
    base = env.unwrapped
    assert base.plant == "dynamic" and base.delay == pytest.approx(0.1)
    assert base.control_dt == pytest.approx(0.05) and base.physics_dt == pytest.approx(0.01)
    assert base.laps == 3 and isinstance(base.vehicle, VehicleParams)
    assert base.track.name == "lakeside"
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    obs, info = env.reset(seed=0)
    # Waypoints cover at least 2 s at top speed.
    wp = obs["waypoints"]
    assert np.sum(np.linalg.norm(np.diff(wp, axis=0), axis=1)) >= 2 * base.vehicle.top_speed
    for key in ("s", "cte", "epsi", "speed", "lap", "lap_times", "off_track", "time", "rewards"):
        assert key in info


def rollout(env, actions, seed=3):
    obs, _ = env.reset(seed=seed, options={"randomize": True})
    trace = [obs["pose"].copy()]
    for a in actions:
        obs, reward, term, trunc, info = env.step(a)
        trace.append(np.concatenate([obs["pose"], [reward, info["cte"]]]))
        if term or trunc:
            break
    return trace


def test_same_seed_same_rollout():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 1.0, size=(100, 2)).astype(np.float32)
    a = rollout(make(), actions)
    b = rollout(make(), actions)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = rollout(make(), actions, seed=4)
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.1, 0.2])
def test_command_reaches_the_actuator_exactly_delay_later(delay):
    env = make(delay=delay, plant="kinematic")
    base = env.unwrapped
    env.reset(seed=0)
    k = 3  # the command changes at step k
    seen_at = None
    for step in range(12):
        action = np.array([0.5 if step >= k else 0.0, 0.2], dtype=np.float32)
        obs, *_ = env.step(action)
        # After step j the observation shows the actuator at time (j + 1) * control_dt - physics_dt.
        t_obs = (step + 1) * base.control_dt
        if obs["steering"][0] != 0.0 and seen_at is None:
            seen_at = step
            assert obs["steering"][0] == pytest.approx(0.5)
            assert t_obs > k * base.control_dt + delay - 1e-9
        if t_obs <= k * base.control_dt + delay:
            assert obs["steering"][0] == 0.0, "a command acted before its delay had passed"
    assert seen_at is not None


def test_delay_changes_the_path_by_exactly_the_delay():
    """The car with delay d driven by commands shifted d earlier follows the same path."""
    n_shift = 2
    actions = [np.array([0.3 * math.sin(0.2 * i), 0.6], dtype=np.float32) for i in range(60)]
    delayed = make(delay=n_shift * 0.05, plant="dynamic")
    direct = make(delay=0.0, plant="dynamic")
    delayed.reset(seed=0)
    direct.reset(seed=0)
    zero = np.zeros(2, dtype=np.float32)
    poses_delayed = [delayed.step(a)[0]["pose"] for a in actions]
    poses_direct = [direct.step(a)[0]["pose"] for a in [zero] * n_shift + actions[:-n_shift]]
    np.testing.assert_allclose(poses_delayed, poses_direct, atol=1e-12)


@pytest.mark.parametrize("bad", [0.015, -0.1, float("nan")])
def test_bad_delay_is_a_value_error_naming_the_allowed_values(bad):
    with pytest.raises(ValueError, match="multiple of the physics step"):
        make(delay=bad)


@pytest.mark.parametrize("kwargs,match", [
    ({"plant": "hover"}, "plant"), ({"laps": 0}, "laps"), ({"render_mode": "ascii"}, "render_mode"),
    ({"track": "no-such-track"}, "track"), ({"control_dt": 0.025}, "control_dt"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


@pytest.mark.parametrize("action", [np.array([np.nan, 0.0]), np.array([0.0, np.inf]), np.zeros(3),
                                    np.zeros((2, 2)), [0.1], "go"])
def test_nan_or_wrong_shape_action_raises(action):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_out_of_range_actions_are_clipped():
    a, b = make(delay=0.0), make(delay=0.0)
    a.reset(seed=0)
    b.reset(seed=0)
    for _ in range(5):
        oa = a.step(np.array([5.0, 3.0], dtype=np.float32))[0]
        ob = b.step(np.array([1.0, 1.0], dtype=np.float32))[0]
    np.testing.assert_array_equal(oa["pose"], ob["pose"])
    assert oa["steering"][0] == 1.0


def test_lap_time_on_a_circle_at_constant_speed():
    """Kinematic car on the centre line of a circle at constant speed: lap = 2 pi R / v."""
    radius, v = 50.0, 15.0
    track = circle_track(radius)
    p = VehicleParams()
    env = TrackFollowEnv(track=track, plant="kinematic", delay=0.0, laps=2)
    env.reset(seed=0, options={"speed": v})
    # Rear-axle circle of radius R needs tan(delta) = L / R; throttle balances drag.
    steer = math.atan(p.wheelbase / radius) / p.max_steer
    throttle = (p.drag_coefficient * v * v + p.rolling_resistance) / p.max_drive_accel
    info = {}
    for _ in range(2000):
        _, _, term, trunc, info = env.step(np.array([steer, throttle], dtype=np.float32))
        assert not term
        if trunc:
            break
    assert info["lap"] == 2
    expected = 2 * math.pi * radius / v
    for lap in info["lap_times"]:
        assert lap == pytest.approx(expected, rel=2e-3)
    assert abs(info["cte"]) < 0.05


def test_leaving_the_track_terminates_with_a_penalty():
    env = make(plant="kinematic", delay=0.0)
    env.reset(seed=0, options={"speed": 15.0})
    for _ in range(200):
        _, reward, term, trunc, info = env.step(np.array([-1.0, 0.5], dtype=np.float32))
        if term:
            break
    assert term and info["off_track"]
    assert info["rewards"]["off_track"] < 0
    assert reward == pytest.approx(sum(info["rewards"].values()))


def test_progress_reward_and_time_limit():
    env = make(plant="kinematic", max_time=1.0)
    env.reset(seed=0)
    total_progress = 0.0
    steps = 0
    trunc = False
    while not trunc:
        _, _, term, trunc, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
        total_progress += info["rewards"]["progress"]
        steps += 1
    assert steps == 20 and info["time"] == pytest.approx(1.0)
    w = env.unwrapped.reward_weights
    assert total_progress == pytest.approx(w.progress * info["s"], rel=1e-6)


def test_reset_options():
    env = make()
    obs, info = env.reset(seed=0, options={"s": 30.0, "n": 1.0, "speed": 7.0})
    assert info["s"] == pytest.approx(30.0, abs=1e-6)
    assert info["cte"] == pytest.approx(1.0, abs=1e-6)
    assert obs["speed"][0] == 7.0
    with pytest.raises(ValueError, match="reset options"):
        env.reset(options={"velocity": 3.0})


def test_csv_path_and_track_object_accepted(tmp_path):
    track = circle_track(40.0)
    csv = tmp_path / "my_loop.csv"
    xy = track.position(np.linspace(0, track.length, 60, endpoint=False))
    np.savetxt(csv, xy, delimiter=",", header="x,y", comments="")
    env = make(track=str(csv))
    assert env.unwrapped.track.name == "my_loop"
    env = make(track=track)
    assert env.unwrapped.track is track


def test_edge_margin_is_the_body_to_the_nearer_edge():
    """info["edge_margin"]: the half width of the road at s less |n| less half the car's width, m."""
    env = TrackFollowEnv(track="circle", plant="kinematic")  # 5 m either side
    half = 0.5 * env.vehicle.width
    _, info = env.reset(options={"n": 1.5})
    assert info["edge_margin"] == pytest.approx(5.0 - 1.5 - half)
    _, info = env.reset(options={"n": -4.5})  # on the road, but the body hangs over the right edge
    assert info["edge_margin"] == pytest.approx(0.5 - half) and info["edge_margin"] < 0
    assert not info["off_track"]
    track = env.track
    np.testing.assert_allclose(edge_margin(track, np.array([0.0, 10.0]), np.array([0.0, 4.0]), half),
                               [5.0 - half, 1.0 - half])
