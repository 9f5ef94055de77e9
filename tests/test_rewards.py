"""Reward terms and the termination penalty, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc_gym.env import TrackFollowEnv
from mpc_gym.rewards import RewardWeights, reward_terms
from mpc_gym.vector import BatchedTrackSim

W = RewardWeights(progress=0.1, cte=0.02, action_rate=0.05, off_track=5.0, tracking=0.08, tracking_scale=0.5)


def test_terms_by_hand():
    r = reward_terms(2.0, 0.5, 0.2, -0.1, False, W)
    assert r["progress"] == pytest.approx(0.2)                       # 0.1 /m x 2 m
    assert r["tracking"] == pytest.approx(-0.08 * 2.0 * (1.0 - math.exp(-1.0)))  # |cte| = one scale: 63 %
    assert r["cte"] == pytest.approx(-0.02 * 0.25)
    assert r["action_rate"] == pytest.approx(-0.05 * (0.04 + 0.01))
    assert r["off_track"] == 0.0
    assert sum(r.values()) == pytest.approx(0.2 - 0.1011392 - 0.005 - 0.0025, abs=1e-6)


def test_tracking_term_properties():
    on_line = reward_terms(1.5, 0.0, 0.0, 0.0, False, W)
    assert on_line["tracking"] == 0.0                                  # nothing taken back on the line
    far = reward_terms(1.5, -40.0, 0.0, 0.0, False, W)
    assert far["tracking"] == pytest.approx(-0.08 * 1.5)               # at most `tracking` per metre
    assert far["progress"] + far["tracking"] > 0.0                     # driving forward never pays less than 0
    back = reward_terms(-1.0, 1.0, 0.0, 0.0, False, W)
    assert back["tracking"] == 0.0 and back["progress"] == pytest.approx(-0.1)
    # symmetric in the side of the line, and the same for arrays as for floats
    arr = reward_terms(np.array([2.0, 2.0]), np.array([0.5, -0.5]), 0.0, 0.0, np.array([False, True]), W)
    assert np.allclose(arr["tracking"], reward_terms(2.0, 0.5, 0.0, 0.0, False, W)["tracking"])
    assert np.allclose(arr["off_track"], [0.0, -5.0])


def test_offset_term_is_per_step_whatever_the_speed():
    w = RewardWeights(progress=0.1, cte=0.0, action_rate=0.0, off_track=5.0, tracking=0.0, tracking_scale=0.5,
                      offset=0.04)
    slow, fast = reward_terms(0.2, 0.5, 0.0, 0.0, False, w), reward_terms(1.5, 0.5, 0.0, 0.0, False, w)
    assert slow["offset"] == fast["offset"] == pytest.approx(-0.04 * (1.0 - math.exp(-1.0)))  # one scale: 63 %
    assert slow["tracking"] == fast["tracking"] == 0.0
    assert reward_terms(0.0, 0.0, 0.0, 0.0, False, w)["offset"] == 0.0                      # nothing on the line
    assert reward_terms(0.0, -40.0, 0.0, 0.0, False, w)["offset"] == pytest.approx(-0.04)   # at most `offset`
    # The default weights have no offset term: the reward of existing recipes is unchanged.
    assert reward_terms(1.0, 2.0, 0.0, 0.0, False, W)["offset"] == 0.0


def test_weights_validation():
    with pytest.raises(ValueError, match="tracking_scale"):
        RewardWeights(tracking_scale=0.0)
    with pytest.raises(ValueError, match="tracking"):
        RewardWeights(tracking=-1.0)
    with pytest.raises(ValueError, match="offset"):
        RewardWeights(offset=-0.1)


def test_termination_penalty_single_and_batched():
    # 20 m/s, heading 0.5 rad off the line towards the left edge (6 m away), 0.5 m from it: off within a step or two.
    start = {"s": 50.0, "n": 5.5, "heading": 0.5, "speed": 20.0}
    env = TrackFollowEnv("oval", reward_weights=W, delay=0.0)
    env.reset(seed=0, options=start)
    half = float(env.track.width_left(50.0))
    assert 5.5 < half < 7.0
    for _ in range(20):
        _, reward, terminated, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
        if terminated:
            break
    assert terminated and info["off_track"]
    assert info["rewards"]["off_track"] == pytest.approx(-5.0)
    assert reward == pytest.approx(sum(info["rewards"].values()))

    sim = BatchedTrackSim(2, "oval", reward_weights=W, delay=0.0, randomize_start=False)
    sim.reset(options={k: np.array([v, v if k not in ("n", "heading") else 0.0]) for k, v in start.items()})
    for _ in range(20):
        _, rew, term, _, inf = sim.step(np.zeros((2, 2)))
        if term[0]:
            break
    assert term[0] and not term[1]
    assert inf["reward_off_track"][0] == pytest.approx(-5.0) and inf["reward_off_track"][1] == 0.0
    terms = [k for k in inf if k.startswith("reward_")]
    assert rew[0] == pytest.approx(sum(inf[k][0] for k in terms))


def test_limits_charges_the_body_over_the_edge_by_hand():
    w = RewardWeights(limits=2.0)
    assert reward_terms(1.0, 0.0, 0.0, 0.0, False, w, edge_margin=0.3)["limits"] == 0.0       # inside the edges
    assert reward_terms(1.0, 0.0, 0.0, 0.0, False, w, edge_margin=-0.25)["limits"] == pytest.approx(-0.5)
    assert reward_terms(1.0, 0.0, 0.0, 0.0, False, w)["limits"] == 0.0                         # not measured
    arr = reward_terms(np.ones(3), np.zeros(3), 0.0, 0.0, np.zeros(3, bool), w, edge_margin=np.array([1.0, 0.0, -1.0]))
    assert np.allclose(arr["limits"], [0.0, 0.0, -2.0])
    with pytest.raises(ValueError, match="limits"):
        RewardWeights(limits=-1.0)


def test_limits_single_and_batched_agree_over_the_edge():
    """A car driving across the road towards the left edge: the term is weight x metres over, in both envs."""
    w = RewardWeights(limits=1.5, off_track=5.0)
    start = {"s": 50.0, "n": 4.0, "heading": 0.3, "speed": 15.0}
    env = TrackFollowEnv("oval", reward_weights=w, delay=0.0)
    env.reset(seed=0, options=start)
    sim = BatchedTrackSim(1, "oval", reward_weights=w, delay=0.0, randomize_start=False)
    sim.reset(options={k: np.array([v]) for k, v in start.items()})
    charged = 0
    for _ in range(30):
        _, reward, terminated, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
        _, rew, term, _, inf = sim.step(np.zeros((1, 2)))
        expected = -1.5 * max(-info["edge_margin"], 0.0)
        assert info["rewards"]["limits"] == pytest.approx(expected, abs=1e-12)
        assert inf["reward_limits"][0] == pytest.approx(expected, abs=1e-9)
        charged += expected < 0.0
        if terminated:
            break
    assert charged >= 1 and terminated and term[0]  # over the edge for a step at least, then off the track
