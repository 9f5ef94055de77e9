"""The benchmark: the evaluation loop, failures recorded, CSV tracks, and --quick end to end."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import mpc_gym  # noqa: F401
from agents.evaluation import run_episode, start_options
from agents.registry import agent_names, make_agent

from benchmarks.suite import cli
from benchmarks.suite.core import Interrupted, run_suite
from benchmarks.suite.report import render_report
from benchmarks.suite.results import RunLog, load_results, validate_results
from benchmarks.suite.runner import Task, run_one, run_tasks
from benchmarks.suite.spec import RunSpec, Suite, default_suite, track_label


class _Raises:
    """An agent that fails on its fifth step."""

    def __init__(self) -> None:
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.calls > 4:
            raise RuntimeError("boom")
        return np.array([0.0, 0.5], dtype=np.float32), state


class _Straight:
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.array([0.0, 0.2], dtype=np.float32), state


def _square_csv(path: Path, r: float = 100.0) -> Path:
    """A rounded square loop of side ``2 r`` (m) as an x,y waypoint file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    x = r * np.sign(np.cos(t)) * np.abs(np.cos(t)) ** 0.5
    y = r * np.sign(np.sin(t)) * np.abs(np.sin(t)) ** 0.5
    with path.open("w") as fh:
        fh.write("x,y\n")
        for a, b in zip(x, y):
            fh.write(f"{a:.4f},{b:.4f}\n")
    return path


def test_registry_names_and_unknown():
    assert agent_names() == ["mpc", "mpc_udacity", "mpc_nocomp", "mpcc", "ppo", "ppo_bc", "ppo_race", "pure_pursuit"]
    with pytest.raises(ValueError, match="unknown agent"):
        make_agent("nope", None)


def test_run_episode_record_and_trace():
    env = gym.make("mpc_gym/TrackFollow-v0", track="circle", plant="kinematic", delay=0.1, laps=1)
    record, trace = run_episode(make_agent("pure_pursuit", env), env, seed=0)
    assert record["laps_completed"] == 1 and len(record["lap_times"]) == 1
    assert record["best_lap_time"] == record["lap_times"][0]
    assert record["solve_ms"] is None and record["failures"] == 0
    assert 0.99 <= record["completion"] <= 1.0
    assert record["rms_cte"] >= record["mean_abs_cte"] - 1e-12
    assert len(trace["s"]) == record["steps"] + 1
    assert trace["distance"][-1] == pytest.approx(record["distance"])


def test_start_options_reproducible():
    assert start_options(0) == {"s": 0.0, "n": 0.0, "heading": 0.0, "speed": 0.0}
    assert start_options(3) == start_options(3)
    assert start_options(3) != start_options(4)


def test_stall_ends_episode():
    class _Still:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.array([0.0, -1.0], dtype=np.float32), state

    env = gym.make("mpc_gym/TrackFollow-v0", track="circle", laps=1)
    record, _ = run_episode(_Still(), env, seed=0, stall_time=2.0)
    assert record["stalled"] and record["sim_time"] < 3.0


def test_a_run_that_raises_is_recorded(tmp_path):
    spec = RunSpec("boom", "circle", laps=1)
    rec = run_one(spec, tmp_path, make_agent=lambda name, env: _Raises())
    assert rec["error"] == "RuntimeError: boom"
    assert rec["laps_completed"] == 0 and rec["lap_times"] == []
    rec2 = run_one(RunSpec("pure_pursuit", "no_such_track", laps=1), tmp_path)
    assert rec2["error"] and "no_such_track" in rec2["error"]


def test_run_tasks_survives_a_failure_and_keeps_order(tmp_path):
    tasks = [Task("run", run=RunSpec("pure_pursuit", "circle", plant="kinematic", laps=1)),
             Task("run", run=RunSpec("no_such_agent", "circle", laps=1)),
             Task("nonsense")]
    results = run_tasks(tasks, jobs=1, out_dir=tmp_path, progress=False)
    assert [r["kind"] for r in results] == ["run", "run", "nonsense"]
    assert results[0]["record"]["error"] is None and results[0]["record"]["laps_completed"] == 1
    assert "unknown agent" in results[1]["record"]["error"]
    assert "unknown task kind" in results[2]["record"]["error"]


