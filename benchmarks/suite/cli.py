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

from .spec import ALL_AGENTS, Suite, SuiteError, comma_names, default_suite, quick_suite, robustness_suite

__all__ = ["build_parser", "suite_from_args", "main", "SUITE_OPTIONS"]

PROG = "run_benchmark.py"

SUITE_OPTIONS = ("quick", "agents", "tracks", "plant", "delays", "laps", "seeds", "sweep_delay", "no_sweep",
                 "sweep_track", "highway", "no_highway", "gif", "no_gif", "scenarios", "sweep")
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


def _defaults() -> tuple[Suite, Suite]:
    """The default and the quick suite of every agent: ``--help`` quotes their values."""
    return default_suite(ALL_AGENTS), quick_suite(ALL_AGENTS)


def _list(values: tuple) -> str:
    return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; every default in ``--help`` is read from :func:`default_suite` and
    :func:`quick_suite`, so the help cannot drift from what runs."""
    d, q = _defaults()
    p = _Parser(
        prog=PROG,
        description="Race every agent on every task under actuation delay; write results.json/.csv, "
                    "report.md and plots. Without suite options it runs the default suite: "
                    f"{len(d.agents) * len(d.tracks) * len(d.delays) * d.seeds} runs ({len(d.agents)} agents x "
                    f"{len(d.tracks)} tracks x {len(d.delays)} delays), the delay sweep "
                    f"({len(d.runs()) - len(d.agents) * len(d.tracks) * len(d.delays) * d.seeds} runs), "
                    "the highway-env check and a GIF.")
    p.add_argument("--agents", type=comma_names, default=None,
                   help=f"comma-separated subset of {', '.join(ALL_AGENTS)} (default: all), and external=ws://HOST:PORT "
                        "for a controller written for the Udacity simulator (run one at a time)")
    p.add_argument("--tracks", type=comma_names, default=None,
                   help="comma-separated track names (built-ins and shipped circuits, e.g. lakeside,Spielberg,lake; "
                        "see mpc_gym.list_tracks()), random:<seed> or CSV paths (a CSV's name is its stem). "
                        f"Default: {', '.join(d.tracks)} (--quick: {', '.join(q.tracks)}). With --tracks only those tracks "
                        "run: no delay sweep, highway-env check or GIF unless asked")
    p.add_argument("--plant", choices=("dynamic", "kinematic"), default=None, help=f"plant (default {d.plant})")
    p.add_argument("--delays", type=_floats, default=None,
                   help=f"actuation delays in s, e.g. 0.1,0.2 (default {_list(d.delays)}; --quick: {_list(q.delays)})")
    p.add_argument("--laps", type=int, default=None, help=f"laps per run (default {d.laps}; --quick: {q.laps}; the delay sweep: {d.sweep_laps})")
    p.add_argument("--seeds", type=int, default=None,
                   help=f"seeds per task, 0..N-1 (the start offset); tables show their mean and spread "
                        f"(default {d.seeds})")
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
    p.add_argument("--sweep-delay", action="store_true",
                   help=f"add the delay sweep, {_list(d.sweep_delays)} s, {d.sweep_laps} laps, for "
                        f"{_list(d.sweep_agents)} (in the default suite)")
    p.add_argument("--no-sweep", action="store_true", help="leave the delay sweep out of the default suite")
    p.add_argument("--sweep-track", default=None, help=f"track of the delay sweep (default {d.sweep_track})")
    p.add_argument("--highway", action="store_true",
                   help=f"add the external check on highway-env's racetrack-v0 (in the default suite, "
                        f"{d.highway_seconds:g} s; --quick: {q.highway_seconds:g} s)")
    p.add_argument("--no-highway", action="store_true", help="leave the highway-env check out of the default suite")
    p.add_argument("--gif", action="store_true",
                   help="add a GIF of one lap of the MPC (else the first agent) on the suite's first track "
                        "(in the default suite)")
    p.add_argument("--no-gif", action="store_true", help="leave the GIF out of the default suite")
    p.add_argument("--quick", action="store_true", help=f"a smoke suite under a minute: {q.laps} lap of {_list(q.tracks)} per agent at "
                                               f"{_list(q.delays)} s")
    from mpc_gym.scenarios import SCENARIOS

    r = robustness_suite(ALL_AGENTS)
    p.add_argument("--scenarios", type=comma_names, default=None,
                   help=f"comma-separated robustness scenarios of the main grid, from {', '.join(SCENARIOS)} "
                        "(see mpc_gym.scenarios; default nominal), or 'robustness' for the robustness suite: "
                        f"every agent, {r.laps} laps of {', '.join(r.tracks)} at {_list(r.delays)} s in every "
                        "scenario (--agents and the other options narrow it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--sweep", type=Path, default=None, metavar="FILE",
                   help="a sweep file (YAML: agents, tracks, plants, delays, seeds, laps; see benchmarks/sweeps/) "
                        "defining the whole suite, instead of the suite options")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where runs execute: local worker processes (default) or Ray tasks, one CPU each "
                        '(pip install -e ".[cluster]"); without --ray-address a local Ray with --jobs CPUs')
    p.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                   help="the Ray cluster to run on (with --backend ray): auto, or the head's HOST:PORT")
    return p


def _given(args: argparse.Namespace) -> list[str]:
    """The suite options given, as they would be typed (``--quick`` first)."""
    defaults = build_parser().parse_args([])
    out = []
    for name in SUITE_OPTIONS:
        value = getattr(args, name)
        if value == getattr(defaults, name):
            continue
        flag = f"--{name.replace('_', '-')}"
        out.append(flag if value is True else f"{flag} {_list(value) if isinstance(value, tuple) else value}")
    return out


def suite_name(args: argparse.Namespace) -> str:
    """How the suite was asked for: "default", "quick", or "custom: <the options given>"."""
    given = _given(args)
    if not given:
        return "default"
    if given == ["--quick"]:
        return "quick"
    if given == ["--scenarios robustness"]:
        return "robustness"
    return "custom: " + " ".join(given)


def suite_from_args(args: argparse.Namespace) -> Suite:
    """The :class:`Suite` the arguments describe (default or quick suite, then the overrides).

    The delay sweep, the highway-env check and the GIF stay in the default suite unless removed
    (``--no-sweep``, ...); with ``--tracks`` or ``--quick`` they run only when asked
    (``--sweep-delay``, ``--highway``, ``--gif``). A :class:`SuiteError` for an unknown agent,
    contradictory flags or anything :class:`Suite` rejects. ``--sweep FILE`` is the suite alone
    (:func:`benchmarks.suite.sweeps.load_sweep`).
    """
    if getattr(args, "sweep", None) is not None:
        from .sweeps import load_sweep

        others = [g.split()[0] for g in _given(args) if not g.startswith("--sweep ")]
        if others:
            raise SuiteError(f"--sweep {args.sweep} defines the suite; leave out {', '.join(others)}")
        return load_sweep(args.sweep)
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
    for on, off in (("sweep_delay", "no_sweep"), ("highway", "no_highway"), ("gif", "no_gif")):
        if getattr(args, on) and getattr(args, off):
            raise SuiteError(f"--{on.replace('_', '-')} and --{off.replace('_', '-')} exclude each other")
    robust = args.scenarios == ("robustness",)
    if args.scenarios and "robustness" in args.scenarios and not robust:
        raise SuiteError("--scenarios robustness stands for the robustness suite; give it alone")
    if robust and args.quick:
        raise SuiteError("--quick and --scenarios robustness exclude each other")
    suite = robustness_suite(agents) if robust else quick_suite(agents) if args.quick else default_suite(agents)
    extras = not args.quick and not args.tracks and not robust  # the default suite's sweep, check and GIF
    changes: dict = {"name": suite_name(args), "sweep": extras and not args.no_sweep or args.sweep_delay,
                     "highway_check": extras and not args.no_highway or args.highway,
                     "gif": extras and not args.no_gif or args.gif}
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
    if args.scenarios and not robust:
        changes["scenarios"] = args.scenarios
    if args.sweep_track:
        changes["sweep_track"] = args.sweep_track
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


def finished_line(doc: dict, seconds: float, out: Path) -> str:
    """The last line of a benchmark: the tasks it counts are those of the progress bar."""
    from .core import describe_tasks

    kinds = ["run"] * len(doc["runs"]) + ["highway"] * len(doc.get("highway_check") or []) + \
        ["gif"] * len(doc.get("media") or [])
    failed = sum(1 for key in ("runs", "highway_check", "media") for r in doc.get(key) or [] if r.get("error"))
    return (f"{len(kinds)} tasks ({describe_tasks(kinds)}; {failed} failed) in {seconds:.1f} s "
            f"-> {out}/report.md")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print where the outputs went. See the module docstring for exit codes."""
    from .core import Interrupted, run_suite, solver_note

    args = build_parser().parse_args(argv)
    command = "python benchmarks/run_benchmark.py" + ("" if not argv and len(sys.argv) <= 1 else " " +
                                                       " ".join(argv if argv is not None else sys.argv[1:]))
    t0 = time.perf_counter()
    try:
        jobs = _jobs(args)
        from .backends import make_backend

        backend = make_backend(args.backend, jobs, args.ray_address, jobs_given=args.jobs is not None)
        suite, out = _plan(args)
        doc = run_suite(suite, out, jobs=jobs, progress=not args.no_progress, command=command,
                        resume=args.resume is not None, overwrite=args.overwrite, backend=backend)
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
    print(finished_line(doc, time.perf_counter() - t0, out))
    note = solver_note(doc.get("solvers") or {})
    if note:
        print(f"{PROG}: note: {note}", file=sys.stderr)
    problems = doc["environment"]["outputs"]["problems"]
    for p in problems:
        print("schema problem:", p, file=sys.stderr)
    if (failed or others) and not args.allow_errors:
        print(f"{PROG}: {failed} run(s) and {len(others)} check(s) failed (see the Failures section of "
              f"{out}/report.md; --allow-errors exits 0 anyway)", file=sys.stderr)
        return 1
    return 1 if problems else 0

