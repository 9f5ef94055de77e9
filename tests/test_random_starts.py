"""Random starts: the default draw, and the recovery starts across the road (training)."""

import numpy as np
import pytest

from mpc_gym.env import (RECOVERY_HEADING, RECOVERY_OFFSET, RECOVERY_SPEED, START_HEADING, START_SPEED,
                         random_starts)
from mpc_gym.vector import BatchedTrackSim


def _draw(share: float, k: int = 20_000, half: float = 6.0):
    return random_starts(np.random.default_rng(3), np.full(k, 1000.0), lambda s: np.full(s.shape, half), share)


def test_no_recovery_share_keeps_the_default_draws_and_stream():
    rng = np.random.default_rng(3)
    plain = random_starts(rng, np.full(50, 1000.0), lambda s: np.full(s.shape, 6.0))
    after_plain = rng.uniform()
    rng = np.random.default_rng(3)
    zero = random_starts(rng, np.full(50, 1000.0), lambda s: np.full(s.shape, 6.0), 0.0)
    for a, b in zip(plain, zero):
        np.testing.assert_array_equal(a, b)
    assert rng.uniform() == after_plain


def test_default_starts_stay_within_a_third_of_the_half_width():
    s, n, heading, speed = _draw(0.0)
    assert np.abs(n).max() <= 2.0 and np.abs(n).max() > 1.9
    assert np.abs(heading).max() <= START_HEADING and speed.max() < START_SPEED


def test_recovery_starts_have_their_share_and_ranges():
    s, n, heading, speed = _draw(0.25)
    wide = np.abs(n) > 2.0  # beyond the default third: recovery starts only
    # Recovery offsets are uniform in +-5.4 m: 1 - 2/5.4 of them lie beyond 2 m.
    expected = 0.25 * (1.0 - 2.0 / (RECOVERY_OFFSET * 6.0))
    assert wide.mean() == pytest.approx(expected, abs=0.01)
    assert np.abs(n).max() <= RECOVERY_OFFSET * 6.0
    assert speed[wide].max() < RECOVERY_SPEED and np.abs(heading[wide]).max() <= RECOVERY_HEADING
    # Slow starts: the default draw puts 25% of cars below 5 m/s; with the recovery share 25% + 75% x 25%.
    assert (speed < RECOVERY_SPEED).mean() == pytest.approx(0.25 + 0.75 * 0.25, abs=0.01)


def test_batched_sim_recovery_starts_lie_on_the_road():
    sim = BatchedTrackSim(256, ["oval", "technical"], seed=1, recovery_starts=1.0)
    sim.reset()
    info = sim.info()
    half = np.array([min(sim.tracks[t].width_left(s), sim.tracks[t].width_right(s))
                     for t, s in zip(sim.track_index, info["s"])])
    assert np.all(np.abs(info["cte"]) <= RECOVERY_OFFSET * half + 1e-9)
    assert np.abs(info["cte"]).max() > 0.8 * half.min()  # well beyond the default third
    assert not np.any(info["off_track"])
    assert np.all(sim.observation()["speed"][:, 0] < RECOVERY_SPEED)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_batched_sim_rejects_a_share_outside_0_1(bad):
    with pytest.raises(ValueError, match="recovery_starts"):
        BatchedTrackSim(4, "oval", recovery_starts=bad)


def test_speed_cap_draws_a_uniform_share_of_the_cap():
    rng = np.random.default_rng(3)
    length = np.full(20_000, 1000.0)
    s, _, _, v = random_starts(rng, length, lambda s: np.full(s.shape, 6.0), speed_cap=lambda s: 10.0 + s / 100.0)
    cap = 10.0 + s / 100.0
    assert np.all(v >= 0.0) and np.all(v <= cap)
    share = v / cap
    assert abs(share.mean() - 0.5) < 0.01 and abs(np.median(share) - 0.5) < 0.015  # U(0, 1) of the cap


def test_batched_profile_starts_follow_the_reference_speed_profile():
    from mpc_gym.reference import speed_profile

    sim = BatchedTrackSim(2048, ["oval", "technical"], seed=2, profile_starts=True)
    sim.reset()
    speed = sim._state[3]
    for k, track in enumerate(sim.tracks):
        cars = sim.track_index == k
        grid, v = speed_profile(track, sim.vehicle)
        cap = np.interp(sim.s[cars], grid, v, period=track.length)
        assert np.all(speed[cars] <= cap + 1e-9)
        assert abs(np.mean(speed[cars] / cap) - 0.5) < 0.04
    # Faster than the default's 20 m/s where the profile allows it (the oval's straights).
    assert speed.max() > 25.0
    with pytest.raises(ValueError, match="profile_starts"):
        BatchedTrackSim(4, "oval", profile_starts="yes")
