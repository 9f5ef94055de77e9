"""The delay-aware observation wrapper: features from the observation, the pending-command buffer."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mpc_gym.env import TrackFollowEnv
from mpc_gym.vector import BatchedTrackSim
from mpc_gym.wrappers import (
    CTE_SCALE,
    CommandHistory,
    DelayFeatureObservation,
    policy_features,
    feature_names,
    feature_size,
    pending_slots,
    steering_for_lateral_accel,
)

M = 20


def test_pending_slots_and_sizes():
    assert pending_slots(0.1, 0.05) == 2
    assert pending_slots(0.12, 0.05) == 3
    assert pending_slots(0.0, 0.05) == 0
    assert pending_slots(0.05, 0.05) == 1
    assert feature_size(M, 2) == len(feature_names(M, 2)) == 5 + 40 + 18 + 4
    with pytest.raises(ValueError):
        pending_slots(0.1, 0.0)


def test_wrapped_env_passes_gymnasium_check_env():
    env = DelayFeatureObservation(TrackFollowEnv("oval"))
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (feature_size(M, 2),)


def test_cte_and_heading_error_come_from_the_waypoints():
    """On the circle the features' cte/epsi equal the env's (exact); elsewhere close."""
    for track, tol_cte, tol_epsi in (("circle", 1e-5, 1e-5), ("lakeside", 0.01, 0.02), ("technical", 0.02, 0.1)):
        env = DelayFeatureObservation(TrackFollowEnv(track))
        for seed in range(6):
            f, info = env.reset(seed=seed, options={"randomize": True})
            assert f[1] * CTE_SCALE == pytest.approx(info["cte"], abs=tol_cte)
            assert f[2] == pytest.approx(info["epsi"], abs=tol_epsi)


def test_car_frame_points_ahead_on_a_straight():
    """On the oval's start straight, heading along the track, the points lie straight ahead."""
    env = DelayFeatureObservation(TrackFollowEnv("oval"))
    f, _ = env.reset(options={"s": 100.0, "n": 1.0, "speed": 10.0})
    names = feature_names(M, 2)
    px = f[[names.index(f"point{i}_x") for i in range(5)]] * 50.0
    py = f[[names.index(f"point{i}_y") for i in range(5)]] * 50.0
    np.testing.assert_allclose(px, 5.0 * np.arange(5), atol=0.05)
    np.testing.assert_allclose(py, -1.0, atol=0.05)  # the car is 1 m left of the line
    assert f[names.index("speed")] == pytest.approx(10.0 / 44.7, rel=1e-6)


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.1, 0.12, 0.2])
def test_history_holds_exactly_the_pending_commands(delay):
    """The buffer repeated at physics resolution is BatchedTrackSim.pending_commands."""
    n = 4
    sim = BatchedTrackSim(n, "lakeside", delay=delay, seed=1)
    sim.reset()
    slots = pending_slots(delay, sim.control_dt)
    hist = CommandHistory(n, slots)
    rng = np.random.default_rng(0)
    steps = round(delay / sim.physics_dt)
    for _ in range(8):
        a = rng.uniform(-1.3, 1.3, (n, 2))  # out of range: both clip
        sim.step(a)
        hist.push(a)
        fine = np.repeat(hist.commands, sim.substeps, axis=1)[:, fine_len(slots, sim.substeps) - steps:]
        np.testing.assert_array_equal(fine, sim.pending_commands)


def fine_len(slots: int, substeps: int) -> int:
    return slots * substeps


def test_oldest_pending_command_acts_next():
    """With delay = 2 control periods, the oldest buffered command is "steering now" one step later."""
    env = DelayFeatureObservation(TrackFollowEnv("lakeside", delay=0.1))
    names = feature_names(M, 2)
    i_now, i_old = names.index("steering_now"), names.index("pending0_steer")
    f, _ = env.reset(options={"speed": 5.0})
    assert f[i_old] == 0.0 and f[i_now] == 0.0
    rng = np.random.default_rng(3)
    for _ in range(10):
        oldest = f[i_old]
        f, *_ = env.step(rng.uniform(-0.3, 0.3, 2).astype(np.float32))
        assert f[i_now] == pytest.approx(oldest, abs=1e-6)


