"""Tests of agents.mpcc: the contouring MPC (fast ones on the uncompiled SQP, a clean race marked slow)."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import mpc_gym  # noqa: F401  (registers the environment)
from agents.evaluation import run_episode
from agents.mpcc import ContouringWeights, MPCCAgent, MPCCConfig
from agents.mpc_model import slip_model
from agents.mpcc_model import STAGE_FIELDS, ContouringLayout, _soft_excess
from agents.registry import make_agent
from mpc_gym.reference import reference_lap_time
from mpc_gym.vehicle import SCALAR_OPS, lateral_grip_share, longitudinal_accel
from mpc_gym.task import TaskSpec

FAST = MPCCConfig(solver="sqp")  # no C build: the fast tests stay fast on a machine without a cache


def _env(track: str = "circle", **kwargs) -> gym.Env:
    return gym.make("mpc_gym/TrackFollow-v0", track=track, plant="dynamic", **kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"grip_scale": 0.0}, "grip_scale"),
    ({"grip_scale": 1.2}, "grip_scale"),
    ({"line_margin": -1.0}, "line_margin"),
    ({"cap_scale": float("nan")}, "cap_scale"),
    ({"brake_scale": 0.0}, "brake_scale"),
    ({"brake_scale": 1.5}, "brake_scale"),
    ({"target": "poly3"}, "target"),
    ({"contouring_weights": {"lag": 1.0}}, "ContouringWeights"),
])
def test_bad_config_is_a_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPCCConfig(**kwargs)


def test_bad_weights_and_missing_map():
    with pytest.raises(ValueError, match="ContouringWeights.lag"):
        ContouringWeights(lag=-1.0)
    with pytest.raises(ValueError, match="track map"):
        MPCCAgent.from_task(TaskSpec(), FAST, track=None)


def test_layout_covers_the_parameter_vector():
    lay = ContouringLayout(10)
    blocks = sorted([lay.x0, lay.u_prev] + [lay.field(f) for f in STAGE_FIELDS], key=lambda s: s.start)
    assert blocks[0].start == 0 and blocks[-1].stop == lay.size
    assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:]))


def test_soft_bound_slack_only_pushes_away_from_the_bound():
    """The rounded slack max(0, e) is positive and rising (its square never pulls towards the bound),
    near 0 well inside, width/2 on the bound, e well beyond it."""
    width = 0.1
    e = np.linspace(-2.0, 5.0, 1401)  # (further inside, e + sqrt(e^2 + w^2) cancels to rounding)
    slack = np.array([float(_soft_excess(v, 0.0, width)) for v in e])
    assert np.all(slack > 0.0) and np.all(np.diff(slack) > 0.0)
    assert float(_soft_excess(0.0, 0.0, width)) == pytest.approx(width / 2)
    assert float(_soft_excess(-2.0, 0.0, width)) == pytest.approx(width**2 / 8, rel=1e-2)  # w^2 / (4 |e|)
    assert float(_soft_excess(3.0, 1.0, width)) == pytest.approx(2.0 + width**2 / 8, rel=1e-3)


def test_drives_off_the_line_within_the_edges_and_follows_the_racing_line():
    """From rest on the circle: progress, on the road with the whole body, on the outer-edge racing line."""
    env = _env()
    agent = MPCCAgent.for_env(env, FAST)
    obs, info = env.reset(seed=0)
    margins, ns = [], []
    for _ in range(160):
        action, _ = agent.predict(obs)
        assert action.shape == (2,) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
        margins.append(info["edge_margin"])
        ns.append(info["cte"])
    assert info["s"] > 80.0 and info["speed"] > 12.0  # 8 s from rest towards the cap (about 20 m/s here)
    assert min(margins) >= 0.0
    assert np.mean(ns[-40:]) < -1.5  # the outer (right) side, where the racing line is on a circle
    stats = agent.solve_stats()
    assert stats["solves"] == 160 and stats["brakes"] == 0
    env.close()


def test_bad_observation_falls_back_and_is_counted():
    env = _env()
    agent = MPCCAgent.for_env(env, FAST)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        action, _ = agent.predict(obs)
        obs, *_ = env.step(action)
    bad = {**obs, "pose": np.array([np.nan, 0.0, 0.0])}
    action, _ = agent.predict(bad)
    assert np.all(np.isfinite(action))
    assert agent.last_status.startswith("fallback") and agent.solve_stats()["bad_observations"] == 1
    env.close()


def test_braking_feedforward_steers_for_the_grip_the_brakes_leave():
    """``slip_ellipse``: braking into a corner the understeer feedforward is that of the car on the
    grip the plant's friction ellipse leaves (the steady-state fit for ``mu * share``), more than
    the full-grip one; without it the feedforward ignores the throttle."""
    env = _env()
    obs, _ = env.reset(seed=0)
    model_u = np.array([0.05, -0.6])
    offsets = {}
    for on in (True, False):
        agent = MPCCAgent.for_env(env, replace(FAST, slip_ellipse=on))

        def act(pose, v, wps, agent=agent):
            agent._v_apply, agent._kappa_apply = 25.0, 0.008  # a_y 5 m/s^2, braking at 0.6
            return model_u.copy()

        agent._act = act
        action, _ = agent.predict(obs)
        offsets[on] = float(action[0]) - model_u[0]
    vehicle = env.unwrapped.task.vehicle
    # the plant's own ellipse at 25 m/s braking at -0.6, not the agent's helper
    share = float(lateral_grip_share(longitudinal_accel(25.0, -0.6, vehicle, SCALAR_OPS), vehicle, SCALAR_OPS))
    assert 0.7 < share < 0.9
    a_y = 25.0**2 * 0.008
    full = float(slip_model(vehicle).understeer(a_y)) / vehicle.max_steer
    braking = float(slip_model(replace(vehicle, mu=vehicle.mu * share)).understeer(a_y)) / vehicle.max_steer
    assert offsets[False] == pytest.approx(full, rel=1e-6)
    assert offsets[True] == pytest.approx(braking, rel=0.01) and offsets[True] > 1.03 * full
    env.close()


def test_registry_builds_mpcc():
    env = _env()
    agent = make_agent("mpcc", env)
    assert isinstance(agent, MPCCAgent) and agent.line.name == "circle racing line"
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("track", ["lakeside", "lake"])
def test_three_clean_laps(track):
    """3 laps without a moment over the track limits, within 3% of the centre-line reference.

    The issue's target is 0.95x that reference; the measured laps are 0.97-0.99x on these tracks
    (session 13; 1.01-1.07x before; the defaults keep margins for zero track-limit time, see
    agents/mpcc.py), so this guards the clean laps and a regression of the lap time, not the target.
    """
    env = _env(track, laps=3)
    record, _ = run_episode(MPCCAgent.for_env(env), env, seed=0)
    env.close()
    assert record["laps_completed"] == 3 and record["track_limit_time"] == 0.0
    assert record["best_lap_time"] < 1.03 * reference_lap_time(env.unwrapped.track)


def test_overlays_draw_the_racing_line_ahead():
    """The rendering shows the racing line the agent races on: points on the line, ahead of the car."""
    from mpc_gym.render import RACING_LINE_COLOUR

    env = _env("lakeside", render_mode="rgb_array")
    agent = MPCCAgent.for_env(env, FAST)
    obs, _ = env.reset(seed=0)
    assert "racing_line" not in agent.overlays()  # nothing before a solve
    for _ in range(3):
        action, _ = agent.predict(obs)
        obs, *_ = env.step(action)
    points, colour = agent.overlays()["racing_line"]
    assert colour == RACING_LINE_COLOUR and len(points) >= 10
    s, n, _ = agent.line.project_many(points)
    assert np.max(np.abs(n)) < 0.05  # on the line
    s_car, _, _ = agent.line.project(*obs["pose"][:2])
    ahead = np.mod(s - s_car, agent.line.length)
    assert np.all(ahead < 0.5 * agent.line.length) and np.max(ahead) > 50.0  # ahead of the car, tens of m
    frame = env.render()
    assert frame.ndim == 3
    env.close()
