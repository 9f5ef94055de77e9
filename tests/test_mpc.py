"""Tests of the MPC agent (agents/mpc.py, mpc_model.py, mpc_solvers.py) and agents/geometry.py.

Analytic answers with tolerances; long drives belong to benchmarks/mpc_quality.py.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agents.mpc import MPCAgent, MPCConfig, MPCWeights
from agents.mpc_model import build_problem, model_step_function, slip_model
from agents.mpc_solvers import IpoptSolver, SolveResult, SQPSolver
from agents.geometry import Path, fit_poly3
from mpc_gym.task import TaskSpec
from mpc_gym.vehicle import SCALAR_OPS, VehicleParams, dynamic_rhs, kinematic_rhs, kinematic_step, rk2_step

VEH = VehicleParams()


def circle_obs(x: float, y: float, psi: float, v: float, radius: float = 60.0, m: int = 20,
               spacing: float = 5.0) -> dict[str, np.ndarray]:
    """Observation on a counter-clockwise circle centred at (0, radius) through the origin."""
    theta0 = math.atan2(y - radius, x) + math.pi / 2.0
    th = theta0 + np.arange(m) * spacing / radius
    wps = np.column_stack((radius * np.sin(th), radius - radius * np.cos(th)))
    return {"waypoints": wps, "pose": np.array([x, y, psi]), "speed": np.array([v]),
            "steering": np.zeros(1), "throttle": np.zeros(1)}


def straight_obs(x: float, y: float, psi: float, v: float, m: int = 20) -> dict[str, np.ndarray]:
    """Observation on the line y = 0, heading +x, waypoints from the car's projection."""
    wps = np.column_stack((x + 5.0 * np.arange(m), np.zeros(m)))
    return {"waypoints": wps, "pose": np.array([x, y, psi]), "speed": np.array([v]),
            "steering": np.zeros(1), "throttle": np.zeros(1)}


@pytest.fixture(scope="module")
def agent() -> MPCAgent:
    return MPCAgent(MPCConfig.default(pose_offset=0.0, tyre_slip=False))


# Model ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("small_angle", [False, True])
def test_model_matches_vehicle_equations(small_angle: bool) -> None:
    cfg = MPCConfig.default(small_angle=small_angle, tyre_slip=False, throttle_smoothing=0.0)
    step = model_step_function(cfg, VEH)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = np.array([rng.normal(), rng.normal(), rng.normal(), rng.uniform(0.5, 40)])
        u = rng.uniform(-1, 1, 2)
        got = np.asarray(step(x, u, 0.0)).ravel()
        delta = u[0] * VEH.max_steer
        if small_angle:  # classic psi' = v delta / L: the plant's tan with tan(atan(delta)) = delta
            delta = math.atan(delta)
        want = rk2_step(kinematic_rhs, tuple(x), delta, u[1], cfg.dt, VEH, SCALAR_OPS)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_smoothed_throttle_map_stays_close() -> None:
    exact = model_step_function(MPCConfig.default(tyre_slip=False, throttle_smoothing=0.0), VEH)
    smooth = model_step_function(MPCConfig.default(tyre_slip=False, throttle_smoothing=0.02), VEH)
    for thr in np.linspace(-1, 1, 21):
        a = np.asarray(exact([0, 0, 0, 20.0], [0.0, thr], 0.0)).ravel()[3]
        b = np.asarray(smooth([0, 0, 0, 20.0], [0.0, thr], 0.0)).ravel()[3]
        # At most smoothing/2 of throttle times the brake gain, over one 0.1 s stage.
        assert abs(a - b) <= 0.01 * VEH.max_brake_accel * 0.1 + 1e-12


def test_classic_longitudinal_model() -> None:
    cfg = MPCConfig.udacity()
    step = model_step_function(cfg, VEH)
    out = np.asarray(step([0, 0, 0, 10.0], [0.0, 0.5], 0.0)).ravel()
    assert out[3] == pytest.approx(10.0 + 0.5 * cfg.accel_gain * cfg.dt)
    assert out[0] == pytest.approx(10.0 * cfg.dt + 0.5 * 0.5 * cfg.accel_gain * cfg.dt**2)


