"""Tests of mpc_gym.track (Track) and mpc_gym.track_library (built-ins, procedural, highway-env).

The circuits shipped as package data: tests/test_track_shipped.py.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_gym.track import Track
from mpc_gym.track_library import (
    BUILTIN_LENGTHS,
    BUILTIN_TRACKS,
    HIGHWAY_ENV_LENGTHS,
    HIGHWAY_ENV_TRACKS,
    builtin_track,
    make_track,
    procedural_track,
)


def circle_xy(radius: float = 50.0, count: int = 64, centre=(0.0, 0.0)) -> np.ndarray:
    theta = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    return np.column_stack([centre[0] + radius * np.cos(theta), centre[1] + radius * np.sin(theta)])


def circ_diff(a: float, b: float, period: float) -> float:
    """Smallest distance between a and b on a circle of circumference ``period``."""
    d = (a - b) % period
    return min(d, period - d)


@functools.lru_cache(maxsize=None)
def cached_random(seed: int) -> Track:
    return procedural_track(seed)


# Geometry -------------------------------------------------------------------------------------
def test_circle_length_curvature_heading():
    track = Track(circle_xy(50.0, 128), 5.0, 5.0, name="c")
    assert track.length == pytest.approx(2.0 * np.pi * 50.0, abs=2e-3)
    s = np.linspace(0.0, track.length, 200, endpoint=False)
    np.testing.assert_allclose(track.curvature(s), 1.0 / 50.0, rtol=5e-4)
    # Counter-clockwise circle starting at (50, 0): heading = angle + 90 degrees.
    angle = np.arctan2(*track.position(s).T[::-1])
    np.testing.assert_allclose(np.angle(np.exp(1j * (track.heading(s) - angle - np.pi / 2))), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.hypot(*track.position(s).T), 50.0, atol=1e-5)
    # n is positive to the left: towards the centre of a left-turning circle.
    np.testing.assert_allclose(np.hypot(*track.position(s, 3.0).T), 47.0, atol=1e-5)


def test_clockwise_curvature_is_negative():
    track = Track(circle_xy(40.0, 64)[::-1])
    assert float(np.max(track.curvature(np.linspace(0, track.length, 50)))) < 0.0


@pytest.mark.parametrize("name", BUILTIN_TRACKS)
def test_builtin_track_documented(name):
    track = builtin_track(name)
    assert track.name == name
    assert track.length == pytest.approx(BUILTIN_LENGTHS[name], abs=1.0)
    np.testing.assert_allclose(track.position(0.0), track.position(track.length), atol=1e-9)
    assert track.heading(0.0) == pytest.approx(track.heading(track.length), abs=1e-9)
    assert track.min_radius() >= 12.0
    width = track.table_width_left + track.table_width_right
    assert 8.0 <= width.min() and width.max() <= 12.0
    assert not track.is_self_intersecting()
    assert track.clearance > width.max() / 2  # distinct parts of the loop never touch
    assert make_track(name) is track  # cached


@pytest.mark.parametrize("name", BUILTIN_TRACKS)
def test_heading_continuity(name):
    track = builtin_track(name)
    s = np.arange(0.0, track.length, 0.25)
    heading = np.unwrap(track.heading(np.append(s, track.length)))
    assert np.max(np.abs(np.diff(heading))) < 0.25 / track.min_radius() * 1.05 + 1e-9
    assert abs(heading[-1] - heading[0]) == pytest.approx(2.0 * np.pi, abs=1e-6)  # one loop, CCW
    # Heading is the direction of the centre line (finite differences of positions).
    d = np.diff(track.position(s), axis=0)
    chord = np.arctan2(d[:, 1], d[:, 0])
    mid = track.heading(s[:-1] + 0.125)
    assert np.max(np.abs(np.angle(np.exp(1j * (chord - mid))))) < 1e-4


def test_lakeside_is_about_the_lake_track_size():
    assert 1000.0 <= builtin_track("lakeside").length <= 1200.0


@pytest.mark.parametrize("env_id", HIGHWAY_ENV_TRACKS)
def test_highway_env_tracks(env_id):
    track = make_track(env_id)
    assert track.name == env_id
    assert track.length == pytest.approx(HIGHWAY_ENV_LENGTHS[env_id], abs=2.0)
    np.testing.assert_allclose(track.position(0.0), track.position(track.length), atol=1e-9)
    assert track.min_radius() >= 10.0  # drivable by a full-size car
    assert not track.is_self_intersecting()
    assert track.clearance >= track.table_width_left.max() * 0.7
    assert track.table_width_left.min() >= 5.0


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_highway_env_track_follows_its_lanes():
    """The centre line lies between highway-env's lanes, within the road (converted, not copied)."""
    import gymnasium as gym

    env = gym.make("racetrack-v0")
    env.reset(seed=0)
    track = make_track("racetrack-v0")
    for lanes in (lanes for d in env.unwrapped.road.network.graph.values() for lanes in d.values()):
        for lane in lanes:
            for f in (0.25, 0.5, 0.75):
                x, y = lane.position(f * lane.length, 0.0)
                _, n, _ = track.project(x, -y)  # highway-env is y-down
                assert abs(abs(n) - 2.5) < 0.6  # lane centres are 2.5 m either side
    env.close()


