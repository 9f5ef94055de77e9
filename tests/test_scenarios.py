"""Robustness scenarios: the delay line under jitter, mismatch, noise, realtime; the benchmark plumbing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc_gym.delay import DelayLine, VariableDelayLine, compute_steps
from mpc_gym.env import TrackFollowEnv
from mpc_gym.scenarios import SCENARIOS, GripPatch, Scenario, SensorNoise, get_scenario


def _command_index_applied(env: TrackFollowEnv, steps: int) -> list[int]:
    """Drive ``env`` with command k = steering (k + 1) / 1000 (a label); return the label acting
    at each control step's end (from the observation), -1 while neutral."""
    seen = []
    for k in range(steps):
        obs, *_ = env.step(np.array([(k + 1) / 1000.0, 0.0], dtype=np.float32))
        seen.append(int(round(float(obs["steering"][0]) * 1000.0)) - 1)
    return seen


# The delay lines ---------------------------------------------------------------------------------
def test_variable_line_without_extra_is_the_fixed_line() -> None:
    rng = np.random.default_rng(3)
    for steps in (0, 3, 10, 12):
        fixed, variable = DelayLine(steps), VariableDelayLine(steps)
        for _ in range(40):
            v = float(rng.uniform(-1, 1))
            assert variable.feed(v, 5) == fixed.feed(v, 5)


def test_variable_line_command_acts_from_its_arrival() -> None:
    line = VariableDelayLine(10)
    assert line.feed(0.5, 5, extra=3) == [0.0] * 5  # issued at 0, arrives at 13
    assert line.feed(0.7, 5) == [0.0] * 5  # issued at 5, arrives at 15
    assert line.feed(0.9, 5) == [0.0, 0.0, 0.0, 0.5, 0.5]  # steps 10..14: 0.5 from 13
    assert line.feed(0.0, 5) == [0.7] * 5  # steps 15..19: 0.7 from 15, 0.9 arrives at 20


def test_variable_line_never_reorders() -> None:
    # A command that would overtake (huge extra, then none) is held back to arrive with its successor.
    line = VariableDelayLine(2)
    out = line.feed(1.0, 5, extra=20) + line.feed(2.0, 5) + line.feed(3.0, 30)
    assert line.arrivals == [] and out[-1] == 3.0
    labels = [v for v in out if v]
    assert labels == sorted(labels)  # 1.0 never acts after 2.0, nor 2.0 after 3.0
    with pytest.raises(ValueError, match="extra delay"):
        line.feed(0.0, 5, extra=-1)


def test_compute_steps_rounds_up() -> None:
    assert [compute_steps(t) for t in (0.0, 0.0001, 0.01, 0.0100001, 0.07, 0.25)] == [0, 1, 1, 2, 7, 25]
    for bad in (-0.001, math.nan, "0.01"):
        with pytest.raises(ValueError, match="compute time"):
            compute_steps(bad)  # type: ignore[arg-type]


# Jitter --------------------------------------------------------------------------------------------
def test_jitter_has_the_documented_mean() -> None:
    env = TrackFollowEnv("circle", scenario="jitter", max_time=1e4)
    env.reset(seed=5)
    added, labels = [], []
    for k in range(2000):
        obs, _, _, _, info = env.step(np.array([(k + 1) / 10000.0, 0.0], dtype=np.float32))
        added.append(info["added_delay"])
        labels.append(int(round(float(obs["steering"][0]) * 10000.0)))
    steps = np.round(np.array(added) / 0.01).astype(int)
    assert set(steps) == {0, 1, 2, 3, 4}  # uniform on {0, ..., 4} physics steps
    # Documented mean 20 ms = 2 steps; 2000 draws of variance 2 steps^2.
    assert abs(steps.mean() - 2.0) < 5 * math.sqrt(2.0 / len(steps))
    counts = np.bincount(steps, minlength=5) / len(steps)
    assert np.all(np.abs(counts - 0.2) < 0.04)
    # 100-140 ms at 50 ms periods: at each step's end the command of two steps before acts.
    assert labels[2:] == list(range(1, len(labels) - 1))


