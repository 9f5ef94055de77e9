"""The compiled loops of the batched simulation are its NumPy reference, to rounding.

The physics kernel is generated from `mpc_gym.vehicle` and the track kernel from
`mpc_gym.track.spline`; these tests hold the generated C to the Python functions it was printed
from (1e-9, in practice a few ulp), check the stacked track tables against every track's own
queries, and that everything still runs (in NumPy, with a warning) without a C compiler.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

import mpc_gym.native as native
from mpc_gym import kernels
from mpc_gym.codegen import c_statements
from mpc_gym.delay import BatchDelayLine
from mpc_gym.kernels import PhysicsKernel
from mpc_gym.rewards import RewardWeights
from mpc_gym.track.kernel import TrackKernel
from mpc_gym.track.pool import TrackPool
from mpc_gym.track_library import make_track
from mpc_gym.vector import BatchedTrackSim
from mpc_gym.vehicle import STATE_NAMES, VehicleParams

needs_cc = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")
POOL = ["lakeside", "circle", "Austin", "Norisring", "random:3"]  # Austin and Norisring: widths vary along them


def random_states(plant: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """States from standstill (the kinematic blend) to fast slides, headings all round."""
    d = len(STATE_NAMES[plant])
    state = np.zeros((d, n))
    state[0], state[1] = rng.uniform(-500, 500, (2, n))
    state[2] = rng.uniform(-4, 4, n)
    state[3] = np.concatenate([rng.uniform(0, 5, n // 2), rng.uniform(5, 45, n - n // 2)])
    if d == 6:
        state[4], state[5] = rng.normal(0, 1.0, n), rng.normal(0, 0.5, n)
    return state


@needs_cc
@pytest.mark.parametrize("plant", ["kinematic", "dynamic"])
def test_compiled_physics_is_the_vehicle_model(plant):
    """200 control periods of 10 physics steps (full lock, full brake, standstill included), with the
    delay line's views as inputs (shared lag, per-car lags, no delay: three layouts in memory)."""
    p = VehicleParams()
    compiled, reference = PhysicsKernel(plant, p, 0.01), PhysicsKernel(plant, p, 0.01, compiled=False)
    assert compiled.mode in ("simd", "scalar") and reference.mode == "numpy"
    rng = np.random.default_rng(0)
    n = 97  # not a multiple of the vector width: the loop's remainder is exercised
    for lag in (10, rng.integers(0, 25, n), 0):
        line = BatchDelayLine(lag, n, capacity=None if np.ndim(lag) == 0 else 25)
        a = b = random_states(plant, n, rng)
        for _ in range(200):
            steer = line.feed(rng.choice([-1.0, 1.0, 0.0, 0.3]) * rng.uniform(0, 1, n), 10)
            throttle = np.broadcast_to(rng.uniform(-1, 1, n), (10, n))
            a, b = compiled(a, steer, throttle), reference(b, steer, throttle)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        assert np.all(a[3] >= 0.0)


@needs_cc
def test_compiled_physics_propagates_nan_like_numpy():
    p = VehicleParams()
    state = random_states("dynamic", 8, np.random.default_rng(1))
    state[4, 3] = np.nan
    steer, throttle = np.zeros((10, 8)), np.full((10, 8), 0.5)
    a = PhysicsKernel("dynamic", p, 0.01)(state, steer, throttle)
    b = PhysicsKernel("dynamic", p, 0.01, compiled=False)(state, steer, throttle)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    assert np.isnan(a[:, 3]).any() and not np.isnan(a[:, [0, 1, 2, 4, 5, 6, 7]]).any()


def test_c_statements_follow_casadi_and_refuse_the_unknown():
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.vertcat(ca.fmax(x[0], 0.0) * x[1] - ca.atan(x[0]) / 3.0)])
    lines, used = c_statements(f, [["a", "b"]], ["y"])
    assert used == {"atan"} and lines[-1].startswith("y = ")
    g = ca.Function("g", [x], [ca.vertcat(ca.erf(x[0]))])
    with pytest.raises(NotImplementedError, match="OP_ERF"):
        c_statements(g, [["a", "b"]], ["y"])