def test_constant_steering_circle_radius() -> None:
    """The model's constant-steering path is a circle of radius L / tan(delta)."""
    cfg = MPCConfig.default(tyre_slip=False, dt=0.01)
    step = model_step_function(cfg, VEH)
    u = np.array([0.2, 0.0])
    x = np.array([0.0, 0.0, 0.0, 10.0])
    pts = []
    for _ in range(300):
        x = np.asarray(step(x, u, 0.0)).ravel()
        x[3] = 10.0
        pts.append(x[:2].copy())
    radius = VEH.wheelbase / math.tan(0.2 * VEH.max_steer)
    d = np.hypot(np.array(pts)[:, 0], np.array(pts)[:, 1] - radius)
    np.testing.assert_allclose(d, radius, rtol=1e-4)


def test_slip_model_is_a_steady_state_of_the_dynamic_plant() -> None:
    slip = slip_model(VEH)
    v, L = 20.0, VEH.wheelbase
    for a_y in (2.0, 5.0, 8.0):
        r = a_y / v
        delta = math.atan(L * r / v) + slip.understeer(a_y)
        vy = v * math.tan(slip.rear_slip(a_y)) + VEH.lr * r
        thr = (VEH.drag_coefficient * v * v + VEH.rolling_resistance) / VEH.max_drive_accel
        d = dynamic_rhs((0, 0, 0, v, vy, r), delta, thr, VEH, SCALAR_OPS)
        assert abs(d[4]) < 0.1 * a_y and abs(d[5]) < 0.05, (a_y, d)


