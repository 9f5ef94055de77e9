"""Sweep files: a study's grid in one reviewed YAML file (``run_benchmark.py --sweep FILE``).

::

    name: delay-study            # optional; the suite's name in the report is "sweep: <name>"
    agents: [mpc, pure_pursuit]  # registered agent names (required)
    tracks: [lakeside, oval]     # track names, random:<seed> or CSV paths (required)
    plants: [dynamic, kinematic] # default [dynamic]
    delays: [0.1, 0.2]           # actuation delays, s (multiples of 0.01 s)
    seeds: 2                     # seeds per task, 0..N-1
    laps: 3                      # laps per run
    scenarios: [nominal, wet]    # robustness scenarios (mpc_gym.scenarios.SCENARIOS), default [nominal]

A single value stands for a one-item list; a key left out takes the default suite's value
(``run_benchmark.py --help`` quotes them). The file is read with ``yaml.safe_load`` (no code
runs), and checked before any run: an unknown key, a value of the wrong type, an unknown agent or
track is a :class:`~benchmarks.suite.spec.SuiteError` naming the file and the key. The suite is
the main grid only: no delay sweep, highway-env check or GIF.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml

from .spec import Suite, SuiteError, check_tracks

__all__ = ["load_sweep", "SWEEP_KEYS"]

SWEEP_KEYS = ("name", "agents", "tracks", "plants", "delays", "seeds", "laps", "scenarios")
"""The keys a sweep file may have."""


def _strings(path: Path, key: str, value: Any) -> tuple[str, ...]:
    items = value if isinstance(value, list) else [value]
    if not items or not all(isinstance(v, str) and v.strip() for v in items):
        raise SuiteError(f"{path}: {key} must be a name or a list of names, got {value!r}")
    return tuple(v.strip() for v in items)


def _numbers(path: Path, key: str, value: Any) -> tuple[float, ...]:
    items = value if isinstance(value, list) else [value]
    if not items or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
        raise SuiteError(f"{path}: {key} must be a number or a list of numbers (seconds), got {value!r}")
    return tuple(float(v) for v in items)


def _count(path: Path, key: str, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise SuiteError(f"{path}: {key} must be a whole number >= 1, got {value!r}")
    return value


def load_sweep(path: str | Path) -> Suite:
    """The :class:`Suite` a sweep file describes (see the module docstring); a :class:`SuiteError`
    for a missing or malformed file, an unknown key, agent or track, before anything runs."""
    from .cli import build_parser, suite_from_args  # the agent checks of the command line, not a copy

    path = Path(path)
    if not path.is_file():
        raise SuiteError(f"sweep file {path} not found")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise SuiteError(f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(doc, dict):
        raise SuiteError(f"{path}: a sweep file is a mapping of {', '.join(SWEEP_KEYS)}")
    unknown = [str(k) for k in doc if k not in SWEEP_KEYS]
    if unknown:
        raise SuiteError(f"{path}: unknown key(s) {', '.join(unknown)}; a sweep file has {', '.join(SWEEP_KEYS)}")
    for key in ("agents", "tracks"):
        if key not in doc:
            raise SuiteError(f"{path}: {key} is required (e.g. {key}: [{'mpc' if key == 'agents' else 'lakeside'}])")
    args = build_parser().parse_args([])
    args.agents = _strings(path, "agents", doc["agents"])
    args.tracks = _strings(path, "tracks", doc["tracks"])
    plants = _strings(path, "plants", doc.get("plants", "dynamic"))
    args.plant = plants[0]
    if "delays" in doc:
        args.delays = _numbers(path, "delays", doc["delays"])
    if "seeds" in doc:
        args.seeds = _count(path, "seeds", doc["seeds"])
    if "laps" in doc:
        args.laps = _count(path, "laps", doc["laps"])
    name = str(doc.get("name") or path.stem)
    changes: dict[str, Any] = {"name": f"sweep: {name}", "plants": plants if len(plants) > 1 else ()}
    if "scenarios" in doc:
        changes["scenarios"] = _strings(path, "scenarios", doc["scenarios"])
    try:
        suite = replace(suite_from_args(args), **changes)
        check_tracks(suite)
    except SuiteError as exc:
        raise SuiteError(f"{path}: {exc}") from None
    return suite
