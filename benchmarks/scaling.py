"""Runs/s of the quick suite against worker count, local processes and Ray, and Ray's cost per run.

    python benchmarks/scaling.py                      # 1 and 2 workers, local and Ray, then a projection
    python benchmarks/scaling.py --workers 1,2,4 --sweep benchmarks/sweeps/delay_robustness.yaml

For each backend and worker count it runs the quick suite's runs (every agent, one lap of circle)
through :func:`benchmarks.suite.runner.run_tasks` and prints the wall time and runs/s (worker
processes start, and import the project, inside it, on either backend); a local Ray is started, and
timed apart, before its runs. Ray's overhead per run is
measured twice: the wall time of no-op tasks on one CPU (scheduling, the scratch folder, the
round trip of a record), and the difference between Ray and local at the same worker count.
Then the wall time of a sweep file on N cores is projected from the measured seconds per
unit of :attr:`~benchmarks.suite.runner.Task.cost` (track length x laps, doubled for the MPCs) of
the quick suite on one local worker, plus Ray's overhead per run. Figures only: no assertion.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.suite.backends import Backend, LocalBackend, RayBackend
from benchmarks.suite.core import suite_tasks
from benchmarks.suite.results import machine
from benchmarks.suite.runner import Task, run_tasks
from benchmarks.suite.spec import quick_suite
from benchmarks.suite.sweeps import load_sweep

DEFAULT_SWEEP = Path(__file__).resolve().parent / "sweeps" / "delay_robustness.yaml"


def _noop(task: Task, out: str | None) -> dict[str, Any]:
    """A task that does nothing: what is left of its wall time is the backend's overhead."""
    return {"kind": task.kind, "record": {"agent": task.agent, "error": None}}


def timed(tasks: list[Task], backend: Backend, fn: Any = None) -> tuple[float, int]:
    """(wall time s, failed tasks) of running ``tasks`` on ``backend`` into a scratch folder."""
    kwargs = {"fn": fn} if fn is not None else {}
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        results = run_tasks(tasks, 1, out, progress=False, backend=backend, **kwargs)
        wall = time.perf_counter() - t0
    return wall, sum(1 for r in results if r["record"].get("error"))


def measure(workers: list[int], noop_tasks: int = 20) -> dict[str, Any]:
    """Every measurement (see the module docstring), as a dict of plain numbers."""
    from agents.cluster import ray_session

    tasks = suite_tasks(quick_suite())
    rows: list[dict[str, Any]] = []
    for n in workers:
        wall, failed = timed(tasks, LocalBackend(n))
        rows.append({"backend": "local", "workers": n, "wall_s": wall, "runs_per_s": len(tasks) / wall,
                     "failed": failed, "startup_s": 0.0})
    noop: dict[int, float] = {}
    for n in workers:
        t0 = time.perf_counter()
        with ray_session(num_cpus=n):
            startup = time.perf_counter() - t0
            wall, failed = timed(tasks, RayBackend())
            if n == 1:
                noops = [Task("noop", agent=f"n{i}") for i in range(noop_tasks)]
                noop[1] = timed(noops, RayBackend(), fn=_noop)[0] / noop_tasks
        rows.append({"backend": "ray", "workers": n, "wall_s": wall, "runs_per_s": len(tasks) / wall,
                     "failed": failed, "startup_s": startup})
    local_noops = [Task("noop", agent=f"n{i}") for i in range(noop_tasks)]
    local_noop = timed(local_noops, LocalBackend(1), fn=_noop)[0] / noop_tasks
    diffs = [(r["wall_s"] - l["wall_s"]) / len(tasks) for r in rows if r["backend"] == "ray"
             for l in rows if l["backend"] == "local" and l["workers"] == r["workers"]]
    serial = next(r for r in rows if r["backend"] == "local" and r["workers"] == 1)
    return {"runs": len(tasks), "rows": rows, "ray_noop_s": noop.get(1), "local_noop_s": local_noop,
            "ray_minus_local_s": statistics.median(diffs) if diffs else None,
            "s_per_cost": serial["wall_s"] / sum(t.cost for t in tasks), "machine": machine()}


def projection(figures: dict[str, Any], sweep: Path, cores: list[int]) -> tuple[int, list[tuple[int, float]]]:
    """(runs, [(cores, projected wall s)]) of the sweep file on Ray: its total cost at the measured
    seconds per cost unit, plus Ray's overhead per run, spread over the cores."""
    tasks = suite_tasks(load_sweep(sweep))
    work = sum(t.cost for t in tasks) * figures["s_per_cost"]
    overhead = max(figures["ray_noop_s"] or 0.0, figures["ray_minus_local_s"] or 0.0) * len(tasks)
    return len(tasks), [(n, (work + overhead) / n) for n in cores]


def _hms(seconds: float) -> str:
    h, rest = divmod(int(round(seconds)), 3600)
    return f"{h} h {rest // 60:02d} min" if h else f"{rest // 60} min {rest % 60:02d} s"


def report(figures: dict[str, Any], sweep: Path, cores: list[int]) -> str:
    """The figures as Markdown tables, with the machine's load beside them."""
    m = figures["machine"]
    lines = [f"Quick suite, {figures['runs']} runs, on {m['cores']} cores (load average {m['load_average']} "
             "at the end: the machine is shared, figures are noisy)", "",
             "| backend | workers | wall (s) | runs/s | Ray start (s) | failed |", "|:---|---:|---:|---:|---:|---:|"]
    for r in figures["rows"]:
        lines.append(f"| {r['backend']} | {r['workers']} | {r['wall_s']:.1f} | {r['runs_per_s']:.3f} | "
                     f"{r['startup_s']:.1f} | {r['failed']} |")
    lines += ["", f"Ray's overhead per run: {figures['ray_noop_s'] * 1000:.0f} ms for a no-op task on one CPU "
                  f"(local process pool: {figures['local_noop_s'] * 1000:.1f} ms); Ray minus local at the same "
                  f"worker count: {figures['ray_minus_local_s']:+.2f} s per run (median over worker counts).", ""]
    runs, proj = projection(figures, sweep, cores)
    lines += [f"Projected wall time of {sweep.name} ({runs} runs) on Ray, from "
              f"{figures['s_per_cost'] * 1000:.2f} ms per cost unit (quick suite, one local worker) "
              "plus Ray's overhead per run:", "", "| cores | wall time |", "|---:|---:|"]
    lines += [f"| {n} | {_hms(s)} |" for n, s in proj]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/scaling.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", default="1,2", help="worker counts, comma-separated (default 1,2)")
    p.add_argument("--sweep", type=Path, default=DEFAULT_SWEEP, help="sweep file to project (default: the example)")
    p.add_argument("--cores", default="2,8,32,128", help="core counts of the projection (default 2,8,32,128)")
    args = p.parse_args(argv)
    workers = [int(v) for v in args.workers.split(",")]
    if 1 not in workers:
        p.error("--workers must include 1 (the serial cost the projection scales)")
    figures = measure(workers)
    print(report(figures, args.sweep, [int(v) for v in args.cores.split(",")]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
