"""The batched simulation is the single environment's physics, step for step."""

from __future__ import annotations

from typing import Callable

import numpy as np
import pytest

from mpc_gym.env import TrackFollowEnv
from mpc_gym.vector import BatchedTrackSim

STARTS = {"s": np.array([0.0, 120.0, 400.0]), "n": np.array([0.0, 1.5, -2.0]),
          "heading": np.array([0.0, 0.05, -0.08]), "speed": np.array([0.0, 12.0, 16.0])}


def follow(obs: dict[str, np.ndarray], k: int) -> np.ndarray:
    """A crude closed-loop driver (steer at a waypoint ahead, weave the throttle) for long drives."""
    target = obs["waypoints"][:, 3]
    x, y, psi = obs["pose"].T
    bearing = np.arctan2(target[:, 1] - y, target[:, 0] - x) - psi
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    steer = np.clip(2.0 * bearing, -1, 1)
    throttle = 0.1 + 0.25 * np.sin(0.05 * k + np.arange(len(x)))
    return np.stack([steer, throttle], axis=1).astype(np.float32)  # the action space is float32


def drive_side_by_side(sim: BatchedTrackSim, singles: list[TrackFollowEnv], steps: int,
                       check: Callable[[int, int], None] | None = None) -> np.ndarray:
    """Drive car i of ``sim`` and ``singles[i]`` with the same actions from `STARTS`, comparing observations (the sim observing the widths),
    rewards, episode ends, cte, edge margin and laps at 1e-9 while each lives (``check(step, car)`` adds checks);
    returns which cars are still alive."""
    obs_b = sim.reset(options=STARTS)
    obs_s = [env.reset(options={k: float(v[i]) for k, v in STARTS.items()})[0] for i, env in enumerate(singles)]
    alive = np.ones(len(singles), dtype=bool)
    for k in range(steps):
        for i in np.flatnonzero(alive):
            for key in obs_s[i]:
                np.testing.assert_allclose(obs_b[key][i], obs_s[i][key], rtol=0, atol=1e-9, err_msg=f"{key} step {k}")
            if check is not None:
                check(k, i)
        actions = follow(obs_b, k)
        obs_b, rew_b, term_b, trunc_b, info_b = sim.step(actions)
        for i in np.flatnonzero(alive):
            obs_s[i], rew, term, trunc, info = singles[i].step(actions[i])
            assert rew_b[i] == pytest.approx(rew, abs=1e-9)
            assert term_b[i] == term and trunc_b[i] == trunc
            assert info_b["cte"][i] == pytest.approx(info["cte"], abs=1e-9)
            assert info_b["edge_margin"][i] == pytest.approx(info["edge_margin"], abs=1e-9)
            assert info_b["lap"][i] == info["lap"]
            if term or trunc:
                alive[i] = False
    return alive


@pytest.mark.parametrize("plant", ["kinematic", "dynamic"])
def test_batched_matches_single_env_over_a_long_rollout(plant):
    sim = BatchedTrackSim(3, "lakeside", plant=plant, delay=0.1, randomize_start=False, observe_widths=True)
    singles = [TrackFollowEnv("lakeside", plant=plant, delay=0.1) for _ in range(3)]
    assert drive_side_by_side(sim, singles, 400).all(), "the test drives should stay on the track for the whole rollout"


def test_a_mixed_pool_matches_single_envs_on_each_track():
    """Cars on three tracks at once (one whose widths vary along it): each is its track's single env (1e-9)."""
    tracks = ["lakeside", "Austin", "random:3"]
    sim = BatchedTrackSim(3, tracks, plant="dynamic", delay=0.1, randomize_start=False, observe_widths=True)
    singles = [TrackFollowEnv(t, plant="dynamic", delay=0.1) for t in tracks]
    assert drive_side_by_side(sim, singles, 200).all(), "the test drives should stay on their tracks"


def test_partial_reset_only_touches_masked_cars():
    sim = BatchedTrackSim(4, "circle", plant="dynamic", seed=0)
    sim.reset()
    for _ in range(10):
        sim.step(np.tile([0.05, 0.5], (4, 1)))
    before = [c.copy() for c in sim.state]
    mask = np.array([False, True, False, False])
    obs = sim.reset(mask)
    full = sim.observation()  # recomputed for every car
    for key in full:
        np.testing.assert_array_equal(obs[key], full[key])
    for c_before, c_after in zip(before, sim.state):
        np.testing.assert_array_equal(c_before[~mask], c_after[~mask])
    assert sim.time[1] == 0.0 and sim.time[0] > 0.0
    assert np.all(sim.pending_commands[1] == 0.0)


def test_track_pool_and_resampling():
    sim = BatchedTrackSim(6, ["circle", "oval", "random:3"], resample_tracks=True, seed=1)
    obs = sim.reset()
    assert set(sim.track_index) <= {0, 1, 2}
    assert obs["waypoints"].shape == (6, sim.waypoint_count, 2)
    _, reward, *_ = sim.step(np.zeros((6, 2)))
    assert reward.shape == (6,)


def test_bad_batched_actions():
    sim = BatchedTrackSim(2, "circle")
    sim.reset()
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        sim.step(np.array([[0.0, np.nan], [0.0, 0.0]]))