def test_one_definition_for_single_and_batch():
    env = TrackFollowEnv("kidney")
    wrapped = DelayFeatureObservation(TrackFollowEnv("kidney"))
    obs, _ = env.reset(options={"s": 100.0, "speed": 12.0})
    f, _ = wrapped.reset(options={"s": 100.0, "speed": 12.0})
    a = np.array([0.2, 0.5], dtype=np.float32)
    obs, *_ = env.step(a)
    f, *_ = wrapped.step(a)
    hist = np.zeros((1, 2, 2))
    hist[0, 1] = a
    batch = {k: v[None] for k, v in obs.items()}
    np.testing.assert_array_equal(policy_features(batch, hist)[0], f)


def test_wrapper_rejects_too_few_slots():
    with pytest.raises(ValueError, match="slots"):
        DelayFeatureObservation(TrackFollowEnv("circle", delay=0.2), slots=2)


def test_delay_feature_layout_masks_older_slots_and_appends_the_delay():
    from mpc_gym.wrappers import DELAY_SCALE, mask_pending

    assert feature_size(M, 6, delay_feature=True) == feature_size(M, 6) + 1
    names = feature_names(M, 6, delay_feature=True)
    assert names[-1] == "delay" and len(names) == feature_size(M, 6, True)
    pend = np.arange(2 * 6 * 2, dtype=float).reshape(2, 6, 2) + 1.0
    masked = mask_pending(pend, np.array([0.1, 0.3]), 0.05)
    assert np.all(masked[0, :4] == 0.0) and np.all(masked[0, 4:] == pend[0, 4:])
    np.testing.assert_array_equal(masked[1], pend[1])
    with pytest.raises(ValueError, match="slots"):
        mask_pending(pend, 0.35, 0.05)
    env = DelayFeatureObservation(TrackFollowEnv("circle", delay=0.15), slots=6, delay_feature=True)
    assert env.observation_space.shape == (feature_size(M, 6, True),)
    f, _ = env.reset(options={"speed": 5.0})
    assert f[-1] == pytest.approx(0.15 / DELAY_SCALE)
    rng = np.random.default_rng(0)
    sent = []
    for _ in range(5):
        a = rng.uniform(-0.5, 0.5, 2).astype(np.float32)
        sent.append(a)
        f, *_ = env.step(a)
    pending = f[names.index("pending0_steer"):names.index("delay")].reshape(6, 2)
    assert np.all(pending[:3] == 0.0)  # 0.15 s = 3 control periods: older slots read zero
    np.testing.assert_allclose(pending[3:], np.array(sent[-3:]), atol=1e-6)
    check_env(env, skip_render_check=True)


def _features_as_first_trained(obs, pending):
    """The policy features exactly as the shipped policies were trained on them (inline copy)."""
    wp, pose = obs["waypoints"], obs["pose"]
    n = wp.shape[0]
    x, y, psi = pose[:, 0:1], pose[:, 1:2], pose[:, 2:3]
    c, s = np.cos(psi), np.sin(psi)
    dx, dy = wp[..., 0] - x, wp[..., 1] - y
    px, py = c * dx + s * dy, -s * dx + c * dy
    seg = np.diff(wp, axis=1)
    head = np.arctan2(seg[..., 1], seg[..., 0])
    seg_len = np.maximum(np.hypot(seg[..., 0], seg[..., 1]), 1e-6)
    turn = (np.diff(head, axis=1) + np.pi) % (2 * np.pi) - np.pi
    h0 = head[:, 0] - 0.5 * turn[:, 0]
    cte = np.cos(h0) * (-dy[:, 0]) - np.sin(h0) * (-dx[:, 0])
    epsi = (psi[:, 0] - h0 + np.pi) % (2 * np.pi) - np.pi
    curv = turn / (0.5 * (seg_len[:, 1:] + seg_len[:, :-1]))
    return np.concatenate([obs["speed"].reshape(n, 1) / 44.7, (cte / 5.0)[:, None], epsi[:, None],
                           np.stack([px, py], axis=2).reshape(n, -1) / 50.0, curv * 10.0,
                           obs["steering"].reshape(n, 1), obs["throttle"].reshape(n, 1),
                           pending.reshape(n, -1)], axis=1).astype(np.float32)