@pytest.mark.parametrize("largest", [4, 12])
def test_jitter_never_reorders_commands(largest: int) -> None:
    """Labelled commands with random extra delays (up to ``largest`` steps, beyond a 5-step period
    for 12): the labels acting never decrease, and none acts before its own delay has passed."""
    rng = np.random.default_rng(largest)
    line = VariableDelayLine(10)
    applied, issued = [], []
    for k in range(400):
        extra = int(rng.integers(0, largest + 1))
        issued.append(5 * k + 10 + extra)
        applied += line.feed(float(k + 1), 5, extra)
    labels = np.array(applied)
    assert np.all(np.diff(labels) >= 0)
    for t, label in enumerate(labels):
        if label:
            assert t >= issued[int(label) - 1]


def test_jitter_is_reproducible_from_the_seed() -> None:
    def run(seed: int) -> list[float]:
        env = TrackFollowEnv("circle", scenario="jitter")
        env.reset(seed=seed)
        return [env.step(np.array([0.1, 0.5], dtype=np.float32))[4]["added_delay"] for _ in range(50)]

    assert run(1) == run(1) and run(1) != run(2)


# Mismatch ------------------------------------------------------------------------------------------
def test_mismatch_tells_one_delay_and_applies_another() -> None:
    env = TrackFollowEnv("circle", scenario="mismatch", delay=0.1)
    assert env.task.delay == pytest.approx(0.1) and env.delay == pytest.approx(0.15)
    env.reset(seed=0)
    seen = _command_index_applied(env, 12)
    # Plant delay 0.15 s = 15 physics steps: the command sent at control step k acts from physics
    # step 5k + 15 on, so at the end of step j (physics step 5j + 4) command j - 3 acts.
    assert seen == [-1, -1, -1] + list(range(9))
    nominal = TrackFollowEnv("circle", delay=0.1)
    nominal.reset(seed=0)
    assert _command_index_applied(nominal, 12) == [-1, -1] + list(range(10))


def test_mismatch_refuses_a_negative_plant_delay() -> None:
    with pytest.raises(ValueError, match="negative"):
        TrackFollowEnv("circle", delay=0.0, scenario=Scenario("short", delay_error=-0.05))


# Noise -------------------------------------------------------------------------------------------------
def test_noise_has_the_documented_std_and_is_reproducible() -> None:
    noise = SCENARIOS["noise"].noise
    clean = TrackFollowEnv("oval")
    noisy = TrackFollowEnv("oval", scenario="noise")
    o_clean, _ = clean.reset(seed=0, options={"speed": 20.0})
    samples = {"x": [], "psi": [], "speed": [], "wp": []}
    for seed in range(400):
        o, _ = noisy.reset(seed=seed, options={"speed": 20.0})
        samples["x"].append(o["pose"][:2] - o_clean["pose"][:2])
        samples["psi"].append(o["pose"][2] - o_clean["pose"][2])
        samples["speed"].append(o["speed"][0] - o_clean["speed"][0])
        samples["wp"].append((o["waypoints"] - o_clean["waypoints"]).ravel())
    for key, std in (("x", noise.position), ("psi", noise.heading), ("speed", noise.speed), ("wp", noise.waypoints)):
        x = np.concatenate([np.ravel(v) for v in samples[key]])
        # The sample std of n normal draws has relative std 1/sqrt(2n).
        assert abs(x.std() / std - 1.0) < 5.0 / math.sqrt(2 * x.size), key
        assert abs(x.mean()) < 5.0 * std / math.sqrt(x.size), key
    a, _ = noisy.reset(seed=7, options={"speed": 20.0})
    b, _ = noisy.reset(seed=7, options={"speed": 20.0})
    assert all(np.array_equal(a[k], b[k]) for k in a)
    # info is the truth
    _, info = noisy.reset(seed=3, options={"speed": 20.0})
    _, info_clean = clean.reset(seed=3, options={"speed": 20.0})
    assert info["cte"] == info_clean["cte"] and info["speed"] == info_clean["speed"]