# Projection -----------------------------------------------------------------------------------
_TRACKS = st.one_of(st.sampled_from(BUILTIN_TRACKS).map(builtin_track),
                    st.integers(0, 30).map(cached_random))


@settings(max_examples=150, deadline=None)
@given(track=_TRACKS, frac_s=st.floats(0.0, 1.0, exclude_max=True), frac_n=st.floats(-0.95, 0.95),
       offset=st.floats(-3.0, 3.0))
def test_projection_round_trip(track, frac_s, frac_n, offset):
    s = frac_s * track.length
    half = track.width_left(s) if frac_n >= 0 else track.width_right(s)
    n = frac_n * min(half, 0.95 * track.clearance)
    x, y = track.position(s, n)
    for guess in (s + offset, None, s + 0.5 * track.length):  # warm, none, bad guess
        s_p, n_p, h_p = track.project(x, y, guess)
        assert 0.0 <= s_p < track.length
        assert circ_diff(s_p, s, track.length) < 1e-6
        assert n_p == pytest.approx(n, abs=1e-6)
        assert math.cos(h_p - track.heading(s)) == pytest.approx(1.0, abs=1e-9)


def test_project_far_away_matches_brute_force():
    track = builtin_track("technical")
    dense_s = np.linspace(0.0, track.length, 200_000, endpoint=False)
    dense = track.position(dense_s)
    rng = np.random.default_rng(1)
    lo, hi = track.table_xy.min(axis=0) - 200.0, track.table_xy.max(axis=0) + 200.0
    for x, y in rng.uniform(lo, hi, size=(40, 2)):
        d = np.hypot(dense[:, 0] - x, dense[:, 1] - y)
        k = int(np.argmin(d))
        for guess in (None, 0.0, float(rng.uniform(0, track.length))):
            s_p, n_p, _ = track.project(x, y, guess)
            assert abs(n_p) == pytest.approx(d[k], abs=1e-3)
            p = track.position(s_p)
            assert math.hypot(p[0] - x, p[1] - y) == pytest.approx(abs(n_p), abs=1e-9)


def test_project_many_matches_project():
    track = builtin_track("lakeside")
    rng = np.random.default_rng(2)
    s = rng.uniform(0.0, track.length, 256)
    n = rng.uniform(-4.0, 4.0, 256)
    xy = track.position(s, n)
    guess = s + rng.uniform(-2.0, 2.0, 256)
    guess[:10] += track.length / 2.0  # some bad guesses: the global fallback must catch them
    for g in (guess, None):
        s_p, n_p, h_p = track.project_many(xy, g)
        assert s_p.shape == n_p.shape == h_p.shape == (256,)
        ds = np.mod(s_p - s + track.length / 2, track.length) - track.length / 2
        np.testing.assert_allclose(ds, 0.0, atol=1e-6)
        np.testing.assert_allclose(n_p, n, atol=1e-6)
        np.testing.assert_allclose(np.cos(h_p - track.heading(s)), 1.0, atol=1e-9)
    # Far-away points in a batch agree with the scalar search.
    far = rng.uniform(-300.0, 500.0, size=(20, 2))
    s_p, n_p, _ = track.project_many(far, np.zeros(20))
    for k in range(20):
        s1, n1, _ = track.project(*far[k])
        assert abs(n_p[k]) == pytest.approx(abs(n1), abs=1e-6)