def test_csv_track_by_path_named_by_stem(tmp_path):
    path = _square_csv(tmp_path / "square_loop.csv")
    assert track_label(str(path)) == "square_loop"
    rec = run_one(RunSpec("pure_pursuit", str(path), plant="kinematic", laps=1), tmp_path)
    assert rec["error"] is None, rec["error"]
    assert rec["track"] == "square_loop" and rec["laps_completed"] == 1
    assert rec["reference_lap_time"] > 0 and rec["best_lap_ratio"] > 0.9


def test_default_suite_definition():
    suite = default_suite()
    assert suite.tracks[:2] == ("lakeside", "technical")
    assert suite.sweep and set(suite.sweep_agents) == {"mpc", "mpc_nocomp", "ppo", "ppo_bc"}
    runs = suite.runs()
    assert len({r.run_id for r in runs}) == len(runs)
    sweep = [r for r in runs if r.kind == "sweep"]
    assert sorted({r.delay for r in sweep}) == [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3]


def test_cli_arguments_override_the_suite():
    args = cli.build_parser().parse_args(["--agents", "mpc,ppo", "--tracks", "oval,x/y/my.csv", "--delays",
                                          "0.1,0.2", "--laps", "2", "--seeds", "2", "--no-sweep"])
    suite = cli.suite_from_args(args)
    assert suite.agents == ("mpc", "ppo") and suite.tracks == ("oval", "x/y/my.csv")
    assert suite.delays == (0.1, 0.2) and suite.laps == 2 and suite.seeds == 2 and not suite.sweep
    with pytest.raises(ValueError, match="unknown agent"):
        cli.suite_from_args(cli.build_parser().parse_args(["--agents", "mpc,bogus"]))


TINY = ["--agents", "pure_pursuit", "--tracks", "circle", "--laps", "1", "--delays", "0.1", "--no-progress",
        "--jobs", "1"]
"""One pure-pursuit lap of the circle through the command line (about a second): with --tracks there
is no delay sweep, highway-env check or GIF."""


def _cli(argv: list[str], capsys) -> tuple[int, str]:
    """``cli.main(argv)``'s exit code (argparse's SystemExit included) and its stderr."""
    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.mark.timeout(120)