# Solvers -------------------------------------------------------------------------------------
def _random_problems(agent: MPCAgent, count: int, seed: int = 1) -> list[np.ndarray]:
    """Parameter vectors the agent builds for random poses near a circle."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        agent.reset()
        y = rng.uniform(-1.5, 1.5)
        psi = rng.uniform(-0.2, 0.2)
        agent.predict(circle_obs(0.0, y, psi, rng.uniform(5, 25)))
        out.append(agent._p.copy())
    agent.reset()
    return out


def test_solver_variants_agree_with_ipopt(agent: MPCAgent) -> None:
    problem = agent.problem
    ipopt = IpoptSolver(problem, tol=1e-10)
    variants = [agent.solver, SQPSolver(problem, "daqp", 30, 1e-10, compiled=False),
                SQPSolver(problem, "qrqp", 30, 1e-10, compiled=False)]
    n = agent.config.N
    for p in _random_problems(agent, 6):
        ref = ipopt.solve(p, np.zeros(2 * n))
        assert ref.success
        for solver in variants:
            res = solver.solve(p, np.zeros(2 * n))
            assert res.success, solver.name
            np.testing.assert_allclose(res.u[0], ref.u[0], atol=1e-6, err_msg=solver.name)


@pytest.mark.parametrize("name", ["sqp_c", "sqp", "ipopt"])
def test_bounds_respected_under_every_solver(name: str) -> None:
    cfg = MPCConfig.default(solver=name, steer_bound=0.5, throttle_bounds=(-0.3, 0.6), tyre_slip=False)
    ag = MPCAgent(cfg)
    rng = np.random.default_rng(2)
    for _ in range(8):
        ag.reset()
        obs = circle_obs(0.0, rng.uniform(-3, 3), rng.uniform(-0.5, 0.5), rng.uniform(0, 40), radius=25.0)
        for _ in range(3):
            action, _ = ag.predict(obs)
            assert action.dtype == np.float32 and action.shape == (2,)
            assert -0.5 - 1e-6 <= action[0] <= 0.5 + 1e-6
            assert -0.3 - 1e-6 <= action[1] <= 0.6 + 1e-6
        res = ag.last_result
        assert np.all(res.u[:, 0] <= 0.5 + 1e-6) and np.all(res.u[:, 0] >= -0.5 - 1e-6)
        assert np.all(res.u[:, 1] <= 0.6 + 1e-6) and np.all(res.u[:, 1] >= -0.3 - 1e-6)


# Closed loop without the environment (kinematic plant, 100 ms delay) --------------------------
def _drive_straight(cfg: MPCConfig, y0: float, seconds: float = 6.0) -> list[float]:
    task = TaskSpec(plant="kinematic")
    ag = MPCAgent(cfg, task)
    state = (0.0, y0, 0.0, 10.0)
    pipeline = [(0.0, 0.0)] * task.pending_slots
    ctes = []
    for _ in range(int(seconds / task.control_dt)):
        action, _ = ag.predict(straight_obs(state[0], state[1], state[2], state[3]))
        pipeline.append((float(action[0]), float(action[1])))
        steer, thr = pipeline.pop(0)
        for _ in range(5):
            state = kinematic_step(state, steer * VEH.max_steer, thr, 0.01, VEH, SCALAR_OPS)
        ctes.append(state[1])
    return ctes


def test_cte_decays_on_a_straight() -> None:
    cfg = MPCConfig.default(ref_v=10.0, tyre_slip=False)
    ctes = _drive_straight(cfg, 2.0)
    assert abs(ctes[-1]) < 0.05
    assert max(abs(c) for c in ctes[len(ctes) // 2:]) < 0.3


def test_latency_state_uses_the_commands_in_the_pipeline() -> None:
    cfg = MPCConfig.default(tyre_slip=False)
    ag = MPCAgent(cfg, TaskSpec.from_delay(0.1))
    for command in [(0.9, 0.9), (0.3, 1.0), (-0.2, -0.5)]:
        ag.history.push(np.array([command]))
    got = ag._latency_state(15.0)
    # Acting during [0, 0.05): the command sent 0.1 s ago; during [0.05, 0.1): the last one.
    state = (0.0, 0.0, 0.0, 15.0)
    for steer, thr in [(0.3, 1.0)] * 5 + [(-0.2, -0.5)] * 5:
        state = rk2_step(kinematic_rhs, state, steer * VEH.max_steer, thr, 0.01, VEH, SCALAR_OPS)
    np.testing.assert_allclose(got, state, atol=1e-12)
    off = MPCAgent(replace(cfg, latency_compensation=False), TaskSpec.from_delay(0.1))
    np.testing.assert_allclose(off._latency_state(15.0), (0, 0, 0, 15.0))
    # Split delays: steering 0.15 s (three commands back), throttle 0.05 s (the last one, then held).
    split = MPCAgent(cfg, TaskSpec(steer_delay=0.15, throttle_delay=0.05))
    for command in [(0.9, 0.9), (0.3, 1.0), (-0.2, -0.5)]:
        split.history.push(np.array([command]))
    state = (0.0, 0.0, 0.0, 15.0)
    for steer, thr in zip([0.9] * 5 + [0.3] * 5 + [-0.2] * 5, [-0.5] * 15):
        state = rk2_step(kinematic_rhs, state, steer * VEH.max_steer, thr, 0.01, VEH, SCALAR_OPS)
    np.testing.assert_allclose(split._latency_state(15.0), state, atol=1e-12)


def test_batch_of_many_observations_raises(agent: MPCAgent) -> None:
    obs = circle_obs(0.0, 0.3, 0.0, 15.0)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    with pytest.raises(ValueError, match="one car"):
        agent.predict(batch)
    action, _ = agent.predict({k: v[:1] for k, v in batch.items()})
    assert action.shape == (1, 2)


# Robustness ----------------------------------------------------------------------------------
def test_fallback_on_forced_solver_failure(agent: MPCAgent, monkeypatch: pytest.MonkeyPatch) -> None:
    agent.reset()
    agent.reset_stats()
    obs = circle_obs(0.0, 0.3, 0.0, 15.0)
    first, _ = agent.predict(obs)
    plan = agent._plan.copy()
    n = agent.config.N

    def failing(p, u0):
        return SolveResult(np.full((n, 2), np.nan), np.full((n + 1, 4), np.nan), 3, "failed", np.inf, False)

    monkeypatch.setattr(agent, "solver", type("S", (), {"solve": staticmethod(failing), "name": "x"})())
    a1, _ = agent.predict(obs)  # 0.05 s later: still the first stage of the old plan
    np.testing.assert_allclose(a1, plan[0], atol=1e-6)
    actions = [agent.predict(obs)[0] for _ in range(2 * n)]
    np.testing.assert_allclose(actions[0], plan[1], atol=1e-6)  # shifted by a stage (0.1 s)
    # Then safe braking: brake_fallback, less what the friction circle keeps for this corner.
    brake = actions[-1][1]
    assert agent.config.grip_ellipse and agent.config.brake_fallback <= brake < 0
    assert brake == pytest.approx(agent._ellipse_throttle(float(agent._plan[0][0]), agent.config.brake_fallback), abs=1e-6)
    stats = agent.solve_stats()
    assert stats["failures"] >= 2 * n and stats["fallbacks"] > 0 and stats["brakes"] > 0

    def raising(p, u0):
        raise RuntimeError("boom")

    monkeypatch.setattr(agent, "solver", type("S", (), {"solve": staticmethod(raising), "name": "x"})())
    action, _ = agent.predict(obs)
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)
    agent.reset()


@pytest.mark.parametrize("waypoints", [
    np.zeros((0, 2)),
    np.array([[0.0, 0.0]]),
    np.array([[0.0, 0.0], [5.0, 0.1], [10.0, 0.3]]),
    np.array([[0.0, 0.0]] * 10),
    np.column_stack((np.zeros(20), np.arange(20) * 5.0)),  # vertical in the car frame
    np.column_stack((np.arange(20.0), np.full(20, np.nan))),
])
@pytest.mark.parametrize("preset", ["default", "udacity"])
def test_degenerate_waypoints(waypoints: np.ndarray, preset: str) -> None:
    ag = MPCAgent(MPCConfig.default(tyre_slip=False) if preset == "default" else MPCConfig.udacity())
    obs = {"waypoints": waypoints, "pose": np.array([0.0, 0.0, 0.0]), "speed": np.array([12.0]),
           "steering": np.zeros(1), "throttle": np.zeros(1)}
    for _ in range(3):
        action, _ = ag.predict(obs)
        assert action.shape == (2,) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)


def test_nan_observation_never_raises(agent: MPCAgent) -> None:
    agent.reset()
    obs = circle_obs(0.0, 0.0, 0.0, 10.0)
    obs["pose"] = np.array([np.nan, 0.0, 0.0])
    action, _ = agent.predict(obs)
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)


def test_batched_observation_and_episode_start(agent: MPCAgent) -> None:
    obs = {k: v[None] for k, v in circle_obs(0.0, 0.2, 0.0, 10.0).items()}
    action, state = agent.predict(obs, state="s", episode_start=np.array([True]))
    assert action.shape == (1, 2) and action.dtype == np.float32 and state == "s"


def test_poly3_fit_and_path() -> None:
    xs = np.linspace(0, 50, 11)
    c = fit_poly3(np.column_stack((xs, 0.5 + 0.01 * xs - 0.002 * xs**2 + 1e-5 * xs**3)))
    np.testing.assert_allclose(c, [0.5, 0.01, -0.002, 1e-5], atol=1e-9)
    path = Path(np.column_stack((xs, np.zeros_like(xs))))
    assert path.project(12.0, 3.0) == pytest.approx(12.0)
    x, y, h = path.sample(np.array([-5.0, 25.0, 60.0]))
    np.testing.assert_allclose(x, [-5.0, 25.0, 60.0])
    np.testing.assert_allclose(y, 0.0, atol=1e-12)


# Configuration -------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [
    dict(N=1), dict(N=2.5), dict(dt=0.0), dict(dt=-0.1), dict(ref_v=float("nan")),
    dict(throttle_bounds=(0.5, -0.5)), dict(steer_bound=0.0), dict(steer_bound=1.5), dict(pose_offset=-0.1),
    dict(solver="osqp"), dict(qp_solver="gurobi"), dict(target="spline"), dict(longitudinal="x"),
    dict(max_iter=0), dict(tol=0.0), dict(grip_prior=0.0), dict(grip_explore=-0.2), dict(grip_explore=float("nan")),
])
def test_bad_config_raises(overrides: dict) -> None:
    with pytest.raises(ValueError):
        MPCConfig.default(**overrides)


def test_bad_weights_and_unknown_field() -> None:
    with pytest.raises(ValueError):
        MPCWeights(cte=-1.0)
    with pytest.raises(TypeError):
        MPCConfig.default(horizon=10)  # misspelled keys fail loudly
    with pytest.raises(ValueError):
        MPCAgent(config="default")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="TaskSpec"):
        MPCAgent(MPCConfig.default(), task=VEH)  # type: ignore[arg-type]


def test_presets_differ_as_documented() -> None:
    classic, default = MPCConfig.udacity(), MPCConfig.default()
    assert classic.target == "poly3" and classic.small_angle and classic.longitudinal == "classic"
    assert not classic.lateral_accel_limit and not classic.speed_profile
    assert default.target == "path" and default.lateral_accel_limit and default.speed_profile
    assert classic.ref_v < default.ref_v
    assert default.N == 10 and default.dt == pytest.approx(0.1)


# With the environment ------------------------------------------------------------------------
def test_for_env_and_a_lap_of_the_circle() -> None:
    import gymnasium as gym

    import mpc_gym  # noqa: F401

    env = gym.make("mpc_gym/TrackFollow-v0", track="circle", plant="dynamic", delay=0.1, laps=1)
    ag = MPCAgent.for_env(env, MPCConfig.default(ref_v=15.0))
    base = env.unwrapped
    assert ag.task is base.task
    assert ag.config.pose_offset == pytest.approx(base.vehicle.lr)
    obs, info = env.reset(seed=0)
    ctes = []
    for _ in range(2000):
        action, _ = ag.predict(obs)
        assert env.action_space.contains(action)
        obs, _, terminated, truncated, info = env.step(action)
        ctes.append(abs(info["cte"]))
        assert not info["off_track"]
        if terminated or truncated:
            break
    assert len(info["lap_times"]) == 1
    assert np.mean(ctes) < 0.3
    assert ag.predicted_path.shape == (ag.config.N + 1, 2)
    assert np.all(np.isfinite(ag.target_path))
    stats = ag.solve_stats()
    assert stats["failures"] == 0 and stats["solves"] == len(ctes)
    env.close()


def test_speed_profile_brakes_in_time() -> None:
    from agents.geometry import braking_speed_profile

    # 50 m straight, then a left circle of radius 20 m.
    straight = np.column_stack((np.arange(0.0, 50.0, 1.0), np.zeros(50)))
    th = np.arange(1, 60) * (1.0 / 20.0)
    arc = np.column_stack((50.0 + 20.0 * np.sin(th), 20.0 - 20.0 * np.cos(th)))
    path = Path(np.vstack((straight, arc)))
    v = braking_speed_profile(path.s, path.curvature(), v_max=40.0, a_lat=8.0, a_brake=6.0)
    v_corner = math.sqrt(8.0 * 20.0)
    assert v[-10] == pytest.approx(v_corner, rel=0.03)
    # 30 m before the corner: the braking parabola.
    i = int(np.searchsorted(path.s, 20.0))
    assert v[i] == pytest.approx(math.sqrt(v_corner**2 + 2 * 6.0 * (50.0 - path.s[i])), rel=0.05)
    assert v[0] <= 40.0


def test_solve_statistics_summary(agent: MPCAgent) -> None:
    agent.reset()
    agent.reset_stats()
    for _ in range(5):
        agent.predict(circle_obs(0.0, 0.1, 0.0, 12.0))
    stats = agent.solve_stats()
    assert stats["solves"] == 5 and stats["failures"] == 0
    assert 0 < stats["median_ms"] <= stats["p99_ms"] <= stats["max_ms"]
    assert stats["mean_iterations"] >= 1


@pytest.mark.slow
def test_default_laps_lakeside_fast_and_close() -> None:
    """Three laps of the lakeside track on the dynamic plant with 100 ms delay: the first on road
    not yet driven (planned at the grip map's prior), the second at the prior and one step more,
    the third at the full grip."""
    from benchmarks.mpc_quality import mpc_run

    r = mpc_run("lakeside", MPCConfig.default(), laps=3)
    assert r["laps_completed"] == 3 and not r["off_track"]
    assert r["lap_times"][0] > r["lap_times"][1] > r["lap_times"][2]  # faster as the road becomes known
    assert r["mean_abs_cte"] < 0.3
    assert r["best_lap_ratio"] < 1.10


def test_the_udacity_preset_and_the_contouring_mpc_keep_the_steady_grip_handling():
    from agents.mpc import STEADY_GRIP
    from agents.mpcc import MPCCConfig

    for config in (MPCConfig.udacity(), MPCCConfig()):
        assert {name: getattr(config, name) for name in STEADY_GRIP} == STEADY_GRIP
    assert MPCConfig().grip_map and MPCConfig().grip_estimator == "model"  # the default does not