def test_policy_features_keep_the_numbers_policies_were_trained_on():
    sim = BatchedTrackSim(4, ["kidney", "technical"], seed=3)
    obs = sim.reset()
    pending = np.random.default_rng(0).uniform(-1, 1, (4, 2, 2))
    for _ in range(30):
        obs, *_ = sim.step(np.tile([0.1, 0.6], (4, 1)))
    np.testing.assert_array_equal(policy_features(obs, pending), _features_as_first_trained(obs, pending))


def test_widths_are_the_tracks_at_each_waypoint_across_the_start_line():
    env = TrackFollowEnv("Spielberg")
    track = env.unwrapped.track
    s0 = track.length - 12.0  # the waypoints run over the start line
    obs, _ = env.reset(options={"s": s0, "n": 0.0, "speed": 5.0})
    at = np.mod(s0 + 5.0 * np.arange(M), track.length)
    np.testing.assert_allclose(obs["widths"][:, 0], [track.width_left(v) for v in at], atol=1e-9)
    np.testing.assert_allclose(obs["widths"][:, 1], [track.width_right(v) for v in at], atol=1e-9)
    assert np.ptp(obs["widths"]) > 0.1  # Spielberg's widths vary: not a constant passed through
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("compiled", [True, False])
def test_batched_widths_equal_the_single_envs(compiled):
    tracks = ["Spielberg", "random:5", "circle"]
    sim = BatchedTrackSim(3, tracks, randomize_start=True, seed=2, observe_widths=True, compiled=compiled)
    obs = sim.reset()
    for _ in range(40):
        obs, *_ = sim.step(np.tile([0.05, 0.7], (3, 1)))
    for i, spec in enumerate(tracks):
        env = TrackFollowEnv(spec)
        single, _ = env.reset(options={"s": float(sim.s[i]), "n": 0.0, "speed": 1.0})
        np.testing.assert_allclose(obs["widths"][i], single["widths"], atol=1e-9)
    assert "widths" not in BatchedTrackSim(1, "circle").reset()  # off by default: it costs a lookup per point


def test_edge_feature_appends_the_widths_over_the_cte_scale():
    sim = BatchedTrackSim(2, ["Spielberg", "oval"], seed=1, observe_widths=True)
    obs = sim.reset()
    pending = np.zeros((2, 6, 2))
    plain = policy_features(obs, pending, np.array([0.1, 0.2]))
    edged = policy_features(obs, pending, np.array([0.1, 0.2]), edge_feature=True)
    assert edged.shape == (2, feature_size(M, 6, True, True)) == (2, plain.shape[1] + 2 * M)
    assert len(feature_names(M, 6, True, True)) == edged.shape[1]
    np.testing.assert_array_equal(edged[:, :plain.shape[1]], plain)
    np.testing.assert_allclose(edged[:, plain.shape[1]:], (obs["widths"] / CTE_SCALE).reshape(2, -1), rtol=1e-6)
    del obs["widths"]
    with pytest.raises(ValueError, match="observe_widths"):
        policy_features(obs, pending, edge_feature=True)


def test_motion_features_are_the_feature_rates_with_hand_computed_values():
    """speed 10 -> 11 m/s in 0.05 s: 20 m/s^2, read 2.0; cte 0 -> 0.1 m: 2 m/s, read 0.4; epsi rate in rad/s."""
    from mpc_gym.wrappers import MOTION_SCALES, SPEED_SCALE

    obs = TrackFollowEnv("oval").reset(seed=0)[0]
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    pending = np.zeros((1, 2, 2))
    base = policy_features(batch, pending)
    assert feature_size(M, 2, motion_feature=True) == base.shape[1] + 3
    assert feature_names(M, 2, motion_feature=True)[-3:] == ["speed_rate", "cte_rate", "epsi_rate"]
    previous = base[:, :3].astype(float) - np.array([[1.0 / SPEED_SCALE, 0.1 / CTE_SCALE, 0.02]])
    moved = policy_features(batch, pending, previous=previous)
    np.testing.assert_array_equal(moved[:, :-3], base)
    np.testing.assert_allclose(moved[0, -3:], [2.0, 0.4, 0.4], rtol=1e-5)
    assert MOTION_SCALES[0] * (1.0 / SPEED_SCALE) / 0.05 == pytest.approx(2.0)
    fresh = policy_features(batch, pending, previous=np.full((1, 3), np.nan))
    np.testing.assert_array_equal(fresh[0, -3:], 0.0)


