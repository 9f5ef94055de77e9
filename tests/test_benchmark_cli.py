"""The benchmark's command line does what was asked (issue 11): --tracks runs only those tracks,
the extras run when asked, --help tells the defaults that run, the suite's name says how it was
asked for, the bar and the final line count the same tasks, and an uncompiled MPC says so."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.suite import cli
from benchmarks.suite.core import describe_tasks, run_suite, solver_note, suite_tasks
from benchmarks.suite.results import load_results
from benchmarks.suite.spec import SuiteError, default_suite, quick_suite

ROOT = Path(__file__).resolve().parents[1]


def suite(*argv: str):
    return cli.suite_from_args(cli.build_parser().parse_args(list(argv)))


def kinds(s) -> list[str]:
    return [t.kind for t in suite_tasks(s)]


def test_tracks_runs_only_those_tracks():
    s = suite("--tracks", "oval")
    assert s.all_tracks == ("oval",) and not s.sweep and not s.highway_check and not s.gif
    assert set(kinds(s)) == {"run"} and len(s.runs()) == len(s.agents) * len(s.delays)
    assert all(r.track == "oval" for r in s.runs())


def test_the_default_suite_keeps_its_extras_and_they_run_elsewhere_when_asked():
    d = suite()
    assert d.name == "default" and d.sweep and d.highway_check and d.gif and d == default_suite()
    assert kinds(d).count("highway") == 2 and kinds(d).count("gif") == 1
    assert not any((suite("--no-sweep").sweep, suite("--no-highway").highway_check, suite("--no-gif").gif))
    s = suite("--tracks", "oval,circle", "--agents", "pure_pursuit", "--sweep-delay", "--highway", "--gif")
    assert s.sweep and s.highway_check and s.gif
    (gif,) = [t for t in suite_tasks(s) if t.kind == "gif"]
    assert gif.track == "oval" and gif.agent == "pure_pursuit"  # a track of the suite, its first agent
    q = suite("--quick")
    assert q.name == "quick" and q == quick_suite() and set(kinds(q)) == {"run"}
    assert suite("--quick", "--highway").highway_check
    with pytest.raises(SuiteError, match="exclude each other"):
        suite("--gif", "--no-gif")


def test_the_suite_is_named_as_it_was_asked_for():
    assert suite().name == "default" and suite("--quick").name == "quick"
    assert suite("--tracks", "oval", "--delays", "0.1,0.2").name == "custom: --tracks oval --delays 0.1,0.2"
    assert suite("--quick", "--seeds", "3").name == "custom: --quick --seeds 3"


def test_help_states_the_defaults_that_run():
    text = " ".join(cli.build_parser().format_help().split())
    d, q = default_suite(), quick_suite()
    assert f"default {','.join(f'{x:g}' for x in d.delays)};" in text and "(default 0.1,0.2;" in text
    assert f"(default {d.laps}; --quick: {q.laps}; the delay sweep: {d.sweep_laps})" in text
    assert "Default: " + ",".join(d.tracks) in text.replace(", ", ",")
    n = len(d.agents) * len(d.tracks) * len(d.delays)
    assert f"default suite: {n} runs" in text and f"the delay sweep ({len(d.runs()) - n} runs)" in text
    assert f"(default {d.sweep_track})" in text


def test_counts_are_those_of_the_bar():
    assert describe_tasks(["run"] * 3 + ["highway", "gif"]) == "3 runs, 1 highway-env check, 1 GIF"
    line = cli.finished_line({"runs": [{"error": None}, {"error": "x"}], "highway_check": [{"error": None}],
                              "media": []}, 1.0, Path("out"))
    assert line.startswith("3 tasks (2 runs, 1 highway-env check; 1 failed)")


@pytest.mark.timeout(600)
def test_the_bar_counts_the_gif_like_the_final_line(tmp_path, capsys):
    code = cli.main(["--agents", "pure_pursuit", "--tracks", "circle", "--laps", "1", "--delays", "0.1", "--gif",
                     "--jobs", "1", "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "1 run, 1 GIF: 100%" in captured.err and "2/2" in captured.err  # the bar
    assert "2 tasks (1 run, 1 GIF; 0 failed)" in captured.out  # the final line
    assert "plots: 100%" in captured.err  # the plots have a bar of their own
    doc = load_results(tmp_path / "out")
    assert doc["media"][0]["track"] == "circle" and (tmp_path / "out" / "pure_pursuit_lap.gif").is_file()
    assert doc["suite"]["name"].startswith("custom: --agents pure_pursuit --tracks circle")
    assert (tmp_path / "out" / "lap_vs_cte.png").is_file()


def test_solver_note_only_for_uncompiled_runs():
    assert solver_note({"compiler": "gcc", "variants": {"mpc": ["sqp_c/daqp"]}, "uncompiled_runs": 0}) is None
    note = solver_note({"compiler": None, "variants": {"mpc": ["sqp/daqp"]}, "uncompiled_runs": 2})
    assert "no C compiler" in note and "2 MPC run(s)" in note


@pytest.mark.timeout(900)
def test_without_a_c_compiler_the_benchmark_says_so_and_records_it(tmp_path):
    """An empty PATH (the interpreter by its full path): no gcc, cc or clang; the MPC runs uncompiled."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "CC"}
    env.update(PATH=str(bindir), PYTHONPATH=str(ROOT), MPC_GYM_CACHE=str(tmp_path / "cache"))
    assert shutil.which("gcc", path=str(bindir)) is None
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run_benchmark.py"), "--agents", "mpc",
                           "--tracks", "circle", "--laps", "1", "--delays", "0.1", "--jobs", "1", "--no-progress", "--out", str(out)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=880)
    assert proc.returncode == 0, proc.stderr[-2000:]
    notes = [line for line in proc.stderr.splitlines() if "uncompiled" in line]
    assert len(notes) == 1 and "no C compiler" in notes[0], proc.stderr
    doc = load_results(out)
    assert doc["solvers"]["compiler"] is None and doc["solvers"]["uncompiled_runs"] == 1
    assert doc["solvers"]["variants"]["mpc"][0].startswith("sqp/")
    report = (out / "report.md").read_text()
    assert "used the uncompiled SQP" in report and "no C compiler found" in report
