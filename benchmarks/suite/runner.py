"""Run benchmark tasks, in parallel processes, each failure recorded rather than raised.

A task is a run (:class:`~benchmarks.suite.spec.RunSpec`), the highway-env external check or
the MPC GIF. :func:`execute` runs one task and never raises: an exception becomes the record's
``error``. :func:`run_tasks` maps it over worker processes (spawned, one BLAS/torch thread
each, so two cores are not oversubscribed) with a progress bar. Each worker is fed one task at
a time through its own pipe, so when a worker dies (a crash in compiled code, the OOM killer, a
``kill``) the task it held is known: that task, and only that one, is recorded as failed and a
fresh worker takes the rest. On an interrupt (Ctrl-C, SIGTERM) the workers are terminated
before :func:`run_tasks` lets the exception through.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
import time
import traceback
import warnings
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from mpc_gym.task import DEFAULT_DELAY

from .spec import RunSpec

__all__ = ["Task", "execute", "run_one", "run_tasks", "failed_record", "RUN_FIELDS", "reference_time",
           "racing_reference_time", "WORKER_DIED"]

WORKER_DIED = "WorkerDied: worker process died"
"""Start of the ``error`` of a task whose worker process died while running it."""

RUN_FIELDS = (
    "agent", "track", "plant", "delay", "seed", "laps", "kind", "laps_completed", "lap_times",
    "best_lap_time", "reference_lap_time", "best_lap_ratio", "mean_speed", "mean_abs_cte", "rms_cte",
    "max_abs_cte", "off_track", "racing_reference_lap_time", "track_limit_time", "min_edge_margin", "stalled", "completion", "distance", "sim_time", "steps", "wall_time",
    "solve_ms", "failures", "error", "track_spec", "track_length", "trace_file", "solver",
    "scenario", "scenario_params", "added_delay",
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
    def id(self) -> str:
        """A unique, file-name-safe id: the run's :attr:`RunSpec.run_id`, else kind and agent."""
        if self.kind == "run" and self.run is not None:
            return self.run.run_id
        if self.kind != "gif":
            return f"{self.kind}__{self.agent}"
        from .spec import track_label

        return f"gif__{self.agent}__" + track_label(self.track).replace(":", "-").replace("/", "-")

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


@functools.lru_cache(maxsize=64)
def racing_reference_time(track: str, vehicle_key: tuple) -> float | None:
    """The reference lap along the track's racing line (``reference_lap_time(..., line="racing")``),
    s, or None when the track has no racing line for the car (too narrow)."""
    from mpc_gym.reference import reference_lap_time
    from mpc_gym.track_library import make_track
    from mpc_gym.vehicle import VehicleParams

    try:
        return reference_lap_time(make_track(track), VehicleParams(**dict(vehicle_key)), line="racing")
    except ValueError:
        return None


def scenario_fields(spec: RunSpec) -> dict[str, Any]:
    """The record's ``scenario`` and ``scenario_params`` (:meth:`mpc_gym.scenarios.Scenario.params`)."""
    from mpc_gym.scenarios import SCENARIOS

    known = SCENARIOS.get(spec.scenario)
    return {"scenario": spec.scenario, "scenario_params": known.params() if known is not None else None}


def failed_record(spec: RunSpec, error: str, **extra: Any) -> dict[str, Any]:
    """A run record with every metric empty and ``error`` set."""
    rec: dict[str, Any] = {name: None for name in RUN_FIELDS}
    rec.update(agent=spec.agent, track=spec.label, plant=spec.plant, delay=spec.delay, seed=spec.seed,
               laps=spec.laps, kind=spec.kind, track_spec=spec.track, laps_completed=0, lap_times=[],
               off_track=None, failures=0, error=error, **scenario_fields(spec))
    rec.update(extra)
    return rec


