"""The benchmark interrupted for real: SIGTERM, Ctrl-C and a killed worker, then ``--resume``.

Each test starts ``benchmarks/run_benchmark.py`` in a subprocess on a tiny suite (pure pursuit,
one lap of the 314 m circle, a few seeds), waits until the run log has a line, then signals.
Worker processes are found and checked through ``/proc`` (Linux), without psutil.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import benchmarks
from benchmarks.suite import cli
from benchmarks.suite.results import load_results, validate_results

pytestmark = [pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc"),
              pytest.mark.timeout(900)]  # seconds each on a quiet machine; minutes when it is loaded

SCRIPT = Path(benchmarks.__file__).resolve().parent / "run_benchmark.py"
TINY = ["--agents", "pure_pursuit", "--tracks", "circle", "--laps", "1", "--delays", "0.1", "--no-sweep",
        "--no-highway", "--no-progress"]
"""A suite of pure-pursuit laps of the circle, about 1 s each; ``--seeds`` sets how many."""
TIMING = ("wall_time",)
"""Run fields that measure the machine, not the run."""


_STARTED: list[subprocess.Popen] = []


def _start(args: list[str], **kw) -> subprocess.Popen:
    """``run_benchmark.py args`` in a subprocess (stopped by :func:`_cleanup` if a test fails)."""
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)
    _STARTED.append(proc)
    return proc


@pytest.fixture(autouse=True)
def _cleanup():
    """After each test, SIGTERM any benchmark it left running (which stops its workers), then kill."""
    yield
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()


def _stat(pid: int) -> list[str] | None:
    """Fields of /proc/<pid>/stat from the state on (state, ppid, ..., starttime at index 19)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()


def _workers_of(pid: int) -> dict[int, str]:
    """Live worker processes (multiprocessing's spawn_main) of ``pid``: pid -> start time (clock ticks)."""
    out = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            try:
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            except OSError:
                continue
            if st is not None and int(st[1]) == pid and st[0] not in "ZX" and b"spawn_main" in cmdline:
                out[int(entry)] = st[19]
    return out


def _alive(pid: int, start: str) -> bool:
    """Whether the process ``pid`` that started at ``start`` still runs (not a zombie, not reused)."""
    st = _stat(pid)
    return st is not None and st[19] == start and st[0] not in "ZX"


def _log_lines(out: Path) -> int:
    log = out / "runs.jsonl"
    return sum(1 for line in log.read_text().splitlines() if line.strip()) if log.is_file() else 0


def _wait_for_log(proc: subprocess.Popen, out: Path, timeout: float = 240.0) -> None:
    """Block until the run log has a line (fails if the benchmark ends or times out first)."""
    t_end = time.monotonic() + timeout
    while _log_lines(out) < 1:
        assert proc.poll() is None, f"benchmark ended (rc {proc.returncode}) before logging a run: {proc.communicate()}"
        assert time.monotonic() < t_end, "no run logged in time"
        time.sleep(0.02)


def _workers(proc: subprocess.Popen, count: int, timeout: float = 60.0) -> dict[int, str]:
    """The benchmark's worker processes, once ``count`` of them run."""
    t_end = time.monotonic() + timeout
    while len(kids := _workers_of(proc.pid)) < count:
        assert time.monotonic() < t_end, f"expected {count} worker processes, saw {len(kids)}"
        time.sleep(0.02)
    return kids


def _assert_consistent(out: Path) -> dict:
    """results.json agrees with the run log, every trace it names exists and no other trace lies there."""
    doc = load_results(out)
    assert validate_results(doc) == []
    logged = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines() if line.strip()]
    assert len(doc["runs"]) == sum(1 for e in logged if e["kind"] == "run")
    named = {r["trace_file"] for r in doc["runs"] if r.get("trace_file")}
    on_disk = {f"traces/{p.name}" for p in (out / "traces").iterdir()} if (out / "traces").is_dir() else set()
    assert named == on_disk
    assert "## Failures" not in (out / "report.md").read_text() or any(r["error"] for r in doc["runs"])
    return doc


def _strip(runs: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in runs]