def test_command_history_remembers_and_forgets_previous_features():
    from mpc_gym.wrappers import CommandHistory

    h = CommandHistory(3, 2)
    assert np.isnan(h.previous).all()
    h.remember(np.arange(15.0).reshape(3, 5))
    np.testing.assert_array_equal(h.previous, [[0, 1, 2], [5, 6, 7], [10, 11, 12]])
    h.remember(np.full((1, 4), -1.0), np.array([False, True, False]))
    np.testing.assert_array_equal(h.previous[1], -1.0)
    h.reset(np.array([True, False, False]))
    assert np.isnan(h.previous[0]).all() and not np.isnan(h.previous[1:]).any()


def test_history_features_are_policy_features_and_remember_only_with_motion():
    from mpc_gym.wrappers import CommandHistory

    obs = TrackFollowEnv("oval").reset(seed=0)[0]
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    h = CommandHistory(1, 2)
    h.push(np.array([[0.3, -0.2]]))
    np.testing.assert_array_equal(h.features(batch), policy_features(batch, h.commands))
    assert np.isnan(h.previous).all()  # without motion features nothing is kept
    first = h.features(batch, motion_feature=True)
    np.testing.assert_array_equal(first[:, -3:], 0.0)
    np.testing.assert_array_equal(h.previous, first[:, :3])


def test_steering_for_lateral_accel_is_the_kinematic_turn_with_full_lock_below_the_lock_speed():
    from mpc_gym.vehicle import VehicleParams

    car = VehicleParams()
    L, lock, accel = car.wheelbase, car.max_steer, 15.0
    share = np.array([-1.0, -0.3, 0.0, 0.2, 1.0])
    # above the lock speed: tan(delta) = L a / v^2 with a = share * accel (at 30 m/s, share 0.2: 3 m/s^2)
    cmd = steering_for_lateral_accel(share, 30.0, accel, L, lock)
    np.testing.assert_allclose(np.tan(cmd * lock), L * share * accel / 30.0 ** 2, rtol=1e-12)
    assert cmd[3] == pytest.approx(np.arctan(2.67 * 3.0 / 900.0) / 0.436332, rel=1e-6)
    # the lock speed sqrt(L accel / tan(max_steer)) = 9.27 m/s: at and below it, share 1 is full lock
    v_lock = np.sqrt(L * accel / np.tan(lock))
    assert v_lock == pytest.approx(9.27, abs=0.01)
    for v in (0.0, 3.0, v_lock, -2.0):
        np.testing.assert_allclose(steering_for_lateral_accel(share, v, accel, L, lock),
                                   np.arctan(share * np.tan(lock)) / lock, atol=1e-12)
    # odd, monotone in the share, smaller with speed, never outside [-1, 1]
    grid = np.linspace(-1, 1, 41)
    for v in (5.0, 15.0, 40.0):
        out = steering_for_lateral_accel(grid, v, accel, L, lock)
        assert np.all(np.diff(out) > 0) and np.all(np.abs(out) <= 1) and np.allclose(out, -out[::-1])
    assert np.all(np.abs(steering_for_lateral_accel(grid, 40.0, accel, L, lock))
                  < np.abs(steering_for_lateral_accel(grid, 15.0, accel, L, lock)) + 1e-15)
    with pytest.raises(ValueError, match="steer_accel must be a positive number"):
        steering_for_lateral_accel(0.5, 10.0, 0.0, L, lock)


def _straight_observation(speed: float, offset: float) -> dict[str, np.ndarray]:
    """One car on a straight road along +x (waypoints 5 m apart from x = 0), ``offset`` m left of it,
    heading along it at ``speed`` m/s, actuators neutral."""
    wp = np.stack([np.arange(M) * 5.0, np.zeros(M)], axis=1)
    return {"waypoints": wp[None], "pose": np.array([[0.0, offset, 0.0]]), "speed": np.array([[speed]]),
            "steering": np.zeros((1, 1)), "throttle": np.zeros((1, 1))}