@pytest.mark.parametrize("extra, says", [
    (["--tracks", "no_such_track"], "unknown track 'no_such_track'"),
    (["--tracks", "missing/loop.csv"], "missing/loop.csv"),
    (["--delays", "0.105"], "multiple of the physics step"),
    (["--agents", ","], "at least one agent"),
    (["--agents", "pure_pursuit,pure_pursuit"], "duplicate agent"),
    (["--tracks", "circle,Circle"], "duplicate track"),
    (["--sweep-delay", "--sweep-track", "nowhere"], "unknown track 'nowhere'"),
    (["--jobs", "0"], "--jobs"),
    (["--delays", "fast"], "--delays"),
])
def test_options_validated_before_any_work(tmp_path, capsys, extra, says):
    """A bad option: exit 2 with one line on stderr, and no output folder."""
    out = tmp_path / "out"
    code, err = _cli([*TINY, "--out", str(out), *extra], capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (code, err)
    assert len(lines) == 1 and says in lines[0], err
    assert not out.exists()


def test_non_empty_out_refused_unless_resume_or_overwrite(tmp_path, capsys):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    for flag in ([], ["--overwrite"]):  # --overwrite only replaces a benchmark's own folder
        code, err = _cli([*TINY, "--out", str(foreign), *flag], capsys)
        assert code == 2 and "not empty" in err and len(err.strip().splitlines()) == 1, err
    assert os.listdir(foreign) == ["notes.txt"]
    out = tmp_path / "bench"
    assert _cli([*TINY, "--out", str(out)], capsys)[0] == 0
    first = (out / "results.json").read_text()
    code, err = _cli([*TINY, "--out", str(out)], capsys)
    assert code == 2 and "--resume" in err and "--overwrite" in err
    assert (out / "results.json").read_text() == first
    assert _cli([*TINY, "--out", str(out), "--overwrite"], capsys)[0] == 0
    assert len(load_results(out)["runs"]) == 1


def test_csv_tracks_with_the_same_file_name_stay_apart(tmp_path):
    """Two loop.csv in different folders: two run ids, two traces, two rows."""
    a, b = _square_csv(tmp_path / "a" / "loop.csv"), _square_csv(tmp_path / "b" / "loop.csv", r=80.0)
    suite = Suite(agents=("pure_pursuit",), tracks=(str(a), str(b)), plant="kinematic", laps=1,
                  highway_check=False)
    runs = suite.runs()
    assert len({r.run_id for r in runs}) == 2 and [r.label for r in runs] == ["a/loop", "b/loop"]
    out = tmp_path / "out"
    doc = run_suite(suite, out, jobs=1, progress=False, plots=False)
    assert [r["track"] for r in doc["runs"]] == ["a/loop", "b/loop"]
    assert [r["error"] for r in doc["runs"]] == [None, None]
    assert doc["runs"][0]["track_length"] > doc["runs"][1]["track_length"] + 100.0
    assert len(list((out / "traces").glob("*.npz"))) == 2
    report = (out / "report.md").read_text()
    assert "| a/loop |" in report and "| b/loop |" in report


def test_a_signal_right_after_the_log_line_keeps_that_run(tmp_path, monkeypatch):
    """SIGTERM landing between a run's log line and the in-memory record: results.json still has it."""
    original = RunLog.append

    def append_then_signal(self, task_id, result):
        entry = original(self, task_id, result)
        raise Interrupted(15)  # what the SIGTERM handler raises, at the worst moment

    monkeypatch.setattr(RunLog, "append", append_then_signal)
    suite = Suite(agents=("pure_pursuit",), tracks=("circle",), plant="kinematic", laps=1, highway_check=False)
    out = tmp_path / "out"
    with pytest.raises(Interrupted):
        run_suite(suite, out, jobs=1, progress=False, plots=False)
    doc = load_results(out)
    logged = RunLog(out / "runs.jsonl").read()
    assert len(logged) == 1 and len(doc["runs"]) == 1 and doc["environment"]["interrupted"] == "SIGTERM"
    assert validate_results(doc) == []


@pytest.mark.timeout(900)  # two suites on worker processes: seconds on a quiet machine, minutes on a loaded one
def test_jobs_capped_at_the_cores_unless_forced(tmp_path, capsys):
    cores = os.cpu_count() or 1
    code, err = _cli([*TINY, "--jobs", str(cores + 3), "--out", str(tmp_path / "capped")], capsys)
    assert code == 0 and "capped" in err
    assert load_results(tmp_path / "capped")["environment"]["jobs"] == cores
    code, err = _cli([*TINY, "--jobs", str(cores + 3), "--force-jobs", "--out", str(tmp_path / "forced")], capsys)
    assert code == 0 and "capped" not in err
    assert load_results(tmp_path / "forced")["environment"]["jobs"] == cores + 3


def test_quick_end_to_end(tmp_path):
    """The --quick path on a tiny configuration: valid results.json, results.csv, report.md, a PNG."""
    suite = Suite(agents=("pure_pursuit", "ppo_missing_agent"), tracks=("circle",), laps=1,
                  highway_check=True, highway_seconds=3.0, name="quick")
    doc = run_suite(suite, tmp_path, jobs=1, progress=False, command="pytest")
    assert validate_results(load_results(tmp_path)) == []
    loaded = json.loads((tmp_path / "results.json").read_text())
    assert loaded["version"] == 1
    for key in ("mu", "top_speed", "max_accel", "max_brake", "wheelbase", "mass"):
        assert key in loaded["vehicle"]
    by_agent = {r["agent"]: r for r in loaded["runs"]}
    assert by_agent["pure_pursuit"]["laps_completed"] == 1 and by_agent["pure_pursuit"]["error"] is None
    assert "unknown agent" in by_agent["ppo_missing_agent"]["error"]
    assert loaded["highway_check"][0]["agent"] == "pure_pursuit"
    assert loaded["highway_check"][0]["error"] is None
    assert loaded["highway_check"][0]["progress"] > 10.0
    with (tmp_path / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2
    report = (tmp_path / "report.md").read_text()
    assert "| circle |" in report and "highway-env" in report and "gymnasium" in report
    assert list(tmp_path.glob("*.png"))
    assert doc["environment"]["outputs"]["problems"] == []
    from benchmarks.suite.export import export_docs

    files = export_docs(tmp_path, tmp_path / "docs", plots=("overview.png",))
    text = (tmp_path / "docs" / "benchmark_report.md").read_text()
    assert "(benchmark_overview.png)" in text and "paths_circle" not in text
    assert {f.name for f in files} == {"benchmark_overview.png", "benchmark_report.md"}


def test_report_renders_from_a_document_alone():
    runs = [{"agent": "mpc", "track": "oval", "plant": "dynamic", "delay": 0.1, "seed": 0, "laps": 3, "kind": "main",
             "laps_completed": 3, "lap_times": [50.0, 44.0, 44.5], "best_lap_time": 44.0, "reference_lap_time": 40.0,
             "mean_speed": 30.0, "mean_abs_cte": 0.2, "rms_cte": 0.25, "max_abs_cte": 0.9, "off_track": False,
             "completion": 1.0, "solve_ms": {"median": 0.1, "p99": 0.3, "max": 0.5}, "failures": 0, "error": None},
            {"agent": "ppo", "track": "oval", "plant": "dynamic", "delay": 0.1, "seed": 0, "laps": 3, "kind": "main",
             "laps_completed": 0, "lap_times": [], "best_lap_time": None, "reference_lap_time": 40.0,
             "mean_speed": None, "mean_abs_cte": None, "rms_cte": None, "max_abs_cte": None, "off_track": None,
             "solve_ms": None, "failures": 0, "error": "FileNotFoundError: no policy"}]
    doc = {"version": 1, "vehicle": {"mu": 1.0, "top_speed": 44.7, "max_accel": 5.0, "max_brake": 8.0}, "runs": runs}
    assert validate_results(doc) == []
    text = render_report(doc)
    assert "+10.0%" in text and "44.00" in text and "no policy" in text
    bad = {"version": 2, "vehicle": {}, "runs": [{"agent": "x"}]}
    assert len(validate_results(bad)) > 3


def test_cli_quick_on_two_processes(tmp_path):
    """`run_benchmark.py --quick` through its own entry point, with worker processes."""
    code = cli.main(["--quick", "--agents", "pure_pursuit", "--jobs", "2", "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    doc = load_results(tmp_path)
    assert validate_results(doc) == [] and doc["runs"][0]["laps_completed"] == 1
    assert doc["suite"]["name"] == "custom: --quick --agents pure_pursuit" and (tmp_path / "report.md").is_file()
    assert (tmp_path / "traces").is_dir() and list(tmp_path.glob("paths_*.png"))


def test_same_run_same_numbers(tmp_path):
    spec = RunSpec("pure_pursuit", "circle", plant="dynamic", laps=1, seed=2)
    a, b = run_one(spec, tmp_path), run_one(spec, tmp_path)
    for rec in (a, b):
        rec.pop("wall_time")
    assert a == b


def _die_on_nonsense(task, out):
    """A task function for the pool test: kills its worker on kind "die", echoes otherwise."""
    import os

    if task.kind == "die":
        os._exit(3)
    return {"kind": task.kind, "record": {"agent": task.agent, "error": None}}


def test_pool_survives_a_dying_worker():
    """os._exit inside a task: that task's record says so, the ones beside it finish normally."""
    items = [Task("ok", agent="a"), Task("die", agent="b"), Task("ok", agent="c"), Task("ok", agent="d")]
    finished = []
    results = run_tasks(items, jobs=2, progress=False, fn=_die_on_nonsense,
                        on_result=lambda task, result: finished.append(task.agent))
    assert results[1]["record"]["error"] == "WorkerDied: worker process died (exit code 3)"
    assert [results[i]["record"]["error"] for i in (0, 2, 3)] == [None, None, None]
    assert sorted(finished) == ["a", "b", "c", "d"]


def test_highway_delay_wrapper_holds_actions_back():
    from benchmarks.suite.highway import DelayedAction, make_racetrack

    env = DelayedAction(make_racetrack(seconds=5.0), delay=0.1, dt=0.05)
    env.reset(seed=0)
    sent = [np.array([0.1 * k, -0.1 * k], dtype=np.float32) for k in range(1, 6)]
    applied = []
    for a in sent:
        env.step(a)
        applied.append(env.applied.copy())
    assert np.allclose(applied[0], 0) and np.allclose(applied[1], 0)  # neutral for two steps
    assert np.allclose(applied[2], sent[0]) and np.allclose(applied[4], sent[2])
    with pytest.raises(ValueError, match="multiple"):
        DelayedAction(make_racetrack(seconds=5.0), delay=0.07, dt=0.05)
    env.close()


def test_highway_adapter_observation_follows_their_lane():
    from benchmarks.suite.highway import HighwayRacetrackAdapter

    ad = HighwayRacetrackAdapter(delay=0.1, seconds=5.0)
    obs, info = ad.reset(seed=0)
    assert obs["waypoints"].shape == (20, 2)
    steps = np.hypot(*np.diff(obs["waypoints"], axis=0).T)
    assert np.all(np.abs(steps - 5.0) < 0.5)  # 5 m apart along their lane
    assert abs(info["cte"]) < 1e-6  # highway-env starts the car on its lane centre
    # The rear-axle pose is half a car length behind their centre, heading along the lane.
    assert np.hypot(*(obs["waypoints"][0] - obs["pose"][:2])) < 0.5
    assert ad.track.length > 300.0
    assert info["s"] == 0.0 and info["lap"] == 0 and info["lap_times"] == [] and info["time"] == 0.0
    with pytest.raises(ValueError, match="places the car itself"):
        ad.reset(seed=0, options={"n": 1.0})
    ad.close()


def test_highway_adapter_task_is_their_clock_and_car():
    """The contract agents are built from: kinematic plant, their 5 m car, their 20 Hz step, our delay."""
    from benchmarks.suite.highway import HighwayRacetrackAdapter
    from mpc_gym.task import TaskSpec

    ad = HighwayRacetrackAdapter(delay=0.15, seconds=5.0)
    task = ad.unwrapped.task
    assert isinstance(task, TaskSpec) and task.plant == "kinematic"
    # simulation_frequency = policy_frequency = 20 Hz: one 0.05 s physics step per control step.
    assert task.control_dt == pytest.approx(0.05) and task.physics_dt == pytest.approx(0.05) and task.substeps == 1
    assert task.steer_delay == task.throttle_delay == pytest.approx(0.15) and task.pending_slots == 3
    assert task.vehicle.wheelbase == pytest.approx(5.0) and task.vehicle.max_steer == pytest.approx(np.pi / 4)
    assert (task.waypoint_count, task.waypoint_spacing) == (20, 5.0)
    for name in ("delay", "control_dt", "vehicle", "plant", "physics_dt"):
        assert not hasattr(ad, name), name  # agents read the task, nothing else
    with pytest.raises(ValueError, match="control_dt"):
        HighwayRacetrackAdapter(control_dt=0.03)
    ad.close()


def test_highway_check_drives_the_one_loop():
    """A straight-ahead driver: the check's record is the evaluation record's figures, renamed."""
    from benchmarks.suite.highway import highway_check

    rec = highway_check("straight", seconds=2.0, make_agent=lambda name, env: _Straight())
    assert rec["error"] is None and rec["steps"] == 40 and rec["sim_time"] == pytest.approx(2.0)
    assert rec["progress"] > 0 and rec["laps"] == pytest.approx(rec["progress"] / rec["lane_length"])
    assert rec["max_abs_lane_error"] >= rec["rms_lane_error"] >= rec["mean_abs_lane_error"] >= 0
    assert rec["solve_ms"] is None and rec["failures"] == 0 and rec["lap_times"] == []