# Sampling -------------------------------------------------------------------------------------
def test_pickle_round_trip():
    import pickle

    track = builtin_track("lakeside")
    copy = pickle.loads(pickle.dumps(track))
    x, y = track.position(321.0, -2.0)
    assert copy.project(x, y, 320.0) == track.project(x, y, 320.0)
    np.testing.assert_array_equal(copy.project_many(np.array([[x, y]]))[0], track.project_many(np.array([[x, y]]))[0])


def test_waypoints_ahead():
    track = builtin_track("oval")
    pts = track.waypoints_ahead(track.length - 5.0, 10, 2.0)  # wraps past the start
    assert pts.shape == (10, 2)
    np.testing.assert_allclose(pts[0], track.position(track.length - 5.0))
    np.testing.assert_allclose(pts[3], track.position(1.0), atol=1e-9)
    np.testing.assert_allclose(np.hypot(*np.diff(pts, axis=0).T), 2.0, rtol=1e-3)
    many = track.waypoints_ahead_many(np.array([0.0, 100.0, 1000.0]), 7, 3.0)
    assert many.shape == (3, 7, 2)
    np.testing.assert_allclose(many[1], track.waypoints_ahead(100.0, 7, 3.0))


def test_edges_are_closed_and_at_the_widths():
    track = Track(circle_xy(50.0, 64), 4.0, 6.0)
    left, right = track.edges(1.0)
    np.testing.assert_allclose(left[0], left[-1])
    np.testing.assert_allclose(np.hypot(*left.T), 46.0, atol=1e-5)
    np.testing.assert_allclose(np.hypot(*right.T), 56.0, atol=1e-5)


def test_per_point_widths_are_interpolated():
    xy = circle_xy(50.0, 8)
    wl = np.array([3.0, 4.0, 5.0, 6.0, 3.0, 4.0, 5.0, 6.0])
    track = Track(xy, wl, 5.0)
    s0, _, _ = track.project(*xy[2])
    assert track.width_left(s0) == pytest.approx(5.0, abs=1e-6)
    s1, _, _ = track.project(*xy[3])
    mid = s0 + 0.5 * ((s1 - s0) % track.length)
    assert track.width_left(mid) == pytest.approx(5.5, abs=1e-6)
    assert track.width_right(123.0) == 5.0
    assert np.all(track.width_left(np.array([0.0, 10.0])) > 0)


# Construction errors ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "xy, kwargs, match",
    [
        (circle_xy()[:3], {}, "at least 4 distinct"),
        (np.repeat(circle_xy(count=3), 3, axis=0), {}, "at least 4 distinct"),  # duplicates only
        (np.vstack([circle_xy(count=3), circle_xy(count=3)[:1]]), {}, "at least 4 distinct"),  # closing pt
        (np.where(np.arange(128)[:, None] == 5, np.nan, circle_xy(count=64).repeat(2, axis=0)), {}, "not finite"),
        (np.where(np.arange(64)[:, None] == 7, np.inf, circle_xy()), {}, "not finite"),
        (circle_xy(), {"width_left": 0.0}, "strictly positive"),
        (circle_xy(), {"width_right": -1.0}, "strictly positive"),
        (circle_xy(), {"width_left": np.r_[np.ones(63), 0.0]}, "strictly positive"),
        (circle_xy(), {"width_left": np.full(63, 5.0)}, "one value per waypoint"),
        (circle_xy(), {"width_right": np.nan}, "NaN"),
        (np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]), {}, "collinear"),
        (np.zeros((10, 3)), {}, "shape"),
        (circle_xy(), {"smoothing": -1.0}, "smoothing"),
        (circle_xy(), {"radius_floor": 0.0}, "radius_floor"),
        (circle_xy(5.0), {"radius_floor": 10.0}, "too short"),
    ],
)
def test_constructor_errors(xy, kwargs, match):
    with pytest.raises(ValueError, match=match):
        Track(xy, **kwargs)


def test_cusp_is_rejected():
    # A loop that folds back on itself: out and back along the same line with a tiny bulge.
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [10.0, 1e-9], [0.0, 1e-9], [-10.0, 0.0]])
    with pytest.raises(ValueError, match="collinear|degenerate"):
        Track(xy)


