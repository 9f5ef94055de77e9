"""The road map of the least grip found (agents.grip_map.GripMap) and the MPC planning with it."""

from __future__ import annotations

import numpy as np
import pytest

from agents.grip_map import GripMap


def test_unknown_road_is_planned_at_the_prior_and_known_road_at_what_was_found() -> None:
    road = GripMap(prior=0.6, cell=5.0, memory=10.0)
    ahead = np.array([[2.0, 2.0], [100.0, 0.0]])
    # Nothing driven: the prior, or the estimate when it is lower.
    assert road.scale_at(ahead, 1.0, 0.0) == pytest.approx([0.6, 0.6])
    assert road.scale_at(ahead, 0.5, 0.0) == pytest.approx([0.5, 0.5])
    road.record(2.0, 2.0, 0.7, time=0.0)  # a slippery spot at the origin
    road.record(2.0, 2.0, 1.0, time=1.0)  # driven again with the estimate back up: the least is kept
    assert len(road) == 9  # its cell and the eight around it
    # Driven, but only 5 s ago: not yet known road (the car is still there).
    assert road.scale_at(ahead, 1.0, 5.0) == pytest.approx([0.6, 0.6])
    # A lap later: known, at the least grip found there; the road never driven keeps the prior.
    assert road.scale_at(ahead, 1.0, 60.0) == pytest.approx([0.7, 0.6])
    # A neighbour cell (within one cell of where the car was) counts as driven.
    assert road.scale_at(np.array([[6.0, -3.0]]), 1.0, 60.0) == pytest.approx([0.7])
    # The estimate now lower than the map: the lower one.
    assert road.scale_at(ahead, 0.55, 60.0) == pytest.approx([0.55, 0.55])
    road.reset()
    assert len(road) == 0 and road.scale_at(ahead, 1.0, 60.0) == pytest.approx([0.6, 0.6])


def test_known_road_is_trusted_a_step_more_per_visit_with_explore() -> None:
    # prior 0.6, explore 0.2: 0.6 on the first visit, 0.8 on the second, 1.0 (the most) on the third,
    # whatever the estimate said on a visit that showed nothing; the least found still wins.
    road = GripMap(prior=0.6, cell=5.0, memory=10.0, explore=0.2)
    here, elsewhere = np.array([[2.0, 2.0]]), np.array([[40.0, 2.0]])
    lap = 60.0  # s between visits
    for t in np.arange(0.0, 3.0, 0.1):  # lap 1: 3 s around the origin, estimate at the nominal grip
        road.record(2.0, 2.0, 1.0, t)
    road.record(40.0, 2.0, 0.7, 5.0)  # a slippery spot further on
    assert road.scale_at(here, 1.0, 2.0) == pytest.approx([0.6])  # still there: unknown road
    assert road.scale_at(here, 1.0, lap) == pytest.approx([0.8])  # one visit before: 0.6 + 0.2
    assert road.scale_at(elsewhere, 1.0, lap) == pytest.approx([0.7])  # the least found is lower
    road.record(2.0, 2.0, 1.0, lap)  # lap 2 begins its visit: it does not count while under way
    assert road.scale_at(here, 1.0, lap + 1.0) == pytest.approx([0.8])
    assert road.scale_at(here, 1.0, 2 * lap) == pytest.approx([1.0])  # two visits before: capped at 1
    assert road.scale_at(here, 0.5, 2 * lap) == pytest.approx([0.5])  # the estimate now lower
    # A car standing in a cell for longer than the memory makes one visit, not several.
    parked = GripMap(prior=0.6, memory=10.0, explore=0.2)
    for t in np.arange(0.0, 30.0, 0.5):
        parked.record(2.0, 2.0, 1.0, t)
    assert parked.scale_at(here, 1.0, 100.0) == pytest.approx([0.8])
    # Without explore, known road is planned at the least found (the estimate's 1.0 here).
    plain = GripMap(prior=0.6, memory=10.0)
    plain.record(2.0, 2.0, 1.0, 0.0)
    assert plain.scale_at(here, 1.0, lap) == pytest.approx([1.0])