def test_sigterm_keeps_finished_runs_and_resume_completes(tmp_path):
    """SIGTERM mid-suite: exit 143, finished runs kept, no worker left; --resume gives the full suite."""
    out = tmp_path / "out"
    proc = _start([*TINY, "--seeds", "6", "--jobs", "2", "--out", str(out)])
    _wait_for_log(proc, out)
    workers = _workers(proc, 1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err
    assert not [pid for pid, start in workers.items() if _alive(pid, start)], "a worker survived"
    doc = _assert_consistent(out)
    finished = len(doc["runs"])
    assert 1 <= finished < 6 and doc["environment"]["interrupted"] == "SIGTERM"
    assert "--resume" in err and "interrupted" in (out / "report.md").read_text().lower()

    resumed = _start(["--resume", str(out), "--jobs", "2", "--no-progress"])
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    doc = _assert_consistent(out)
    assert len(doc["runs"]) == 6 and doc["environment"]["resumed"] == finished
    assert "interrupted" not in (out / "report.md").read_text().lower()

    whole = tmp_path / "whole"
    assert cli.main([*TINY, "--seeds", "6", "--jobs", "1", "--out", str(whole)]) == 0
    assert _strip(doc["runs"]) == _strip(load_results(whole)["runs"])


def test_ctrl_c_stops_the_workers_and_exits_130(tmp_path):
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it: exit 130, nothing left running."""
    out = tmp_path / "out"
    # A terminal's foreground job: its own process group, SIGINT handled (a shell leaves it ignored
    # in background jobs, and Python keeps an ignored SIGINT ignored).
    proc = _start([*TINY, "--seeds", "6", "--jobs", "2", "--out", str(out)], start_new_session=True,
                  preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_for_log(proc, out)
    workers = _workers(proc, 1)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert not [pid for pid, start in workers.items() if _alive(pid, start)], "a worker survived"
    doc = _assert_consistent(out)
    assert 1 <= len(doc["runs"]) < 6 and doc["environment"]["interrupted"] == "SIGINT"


def test_a_killed_worker_is_recorded_against_its_run(tmp_path):
    """SIGKILL of one worker: exactly one run errors with the death, the others finish, exit 1.

    ``--resume`` keeps the dead run as finished (exit 1 again); ``--allow-errors`` makes it 0.
    """
    # The kill can land in the instant between a worker being handed its next run and its saying
    # it started it (most likely right after the log line the test waits for, and on a loaded
    # machine): that run was never started, so it goes back to the queue and the suite ends clean
    # (also checked here). Such an attempt is repeated: the death of a started run is the case under test.
    for attempt in range(4):
        out = tmp_path / f"out{attempt}"
        proc = _start([*TINY, "--seeds", "5", "--jobs", "2", "--out", str(out)])
        _wait_for_log(proc, out)
        victim = next(iter(_workers(proc, 2)))
        time.sleep(0.1)  # let the worker that logged take up its next run
        os.kill(victim, signal.SIGKILL)
        _, err = proc.communicate(timeout=300)
        if proc.returncode != 0:
            break
        doc = _assert_consistent(out)
        assert len(doc["runs"]) == 5 and not [r for r in doc["runs"] if r["error"]]
    assert proc.returncode == 1, err
    doc = _assert_consistent(out)
    errors = [r["error"] for r in doc["runs"] if r["error"]]
    assert len(doc["runs"]) == 5 and len(errors) == 1, errors
    assert "worker process died" in errors[0] and "SIGKILL" in errors[0]
    dead = next(r for r in doc["runs"] if r["error"])
    assert dead["trace_file"] is None and dead["laps_completed"] == 0
    report = (out / "report.md").read_text()
    assert "## Failures" in report and "worker process died" in report.split("## Failures")[1]

    again = _start(["--resume", str(out), "--no-progress"])
    _, err = again.communicate(timeout=300)
    assert again.returncode == 1, err
    relaxed = _start(["--resume", str(out), "--no-progress", "--allow-errors"])
    _, err = relaxed.communicate(timeout=300)
    assert relaxed.returncode == 0, err
    assert load_results(out)["runs"] == doc["runs"]