def test_per_car_delays_match_single_envs_with_those_delays():
    delays = [0.0, 0.1, 0.25]
    sim = BatchedTrackSim(3, "lakeside", plant="dynamic", delay=delays, randomize_start=False, observe_widths=True)
    np.testing.assert_allclose(sim.delays, delays)
    assert sim.delay == pytest.approx(0.25)
    singles = [TrackFollowEnv("lakeside", plant="dynamic", delay=d) for d in delays]

    def same_pending(k: int, i: int) -> None:
        lag = round(delays[i] / sim.physics_dt)
        pend = sim.pending_commands[i]
        assert np.all(pend[: pend.shape[0] - lag] == 0.0)
        single = np.stack([singles[i]._steer_line.pending, singles[i]._throttle_line.pending], axis=1).reshape(lag, 2)
        np.testing.assert_array_equal(pend[pend.shape[0] - lag:], single)

    assert drive_side_by_side(sim, singles, 150, same_pending).all()


def test_separate_steering_and_throttle_delays_match_single_envs():
    """Both channels ride one delay line (`CommandLine`); with unequal lags it keeps each channel's own."""
    sim = BatchedTrackSim(2, "lakeside", plant="kinematic", delay=0.1, steer_delay=0.05, throttle_delay=0.15,
                          randomize_start=False, observe_widths=True)
    singles = [TrackFollowEnv("lakeside", plant="kinematic", delay=0.1, steer_delay=0.05, throttle_delay=0.15)
               for _ in range(2)]
    starts = {k: v[:2] for k, v in STARTS.items()}
    obs_b = sim.reset(options=starts)
    [env.reset(options={k: float(v[i]) for k, v in starts.items()}) for i, env in enumerate(singles)]
    for k in range(40):
        actions = follow(obs_b, k)
        obs_b, *_ = sim.step(actions)
        for i, env in enumerate(singles):
            obs_s, *_ = env.step(actions[i])
            np.testing.assert_allclose(obs_b["pose"][i], obs_s["pose"], rtol=0, atol=1e-9)
            np.testing.assert_allclose(obs_b["steering"][i], obs_s["steering"], rtol=0, atol=1e-12)
            np.testing.assert_allclose(obs_b["throttle"][i], obs_s["throttle"], rtol=0, atol=1e-12)


def test_delay_choices_are_drawn_per_car_at_reset():
    sim = BatchedTrackSim(64, "circle", delay_choices=[0.0, 0.1, 0.3], seed=3)
    sim.reset()
    assert set(np.round(sim.delays, 9)) == {0.0, 0.1, 0.3}
    assert sim.delay == pytest.approx(0.3) and sim.pending_commands.shape == (64, 30, 2)
    first = sim.delays.copy()
    mask = np.zeros(64, dtype=bool)
    mask[:8] = True
    sim.reset(mask)
    np.testing.assert_array_equal(sim.delays[8:], first[8:])
    with pytest.raises(ValueError, match="steer_delay"):
        BatchedTrackSim(2, "circle", delay=[0.1, 0.2], steer_delay=0.1)
    with pytest.raises(ValueError, match="2 values"):
        BatchedTrackSim(2, "circle", delay=[0.1, 0.2, 0.3])


def test_replace_track_updates_the_pool_and_its_cars():
    sim = BatchedTrackSim(4, ["circle", "oval"], seed=0)
    sim.reset()
    sim.replace_track(1, "random:7")
    on_new = sim.track_index == 1
    obs = sim.reset(on_new)
    new = sim.tracks[1]
    assert new.name != "oval"
    np.testing.assert_allclose(sim.track_length[on_new], new.length)
    s, n, _ = new.project_many(obs["pose"][on_new, :2], sim.s[on_new])
    assert np.all(np.abs(n) < new.width_left(s) + new.width_right(s))
    with pytest.raises(ValueError, match="slot"):
        sim.replace_track(2, "circle")


def test_seeds_are_one_shot_like_gymnasium():
    """The construction seed or reset(seed=) seeds the rng once; later resets continue the stream."""
    a, b = BatchedTrackSim(4, "circle", seed=5), BatchedTrackSim(4, "circle", seed=5)
    first, again = a.reset(), b.reset()
    np.testing.assert_array_equal(first["pose"], again["pose"])
    second = a.reset()
    assert not np.allclose(second["pose"], first["pose"]), "a reset without a seed must draw new starts"
    np.testing.assert_array_equal(a.reset(seed=5)["pose"], first["pose"])
    np.testing.assert_array_equal(a.reset()["pose"], second["pose"])


def test_sb3_adapter_seed_applies_at_the_next_reset_once():
    from mpc_gym.sb3_vec_env import BatchedSB3VecEnv  # the rl extra

    venv = BatchedSB3VecEnv(4, ["circle"], seed=0)
    first = venv.reset()
    second = venv.reset()
    assert not np.allclose(first, second), "VecEnv resets must not replay the same starts"
    assert venv.seed(0) == [0, 1, 2, 3]  # SB3: one seed per env, used at the next reset
    np.testing.assert_array_equal(venv.reset(), first)
    np.testing.assert_array_equal(venv.reset(), second)
    venv.set_options({"s": np.array([0.0, 10.0, 20.0, 30.0]), "speed": 0.0})
    venv.reset()
    np.testing.assert_allclose(venv.sim.s, [0.0, 10.0, 20.0, 30.0], atol=1e-9)
    venv.reset()
    assert not np.allclose(venv.sim.s, [0.0, 10.0, 20.0, 30.0]), "options apply to one reset"
