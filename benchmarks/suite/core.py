"""Run a whole suite and write every output: results.json/.csv, report.md, plots, GIF.

:func:`run_suite` is what ``python benchmarks/run_benchmark.py`` calls; it is a plain function
so the tests drive it on a tiny suite.
"""

from __future__ import annotations

import datetime as _dt
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from mpc_gym.task import DEFAULT_DELAY

from .results import machine, validate_results, versions, write_csv, write_json
from .runner import Task, run_tasks
from .spec import Suite

__all__ = ["run_suite", "suite_tasks", "HIGHWAY_AGENTS", "write_outputs"]

HIGHWAY_AGENTS = ("mpc", "pure_pursuit")
"""Agents driven on highway-env's racetrack by the external check (those of the suite)."""


def suite_tasks(suite: Suite) -> list[Task]:
    """Every task of ``suite``: its runs, the highway-env check per agent, the GIF."""
    tasks = [Task("run", run=r) for r in suite.runs()]
    if suite.highway_check:
        agents = [a for a in HIGHWAY_AGENTS if a in suite.agents] or [suite.agents[0]]
        tasks += [Task("highway", agent=a, seconds=suite.highway_seconds, delay=DEFAULT_DELAY) for a in agents]
    if suite.gif and "mpc" in suite.agents:
        tasks.append(Task("gif", agent="mpc", track="lakeside", plant=suite.plant, delay=DEFAULT_DELAY))
    return tasks


def _vehicle() -> dict[str, float]:
    from mpc_gym.vehicle import VehicleParams

    return VehicleParams().as_dict()


def write_outputs(document: dict[str, Any], out: Path, plots: bool = True) -> dict[str, Any]:
    """results.json, results.csv, the plots and report.md of ``document`` into ``out``."""
    from .report import render_report

    write_json(out / "results.json", document)
    write_csv(out / "results.csv", document["runs"])
    names: list[str] = []
    if plots:
        from .plots import make_plots

        try:
            names = make_plots(document, out)
        except Exception as exc:  # noqa: BLE001 - a plotting bug must not lose the results
            document.setdefault("environment", {})["plot_error"] = f"{type(exc).__name__}: {exc}"
            write_json(out / "results.json", document)
    (out / "report.md").write_text(render_report(document, names))
    return {"plots": names, "problems": validate_results(document)}


def run_suite(suite: Suite, out: str | Path, jobs: int | None = None, progress: bool = True,
              command: str | None = None, plots: bool = True) -> dict[str, Any]:
    """Run ``suite`` on ``jobs`` processes (default: the core count) and write its outputs.

    Returns the results document (also written to ``out/results.json``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = jobs or os.cpu_count() or 1
    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    load_start = machine()["load_average"]
    t0 = time.perf_counter()
    tasks = suite_tasks(suite)
    results = run_tasks(tasks, jobs, out, progress=progress)
    wall = time.perf_counter() - t0
    document: dict[str, Any] = {
        "version": 1,
        "vehicle": _vehicle(),
        "environment": {"versions": versions(), **machine(), "load_average_at_start": load_start,
                        "jobs": jobs, "started": started,
                        "wall_time": wall, "command": command or " ".join(["python"] + sys.argv)},
        "suite": {**asdict(suite), "runs": sum(1 for t in tasks if t.kind == "run")},
        "runs": [r["record"] for r in results if r["kind"] == "run"],
        "highway_check": [r["record"] for r in results if r["kind"] == "highway"],
        "media": [r["record"] for r in results if r["kind"] == "gif"],
    }
    info = write_outputs(document, out, plots=plots)
    document["environment"]["outputs"] = info
    return document
