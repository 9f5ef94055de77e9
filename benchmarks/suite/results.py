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

Beside it, while the suite runs: ``suite.json`` (the suite, written before the first run, read
by ``--resume``) and ``runs.jsonl``, the run log (:class:`RunLog`): one line per finished task,
``{"id": task id, "kind": ..., "record": ...}``, flushed and fsynced as each task finishes.
results.json, results.csv and report.md are rewritten from the log, each file replaced
atomically, so an interrupt leaves either the old or the new version, never half of one.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["SCHEMA_VERSION", "REQUIRED_RUN_FIELDS", "versions", "write_json", "write_csv",
           "validate_results", "load_results", "write_text", "RunLog", "RUN_LOG", "SUITE_FILE"]

RUN_LOG = "runs.jsonl"
"""File name of the run log in the output folder."""
SUITE_FILE = "suite.json"
"""File name of the suite definition in the output folder."""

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


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically: a temporary file beside it, then a rename."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.part")
    tmp.write_text(text)
    os.replace(tmp, p)
    return p


def write_json(path: str | Path, document: dict[str, Any]) -> Path:
    """Write the results document (NaN-free, indented) to ``path`` (atomically)."""
    return write_text(path, json.dumps(_clean(document), indent=1, sort_keys=False) + "\n")


class RunLog:
    """The append-only run log: one JSON line per finished task, on disk before the next starts.

    ``path`` is ``<out>/runs.jsonl``. A line cut short by a crash (the last one, without its
    newline) is dropped by :meth:`read`, and removed from the file, so the task runs again.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def read(self) -> dict[str, dict[str, Any]]:
        """Finished tasks: ``{task id: {"kind": ..., "record": ...}}``, in the order they finished."""
        if not self.path.is_file():
            return {}
        data = self.path.read_bytes()
        whole = data[: data.rfind(b"\n") + 1]
        if len(whole) < len(data):  # a torn last line
            with self.path.open("r+b") as fh:
                fh.truncate(len(whole))
        out: dict[str, dict[str, Any]] = {}
        for n, line in enumerate(whole.decode().splitlines(), start=1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
                out[entry["id"]] = {"kind": entry["kind"], "record": entry["record"]}
            except (ValueError, KeyError, TypeError):
                raise ValueError(f"run log {self.path} line {n} is not a task entry: {line[:80]!r}") from None
        return out

    def append(self, task_id: str, result: dict[str, Any]) -> dict[str, Any]:
        """Append one finished task (flushed, fsynced); return the entry as it reads back from JSON."""
        entry = {"id": task_id, "kind": result["kind"], "record": _clean(result["record"])}
        line = json.dumps(entry)
        with self.path.open("a") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        back = json.loads(line)
        return {"kind": back["kind"], "record": back["record"]}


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
    """The runs, one row each, flat: lap times joined by ";", solve times as three columns (atomically)."""
    fh = io.StringIO(newline="")
    w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
    w.writeheader()
    for run in runs:
        row = dict(run)
        row["lap_times"] = ";".join(f"{t:.3f}" for t in run.get("lap_times") or [])
        sm = run.get("solve_ms") or {}
        for k in ("median", "p99", "max"):
            row[f"solve_ms_{k}"] = sm.get(k)
        w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_FIELDS})
    return write_text(path, fh.getvalue())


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
