"""Run a whole suite and write every output: results.json/.csv, report.md, plots, GIF.

:func:`run_suite` is what ``python benchmarks/run_benchmark.py`` calls; it is a plain function
so the tests drive it on a tiny suite. Before any run it checks the suite (every track is
built once) and the output folder (a non-empty one is refused unless resumed or overwritten),
then writes ``suite.json``. Each finished task goes to the run log (``runs.jsonl``) at once;
results.json, results.csv and report.md are written from the log at the end, or, on Ctrl-C or
SIGTERM, from the tasks that finished (the workers are stopped first), and :class:`Interrupted`
is raised. ``resume=True`` skips the tasks the log holds and runs the rest.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from agents.registry import is_external
from mpc_gym.task import DEFAULT_DELAY

from .results import (RUN_LOG, SUITE_FILE, RunLog, machine, validate_results, versions, write_csv, write_json,
                      write_text)
from .backends import LocalBackend
from .runner import Task, run_tasks
from .spec import Suite, SuiteError, check_tracks

__all__ = ["run_suite", "suite_tasks", "HIGHWAY_AGENTS", "write_outputs", "Interrupted", "load_suite",
           "prepare_folder", "describe_tasks", "solver_summary", "solver_note", "TASK_NOUNS"]


class Interrupted(KeyboardInterrupt):
    """The suite was stopped by a signal (``signum``) after ``document`` was written from the runs
    that finished. A ``KeyboardInterrupt``, so code that handles Ctrl-C handles SIGTERM alike."""

    def __init__(self, signum: int, document: dict[str, Any] | None = None) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.document = document


def _raise_interrupted(signum: int, frame: Any) -> None:
    raise Interrupted(signum)

HIGHWAY_AGENTS = ("mpc", "pure_pursuit")
"""Agents driven on highway-env's racetrack by the external check (those of the suite)."""


def suite_tasks(suite: Suite) -> list[Task]:
    """Every task of ``suite``: its runs, the highway-env check per agent, the GIF (of the MPC, else
    the first agent, on the suite's first track at its first delay; the check and the GIF never
    drive an external controller)."""
    tasks = [Task("run", run=r) for r in suite.runs()]
    if suite.highway_check:
        agents = [a for a in HIGHWAY_AGENTS if a in suite.agents] or [a for a in suite.agents if not is_external(a)][:1]
        tasks += [Task("highway", agent=a, seconds=suite.highway_seconds, delay=DEFAULT_DELAY) for a in agents]
    if suite.gif:
        local = [a for a in suite.agents if not is_external(a)]
        agent = "mpc" if "mpc" in local else (local[0] if local else None)
        if agent is not None:
            tasks.append(Task("gif", agent=agent, track=suite.tracks[0], plant=suite.plant, delay=float(suite.delays[0])))
    return tasks


TASK_NOUNS = {"run": ("run", "runs"), "highway": ("highway-env check", "highway-env checks"), "gif": ("GIF", "GIFs")}
"""How the progress bar's and the final line's items are called, per task kind."""


def describe_tasks(kinds: list[str]) -> str:
    """``"112 runs, 2 highway-env checks, 1 GIF"``: the tasks of each kind, in that order."""
    parts = []
    for kind, (one, many) in TASK_NOUNS.items():
        n = kinds.count(kind)
        if n:
            parts.append(f"{n} {one if n == 1 else many}")
    return ", ".join(parts)


