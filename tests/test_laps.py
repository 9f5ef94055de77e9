"""The lap timer: one vectorised timer for the single env (a batch of one) and the batched sim."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_gym import Track
from mpc_gym.env import TrackFollowEnv
from mpc_gym.laps import LapTimer, arc_step
from mpc_gym.vector import BatchedTrackSim


def test_interpolates_the_crossing():
    timer = LapTimer(100.0)
    t = 0.0
    # 10 m/s in 0.3 s steps from the line: the line at 100 m is crossed at exactly 10 s.
    while timer.laps[0] == 0:
        timer.advance(3.0, t, t + 0.3)
        t += 0.3
    assert timer.lap_times[0][0] == pytest.approx(10.0, abs=1e-9)
    assert timer.last_lap_time[0] == pytest.approx(10.0, abs=1e-9)
    assert timer.current_lap_time(t)[0] == pytest.approx(t - 10.0, abs=1e-9)


def test_mid_track_start_waits_for_the_line_and_ignores_reversing():
    timer = LapTimer(100.0)
    timer.reset(50.0)
    assert timer.current_lap_time(0.5)[0] == 0.0
    timer.advance(60.0, 0.0, 1.0)   # crosses the line: timing starts, no lap yet
    assert timer.laps[0] == 0 and timer.last_crossing[0] == pytest.approx(50.0 / 60.0)
    timer.advance(-20.0, 1.0, 2.0)  # back over the line
    timer.advance(20.0, 2.0, 3.0)   # and forward again: not a lap
    assert timer.laps[0] == 0
    timer.advance(100.0, 3.0, 4.0)  # the line at 200 m at 3.9 s
    assert timer.laps[0] == 1
    assert timer.lap_times[0][0] == pytest.approx(3.9 - 50.0 / 60.0, abs=1e-12)


def test_several_crossings_in_one_step_are_all_timed():
    """A 10 m track, 30 m in 1 s from s = 5 m: lines at 10, 20, 30 m at 5/30, 15/30, 25/30 s."""
    timer = LapTimer(10.0)
    timer.reset(5.0, time=2.0)
    completed = timer.advance(30.0, 2.0, 3.0)
    assert completed[0] == 2 and timer.laps[0] == 2
    np.testing.assert_allclose(timer.lap_times[0], [10.0 / 30.0, 10.0 / 30.0], atol=1e-12)
    assert timer.last_crossing[0] == pytest.approx(2.0 + 25.0 / 30.0, abs=1e-12)
    assert timer.next_line[0] == 40.0


def test_cars_are_independent_and_reset_by_rows():
    timer = LapTimer(np.array([100.0, 50.0, 200.0]), 3)
    timer.reset([0.0, 10.0, 0.0])
    timer.advance(np.array([120.0, 45.0, 150.0]), 0.0, 1.0)
    np.testing.assert_array_equal(timer.laps, [1, 0, 0])
    assert timer.lap_times == [[pytest.approx(100.0 / 120.0)], [], []]
    assert timer.last_crossing[1] == pytest.approx(40.0 / 45.0)
    timer.reset(25.0, rows=np.array([0]), track_length=30.0)
    assert timer.laps[0] == 0 and timer.lap_times[0] == [] and timer.track_length[0] == 30.0
    assert timer.next_line[0] == 30.0 and np.isnan(timer.last_crossing[0])
    assert timer.last_crossing[1] == pytest.approx(40.0 / 45.0)  # untouched
    with pytest.raises(ValueError, match="track_length"):
        LapTimer(-1.0)
    with pytest.raises(ValueError, match="s_start"):
        timer.reset([1.0, 2.0])


def test_scalar_fast_path_equals_the_array_path():
    """One car fed floats (the single env) and fed arrays of one give exactly the same record."""
    rng = np.random.default_rng(5)
    fast, general = LapTimer(37.0), LapTimer(37.0)
    fast.reset(0.0)
    general.reset(np.array([0.0]))
    t = 0.0
    for ds in rng.uniform(-15.0, 60.0, 400):  # reversals and several crossings per step
        a = fast.advance(float(ds), t, t + 0.05)
        b = general.advance(np.array([ds]), np.array([t]), np.array([t + 0.05]))
        np.testing.assert_array_equal(a, b)
        t += 0.05
    assert fast.laps[0] > 50
    assert fast.lap_times == general.lap_times
    for name in ("distance", "next_line", "last_crossing", "last_lap_time", "laps"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(general, name), err_msg=name)


def test_arc_step_is_the_short_way_round():
    assert arc_step(99.0, 1.0, 100.0) == pytest.approx(2.0)
    assert arc_step(1.0, 99.0, 100.0) == pytest.approx(-2.0)
    np.testing.assert_allclose(arc_step(np.array([10.0, 0.5]), np.array([20.0, 99.5]), 100.0), [10.0, -1.0])


def circle(radius: float, half_width: float) -> Track:
    angles = np.linspace(0.0, 2 * np.pi, 240, endpoint=False)
    xy = radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return Track(xy, half_width, half_width, name=f"circle-{radius:g}-{half_width:g}")


def drive(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Steer at a waypoint ahead (a car facing backwards turns round), a fixed throttle per car."""
    target = obs["waypoints"][:, 2]
    x, y, psi = obs["pose"].T
    bearing = np.arctan2(target[:, 1] - y, target[:, 0] - x) - psi
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    steer = np.clip(2.0 * bearing, -1, 1)
    throttle = np.array([0.6, 0.7, 0.6, 0.6])
    return np.stack([steer, throttle], axis=1).astype(np.float32)


def test_batched_lap_times_equal_the_single_envs():
    """Cars on four tracks: on the line, mid-track, backwards over the line then forwards."""
    tracks = [circle(30.0, 5.0), circle(20.0, 6.0), circle(25.0, 20.0), circle(30.0, 5.0)]
    starts = {"s": np.array([0.0, 100.0, 3.0, 150.0]), "n": np.array([0.0, 1.0, 0.0, -1.0]),
              "heading": np.array([0.0, 0.0, np.pi, 0.05]), "speed": np.array([12.0, 15.0, 6.0, 10.0])}
    cars = len(tracks)
    sim = BatchedTrackSim(cars, tracks, plant="kinematic", delay=0.1, laps=2, randomize_start=False)
    obs_b = sim.reset(options=starts)
    singles = [TrackFollowEnv(track=sim.tracks[i], plant="kinematic", delay=0.1, laps=2) for i in range(cars)]
    obs_s = [env.reset(options={k: float(v[i]) for k, v in starts.items()})[0] for i, env in enumerate(singles)]
    alive = np.ones(cars, dtype=bool)
    reversed_over_line = False
    for k in range(1000):
        actions = drive(obs_b)
        obs_b, _, term_b, trunc_b, info_b = sim.step(actions)
        reversed_over_line |= bool(alive[2] and sim.distance[2] < 0.0)
        for i in np.flatnonzero(alive):
            obs_s[i], _, term, trunc, info = singles[i].step(actions[i])
            assert info_b["lap"][i] == info["lap"], f"car {i} step {k}"
            if info["lap"]:
                np.testing.assert_allclose(sim.lap_times[i], info["lap_times"], rtol=0, atol=1e-9)
                assert info_b["last_lap_time"][i] == pytest.approx(info["lap_times"][-1], abs=1e-9)
            assert not term, f"car {i} left the track at step {k}"
            if trunc:
                assert trunc_b[i] and info["lap"] == 2
                alive[i] = False
        if not alive.any():
            break
    assert reversed_over_line, "car 2 should cross the line backwards first"
    assert not alive.any(), "every car should finish its laps"