def test_near_duplicates_are_dropped_and_non_finite_points_are_refused():
    xy = circle_xy(30.0, 16)
    ref = Track(xy)
    near = np.insert(xy, 5, xy[4] + 1e-6, axis=0)
    near = np.vstack([near, xy[:1] + 1e-7])  # an almost repeated closing point
    assert Track(near).length == pytest.approx(ref.length, abs=1e-4)
    with pytest.raises(ValueError, match="non-finite"):
        ref.project(float("nan"), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        ref.project_many(np.array([[0.0, np.inf]]))


def test_consecutive_duplicates_and_closing_point_are_dropped():
    xy = circle_xy(30.0, 16)
    ref = Track(xy)
    dup = np.insert(xy, [3, 3, 9], xy[[2, 2, 8]], axis=0)
    assert len(dup) == 19
    closed = np.vstack([dup, xy[:1]])
    for variant in (dup, closed):
        track = Track(variant)
        assert track.length == pytest.approx(ref.length, abs=1e-9)
        np.testing.assert_allclose(track.position(7.0), ref.position(7.0), atol=1e-9)


# CSV loading -----------------------------------------------------------------------------------
def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_from_csv_lake_format_with_repeated_closing_point(tmp_path):
    xy = circle_xy(60.0, 40)
    rows = "\n".join(f"{x:.6f},{y:.6f}" for x, y in np.vstack([xy, xy[:1]]))
    path = _write(tmp_path, "my_loop.csv", "x,y\n" + rows + "\n")
    track = Track.from_csv(path)
    assert track.name == "my_loop"
    assert track.length == pytest.approx(2 * np.pi * 60.0, rel=1e-4)
    assert track.width_left(0.0) == track.width_right(0.0) == 5.0  # default_width 10 m
    assert Track.from_csv(path, default_width=8.0).width_left(3.0) == 4.0
    assert Track.from_csv(str(path), name="other").name == "other"
    assert make_track(str(path)).length == pytest.approx(track.length)
    assert make_track(path).name == "my_loop"


def test_from_csv_tum_format(tmp_path):
    rng = np.random.default_rng(3)
    radius = 150.0
    xy = circle_xy(radius, int(2 * np.pi * radius / 5.0)) + rng.normal(0.0, 0.05, (188, 2))
    wr = np.full(len(xy), 6.5)
    wl = np.full(len(xy), 7.5)
    rows = "\n".join(f"{x:.4f},{y:.4f},{a:.3f},{b:.3f}" for (x, y), a, b in zip(xy, wr, wl))
    path = _write(tmp_path, "Ring.csv", "# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + rows + "\n")
    track = Track.from_csv(path)
    assert track.name == "Ring"
    assert track.width_right(10.0) == pytest.approx(6.5)
    assert track.width_left(10.0) == pytest.approx(7.5)
    assert track.length == pytest.approx(2 * np.pi * radius, rel=2e-3)
    # GPS jitter of 5 cm every 5 m: the automatic smoothing makes the curvature usable.
    kappa = track.curvature(np.linspace(0.0, track.length, 2000))
    assert np.max(np.abs(kappa - 1.0 / radius)) < 0.25 / radius
    raw = Track.from_csv(path, smoothing=0.0)
    raw_kappa = raw.curvature(np.linspace(0.0, raw.length, 2000))
    assert np.max(np.abs(raw_kappa - 1.0 / radius)) > 2.0 * np.max(np.abs(kappa - 1.0 / radius))


def test_from_csv_headerless_and_named_columns(tmp_path):
    xy = circle_xy(40.0, 30)
    two = _write(tmp_path, "two.csv", "\n".join(f"{x},{y}" for x, y in xy))
    assert Track.from_csv(two).length == pytest.approx(2 * np.pi * 40.0, rel=1e-3)
    four = _write(tmp_path, "four.csv", "\n".join(f"{x},{y},3,4" for x, y in xy))
    t4 = Track.from_csv(four)
    assert (t4.width_right(0.0), t4.width_left(0.0)) == (3.0, 4.0)


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("empty.csv", "", "empty"),
        ("header_only.csv", "x,y\n", "no waypoints"),
        ("letters.csv", "x,y\n1,2\n3,abc\n5,6\n7,8\n", "not a number"),
        ("short_row.csv", "x,y\n1,2\n3\n5,6\n7,8\n", "expected 2 columns"),
        ("bad_header.csv", "a,b\n1,2\n3,4\n5,6\n7,8\n", "names no x/y"),
        ("three.csv", "1,2,3\n4,5,6\n7,8,9\n1,1,1\n", "3 columns"),
        ("one_width.csv", "# x_m,y_m,w_tr_right_m\n0,0,1\n1,0,1\n1,1,1\n0,1,1\n", "both left and right"),
        ("few.csv", "x,y\n0,0\n1,0\n1,1\n", "at least 4 distinct"),
        ("nan.csv", "x,y\n0,0\n10,0\nnan,10\n0,10\n", "not finite"),
        ("zero_width.csv", "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,1,0\n10,0,1,1\n10,10,1,1\n0,10,1,1\n",
         "strictly positive"),
        ("binary.csv", None, "cannot read"),
    ],
)
def test_from_csv_errors(tmp_path, name, text, match):
    path = tmp_path / name
    if text is None:
        path.write_bytes(b"\xff\xfe\x00\x81\x9f garbage")
    else:
        path.write_text(text)
    with pytest.raises(ValueError, match=match):
        Track.from_csv(path)


