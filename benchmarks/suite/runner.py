"""Run benchmark tasks, in parallel processes, each failure recorded rather than raised.

A task is a run (:class:`~benchmarks.suite.spec.RunSpec`), the highway-env external check or
the MPC GIF. :func:`execute` runs one task and never raises: an exception becomes the record's
``error``. :func:`run_tasks` maps it over a process pool (spawned workers, one BLAS/torch
thread each, so two cores are not oversubscribed) with a progress bar.
"""

from __future__ import annotations

import functools
import os
import sys
import time
import traceback
import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from mpc_gym.task import DEFAULT_DELAY

from .spec import RunSpec

__all__ = ["Task", "execute", "run_one", "run_tasks", "failed_record", "RUN_FIELDS", "reference_time"]

RUN_FIELDS = (
    "agent", "track", "plant", "delay", "seed", "laps", "kind", "laps_completed", "lap_times",
    "best_lap_time", "reference_lap_time", "best_lap_ratio", "mean_speed", "mean_abs_cte", "rms_cte",
    "max_abs_cte", "off_track", "stalled", "completion", "distance", "sim_time", "steps", "wall_time",
    "solve_ms", "failures", "error", "track_spec", "track_length", "trace_file", "solver",
)
"""Fields of a run record, in order (the first ones are those issue 5 names)."""


@dataclass(frozen=True)
class Task:
    """One unit of work for a worker: ``kind`` is "run", "highway" or "gif"."""

    kind: str
    run: RunSpec | None = None
    agent: str = "mpc"
    seconds: float = 60.0
    seed: int = 0
    track: str = "lakeside"
    plant: str = "dynamic"
    delay: float = DEFAULT_DELAY

    @property
    def cost(self) -> float:
        """A rough relative cost, for scheduling the longest tasks first."""
        if self.kind == "run" and self.run is not None:
            from .spec import track_label

            lengths = {"circle": 314.0, "oval": 1428.0, "lakeside": 1117.0, "technical": 1600.0,
                       "sweeper": 2200.0, "kidney": 1400.0}
            length = lengths.get(track_label(self.run.track), 4000.0)
            return length * self.run.laps * (2.0 if self.run.agent.startswith("mpc") else 1.0)
        if self.kind == "highway":
            return 30.0 * self.seconds * 20
        return 20000.0