def test_after_delay_features_turn_with_the_pending_steering_by_the_kinematic_bicycle():
    """20 m/s, 0.1 s delay, both pending commands steer 0.1 (2.5 deg): the yaw rate v tan(delta) / L =
    0.327 rad/s acts for the whole delay, so epsi 0.0327 rad and the car 0.0327 m further left
    (v^2 tan(delta) / L t^2 / 2); with no command pending the features are the observed ones."""
    from mpc_gym.pipeline import observed_after_delay
    from mpc_gym.task import TaskSpec
    from mpc_gym.vehicle import VehicleParams
    from mpc_gym.wrappers import SPEED_SCALE

    car, task = VehicleParams(), TaskSpec.from_delay(0.1)
    obs = _straight_observation(20.0, 0.5)
    pending = np.array([[[0.1, 0.0], [0.1, 0.0]]])
    ahead = observed_after_delay(obs, pending, task)
    f = policy_features(obs, pending, predicted=ahead)
    assert feature_size(M, 2, predicted_feature=True) == f.shape[1] == feature_size(M, 2) + 3
    assert feature_names(M, 2, predicted_feature=True)[-3:] == ["speed_after_delay", "cte_after_delay",
                                                                "epsi_after_delay"]
    np.testing.assert_array_equal(f[:, :-3], policy_features(obs, pending))
    rate = 20.0 * np.tan(0.1 * car.max_steer) / car.wheelbase
    assert f[0, -1] == pytest.approx(rate * 0.1, rel=0.02)
    assert f[0, -2] * CTE_SCALE == pytest.approx(0.5 + 20.0 * rate * 0.1**2 / 2, rel=0.02)
    assert 19.5 / SPEED_SCALE < f[0, -3] < 20.0 / SPEED_SCALE   # coasting at zero throttle: drag
    still = policy_features(obs, pending, predicted=observed_after_delay(obs, pending, TaskSpec.from_delay(0.0)))
    np.testing.assert_allclose(still[0, -3:], f[0, :3], atol=1e-6)


def test_history_predicts_each_car_through_its_own_delay():
    from mpc_gym.task import TaskSpec

    obs = {k: np.repeat(v, 3, axis=0) for k, v in _straight_observation(15.0, 0.0).items()}
    h = CommandHistory(3, 6)
    for _ in range(6):
        h.push(np.array([[0.2, 0.0]] * 3))
    f = h.features(obs, np.array([0.0, 0.1, 0.3]), predict_on=TaskSpec.from_delay(0.3))
    epsi = f[:, -1]
    assert epsi[0] == pytest.approx(0.0, abs=1e-9) and 0 < epsi[1] < epsi[2]
    assert epsi[2] == pytest.approx(3 * epsi[1], rel=0.05)    # the same yaw rate for three times as long


def test_path_curvature_ahead_interpolates_from_a_straight_into_a_circle():
    """40 m straight, then a 50 m radius left turn: 0 before the join, 1/50 past it, half-way at the join
    (the discrete curvature's point at 40 m sits between a straight and a bent chord); the feedforward looks
    speed x (delay + half a control period) ahead: 20 m/s x 0.125 s = 2.5 m."""
    from mpc_gym.wrappers import path_curvature_ahead, path_feedforward_curvature

    bend = np.arange(1, 12) * 5.0 / 50.0
    points = np.concatenate([np.stack([np.arange(9) * 5.0, np.zeros(9)], axis=1),
                             np.stack([40.0 + 50.0 * np.sin(bend), 50.0 * (1 - np.cos(bend))], axis=1)])[None]
    got = [float(path_curvature_ahead(points, d)[0]) for d in (0.0, 20.0, 37.5, 40.0, 45.0, 80.0, 500.0)]
    np.testing.assert_allclose(got, [0.0, 0.0, 0.005, 0.01, 0.02, 0.02, 0.02], atol=2e-5)
    ahead = path_feedforward_curvature(points, np.array([[20.0]]), 0.1, 0.05)
    np.testing.assert_allclose(ahead, path_curvature_ahead(points, 2.5), atol=1e-12)
    late = path_feedforward_curvature(points, np.array([[20.0]]), 1.9, 0.05)   # 38.5 m ahead: 0.7 of 35-40 m
    np.testing.assert_allclose(late, 0.007, atol=2e-5)
