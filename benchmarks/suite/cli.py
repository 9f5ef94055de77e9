"""Command line of ``python benchmarks/run_benchmark.py`` (see ``--help``).

Exit codes: 0 when every task ran without an error (``--allow-errors``: whatever they did),
1 when a run errored (its worker died, ...) or the results break the schema, 2 for a bad
option (one line on stderr, nothing run), 130 after Ctrl-C and 143 after SIGTERM (the runs that
finished are written; ``--resume OUT`` finishes the suite).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import NoReturn

from agents.registry import external_url, is_external

from .spec import ALL_AGENTS, Suite, SuiteError, default_suite, quick_suite

__all__ = ["build_parser", "suite_from_args", "main", "SUITE_OPTIONS"]

PROG = "run_benchmark.py"

SUITE_OPTIONS = ("agents", "tracks", "plant", "delays", "laps", "seeds", "sweep_delay", "no_sweep", "sweep_track",
                 "no_highway", "no_gif", "quick")
"""Options that define the suite (``--resume`` takes the suite from the folder instead)."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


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
    p = _Parser(
        prog=PROG,
        description="Race every agent on every task under actuation delay; write results.json/.csv, "
                    "report.md and plots.")
    p.add_argument("--agents", type=_names, default=None,
                   help=f"comma-separated subset of {','.join(ALL_AGENTS)} (default: all), and external=ws://HOST:PORT "
                        "for a controller written for the Udacity simulator (run one at a time)")
    p.add_argument("--tracks", type=_names, default=None,
                   help="comma-separated track names (built-ins and shipped circuits, e.g. lakeside,Spielberg,lake; "
                        "see mpc_gym.list_tracks()), random:<seed> or CSV paths (a CSV's name is its stem)")
    p.add_argument("--plant", choices=("dynamic", "kinematic"), default=None, help="plant (default dynamic)")
    p.add_argument("--delays", type=_floats, default=None, help="actuation delays in s, e.g. 0.1,0.2 (default 0.1)")
    p.add_argument("--laps", type=int, default=None, help="laps per run (default 3; --quick: 1)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per task, 0..N-1 (start offset; default 1)")
    p.add_argument("--jobs", type=int, default=None,
                   help="parallel processes (default and maximum: the cores, see --force-jobs)")
    p.add_argument("--force-jobs", action="store_true", help="allow --jobs above the core count")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default results/<timestamp>); must be new or empty")
    p.add_argument("--resume", type=Path, default=None, metavar="OUT",
                   help="finish the interrupted suite in OUT: its suite.json, the runs not in its run log")
    p.add_argument("--overwrite", action="store_true", help="replace the benchmark already in --out")
    p.add_argument("--allow-errors", action="store_true",
                   help="exit 0 even when runs errored (for sweeps that expect some to fail)")
    p.add_argument("--sweep-delay", action="store_true", help="add the delay sweep 0-0.3 s (on in the default suite)")
    p.add_argument("--no-sweep", action="store_true", help="leave the delay sweep out")
    p.add_argument("--sweep-track", default=None, help="track of the delay sweep (default lakeside)")
    p.add_argument("--no-highway", action="store_true", help="skip the highway-env external check")
    p.add_argument("--no-gif", action="store_true", help="skip the GIF of an MPC lap")
    p.add_argument("--quick", action="store_true", help="a smoke suite under a minute")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def suite_from_args(args: argparse.Namespace) -> Suite:
    """The :class:`Suite` the arguments describe (default or quick suite, then the overrides).

    A :class:`SuiteError` for an unknown agent or anything :class:`Suite` rejects.
    """
    agents = ALL_AGENTS if args.agents is None else args.agents
    unknown = [a for a in agents if a not in ALL_AGENTS and not is_external(a)]
    if unknown:
        raise SuiteError(f"unknown agent(s) {', '.join(unknown)}; choose from {', '.join(ALL_AGENTS)} "
                         "or external=ws://HOST:PORT")
    for a in agents:
        if is_external(a):
            try:
                external_url(a)
            except ValueError as exc:
                raise SuiteError(f"--agents {a}: {exc}") from None
    if not agents:
        raise SuiteError("--agents: at least one agent is needed")
    if args.tracks is not None and not args.tracks:
        raise SuiteError("--tracks: at least one track is needed")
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
    return replace(suite, **changes)


def _jobs(args: argparse.Namespace) -> int:
    """Worker processes: ``--jobs`` (default the cores), capped at the cores unless ``--force-jobs``."""
    cores = os.cpu_count() or 1
    if args.jobs is None:
        return cores
    if args.jobs < 1:
        raise SuiteError(f"--jobs must be >= 1, got {args.jobs}")
    if args.jobs > cores and not args.force_jobs:
        print(f"{PROG}: --jobs {args.jobs} capped at the {cores} cores of this machine "
              f"(--force-jobs keeps {args.jobs})", file=sys.stderr)
        return cores
    return args.jobs


def _plan(args: argparse.Namespace) -> tuple[Suite, Path]:
    """The suite and output folder the arguments ask for (a :class:`SuiteError` when they clash)."""
    from .core import load_suite

    if args.resume is None:
        return suite_from_args(args), args.out or Path("results") / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    defaults = build_parser().parse_args([])
    given = [f"--{name.replace('_', '-')}" for name in SUITE_OPTIONS if getattr(args, name) != getattr(defaults, name)]
    if given:
        raise SuiteError(f"--resume takes the suite from {args.resume}; leave out {', '.join(given)}")
    if args.out is not None and args.out.resolve() != args.resume.resolve():
        raise SuiteError("--resume OUT is the output folder; leave out --out")
    if args.overwrite:
        raise SuiteError("--resume and --overwrite exclude each other")
    return load_suite(args.resume), args.resume


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print where the outputs went. See the module docstring for exit codes."""
    from .core import Interrupted, run_suite

    args = build_parser().parse_args(argv)
    command = "python benchmarks/run_benchmark.py" + ("" if not argv and len(sys.argv) <= 1 else " " +
                                                       " ".join(argv if argv is not None else sys.argv[1:]))
    t0 = time.perf_counter()
    try:
        jobs = _jobs(args)
        suite, out = _plan(args)
        doc = run_suite(suite, out, jobs=jobs, progress=not args.no_progress, command=command,
                        resume=args.resume is not None, overwrite=args.overwrite)
    except SuiteError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        doc = exc.document or {"runs": [], "suite": {}}
        print(f"{PROG}: interrupted by {signal.Signals(exc.signum).name}: {len(doc['runs'])} of "
              f"{doc['suite'].get('runs', '?')} runs finished, written to {out}; finish with "
              f"python benchmarks/run_benchmark.py --resume {out}", file=sys.stderr)
        return 128 + exc.signum
    runs = doc["runs"]
    failed = sum(1 for r in runs if r.get("error"))
    others = [c for key in ("highway_check", "media") for c in doc.get(key) or [] if c.get("error")]
    print(f"{len(runs)} runs ({failed} failed) in {time.perf_counter() - t0:.1f} s -> {out}/report.md")
    problems = doc["environment"]["outputs"]["problems"]
    for p in problems:
        print("schema problem:", p, file=sys.stderr)
    if (failed or others) and not args.allow_errors:
        print(f"{PROG}: {failed} run(s) and {len(others)} check(s) failed (see the Failures section of "
              f"{out}/report.md; --allow-errors exits 0 anyway)", file=sys.stderr)
        return 1
    return 1 if problems else 0