# Grip and mass -----------------------------------------------------------------------------------------
def test_wet_and_heavy_change_the_plant_not_the_task() -> None:
    wet = TrackFollowEnv("circle", scenario="wet")
    assert wet.vehicle.mu == 0.7 and wet.task.vehicle.mu == 1.0
    heavy = TrackFollowEnv("circle", scenario="heavy")
    assert heavy.vehicle.mass == pytest.approx(1.2 * heavy.task.vehicle.mass)
    assert heavy.vehicle.yaw_inertia == pytest.approx(1.2 * heavy.task.vehicle.yaw_inertia)


def test_grip_patch_contains_its_stretch() -> None:
    patch = GripPatch(0.9, 0.2, 0.5)  # wraps over the start line
    assert patch.contains(95.0, 100.0) and patch.contains(5.0, 100.0) and not patch.contains(50.0, 100.0)
    with pytest.raises(ValueError, match="start"):
        GripPatch(1.0, 0.1, 0.5)


# Realtime ------------------------------------------------------------------------------------------------
def test_realtime_adds_exactly_the_rounded_compute_time() -> None:
    env = TrackFollowEnv("circle", scenario="realtime")
    env.reset(seed=0)
    for seconds, steps in ((0.0, 0), (0.0031, 1), (0.01, 1), (0.0234, 3)):
        assert env.add_compute_time(seconds) == steps
        info = env.step(np.array([0.0, 0.1], dtype=np.float32))[4]
        assert info["added_delay"] == pytest.approx(steps * 0.01)
    # Command 2 computed in 63.4 ms: 7 physics steps late, it arrives at 10 + 10 + 7 = 27, after
    # command 3 (due at 25), which is held back to arrive with it and replaces it: never reordered.
    env.reset(seed=0)
    seen = []
    for k in range(7):
        env.add_compute_time(0.0634 if k == 2 else 0.0)
        obs = env.step(np.array([(k + 1) / 10.0, 0.0], dtype=np.float32))[0]
        seen.append(round(float(obs["steering"][0]) * 10))  # label k + 1 of the command acting at the step's end
    assert seen == [0, 0, 1, 2, 2, 4, 5]
    with pytest.raises(ValueError, match="realtime scenario"):
        TrackFollowEnv("circle").add_compute_time(0.01)


def test_run_episode_realtime_records_the_compute_time() -> None:
    import gymnasium as gym

    import mpc_gym  # noqa: F401
    from agents.evaluation import run_episode
    from agents.pure_pursuit import PurePursuitAgent

    env = gym.make("mpc_gym/TrackFollow-v0", track="circle", laps=1, scenario="realtime", max_time=5.0)
    record, _ = run_episode(PurePursuitAgent.for_env(env), env)
    extra = record["added_delay"]
    assert extra is not None and extra["compute_mean_steps"] >= 1.0  # any compute time costs a step
    assert extra["mean_ms"] == pytest.approx(10.0 * extra["compute_mean_steps"], rel=1e-6)
    with pytest.raises(ValueError, match="realtime"):
        run_episode(PurePursuitAgent.for_env(env), gym.make("mpc_gym/TrackFollow-v0", track="circle"), realtime=True)


# Configuration and the benchmark ---------------------------------------------------------------------------
def test_scenarios_are_validated() -> None:
    assert get_scenario(None) is SCENARIOS["nominal"]
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("rainy")
    with pytest.raises(ValueError, match="jitter"):
        Scenario("bad", jitter=0.015)
    with pytest.raises(ValueError, match="position"):
        SensorNoise(position=-1.0)
    assert SCENARIOS["jitter"].params()["jitter"] == pytest.approx(0.04)