@pytest.fixture(scope="module")
def pool_and_cars():
    tracks = [make_track(t) for t in POOL]
    rng = np.random.default_rng(2)
    n = 300
    on = rng.integers(0, len(tracks), n)
    pool = TrackPool(tracks)
    cars = pool.cars(on)
    s = rng.uniform(0, 1, n) * cars.length
    return tracks, pool, cars, on, s, rng


def test_stacked_tables_answer_as_each_track(pool_and_cars):
    """Waypoints, start poses, projections and widths of cars on 5 tracks at once = each track's own."""
    tracks, pool, cars, on, s, rng = pool_and_cars
    n_off = rng.uniform(-3, 3, s.size)
    wp = pool.waypoints_ahead(cars, s, 20, 5.0)
    x, y, head = pool.position(cars, s, n_off)
    xy = np.stack([x, y]) + rng.normal(0, 0.5, (2, s.size))
    xy[:, :5] += 300.0  # far off the road: the global search
    guess = s + rng.normal(0, 2.0, s.size)
    ps, pn, ph = pool.project(cars, xy, guess)
    left, right = pool.widths(cars, s)
    for k, track in enumerate(tracks):
        sel = on == k
        np.testing.assert_allclose(wp[sel], track.waypoints_ahead_many(s[sel], 20, 5.0), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.column_stack([x[sel], y[sel]]), track.position(s[sel], n_off[sel]), rtol=0,
                                   atol=1e-9)
        np.testing.assert_allclose(head[sel], track.heading(s[sel]), rtol=0, atol=1e-12)
        ts, tn, th = track.project_many(xy[:, sel].T, guess[sel])
        np.testing.assert_allclose(ps[sel], ts, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pn[sel], tn, rtol=0, atol=1e-9)
        np.testing.assert_allclose(left[sel], track.width_left(s[sel]), rtol=0, atol=1e-9)
        np.testing.assert_allclose(right[sel], track.width_right(s[sel]), rtol=0, atol=1e-9)
    assert not pool.constant_widths and np.ptp(left[on == POOL.index("Austin")]) > 0.5


