"""The real circuits shipped as package data (mpc_gym.track.shipped) and the names track= accepts."""

from __future__ import annotations

from importlib import resources

import gymnasium as gym
import numpy as np
import pytest

import mpc_gym
from mpc_gym.track import Track, read_waypoint_csv
from mpc_gym.track.shipped import LAKE_TRACK, SHIPPED_TRACKS, shipped_track, shipped_track_file
from mpc_gym.track_library import BUILTIN_TRACKS, HIGHWAY_ENV_TRACKS, make_track, track_name

TUM = tuple(n for n in SHIPPED_TRACKS if n != LAKE_TRACK)


def _raw(name: str) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(xy, width_right, width_left) as written in the shipped file of ``name``."""
    with resources.as_file(shipped_track_file(name)) as path:
        return read_waypoint_csv(path)


def test_shipped_names_are_the_lake_and_the_20_tum_circuits():
    assert SHIPPED_TRACKS[0] == "lake"
    assert len(TUM) == 20 and list(TUM) == sorted(TUM)
    assert {"Spielberg", "BrandsHatch", "Austin", "YasMarina", "IMS"} <= set(TUM)
    # The license and the attribution ship beside the files.
    data = resources.files("mpc_gym").joinpath("data/tracks")
    assert "LESSER GENERAL PUBLIC LICENSE" in data.joinpath("tumftm/LICENSE").read_text(encoding="utf-8")
    readme = data.joinpath("README.md").read_text(encoding="utf-8")
    assert "racetrack-database" in readme and "Udacity" in readme and "LGPL-3.0" in readme


def test_list_tracks_is_every_accepted_name():
    names = mpc_gym.list_tracks()
    assert names == [*BUILTIN_TRACKS, *SHIPPED_TRACKS]
    assert len({n.lower() for n in names}) == len(names), "names must differ in more than case"
    assert not set(names) & set(HIGHWAY_ENV_TRACKS)
    for name in ("lakeside", "circle", "lake", "Spielberg"):
        assert isinstance(make_track(name), Track)


@pytest.mark.parametrize("name", SHIPPED_TRACKS)
def test_shipped_circuit_by_name(name):
    """Loads by name; closed; widths from the file (the lake: 10 m road); length within 1 % of the
    file's polyline; the same Track as the file loaded by path; its name is the file stem."""
    track = make_track(name)
    assert make_track(name) is track and make_track(name.upper()) is track  # cached, case-insensitive
    with resources.as_file(shipped_track_file(name)) as path:
        by_path = Track.from_csv(path)
        stem = path.stem
    assert track.name == by_path.name == stem == track_name(name)
    assert track.length == by_path.length and track.clearance == by_path.clearance
    for attr in ("table_s", "table_xy", "table_heading", "table_curvature", "table_width_left",
                 "table_width_right"):
        np.testing.assert_array_equal(getattr(track, attr), getattr(by_path, attr), err_msg=attr)

    xy, wr, wl = _raw(name)
    closed = np.vstack([xy, xy[:1]])
    polyline = float(np.sum(np.hypot(*np.diff(closed, axis=0).T)))
    assert track.length == pytest.approx(polyline, rel=0.01)
    np.testing.assert_allclose(track.position(track.length), track.position(0.0), atol=1e-9)
    assert track.heading(track.length - 1e-6) == pytest.approx(track.heading(0.0), abs=1e-5)
    assert np.all(track.table_width_left > 0.0) and np.all(track.table_width_right > 0.0)
    if wl is None:  # the lake track's file has no widths: the loader's 10 m road
        assert name == LAKE_TRACK
        np.testing.assert_array_equal(track.table_width_left, 5.0)
        np.testing.assert_array_equal(track.table_width_right, 5.0)
    else:  # linear interpolation of the file's widths stays within their range and varies
        assert wl.min() - 1e-9 <= track.table_width_left.min() < track.table_width_left.max() <= wl.max() + 1e-9
        assert wr.min() - 1e-9 <= track.table_width_right.min() < track.table_width_right.max() <= wr.max() + 1e-9


@pytest.mark.parametrize("name", TUM)
def test_tum_circuits_have_usable_curvature_and_follow_the_survey(name):
    track = shipped_track(name)
    assert 2000.0 <= track.length <= 7000.0
    assert track.min_radius() >= 8.0  # the 10 m radius floor, less its smoothing
    assert not track.is_self_intersecting()
    xy, _, _ = _raw(name)
    _, n, _ = track.project_many(xy)
    assert np.percentile(np.abs(n), 95) < 1.0  # the smoothed centre line stays on the survey


def test_gym_make_by_name():
    env = gym.make("mpc_gym/TrackFollow-v0", track="Spielberg")
    try:
        assert env.unwrapped.track is shipped_track("Spielberg")
        assert env.unwrapped.track.name == "Spielberg"
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()
    env = gym.make("mpc_gym/TrackFollow-v0", track="lake")
    try:
        assert env.unwrapped.track.name == "lake_track_waypoints"
        assert env.unwrapped.track.length == pytest.approx(1138.4, abs=0.1)  # "about 1.14 km"
    finally:
        env.close()


def test_names_match_case_insensitively_and_before_paths(tmp_path, monkeypatch):
    assert make_track("OVAL") is make_track("oval")
    assert make_track("brandshatch") is make_track("BrandsHatch")
    assert track_name("Oval") == "oval" and track_name("spielberg") == "Spielberg"
    # A file called like a circuit in the working folder does not shadow the name.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "lake").write_text("x,y\n0,0\n10,0\n10,10\n0,10\n", encoding="utf-8")
    assert make_track("lake") is shipped_track("lake")


def test_track_name_agrees_with_the_built_track(tmp_path):
    path = tmp_path / "my_loop.csv"
    theta = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    np.savetxt(path, np.column_stack([60 * np.cos(theta), 40 * np.sin(theta)]), delimiter=",",
               header="x,y", comments="")
    for spec in ("lakeside", "lake", "Spielberg", "random:5", str(path), path):
        assert track_name(spec) == make_track(spec).name, spec
    assert track_name(make_track("oval")) == "oval"


def test_unknown_shipped_name_says_what_exists():
    with pytest.raises(ValueError, match="Spielberg"):
        shipped_track("Monza")
    with pytest.raises(ValueError, match="BrandsHatch"):  # the dispatcher lists them too
        make_track("Monza")


def test_default_benchmark_suite_uses_shipped_circuits_with_the_old_labels():
    from benchmarks.suite.spec import REAL_TRACKS, RunSpec, default_suite, track_label

    suite = default_suite()
    assert suite.tracks == ("lakeside", "technical", "sweeper", "oval", "lake", "Spielberg", "BrandsHatch")
    assert REAL_TRACKS == ("lake", "Spielberg", "BrandsHatch") and not suite.notes
    # Labels in results are those of the CSV files the suite used to load by path.
    assert [track_label(t) for t in REAL_TRACKS] == ["lake_track_waypoints", "Spielberg", "BrandsHatch"]
    assert RunSpec("mpc", "lake").run_id == "mpc__lake_track_waypoints__dynamic__d100ms__s0__main"
