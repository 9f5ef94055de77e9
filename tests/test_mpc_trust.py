"""Issue 10 ("Trust"), the MPC side: the compiled-solver cache, driving on unusable
observations, and a horizon whose construction scales.

Cache tests build small solvers (N = 3 or 4) into per-test cache folders (``MPC_GYM_CACHE`` set to
a ``tmp_path``); a populated cache is made once, in a subprocess, so that this process has never
loaded the libraries the tests damage or replace.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from agents.mpc import MPCAgent, MPCConfig
from agents.mpc_model import build_problem
from agents.mpc_solvers import EXPAND_MAX_N, SQPSolver, build_sqp_function, cache_dir, compiler
from mpc_gym.task import TaskSpec
from mpc_gym.vehicle import SCALAR_OPS, VehicleParams, kinematic_step

VEH = VehicleParams()
needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler")

SMALL = {"A": dict(N=3, tyre_slip=False), "B": dict(N=4, tyre_slip=False)}
"""Two variants of the default configuration (different generated code)."""

_POPULATE = """
import sys
from agents.mpc import MPCConfig
from agents.mpc_model import build_problem
from agents.mpc_solvers import SQPSolver
from mpc_gym.vehicle import VehicleParams
cfg = MPCConfig.default(N=int(sys.argv[1]), tyre_slip=False)
assert SQPSolver(build_problem(cfg, VehicleParams()), cfg.qp_solver, cfg.max_iter, cfg.tol).compiled
"""


def _problem(variant: str):
    cfg = MPCConfig.default(**SMALL[variant])
    return cfg, build_problem(cfg, VEH)


def _solve_matches_uncompiled(variant: str) -> SQPSolver:
    """Build the compiled solver of ``variant`` here and check it against the uncompiled SQP."""
    cfg, problem = _problem(variant)
    solver = SQPSolver(problem, cfg.qp_solver, cfg.max_iter, cfg.tol)
    assert solver.compiled
    reference = SQPSolver(problem, cfg.qp_solver, cfg.max_iter, cfg.tol, compiled=False)
    rng = np.random.default_rng(3)
    lay = problem.layout
    for _ in range(3):
        p = np.zeros(lay.size)
        p[lay.x0] = (0.0, rng.uniform(-1, 1), rng.uniform(-0.1, 0.1), 12.0)
        p[lay.xr] = 12.0 * cfg.dt * np.arange(1, cfg.N + 1)
        p[lay.vref] = 15.0
        p[lay.vmax] = 30.0
        got, want = solver.solve(p, np.zeros(2 * cfg.N)), reference.solve(p, np.zeros(2 * cfg.N))
        assert got.success and want.success
        np.testing.assert_allclose(got.u, want.u, atol=1e-7)
    return solver


@pytest.fixture(scope="module")
def populated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Cache folders holding the compiled variants A and B, built in a subprocess."""
    if compiler() is None:
        pytest.skip("no C compiler")
    out = {}
    for variant, overrides in SMALL.items():
        cache = tmp_path_factory.mktemp(f"cache{variant}")
        os.chmod(cache, 0o700)
        env = dict(os.environ, MPC_GYM_CACHE=str(cache))
        subprocess.run([sys.executable, "-c", _POPULATE, str(overrides["N"])], check=True, env=env,
                       cwd=Path(__file__).resolve().parents[1])
        out[variant] = cache
    return out