def test_suite_runs_carry_the_scenario_and_resume_keys() -> None:
    from benchmarks.suite.cli import build_parser, suite_from_args
    from benchmarks.suite.spec import RunSpec, SuiteError, robustness_suite

    assert RunSpec("mpc", "lake").run_id == "mpc__lake_track_waypoints__dynamic__d100ms__s0__main"
    assert RunSpec("mpc", "lake", scenario="wet").run_id.endswith("__main__wet")
    suite = robustness_suite(("mpc", "ppo"))
    runs = suite.runs()
    assert len(runs) == 2 * 3 * len(suite.scenarios) and len({r.run_id for r in runs}) == len(runs)
    args = build_parser().parse_args(["--scenarios", "robustness", "--agents", "mpc"])
    assert suite_from_args(args).scenarios == suite.scenarios and suite_from_args(args).tracks == suite.tracks
    args = build_parser().parse_args(["--scenarios", "nominal,rainy", "--tracks", "circle"])
    with pytest.raises(SuiteError, match="rainy"):
        suite_from_args(args)


def test_run_record_has_the_scenario(tmp_path) -> None:
    from benchmarks.suite.runner import run_one
    from benchmarks.suite.spec import RunSpec

    rec = run_one(RunSpec("pure_pursuit", "circle", laps=1, scenario="wet"), tmp_path)
    assert rec["error"] is None and rec["scenario"] == "wet" and rec["scenario_params"]["mu"] == 0.7


def _rec(agent: str, track: str, scenario: str, lap: float | None, cte: float, off: bool = False) -> dict:
    return {"agent": agent, "track": track, "scenario": scenario, "plant": "dynamic", "delay": 0.1, "kind": "main",
            "laps": 2, "laps_completed": 2 if lap else 0, "best_lap_time": lap, "mean_abs_cte": cte,
            "off_track": off, "error": None, "seed": 0}


def test_robustness_table_is_relative_to_the_agents_own_nominal(tmp_path) -> None:
    from benchmarks.suite.report import render_report
    from benchmarks.suite.robustness import least_degraded, plot_robustness, robustness_cells, scenario_runs

    runs = [_rec("a", "t1", "nominal", 50.0, 0.1), _rec("a", "t2", "nominal", 100.0, 0.2),
            _rec("a", "t1", "wet", 60.0, 0.15), _rec("a", "t2", "wet", None, 0.5, off=True),
            _rec("b", "t1", "nominal", 40.0, 0.3), _rec("b", "t2", "nominal", 80.0, 0.3),
            _rec("b", "t1", "wet", 44.0, 0.3), _rec("b", "t2", "wet", 96.0, 0.6)]
    cells = {(c.agent, c.scenario): c for c in robustness_cells(runs)}
    a, b = cells[("a", "wet")], cells[("b", "wet")]
    assert (a.finished, a.tracks, a.crash_rate) == (1, 2, 0.5) and a.lap_ratio == pytest.approx(1.2)
    assert a.cte_ratio == pytest.approx(1.5)
    assert b.finished == 2 and b.lap_ratio == pytest.approx((1.1 + 1.2) / 2) and b.cte_ratio == pytest.approx(1.5)
    assert cells[("b", "nominal")].lap_ratio == pytest.approx(1.0)
    assert least_degraded(list(cells.values()), "wet").agent == "b"
    assert [r["scenario"] for r in scenario_runs(runs)] == ["nominal"] * 4
    assert plot_robustness(tmp_path, runs) is not None
    doc = {"runs": runs, "environment": {}, "suite": {}}
    text = render_report(doc, ["robustness.png"])
    assert "## Robustness scenarios" in text and "in **wet** b (2/2 finished" in text


def test_delay_estimator_learns_the_plant_delay_from_the_acting_commands() -> None:
    from agents.adaptation import DelayEstimator

    rng = np.random.default_rng(0)
    for scenario, truth in (("nominal", 0.10), ("mismatch", 0.15)):
        env = TrackFollowEnv("circle", scenario=scenario)
        est = DelayEstimator(env.task)
        assert est.delay == pytest.approx(0.10)  # the told delay first
        obs, _ = env.reset(seed=0)
        for _ in range(60):
            action = rng.uniform(-0.3, 0.3, 2).astype(np.float32)
            est.sent(action)
            obs = env.step(action)[0]
            est.observe(np.array([obs["steering"][0], obs["throttle"][0]]))
        assert est.delay == pytest.approx(truth)