def run_one(spec: RunSpec, out_dir: str | Path | None = None,
            make_agent: Callable[[str, Any], Any] | None = None,
            env_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one episode of ``spec``; return its record (never raises; errors are recorded).

    The record is :func:`agents.evaluation.run_episode`'s :class:`~agents.evaluation.EpisodeRecord`
    mapped to :data:`RUN_FIELDS`: the run's identity (agent, track label, plant, delay, seed,
    laps, kind, track spec), the track length and reference lap time, and ``best_lap_ratio``.
    With ``out_dir``, the per-step trace goes to ``out_dir/traces/<run_id>.npz`` and the record
    names it in ``trace_file`` (relative to ``out_dir``). ``env_options`` go to ``gymnasium.make``
    besides the spec's (e.g. ``control_dt``, ``render_mode``). An agent that stopped before the
    episode ended (:func:`agents.evaluation.stop_reason`: an external controller that went away)
    keeps its partial record, with ``error`` saying why; an agent with ``close()`` is closed.
    """
    import gymnasium as gym

    import mpc_gym  # noqa: F401  (registers the environment)
    from agents.evaluation import run_episode, stop_reason
    from agents.registry import make_agent as default_make_agent

    factory = make_agent or default_make_agent
    t0 = time.perf_counter()
    env = agent = None
    known: dict[str, Any] = {}
    try:
        env = gym.make("mpc_gym/TrackFollow-v0", track=spec.track, plant=spec.plant, delay=spec.delay,
                       laps=spec.laps, **{"scenario": spec.scenario, **(env_options or {})})
        vehicle = env.unwrapped.task.vehicle
        vehicle_key = tuple((f.name, getattr(vehicle, f.name)) for f in fields(vehicle))
        ref, length = reference_time(spec.track, vehicle_key)
        known = {"reference_lap_time": ref, "track_length": length,
                 "racing_reference_lap_time": racing_reference_time(spec.track, vehicle_key)}
        agent = factory(spec.agent, env)
        record, trace = run_episode(agent, env, seed=spec.seed)
    except Exception as exc:  # noqa: BLE001 - a failed run is a result, not a crash
        tb = traceback.format_exc(limit=4)
        return failed_record(spec, f"{type(exc).__name__}: {exc}", traceback=tb,
                             wall_time=time.perf_counter() - t0, **known)
    finally:
        if callable(getattr(agent, "close", None)):
            agent.close()
        if env is not None:
            env.close()
    stopped = stop_reason(agent)
    rec: dict[str, Any] = {name: None for name in RUN_FIELDS}
    rec.update(record)
    best = record["best_lap_time"]
    rec.update(agent=spec.agent, track=spec.label, plant=spec.plant, delay=spec.delay, seed=spec.seed,
               laps=spec.laps, kind=spec.kind, track_spec=spec.track, track_length=length,
               reference_lap_time=ref, best_lap_ratio=(best / ref if best is not None else None),
               error=None if stopped is None else f"AgentStopped: {stopped}",
               racing_reference_lap_time=known["racing_reference_lap_time"], **scenario_fields(spec))
    if out_dir is not None:
        folder = Path(out_dir) / "traces"
        folder.mkdir(parents=True, exist_ok=True)
        name = f"{spec.run_id}.npz"
        partial = folder / f".{name}.part"  # renamed when complete: a killed worker leaves no half file
        with partial.open("wb") as fh:
            np.savez_compressed(fh, **{k: v.astype(np.float32) for k, v in trace.items()})
        os.replace(partial, folder / name)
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
            from .media import lap_gif

            path = lap_gif(Path(out_dir or "."), task.track, agent=task.agent, plant=task.plant,
                               delay=task.delay)
            return {"kind": "gif", "record": {"agent": task.agent, "track": task.track, "file": path.name,
                                              "error": None}}
        raise ValueError(f"unknown task kind {task.kind!r}")
    except Exception as exc:  # noqa: BLE001
        return {"kind": task.kind, "record": {"agent": task.agent, "error": f"{type(exc).__name__}: {exc}",
                                              "traceback": traceback.format_exc(limit=4)}}


Result = dict[str, Any]
"""What :func:`execute` returns: ``{"kind": task kind, "record": the task's record}``."""


def run_tasks(tasks: Iterable[Task], jobs: int, out_dir: str | Path | None = None, progress: bool = True,
              fn: Callable[[Task, str | None], Result] = execute,
              on_result: Callable[[Task, Result], None] | None = None, done: int = 0,
              desc: str = "benchmark", backend: Any = None) -> list[Result]:
    """Execute ``tasks`` with ``fn`` on ``jobs`` worker processes (in this process when ``jobs == 1``),
    or on ``backend`` (a :class:`~benchmarks.suite.backends.Backend`, e.g. Ray; ``jobs`` unused then).

    Returns the results in the order of ``tasks``; the longest tasks are started first.
    ``on_result(task, result)`` is called in this process as each task finishes (the run log);
    ``done`` tasks already finished earlier start the progress bar, labelled ``desc`` and counting
    tasks (runs, checks, GIFs alike). A task whose worker dies gets
    a failed record (:data:`WORKER_DIED`). An interrupt (KeyboardInterrupt, or any exception
    raised by a signal handler) stops every worker and is re-raised.
    """
    from tqdm.auto import tqdm

    items = list(tasks)
    order = sorted(range(len(items)), key=lambda i: -items[i].cost)
    results: list[Result | None] = [None] * len(items)
    out = str(out_dir) if out_dir is not None else None
    bar = tqdm(total=len(items) + done, initial=done, desc=desc, unit="task", disable=not progress,
               dynamic_ncols=True)

    def finish(i: int, result: Result) -> None:
        results[i] = result
        if on_result is not None:
            on_result(items[i], result)
        bar.update(1)

    from .backends import LocalBackend

    try:
        (backend or LocalBackend(jobs)).run(items, order, out, fn, finish)
    finally:
        bar.close()
    return [r if r is not None else _crashed(t, RuntimeError("not run")) for r, t in zip(results, items)]


def _worker_main(conn: Any, fn: Callable[[Task, str | None], Result], out: str | None) -> None:
    """A worker: receive ``(index, task)``; send ``("start", index)``, run it, send ``("done", index,
    result)``; until ``None`` or the parent is gone.

    Ctrl-C reaches every process of the terminal's group; the worker ignores it and leaves the
    decision to the parent, which terminates it.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):  # blocked by the parent from the fork on (see _sigint_blocked)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _quiet()
    try:
        while (message := conn.recv()) is not None:
            i, task = message
            conn.send(("start", i))
            try:
                result = fn(task, out)
            except Exception as exc:  # noqa: BLE001 - execute() never raises; a custom fn might
                result = _crashed(task, exc)
            try:
                conn.send(("done", i, result))
            except (TypeError, AttributeError, ValueError) as exc:  # pickling failed: an unsendable record
                conn.send(("done", i, _crashed(task, exc)))
    except (EOFError, OSError):  # the parent is gone
        return


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Hold SIGINT back in this thread (where the platform can) while a worker is started.

    The worker inherits the blocked signal and unblocks it once it ignores SIGINT, so a Ctrl-C
    while it boots does not print a traceback from it; here the signal arrives after the block.
    """
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _death(exitcode: int | None) -> RuntimeError:
    """The error of a task whose worker ended with ``exitcode`` (negative: killed by that signal)."""
    if exitcode is not None and exitcode < 0:
        try:
            how = f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"killed by signal {-exitcode}"
    else:
        how = f"exit code {exitcode}"
    return RuntimeError(f"worker process died ({how})")


@dataclass
class _Worker:
    """A worker process, its end of the pipe, the task it holds and whether it has started it."""

    proc: Any
    conn: Any
    task: int
    started: bool = False


def _run_workers(items: list[Task], order: list[int], jobs: int, out: str | None,
                 fn: Callable[[Task, str | None], Result], finish: Callable[[int, Result], None],
                 max_early_deaths: int = 3) -> None:
    """Run ``fn(task, out)`` for ``items`` (in ``order``) on at most ``jobs`` spawned workers.

    Each worker holds one task at a time and says when it starts it, so a dead worker's task is
    known: a started task is finished with a :data:`WORKER_DIED` record; a task whose worker died
    before starting it (while spawning) goes back to the queue, up to ``max_early_deaths`` times
    in a row. A new worker is started for the tasks left.
    """
    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    queue = deque(order)
    workers: list[_Worker] = []
    early_deaths = 0

    def give(w: _Worker) -> bool:
        """Hand ``w`` the next task (False when there is none or ``w`` is gone)."""
        if not queue:
            return False
        w.task, w.started = queue[0], False
        try:
            w.conn.send((w.task, items[w.task]))
        except OSError:
            return False
        queue.popleft()
        return True

    try:
        while queue or workers:
            while queue and len(workers) < jobs:
                here, there = ctx.Pipe()
                proc = ctx.Process(target=_worker_main, args=(there, fn, out), daemon=True,
                                   name="benchmark-worker")
                with _sigint_blocked():
                    proc.start()
                there.close()
                w = _Worker(proc, here, -1)
                if give(w):
                    workers.append(w)
                else:
                    _stop(proc, here)
            ready = set(wait([x for w in workers for x in (w.conn, w.proc.sentinel)]))
            for w in list(workers):
                idle = False
                while w.conn in ready and w.conn.poll():  # results first: a worker may send, then die
                    try:
                        message = w.conn.recv()
                    except Exception:  # noqa: BLE001 - EOF or a message cut off by the death
                        break
                    if message[0] == "start":
                        w.started, early_deaths = True, 0
                        continue
                    finish(message[1], message[2])
                    idle = w.proc.sentinel in ready or not give(w)
                    break
                if idle:
                    _quit(w)
                    workers.remove(w)
                elif w.proc.sentinel in ready:
                    w.proc.join()
                    w.conn.close()
                    workers.remove(w)
                    early_deaths += not w.started
                    if w.started or early_deaths > max_early_deaths:
                        finish(w.task, _crashed(items[w.task], _death(w.proc.exitcode), "WorkerDied"))
                    else:
                        queue.appendleft(w.task)
    finally:
        for w in workers:
            w.proc.terminate()
        for w in workers:
            _stop(w.proc, w.conn)


def _quit(w: _Worker) -> None:
    """Tell an idle worker to end, and wait for it."""
    try:
        w.conn.send(None)
    except OSError:
        pass
    _stop(w.proc, w.conn)


def _stop(proc: Any, conn: Any, grace: float = 5.0) -> None:
    """Wait up to ``grace`` s for a worker to end, then kill it; close its pipe."""
    proc.join(grace)
    if proc.is_alive():
        proc.kill()
        proc.join()
    conn.close()


def _crashed(task: Task, exc: BaseException, kind: str | None = None) -> dict[str, Any]:
    error = f"{kind or type(exc).__name__}: {exc}"
    if task.kind == "run" and task.run is not None:
        return {"kind": "run", "record": failed_record(task.run, error)}
    return {"kind": task.kind, "record": {"agent": task.agent, "error": error}}
