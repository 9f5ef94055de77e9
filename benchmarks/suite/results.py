"""The results files: ``results.json`` (version 1) and ``results.csv``, and their schema check.

``results.json``::

    {"version": 1,
     "vehicle": {"mu": ..., "top_speed": ..., "max_accel": ..., "max_brake": ..., ...},  # SI
     "environment": {"versions": {...}, "cores": N, "command": "...", "wall_time": s, ...},
     "suite": {...the suite definition...},
     "runs": [{agent, track, plant, delay, seed, laps_completed, lap_times, best_lap_time,
               reference_lap_time, mean_speed, mean_abs_cte, rms_cte, max_abs_cte, off_track,
               solve_ms: {median, p99, max} | null, failures, error, ...}, ...],
     "highway_check": [...], "media": [...]}

Units: s, m, m/s, ms (solve times).
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["SCHEMA_VERSION", "REQUIRED_RUN_FIELDS", "versions", "write_json", "write_csv",
           "validate_results", "load_results"]

SCHEMA_VERSION = 1

REQUIRED_RUN_FIELDS: dict[str, tuple[type, ...]] = {
    "agent": (str,), "track": (str,), "plant": (str,), "delay": (float, int), "seed": (int,),
    "laps_completed": (int,), "lap_times": (list,), "best_lap_time": (float, int, type(None)),
    "reference_lap_time": (float, int, type(None)), "mean_speed": (float, int, type(None)),
    "mean_abs_cte": (float, int, type(None)), "rms_cte": (float, int, type(None)),
    "max_abs_cte": (float, int, type(None)), "off_track": (bool, type(None)),
    "solve_ms": (dict, type(None)), "failures": (int,), "error": (str, type(None)),
}
"""Run fields issue 5 requires, with their allowed JSON types."""

REQUIRED_VEHICLE_FIELDS = ("mu", "top_speed", "max_accel", "max_brake")


def versions() -> dict[str, str]:
    """Installed versions of the project and its main dependencies, and the Python version."""
    out = {"python": platform.python_version()}
    for dist in ("mpc-gym", "gymnasium", "casadi", "stable-baselines3", "highway-env", "numpy", "torch"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    out["mpc-gym commit"] = _git_commit()
    return out


def _git_commit() -> str:
    """The project's git commit (short hash, "+dirty" with local changes), or "unknown"."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> dict[str, Any]:
    """Core count, platform and the 1/5/15-minute load averages of this machine (now)."""
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {"cores": os.cpu_count() or 1, "platform": platform.platform(), "processor": platform.machine(),
            "load_average": load}


def _clean(value: Any) -> Any:
    """JSON-safe: NaN/inf become null; NumPy scalars become Python numbers."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        try:
            value = value.item()
        except (TypeError, ValueError):
            pass
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | Path, document: dict[str, Any]) -> Path:
    """Write the results document (NaN-free, indented) to ``path``."""
    p = Path(path)
    p.write_text(json.dumps(_clean(document), indent=1, sort_keys=False) + "\n")
    return p


def load_results(path: str | Path) -> dict[str, Any]:
    """Read a ``results.json`` (a path to the file or to its folder)."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    return json.loads(p.read_text())


CSV_FIELDS = ("agent", "track", "plant", "delay", "seed", "laps", "kind", "laps_completed", "lap_times",
              "best_lap_time", "reference_lap_time", "best_lap_ratio", "mean_speed", "mean_abs_cte",
              "rms_cte", "max_abs_cte", "off_track", "stalled", "completion", "distance", "sim_time", "steps",
              "wall_time", "solve_ms_median", "solve_ms_p99", "solve_ms_max", "failures", "error")


def write_csv(path: str | Path, runs: list[dict[str, Any]]) -> Path:
    """The runs, one row each, flat: lap times joined by ";", solve times as three columns."""
    p = Path(path)
    with p.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for run in runs:
            row = dict(run)
            row["lap_times"] = ";".join(f"{t:.3f}" for t in run.get("lap_times") or [])
            sm = run.get("solve_ms") or {}
            for k in ("median", "p99", "max"):
                row[f"solve_ms_{k}"] = sm.get(k)
            w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_FIELDS})
    return p


def validate_results(document: dict[str, Any]) -> list[str]:
    """Problems with a results document against the version-1 schema (empty list: valid)."""
    problems: list[str] = []
    if document.get("version") != SCHEMA_VERSION:
        problems.append(f"version must be {SCHEMA_VERSION}, got {document.get('version')!r}")
    vehicle = document.get("vehicle")
    if not isinstance(vehicle, dict):
        problems.append("vehicle must be an object")
    else:
        for key in REQUIRED_VEHICLE_FIELDS:
            if not isinstance(vehicle.get(key), (int, float)):
                problems.append(f"vehicle.{key} must be a number")
    runs = document.get("runs")
    if not isinstance(runs, list):
        return problems + ["runs must be a list"]
    for i, run in enumerate(runs):
        for key, types in REQUIRED_RUN_FIELDS.items():
            if key not in run:
                problems.append(f"runs[{i}] lacks {key!r}")
            elif not isinstance(run[key], types) or (types == (int,) and isinstance(run[key], bool)):
                problems.append(f"runs[{i}].{key} has type {type(run[key]).__name__}")
        sm = run.get("solve_ms")
        if isinstance(sm, dict):
            for k in ("median", "p99", "max"):
                if k not in sm:
                    problems.append(f"runs[{i}].solve_ms lacks {k!r}")
        if run.get("error") is None and not all(isinstance(t, (int, float)) for t in run.get("lap_times", [])):
            problems.append(f"runs[{i}].lap_times must be numbers")
    return problems