def _quiet() -> None:
    """Worker set-up: headless pygame, one thread for BLAS and torch, no library warnings."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    warnings.filterwarnings("ignore")
    torch = sys.modules.get("torch")  # not imported here (slow); OMP_NUM_THREADS covers a later import
    if torch is not None:
        torch.set_num_threads(1)


@functools.lru_cache(maxsize=64)
def reference_time(track: str, vehicle_key: tuple) -> tuple[float, float]:
    """``(reference lap time s, track length m)`` of a track spec for the default car."""
    from mpc_gym.reference import reference_lap_time
    from mpc_gym.track_library import make_track
    from mpc_gym.vehicle import VehicleParams

    tr = make_track(track)
    return reference_lap_time(tr, VehicleParams(**dict(vehicle_key))), float(tr.length)


def failed_record(spec: RunSpec, error: str, **extra: Any) -> dict[str, Any]:
    """A run record with every metric empty and ``error`` set."""
    rec: dict[str, Any] = {name: None for name in RUN_FIELDS}
    rec.update(agent=spec.agent, track=spec.label, plant=spec.plant, delay=spec.delay, seed=spec.seed,
               laps=spec.laps, kind=spec.kind, track_spec=spec.track, laps_completed=0, lap_times=[],
               off_track=None, failures=0, error=error)
    rec.update(extra)
    return rec


def run_one(spec: RunSpec, out_dir: str | Path | None = None,
            make_agent: Callable[[str, Any], Any] | None = None) -> dict[str, Any]:
    """Run one episode of ``spec``; return its record (never raises; errors are recorded).

    The record is :func:`agents.evaluation.run_episode`'s :class:`~agents.evaluation.EpisodeRecord`
    mapped to :data:`RUN_FIELDS`: the run's identity (agent, track label, plant, delay, seed,
    laps, kind, track spec), the track length and reference lap time, and ``best_lap_ratio``.
    With ``out_dir``, the per-step trace goes to ``out_dir/traces/<run_id>.npz`` and the record
    names it in ``trace_file`` (relative to ``out_dir``).
    """
    import gymnasium as gym

    import mpc_gym  # noqa: F401  (registers the environment)
    from agents.evaluation import run_episode
    from agents.registry import make_agent as default_make_agent

    factory = make_agent or default_make_agent
    t0 = time.perf_counter()
    env = None
    known: dict[str, Any] = {}
    try:
        env = gym.make("mpc_gym/TrackFollow-v0", track=spec.track, plant=spec.plant, delay=spec.delay,
                       laps=spec.laps)
        vehicle = env.unwrapped.task.vehicle
        vehicle_key = tuple((f.name, getattr(vehicle, f.name)) for f in fields(vehicle))
        ref, length = reference_time(spec.track, vehicle_key)
        known = {"reference_lap_time": ref, "track_length": length}
        agent = factory(spec.agent, env)
        record, trace = run_episode(agent, env, seed=spec.seed)
    except Exception as exc:  # noqa: BLE001 - a failed run is a result, not a crash
        tb = traceback.format_exc(limit=4)
        return failed_record(spec, f"{type(exc).__name__}: {exc}", traceback=tb,
                             wall_time=time.perf_counter() - t0, **known)
    finally:
        if env is not None:
            env.close()
    rec: dict[str, Any] = {name: None for name in RUN_FIELDS}
    rec.update(record)
    best = record["best_lap_time"]
    rec.update(agent=spec.agent, track=spec.label, plant=spec.plant, delay=spec.delay, seed=spec.seed,
               laps=spec.laps, kind=spec.kind, track_spec=spec.track, track_length=length,
               reference_lap_time=ref, best_lap_ratio=(best / ref if best is not None else None), error=None)
    if out_dir is not None:
        folder = Path(out_dir) / "traces"
        folder.mkdir(parents=True, exist_ok=True)
        name = f"{spec.run_id}.npz"
        np.savez_compressed(folder / name, **{k: v.astype(np.float32) for k, v in trace.items()})
        rec["trace_file"] = f"traces/{name}"
    return rec


def execute(task: Task, out_dir: str | None = None) -> dict[str, Any]:
    """Run any task; return ``{"kind": ..., "record": ...}`` (never raises)."""
    _quiet()
    if task.kind == "run":
        assert task.run is not None
        return {"kind": "run", "record": run_one(task.run, out_dir)}
    try:
        if task.kind == "highway":
            from .highway import highway_check

            return {"kind": "highway", "record": highway_check(task.agent, seconds=task.seconds, seed=task.seed,
                                                               delay=task.delay)}
        if task.kind == "gif":
            from .media import mpc_lap_gif

            path = mpc_lap_gif(Path(out_dir or "."), task.track, agent=task.agent, plant=task.plant,
                               delay=task.delay)
            return {"kind": "gif", "record": {"agent": task.agent, "file": path.name, "error": None}}
        raise ValueError(f"unknown task kind {task.kind!r}")
    except Exception as exc:  # noqa: BLE001
        return {"kind": task.kind, "record": {"agent": task.agent, "error": f"{type(exc).__name__}: {exc}",
                                              "traceback": traceback.format_exc(limit=4)}}


def run_tasks(tasks: Iterable[Task], jobs: int, out_dir: str | Path | None = None,
              progress: bool = True) -> list[dict[str, Any]]:
    """Execute ``tasks`` on ``jobs`` processes (in this process when ``jobs == 1``).

    Returns the results in the order of ``tasks``. The longest tasks are started first.
    """
    from tqdm.auto import tqdm

    items = list(tasks)
    order = sorted(range(len(items)), key=lambda i: -items[i].cost)
    results: list[dict[str, Any] | None] = [None] * len(items)
    out = str(out_dir) if out_dir is not None else None
    bar = tqdm(total=len(items), desc="benchmark", unit="run", disable=not progress, dynamic_ncols=True)
    try:
        if jobs <= 1:
            for i in order:
                results[i] = execute(items[i], out)
                bar.update(1)
        else:
            _run_pool(items, order, jobs, out, results, bar)
    finally:
        bar.close()
    return [r if r is not None else _crashed(t, RuntimeError("not run")) for r, t in zip(results, items)]


def _run_pool(items: list[Task], order: list[int], jobs: int, out: str | None,
              results: list[dict[str, Any] | None], bar: Any,
              fn: Callable[[Task, str | None], dict[str, Any]] = execute) -> None:
    """Run ``fn(task, out)`` for ``items`` (in ``order``) on spawned workers, ``jobs`` at a time.

    A worker that dies (a crash in compiled code, the OOM killer) breaks the pool. The tasks that
    were in flight are suspects: each is rerun alone in a pool of one worker, so only the task
    that kills a worker by itself is recorded as failed ("worker process died"), never a task
    that happened to run beside it.
    """
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(order)
    suspects: list[int] = []
    ctx = mp.get_context("spawn")
    while queue or suspects:
        alone = bool(suspects)
        pending = [suspects.pop(0)] if alone else queue
        width = 1 if alone else min(jobs, len(queue))
        with ProcessPoolExecutor(max_workers=width, mp_context=ctx, initializer=_quiet) as pool:
            running: dict[Any, int] = {}
            broken = False
            while (pending or running) and not broken:
                while pending and len(running) < width:
                    i = pending.pop(0)
                    running[pool.submit(fn, items[i], out)] = i
                finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in finished:
                    i = running.pop(fut)
                    try:
                        results[i] = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        running[fut] = i  # handled with the others below
                        continue
                    except Exception as exc:  # noqa: BLE001 - a failed task is a result
                        results[i] = _crashed(items[i], exc)
                    bar.update(1)
            if broken and alone:
                for i in running.values():
                    results[i] = _crashed(items[i], RuntimeError("worker process died"))
                    bar.update(1)
            elif broken:
                suspects += sorted(running.values(), key=order.index)


def _crashed(task: Task, exc: BaseException) -> dict[str, Any]:
    if task.kind == "run" and task.run is not None:
        return {"kind": "run", "record": failed_record(task.run, f"{type(exc).__name__}: {exc}")}
    return {"kind": task.kind, "record": {"agent": task.agent, "error": f"{type(exc).__name__}: {exc}"}}
