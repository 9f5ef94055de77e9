"""Command line of ``python benchmarks/run_benchmark.py`` (see ``--help``)."""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from .spec import ALL_AGENTS, Suite, default_suite, quick_suite

__all__ = ["build_parser", "suite_from_args", "main"]


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (option names as in issue 5)."""
    p = argparse.ArgumentParser(
        prog="run_benchmark.py",
        description="Race every agent on every task under actuation delay; write results.json/.csv, "
                    "report.md and plots.")
    p.add_argument("--agents", type=_names, default=None,
                   help=f"comma-separated subset of {','.join(ALL_AGENTS)} (default: all)")
    p.add_argument("--tracks", type=_names, default=None,
                   help="comma-separated track names (built-ins and shipped circuits, e.g. lakeside,Spielberg,lake; "
                        "see mpc_gym.list_tracks()), random:<seed> or CSV paths (a CSV's name is its stem)")
    p.add_argument("--plant", choices=("dynamic", "kinematic"), default=None, help="plant (default dynamic)")
    p.add_argument("--delays", type=_floats, default=None, help="actuation delays in s, e.g. 0.1,0.2 (default 0.1)")
    p.add_argument("--laps", type=int, default=None, help="laps per run (default 3; --quick: 1)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per task, 0..N-1 (start offset; default 1)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel processes (default: cores)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/<timestamp>)")
    p.add_argument("--sweep-delay", action="store_true", help="add the delay sweep 0-0.3 s (on in the default suite)")
    p.add_argument("--no-sweep", action="store_true", help="leave the delay sweep out")
    p.add_argument("--sweep-track", default=None, help="track of the delay sweep (default lakeside)")
    p.add_argument("--no-highway", action="store_true", help="skip the highway-env external check")
    p.add_argument("--no-gif", action="store_true", help="skip the GIF of an MPC lap")
    p.add_argument("--quick", action="store_true", help="a smoke suite under a minute")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def suite_from_args(args: argparse.Namespace) -> Suite:
    """The :class:`Suite` the arguments describe (default or quick suite, then the overrides)."""
    agents = args.agents or ALL_AGENTS
    unknown = [a for a in agents if a not in ALL_AGENTS]
    if unknown:
        raise SystemExit(f"unknown agent(s) {', '.join(unknown)}; choose from {', '.join(ALL_AGENTS)}")
    suite = quick_suite(agents) if args.quick else default_suite(agents)
    changes: dict = {}
    if args.tracks:
        changes["tracks"] = args.tracks
    if args.plant:
        changes["plant"] = args.plant
    if args.delays:
        changes["delays"] = args.delays
    if args.laps is not None:
        changes["laps"] = args.laps
    if args.seeds is not None:
        changes["seeds"] = args.seeds
    if args.sweep_delay:
        changes["sweep"] = True
    if args.no_sweep:
        changes["sweep"] = False
    if args.sweep_track:
        changes["sweep_track"] = args.sweep_track
    if args.no_highway:
        changes["highway_check"] = False
    if args.no_gif:
        changes["gif"] = False
    sweep_agents = tuple(a for a in suite.sweep_agents if a in agents) or tuple(agents)
    changes["sweep_agents"] = sweep_agents
    try:
        return replace(suite, **changes)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print where the outputs went. Exit code 0 unless the results are invalid."""
    from .core import run_suite

    args = build_parser().parse_args(argv)
    suite = suite_from_args(args)
    out = args.out or Path("results") / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    command = "python benchmarks/run_benchmark.py" + ("" if not argv and len(sys.argv) <= 1 else " " +
                                                       " ".join(argv if argv is not None else sys.argv[1:]))
    t0 = time.perf_counter()
    doc = run_suite(suite, out, jobs=max(1, args.jobs), progress=not args.no_progress, command=command)
    runs = doc["runs"]
    failed = sum(1 for r in runs if r.get("error"))
    print(f"{len(runs)} runs ({failed} failed) in {time.perf_counter() - t0:.1f} s -> {out}/report.md")
    problems = doc["environment"]["outputs"]["problems"]
    for p in problems:
        print("schema problem:", p, file=sys.stderr)
    return 1 if problems else 0