def _use_copy_of(src: Path, dst: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private copy ``dst`` of the cache ``src``, made the cache of this test ($MPC_GYM_CACHE)."""
    shutil.copytree(src, dst)
    os.chmod(dst, 0o700)
    monkeypatch.setenv("MPC_GYM_CACHE", str(dst))
    return dst


def _library(cache: Path) -> Path:
    (lib,) = [p for p in cache.rglob("*.so") if not p.name.startswith(".")]
    return lib


# The cache folder ---------------------------------------------------------------------------------
def test_cache_dir_is_created_private(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MPC_GYM_CACHE", str(tmp_path / "fresh" / "cache"))
    path = cache_dir()
    assert path == tmp_path / "fresh" / "cache"
    assert stat.S_IMODE(path.stat().st_mode) == 0o700


def test_cache_dir_honours_xdg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MPC_GYM_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "mpc_gym"


@pytest.mark.parametrize("kind", ["world_writable", "not_a_folder"])
def test_unsafe_cache_dir_is_never_used(kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A shared (group/world-writable) or unusable cache location is refused with a warning, and
    nothing is silently written to a shared temporary folder instead."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir(mode=0o700)
    if kind == "world_writable":
        shared = tmp_path / "shared"
        shared.mkdir()
        os.chmod(shared, 0o777)
        monkeypatch.setenv("MPC_GYM_CACHE", str(shared))
    else:
        (tmp_path / "file").write_text("x")
        shared = tmp_path / "file" / "cache"
        monkeypatch.setenv("MPC_GYM_CACHE", str(shared))
    with pytest.warns(RuntimeWarning, match="not caching compiled solvers"):
        assert cache_dir() is None
    if compiler() is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            _solve_matches_uncompiled("A")  # built and loaded from a private temporary folder
        if kind == "world_writable":
            assert list(shared.iterdir()) == []
        assert list((tmp_path / "tmp").iterdir()) == []  # the private build folder is gone


# Verified libraries ------------------------------------------------------------------------------
@needs_cc
@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_damaged_library_is_rebuilt(damage: str, populated: dict[str, Path], tmp_path: Path,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    cache = _use_copy_of(populated["A"], tmp_path / "cache", monkeypatch)
    lib = _library(cache)
    data = lib.read_bytes()
    if damage == "truncated":
        lib.write_bytes(data[: len(data) // 2])
    else:
        lib.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, len(data), dtype=np.uint8)))
    damaged = lib.read_bytes()
    with pytest.warns(RuntimeWarning, match="failed its check"):
        _solve_matches_uncompiled("A")
    assert _library(cache).read_bytes() != damaged  # rebuilt in place of the damaged one
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the rebuilt entry verifies: no second rebuild
        _solve_matches_uncompiled("A")


@needs_cc
@pytest.mark.parametrize("planted", ["library", "entry"])
def test_foreign_library_is_never_loaded(planted: str, populated: dict[str, Path], tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Variant A's library (or its whole cache entry) planted under variant B's key is rebuilt."""
    cache = _use_copy_of(populated["B"], tmp_path / "cache", monkeypatch)
    foreign_lib = _library(populated["A"])
    target = _library(cache)
    if planted == "library":
        shutil.copyfile(foreign_lib, target)
    else:
        for f in foreign_lib.parent.iterdir():
            shutil.copyfile(f, target.parent / f.name)
    with pytest.warns(RuntimeWarning, match="failed its check"):
        _solve_matches_uncompiled("B")


@needs_cc
def test_variants_have_their_own_entries(populated: dict[str, Path], tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Variants of the default configuration never share a cache entry (the key hashes the code)."""
    cache = _use_copy_of(populated["A"], tmp_path / "cache", monkeypatch)
    entries_a = {p.parent.name for p in cache.rglob("*.so")}
    _solve_matches_uncompiled("B")
    entries = {p.parent.name for p in cache.rglob("*.so")}
    assert len(entries) == 2 and entries_a < entries


@needs_cc
def test_interrupted_build_leaves_nothing_behind(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A compiler interrupted (Ctrl-C) after writing part of its output: no temporary code-generation
    folder and no partial library remain, and the next build works."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("MPC_GYM_CACHE", str(cache))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir(mode=0o700)
    fake = tmp_path / "fake_cc"
    fake.write_text('#!/bin/sh\nwhile [ $# -gt 0 ]; do if [ "$1" = "-o" ]; then echo partial > "$2"; fi; shift; done\n'
                    f'kill -INT {os.getpid()}\nsleep 30\n')
    fake.chmod(0o700)
    monkeypatch.setenv("CC", str(fake))
    cfg, problem = _problem("A")
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started in the background
    try:
        with pytest.raises(KeyboardInterrupt):
            SQPSolver(problem, cfg.qp_solver, cfg.max_iter, cfg.tol)
    finally:
        signal.signal(signal.SIGINT, previous)
    leftovers = [p for p in cache.rglob("*")] + list((tmp_path / "tmp").iterdir())
    assert leftovers == []
    monkeypatch.delenv("CC")
    _solve_matches_uncompiled("A")


# Never driving blind -------------------------------------------------------------------------------
def circle_obs(x: float, y: float, psi: float, v: float, radius: float = 60.0, m: int = 20) -> dict[str, np.ndarray]:
    """Observation on a counter-clockwise circle centred at (0, radius), waypoints 5 m apart."""
    theta0 = math.atan2(y - radius, x) + math.pi / 2.0
    th = theta0 + np.arange(m) * 5.0 / radius
    wps = np.column_stack((radius * np.sin(th), radius - radius * np.cos(th)))
    return {"waypoints": wps, "pose": np.array([x, y, psi]), "speed": np.array([v]),
            "steering": np.zeros(1), "throttle": np.zeros(1)}


def _bad(kind: str, obs: dict) -> dict:
    obs = dict(obs)
    if kind == "nan_waypoints":
        obs["waypoints"] = np.full((20, 2), np.nan)
    elif kind == "one_nan_waypoint":
        obs["waypoints"] = obs["waypoints"].copy()
        obs["waypoints"][7, 1] = np.nan
    elif kind == "inf_waypoints":
        obs["waypoints"] = obs["waypoints"] + np.inf
    elif kind == "empty_waypoints":
        obs["waypoints"] = np.zeros((0, 2))
    elif kind == "one_waypoint":
        obs["waypoints"] = obs["waypoints"][:1]
    elif kind == "repeated_waypoint":
        obs["waypoints"] = np.repeat(obs["waypoints"][:1], 20, axis=0)
    elif kind == "waypoints_wrong_shape":
        obs["waypoints"] = obs["waypoints"].ravel()[:30]
    elif kind.startswith("missing_"):
        del obs[kind.removeprefix("missing_")]
    elif kind == "nan_pose":
        obs["pose"] = np.array([np.nan, 0.0, 0.0])
    elif kind == "inf_speed":
        obs["speed"] = np.array([np.inf])
    elif kind == "pose_wrong_shape":
        obs["pose"] = np.array([0.0, 0.0])
    elif kind == "pose_not_numeric":
        obs["pose"] = "x=0 y=0"
    return obs


BAD = ["nan_waypoints", "one_nan_waypoint", "inf_waypoints", "empty_waypoints", "one_waypoint", "repeated_waypoint",
       "waypoints_wrong_shape", "missing_waypoints", "missing_pose", "missing_speed", "nan_pose", "inf_speed",
       "pose_wrong_shape", "pose_not_numeric"]


@pytest.fixture(scope="module")
def agent() -> MPCAgent:
    return MPCAgent(MPCConfig.default(tyre_slip=False), TaskSpec(plant="kinematic"))


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("kind", BAD)
def test_unusable_observation_falls_back(kind: str, batched: bool, agent: MPCAgent) -> None:
    """No solve on an unusable observation: the previous plan, shifted, is sent; counted; no raise."""
    agent.reset()
    agent.reset_stats()
    good = circle_obs(0.0, 0.0, 0.0, 15.0)
    agent.predict(good)
    agent.predict(good)
    plan = agent._plan.copy()
    bad = _bad(kind, good)
    if batched:
        bad = {k: np.asarray(v)[None] if not isinstance(v, str) else v for k, v in bad.items()}
    action, _ = agent.predict(bad)
    action = np.asarray(action).reshape(-1)
    np.testing.assert_allclose(action, plan[0], atol=1e-6)  # 0.05 s later: still the plan's first stage (0.1 s)
    stats = agent.solve_stats()
    assert stats["solves"] == 2 and stats["bad_observations"] == 1 and stats["fallbacks"] == 1
    assert stats["last_status"].startswith("fallback") and "ok" not in stats["last_status"]


def test_blind_car_brakes_to_a_stop_in_lane() -> None:
    """On a 60 m circle at 15 m/s the waypoints turn to NaN for good: the car follows the old plan,
    then brakes with the steering held, and stops on the circle (kinematic plant, 100 ms delay)."""
    task = TaskSpec(plant="kinematic")
    ag = MPCAgent(MPCConfig.default(tyre_slip=False, ref_v=15.0), task)
    radius = 60.0
    state = (0.0, 0.0, 0.0, 15.0)
    pipeline = [(0.0, 0.0)] * task.pending_slots
    worst = 0.0
    for step in range(400):
        obs = circle_obs(*state, radius=radius)
        if step >= 60:
            obs["waypoints"] = np.full_like(obs["waypoints"], np.nan)
        action, _ = ag.predict(obs)
        pipeline.append((float(action[0]), float(action[1])))
        steer, thr = pipeline.pop(0)
        for _ in range(5):
            state = kinematic_step(state, steer * VEH.max_steer, thr, 0.01, VEH, SCALAR_OPS)
        off = abs(math.hypot(state[0], state[1] - radius) - radius)
        worst = max(worst, off)
    assert state[3] < 0.05  # stopped
    assert worst < 0.75, worst  # in lane all the way
    stats = ag.solve_stats()
    assert stats["bad_observations"] == 340 and stats["solves"] == 60 and stats["brakes"] > 300


def test_solver_failure_status_says_fallback(agent: MPCAgent, monkeypatch: pytest.MonkeyPatch) -> None:
    from agents.mpc_solvers import SolveResult

    agent.reset()
    obs = circle_obs(0.0, 0.0, 0.0, 15.0)
    agent.predict(obs)
    assert agent.last_status == "ok"
    n = agent.config.N
    nan = SolveResult(np.full((n, 2), np.nan), np.full((n + 1, 4), np.nan), 3, "failed", np.inf, False)
    monkeypatch.setattr(agent.solver, "solve", lambda p, u0: nan)
    action, _ = agent.predict(obs)
    assert np.all(np.isfinite(action))
    assert agent.last_status.startswith("fallback") and "failed" in agent.last_status


def test_not_an_observation_is_a_clear_error(agent: MPCAgent) -> None:
    with pytest.raises(ValueError, match="observation dict"):
        agent.predict(np.zeros(7))  # type: ignore[arg-type]


# The horizon -----------------------------------------------------------------------------------------
def _generated_bytes(N: int) -> int:
    cfg = MPCConfig.default(N=N)
    fun = build_sqp_function(build_problem(cfg, VEH), cfg.qp_solver, cfg.max_iter, cfg.tol)
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("mpc_sqp.c", {"with_header": False})
        cg.add(fun)
        cg.generate(tmp + os.sep)
        return (Path(tmp) / "mpc_sqp.c").stat().st_size


def test_generated_code_grows_linearly_with_the_horizon() -> None:
    """Beyond the expanded short horizons, the C the compiler gets (a proxy for its time and
    memory) about doubles with N (13 -> 26: 2.0x; 26 -> 52: 2.6x, the sensitivities' sparsity
    patterns growing as N^2); it grew 5.4 times from N = 10 to 20 with the expanded condensed
    Hessian (N = 30: 48 s, 1.3 GB of gcc)."""
    n = EXPAND_MAX_N + 1
    small, large = _generated_bytes(n), _generated_bytes(2 * n)
    assert large / small < 2.2, (small, large)


@pytest.mark.parametrize("N", [EXPAND_MAX_N, EXPAND_MAX_N + 1])
def test_stagewise_jacobian_matches_the_symbolic_one(N: int) -> None:
    """The SQP's residual and Jacobian (stage-wise sensitivities, expanded or not) are those of the
    expanded least-squares problem the IPOPT reference solves."""
    cfg = MPCConfig.default(N=N)
    problem = build_problem(cfg, VEH)
    rng = np.random.default_rng(1)
    u0 = rng.uniform(-0.3, 0.3, problem.u.numel())
    r_sx = ca.Function("r", [problem.u, problem.p], [problem.residual])
    p = rng.normal(0.0, 1.0, problem.p.numel())
    r_mx, jac_mx = problem.gauss_newton(u0, p)
    jac_sx = ca.Function("j", [problem.u, problem.p], [ca.jacobian(problem.residual, problem.u)])(u0, p)
    np.testing.assert_allclose(np.asarray(r_mx).ravel(), np.asarray(r_sx(u0, p)).ravel(), atol=1e-10)
    np.testing.assert_allclose(np.asarray(ca.densify(jac_mx)), np.asarray(ca.densify(jac_sx)), atol=1e-9)


def test_horizon_beyond_the_bound_is_refused_with_the_reason() -> None:
    from agents.mpc import N_MAX

    MPCConfig.default(N=N_MAX)
    with pytest.raises(ValueError, match=r"MPCConfig\.N must be <= .*dense QP"):
        MPCConfig.default(N=N_MAX + 1)