def solver_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The solver variants the runs used and whether a C compiler was there.

    ``{"compiler": name or None, "variants": {agent: [variant, ...]}, "uncompiled_runs": n}``;
    ``uncompiled_runs`` counts the runs of the SQP that ran uncompiled (``"sqp/..."``: no C compiler,
    or it failed), whose solves are several times slower than the compiled fast path (``"sqp_c/..."``).
    """
    from agents.mpc_solvers import compiler

    variants: dict[str, list[str]] = {}
    uncompiled = 0
    for r in runs:
        name = (r.get("solver") or {}).get("solver")
        if not name:
            continue
        seen = variants.setdefault(r["agent"], [])
        if name not in seen:
            seen.append(name)
        uncompiled += str(name).startswith("sqp/")
    return {"compiler": compiler(), "variants": variants, "uncompiled_runs": uncompiled}


def solver_note(summary: dict[str, Any]) -> str | None:
    """One line when the MPC ran without its compiled fast path, else None."""
    if not summary.get("uncompiled_runs"):
        return None
    why = "no C compiler found ($CC, gcc, cc, clang)" if summary.get("compiler") is None else \
        f"compiling with {summary['compiler']} failed"
    return (f"{why}: {summary['uncompiled_runs']} MPC run(s) used the uncompiled SQP, whose solves are "
            "several times slower; install a C compiler for the compiled fast path (sqp_c)")


def load_suite(out: str | Path) -> Suite:
    """The :class:`Suite` a benchmark folder was started with (its ``suite.json``)."""
    path = Path(out) / SUITE_FILE
    if not path.is_file():
        raise SuiteError(f"nothing to resume in {out}: it has no {SUITE_FILE}")
    try:
        stored = json.loads(path.read_text())["suite"]
        known = {f.name for f in fields(Suite)}
        return Suite(**{k: tuple(v) if isinstance(v, list) else v for k, v in stored.items() if k in known})
    except (ValueError, KeyError, TypeError) as exc:
        raise SuiteError(f"{path} does not describe a suite ({exc})") from None


def _is_benchmark_folder(out: Path) -> bool:
    return any((out / name).is_file() for name in (SUITE_FILE, RUN_LOG, "results.json"))


def prepare_folder(out: Path, suite: Suite, resume: bool = False, overwrite: bool = False) -> None:
    """Make ``out`` ready for ``suite``: a :class:`SuiteError` unless it is new or empty, or
    ``resume`` (it holds this suite) or ``overwrite`` (it holds a benchmark, which is deleted)."""
    if resume and overwrite:
        raise SuiteError("--resume and --overwrite exclude each other")
    if out.exists() and not out.is_dir():
        raise SuiteError(f"output folder {out} is a file")
    if resume:
        if load_suite(out) != suite:
            raise SuiteError(f"{out / SUITE_FILE} holds another suite; resume without suite options")
        return
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise SuiteError(f"output folder {out} is not empty: pass --resume {out} to finish it, "
                             "--overwrite to replace it, or another --out")
        if not _is_benchmark_folder(out):
            raise SuiteError(f"output folder {out} is not empty and holds no benchmark "
                             f"(no {SUITE_FILE}, {RUN_LOG} or results.json); --overwrite will not delete it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / SUITE_FILE, json.dumps({"version": 1, "suite": asdict(suite)}, indent=1) + "\n")


def _tidy(out: Path, runs: list[dict[str, Any]]) -> None:
    """Delete the traces no finished run names (runs cut off by an interrupt) and partial files."""
    folder = out / "traces"
    if not folder.is_dir():
        return
    named = {Path(r["trace_file"]).name for r in runs if r.get("trace_file")}
    for path in folder.iterdir():
        if path.name not in named:
            path.unlink()


def _vehicle() -> dict[str, float]:
    from mpc_gym.vehicle import VehicleParams

    return VehicleParams().as_dict()


def write_outputs(document: dict[str, Any], out: Path, plots: bool = True, progress: bool = False) -> dict[str, Any]:
    """results.json, results.csv, the plots (a progress bar with ``progress``) and report.md of
    ``document`` into ``out``."""
    from .report import render_report

    write_json(out / "results.json", document)
    write_csv(out / "results.csv", document["runs"])
    names: list[str] = []
    if plots:
        from .plots import make_plots

        try:
            names = make_plots(document, out, progress=progress)
        except Exception as exc:  # noqa: BLE001 - a plotting bug must not lose the results
            document.setdefault("environment", {})["plot_error"] = f"{type(exc).__name__}: {exc}"
            write_json(out / "results.json", document)
    write_text(out / "report.md", render_report(document, names))
    return {"plots": names, "problems": validate_results(document)}


def run_suite(suite: Suite, out: str | Path, jobs: int | None = None, progress: bool = True,
              command: str | None = None, plots: bool = True, resume: bool = False,
              overwrite: bool = False, backend: Any = None) -> dict[str, Any]:
    """Run ``suite`` on ``jobs`` processes (default: the core count), or on ``backend`` (a
    :class:`~benchmarks.suite.backends.Backend`, e.g. Ray), and write its outputs to ``out``.

    Checks first (:class:`SuiteError`, nothing started): the tracks, and the folder (see
    :func:`prepare_folder`). With ``resume`` the tasks in ``out``'s run log are not run again.
    Returns the results document (also written to ``out/results.json``). On SIGTERM or Ctrl-C
    the workers are stopped, the outputs written from the finished tasks (plots are left for the
    completed suite) and :class:`Interrupted` raised.
    """
    out = Path(out)
    check_tracks(suite)
    prepare_folder(out, suite, resume=resume, overwrite=overwrite)
    jobs = jobs or os.cpu_count() or 1
    log = RunLog(out / RUN_LOG)
    tasks = suite_tasks(suite)
    finished = log.read()
    strangers = sorted(set(finished) - {t.id for t in tasks})
    if strangers:
        raise SuiteError(f"{log.path} holds tasks the suite does not have, e.g. {strangers[0]!r}")
    resumed = len(finished)
    todo = [t for t in tasks if t.id not in finished]
    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    load_start = machine()["load_average"]
    at_start = versions()  # the commit the runs ran at, not the one checked out when they end
    t0 = time.perf_counter()

    def record(task: Task, result: dict[str, Any]) -> None:
        finished[task.id] = log.append(task.id, result)

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupted) if main_thread else None
    stopped: int | None = None
    # A controller outside this process holds one connection (the lake-track programs drive one car):
    # its runs go one at a time, in this process, after the others.
    external = [t for t in todo if t.kind == "run" and t.run is not None and is_external(t.run.agent)]
    pooled = [t for t in todo if t not in external]
    try:
        desc = describe_tasks([t.kind for t in tasks])
        run_tasks(pooled, jobs, out, progress=progress, on_result=record, done=resumed, desc=desc, backend=backend)
        if external:
            run_tasks(external, 1, out, progress=progress, on_result=record, done=resumed + len(pooled), desc=desc)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM through _raise_interrupted
        stopped = getattr(exc, "signum", signal.SIGINT)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    wall = time.perf_counter() - t0
    # The run log is the record: a signal that lands between a task's log line and ``record``'s
    # assignment would otherwise leave a logged run out of results.json.
    finished = log.read()
    results = [finished[t.id] for t in tasks if t.id in finished]
    runs = [r["record"] for r in results if r["kind"] == "run"]
    _tidy(out, runs)
    document: dict[str, Any] = {
        "version": 1,
        "vehicle": _vehicle(),
        "environment": {"versions": at_start, **machine(), "load_average_at_start": load_start,
                        "jobs": jobs, "started": started,
                        "backend": (backend or LocalBackend(jobs)).describe(),
                        "wall_time": wall, "command": command or " ".join(["python"] + sys.argv),
                        "resumed": resumed,
                        "interrupted": signal.Signals(stopped).name if stopped is not None else None},
        "suite": {**asdict(suite), "runs": sum(1 for t in tasks if t.kind == "run")},
        "runs": runs,
        "solvers": solver_summary(runs),
        "highway_check": [r["record"] for r in results if r["kind"] == "highway"],
        "media": [r["record"] for r in results if r["kind"] == "gif"],
    }
    info = write_outputs(document, out, plots=plots and stopped is None, progress=progress)
    document["environment"]["outputs"] = info
    if stopped is not None:
        raise Interrupted(stopped, document)
    return document