def test_grip_map_checks_its_arguments() -> None:
    for bad in (dict(prior=0.0), dict(prior=1.2), dict(cell=0.0), dict(memory=-1.0), dict(prior=float("nan")),
                dict(explore=-0.1), dict(explore=float("inf"))):
        with pytest.raises(ValueError, match="GripMap"):
            GripMap(**bad)
    road = GripMap()
    road.record(float("nan"), 0.0, 0.5, 0.0)  # a bad position is ignored
    assert len(road) == 0


def test_speed_profile_takes_grip_that_changes_along_the_road() -> None:
    from agents.geometry import braking_speed_profile

    s = np.arange(0.0, 200.0, 5.0)
    kappa = np.full_like(s, 1 / 50.0)  # a steady 50 m circle
    a_lat = np.where(s < 100.0, 8.0, 4.0)  # half the grip on the second half
    v = braking_speed_profile(s, kappa, 40.0, a_lat, 6.0)
    assert v[-1] == pytest.approx(np.sqrt(4.0 * 50.0))
    assert v[0] == pytest.approx(np.sqrt(8.0 * 50.0))
    # A grip array equal everywhere is the scalar.
    np.testing.assert_allclose(braking_speed_profile(s, kappa, 40.0, 8.0, 6.0, a_grip=np.full_like(s, 9.0)),
                               braking_speed_profile(s, kappa, 40.0, 8.0, 6.0, a_grip=9.0))


def _circle_obs(v: float, radius: float = 60.0) -> dict[str, np.ndarray]:
    th = np.arange(20) * 5.0 / radius
    wps = np.column_stack((radius * np.sin(th), radius - radius * np.cos(th)))
    return {"waypoints": wps, "pose": np.zeros(3), "speed": np.array([v]), "steering": np.zeros(1),
            "throttle": np.zeros(1)}


def test_mpc_plans_unknown_road_at_the_prior() -> None:
    from agents.mpc import MPCAgent, MPCConfig
    from mpc_gym.task import TaskSpec

    cfg = dict(grip_estimator="model", grip_ellipse=True, tyre_slip=False)
    mapped = MPCAgent.from_task(TaskSpec(), MPCConfig.default(grip_map=True, grip_prior=0.5, **cfg))
    plain = MPCAgent.from_task(TaskSpec(), MPCConfig.default(grip_map=False, **cfg))
    for a in (mapped, plain):
        a.predict(_circle_obs(20.0))
    lay = mapped.layout
    # The speed limit of a 60 m circle: sqrt(a_lat_max R) on the nominal grip, with half of it on unknown road.
    a_max = mapped.config.a_lat_max
    np.testing.assert_allclose(plain._p[lay.vmax], np.sqrt(a_max * 60.0), rtol=0.05)
    np.testing.assert_allclose(mapped._p[lay.vmax], np.sqrt(0.5 * a_max * 60.0), rtol=0.05)
    assert mapped._scale_here == pytest.approx(0.5) and plain._scale_here == 1.0
    assert len(mapped.grip_map) == 9  # the car's cell and its neighbours are driven now
    mapped.reset()
    assert len(mapped.grip_map) == 0


def test_grip_map_agent_does_not_read_sensor_noise_as_lost_grip() -> None:
    # The `noise` scenario on the nominal car (heading 0.01 rad, position 0.1 m, speed 0.1 m/s,
    # waypoints 0.05 m, std): the grip is nominal, so the online estimate must stay at the nominal
    # grip; the agent is not told the noise, its estimate measures it.
    from agents.evaluation import run_episode
    from agents.mpc import MPCAgent, MPCConfig
    from benchmarks.suite.robustness import ABLATION_VARIANTS
    from mpc_gym.env import TrackFollowEnv

    env = TrackFollowEnv("circle", scenario="noise", laps=1, max_time=15.0)
    agent = MPCAgent.for_env(env, MPCConfig.default(**ABLATION_VARIANTS["grip_map"]))
    lowest = []
    run_episode(agent, env, seed=0, on_step=lambda env, agent, obs, info: lowest.append(agent.grip_estimate.mu))
    assert len(lowest) > 200 and min(lowest) >= 0.95 - 1e-9
    assert agent.grip_estimate.noise > 0.001  # it saw the noise (about sqrt(2) * 0.01 / 5 rad per period)