@needs_cc
def test_compiled_track_queries_are_the_numpy_ones(pool_and_cars):
    tracks, pool, cars, on, s, rng = pool_and_cars
    reference = TrackPool(tracks, compiled=False)
    assert pool._kernel is not None and reference._kernel is None
    np.testing.assert_allclose(pool.waypoints_ahead(cars, s, 20, 5.0), reference.waypoints_ahead(cars, s, 20, 5.0),
                               rtol=0, atol=1e-12)
    for a, b in zip(pool.widths(cars, s - 1e4), reference.widths(cars, s - 1e4)):  # (any s: wrapped)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    x, y, _ = pool.position(cars, s, rng.uniform(-2, 2, s.size))
    xy = np.stack([x, y]) + rng.normal(0, 0.3, (2, s.size))
    guess = s + rng.normal(0, 1.0, s.size)
    for a, b in zip(pool.project(cars, xy, guess), reference.project(cars, xy, guess)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    xy[1, 7] = np.inf
    for p in (pool, reference):
        with pytest.raises(ValueError, match="non-finite"):
            p.project(cars, xy, guess)


@needs_cc
def test_compiled_and_numpy_simulations_agree_on_a_mixed_pool():
    """Whole rollouts with resets (starts drawn from one seed): the kernels change no episode."""
    def run(compiled: bool) -> list[np.ndarray]:
        sim = BatchedTrackSim(40, POOL, plant="dynamic", seed=4, resample_tracks=True, compiled=compiled,
                              delay_choices=[0.0, 0.1, 0.2])
        # the two sides really are the two paths (a failed build would compare NumPy with NumPy)
        assert (sim.physics.mode != "numpy") == compiled and (sim._pool._kernel is not None) == compiled
        assert (sim._step_kernel is not None) == compiled
        obs, out = sim.reset(), []
        for k in range(150):
            actions = np.column_stack([0.3 * np.sin(0.1 * k + np.arange(40)), np.full(40, 0.6)])
            obs, reward, term, trunc, info = sim.step(actions)
            out += [obs["waypoints"], obs["pose"], reward, info["cte"], info["lap"]]
            done = term | trunc
            if done.any():
                obs = sim.reset(done)
                out.append(obs["pose"])
        return out

    for a, b in zip(run(True), run(False)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@needs_cc
def test_compiled_widths_at_breakpoints_and_bin_edges(pool_and_cars):
    """The compiled width lookup steps from a per-track bin index: exact at and next to every breakpoint, at
    every bin's start and at both ends of the loop, as NumPy's search of the breakpoints."""
    tracks, pool, *_ = pool_and_cars
    reference = TrackPool(tracks, compiled=False)
    for k in (POOL.index("Austin"), POOL.index("Norisring")):
        track = tracks[k]
        w_s, count = track._w_s, len(track._w_s)
        at = np.concatenate([w_s, np.nextafter(w_s, -np.inf), np.nextafter(w_s, np.inf),
                             np.arange(count) * (track.length / count), [0.0, np.nextafter(track.length, 0.0)]])
        rows = pool.cars(np.full(at.size, k))
        for a, b in zip(pool.widths(rows, at), reference.widths(rows, at)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        assert np.ptp(pool.widths(rows, at)[0]) > 0.5  # the widths vary: the lookup did something


@needs_cc
def test_step_kernel_rules_are_the_numpy_episode_arithmetic():
    """Progress, off-track test, edge margin, heading error and every reward term (weights all non-zero: the
    defaults leave the tracking, offset and limits terms at 0) from the step kernel equal the NumPy path's functions."""
    weights = RewardWeights(progress=0.2, cte=0.03, action_rate=0.07, off_track=5.0, tracking=0.08,
                            tracking_scale=0.7, offset=0.04, limits=0.5)
    sims = [BatchedTrackSim(30, POOL, plant="dynamic", seed=9, resample_tracks=True, compiled=c,
                            reward_weights=weights) for c in (True, False)]
    assert sims[0]._step_kernel is not None and sims[1]._step_kernel is None
    kernel, bads = sims[0]._step_kernel, []

    def recorded(*args):  # the real kernel, noting whether its rule rows were used (no global search)
        out = kernel(*args)
        bads.append(out[0])
        return out

    sims[0]._step_kernel = type("Recorded", (), {"__call__": staticmethod(recorded),
                                                 "reward_names": kernel.reward_names})()
    for sim in sims:
        sim.reset()
    tracking = offset = limits = 0.0
    for k in range(150):
        actions = np.column_stack([0.4 * np.sin(0.13 * k + np.arange(30)), 0.5 + 0.4 * np.cos(0.07 * k + np.arange(30))])
        (_, rew_a, term_a, trunc_a, info_a), (_, rew_b, term_b, trunc_b, info_b) = (sim.step(actions) for sim in sims)
        np.testing.assert_array_equal(term_a, term_b)
        np.testing.assert_array_equal(trunc_a, trunc_b)
        np.testing.assert_allclose(rew_a, rew_b, rtol=0, atol=1e-9)
        for key in info_a:
            np.testing.assert_allclose(info_a[key], info_b[key], rtol=0, atol=1e-9, err_msg=key)
        tracking += np.abs(info_a["reward_tracking"]).sum()
        offset += np.abs(info_a["reward_offset"]).sum()
        limits += np.abs(info_a["reward_limits"]).sum()
        done = term_a | trunc_a
        if done.any():
            for sim in sims:
                sim.reset(done)
    assert sum(b == 0 for b in bads) > 100, "most steps should take the kernel's rule rows"
    assert tracking > 0.0 and offset > 0.0 and limits > 0.0


@needs_cc
def test_step_kernel_redoes_only_the_cars_it_could_not_project():
    """Cars moved far off the road need the global search: the one-call step then fixes just those cars'
    projection, widths and waypoints, and every car's observation and info are the NumPy path's."""
    sims = [BatchedTrackSim(12, ["Austin", "lakeside"], plant="dynamic", seed=5, compiled=c) for c in (True, False)]
    assert sims[0]._step_kernel is not None and sims[1]._step_kernel is None
    for sim in sims:
        sim.reset()
        sim._state[0, [2, 7]] += 2000.0  # teleported: far from the warm start's guess and off the road
    actions = np.tile([0.1, 0.4], (12, 1))
    (obs_a, rew_a, term_a, _, info_a), (obs_b, rew_b, term_b, _, info_b) = (sim.step(actions) for sim in sims)
    assert term_a[[2, 7]].all() and not term_a[[0, 1, 3]].any()
    np.testing.assert_array_equal(term_a, term_b)
    for key in obs_a:
        np.testing.assert_allclose(obs_a[key], obs_b[key], rtol=0, atol=1e-9, err_msg=key)
    for key in info_a:
        np.testing.assert_allclose(info_a[key], info_b[key], rtol=0, atol=1e-9, err_msg=key)
    np.testing.assert_allclose(rew_a, rew_b, rtol=0, atol=1e-9)


def test_without_a_compiler_everything_runs_in_numpy(monkeypatch):
    monkeypatch.setattr(native, "compiler", lambda: None)
    monkeypatch.setattr(native, "_WARNED", set())
    monkeypatch.setattr(kernels, "_compiled_cache", {})
    monkeypatch.setattr(TrackKernel, "_mode", None)
    monkeypatch.setattr(TrackKernel, "_lib", None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        sim = BatchedTrackSim(4, ["lakeside", "oval"], seed=0)
    assert sim.physics.mode == "numpy" and sim._pool._kernel is None
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # once per process, not per simulation
        other = BatchedTrackSim(4, ["lakeside", "oval"], seed=0)
    obs_a, obs_b = sim.reset(), other.reset()
    np.testing.assert_array_equal(obs_a["waypoints"], obs_b["waypoints"])
    _, reward, *_ = sim.step(np.tile([0.1, 0.5], (4, 1)))
    assert reward.shape == (4,) and np.isfinite(reward).all()


@pytest.mark.parametrize("compiled", [True, False])
def test_replacing_tracks_keeps_every_slot_answering_as_its_track(compiled):
    """`replace` writes the new track at the table's free end and compacts the table when it is full."""
    tracks = [make_track(t) for t in ["lakeside", "Austin", "random:3"]]
    pool = TrackPool(tracks, compiled=compiled)
    capacity = pool.coef.shape[0]
    s = np.array([10.0, 50.0, 70.0, 5.0])
    for seed in range(12):
        new = make_track(f"random:{100 + seed}")
        pool.replace(1, new)
        cars = pool.cars(np.array([0, 1, 2, 1]))
        wp = pool.waypoints_ahead(cars, s, 5, 5.0)
        np.testing.assert_allclose(wp[1], new.waypoints_ahead(50.0, 5, 5.0), rtol=0, atol=1e-9)
        np.testing.assert_allclose(wp[2], tracks[2].waypoints_ahead(70.0, 5, 5.0), rtol=0, atol=1e-9)
        x, y, _ = pool.position(cars, s, np.zeros(4))
        np.testing.assert_allclose([x[3], y[3]], new.position(5.0), rtol=0, atol=1e-9)
    assert pool._used <= pool.coef.shape[0] and pool.coef.shape[0] != capacity  # compacted at least once