def test_from_csv_missing_file_and_directory(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        Track.from_csv(tmp_path / "nope.csv")
    with pytest.raises(ValueError, match="does not exist"):
        Track.from_csv(tmp_path)
    with pytest.raises(ValueError, match="default_width"):
        Track.from_csv(_write(tmp_path, "ok.csv", "x,y\n0,0\n10,0\n10,10\n0,10\n"), default_width=0.0)


# Procedural tracks -------------------------------------------------------------------------------
def test_procedural_is_deterministic_and_varied():
    a, b = procedural_track(7), procedural_track(7)
    np.testing.assert_array_equal(a.table_xy, b.table_xy)
    assert a.name == "random:7"
    lengths = {round(cached_random(seed).length, 3) for seed in range(10)}
    assert len(lengths) == 10
    np.testing.assert_array_equal(make_track("random:7").table_xy, a.table_xy)


@pytest.mark.parametrize("seed", range(0, 40))
def test_procedural_tracks_are_valid(seed):
    track = cached_random(seed)
    assert 800.0 <= track.length <= 2500.0
    width = track.width_left(0.0) + track.width_right(0.0)
    assert 8.0 <= width <= 12.0
    assert track.min_radius() >= 15.0
    assert not track.is_self_intersecting()
    assert track.clearance >= width / 2  # separate parts of the road never overlap
    np.testing.assert_allclose(track.position(0.0), track.position(track.length), atol=1e-9)


@pytest.mark.parametrize("seed", range(0, 12))
def test_hairpin_tracks_brake_from_a_long_straight_into_a_tight_hairpin(seed):
    """hairpin:<seed>: valid like the plain designs, its tightest corner within HAIRPIN_RADIUS (the joins
    blend the arc, so its radius is never below the drawn one) and a straight of at least the shortest
    approach somewhere on the lap; its own family of seeds."""
    from mpc_gym.track_library import HAIRPIN_APPROACH, HAIRPIN_RADIUS

    track = make_track(f"hairpin:{seed}")
    assert track.name == f"hairpin:{seed}" and 800.0 <= track.length <= 3500.0
    assert HAIRPIN_RADIUS[0] - 1e-6 <= track.min_radius() <= HAIRPIN_RADIUS[1] + 0.5
    assert not track.is_self_intersecting() and track.clearance >= track.width_left(0.0)
    s = np.arange(0.0, track.length, 1.0)
    straight = np.abs(np.asarray(track.curvature(s))) < 1e-4
    runs, run = [], 0
    for flat in np.r_[straight, straight]:  # twice round: a straight across the start line counts whole
        run = run + 1 if flat else 0
        runs.append(run)
    assert max(runs) >= HAIRPIN_APPROACH[0] - 30.0  # the transitions into the arcs take a few tens of m
    np.testing.assert_array_equal(make_track(f"hairpin:{seed}").table_xy, track.table_xy)
    assert track.length != pytest.approx(cached_random(seed).length)


# make_track ----------------------------------------------------------------------------------
def test_make_track_dispatch_and_errors():
    track = Track(circle_xy())
    assert make_track(track) is track
    assert make_track("circle").length == pytest.approx(2 * np.pi * 50.0, abs=1e-2)
    for bad in ("nonexistent", "random:x", "random:-3", "hairpin:y", 42, "racetrack-v9"):
        with pytest.raises(ValueError) as info:
            make_track(bad)
        if not str(bad).startswith(("random:", "hairpin:")):
            message = str(info.value)
            assert "lakeside" in message and "random:<seed>" in message and "racetrack-oval-v0" in message
    with pytest.raises(ValueError, match="does not exist"):
        make_track("no/such/file.csv")
