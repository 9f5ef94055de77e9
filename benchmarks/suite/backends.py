"""Where the benchmark's tasks run: this machine's worker processes, or a Ray cluster.

A backend's :meth:`run` is what :func:`benchmarks.suite.runner.run_tasks` hands the tasks to:
``run(items, order, out, fn, finish)`` runs ``fn(task, out)`` for each task (``order``: the
longest first) and calls ``finish(index, result)`` in this process as each one finishes, so the
run log is written as runs finish whatever the backend (and ``--resume`` finishes a suite on
another backend than the one it started on).

- :class:`LocalBackend`: ``jobs`` spawned worker processes (:mod:`benchmarks.suite.runner`).
- :class:`RayBackend`: one Ray task per benchmark task (one CPU each), retried once by Ray when its
  worker dies, then recorded as failed (:data:`~benchmarks.suite.runner.WORKER_DIED`) against that
  run. A task writes its files (traces, the GIF) to a scratch folder on its worker; they come back
  with its record and are written to ``out`` here, so results land on the driver's disk whether or
  not the nodes share a filesystem.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable, Protocol

from agents.cluster import import_ray, in_scratch, ray_session, run_remote, unpack, worker_died

from .runner import Result, Task, _crashed, _run_workers
from .spec import SuiteError

__all__ = ["Backend", "LocalBackend", "RayBackend", "make_backend", "BACKENDS"]

BACKENDS = ("local", "ray")
"""Names of the backends (``--backend``)."""


class Backend(Protocol):
    """Runs tasks and reports each one as it finishes (see the module docstring)."""

    def run(self, items: list[Task], order: list[int], out: str | None, fn: Callable[[Task, str | None], Result],
            finish: Callable[[int, Result], None]) -> None: ...

    def describe(self) -> str: ...


@dataclass(frozen=True)
class LocalBackend:
    """``jobs`` worker processes on this machine (in this process when ``jobs == 1``)."""

    jobs: int = 1

    def run(self, items: list[Task], order: list[int], out: str | None, fn: Callable[[Task, str | None], Result],
            finish: Callable[[int, Result], None]) -> None:
        """Run the tasks; see :class:`Backend`."""
        if self.jobs <= 1:
            for i in order:
                finish(i, fn(items[i], out))
        else:
            _run_workers(items, order, self.jobs, out, fn, finish)

    def describe(self) -> str:
        return f"local, {self.jobs} process{'es' if self.jobs != 1 else ''}"


@dataclass(frozen=True)
class RayBackend:
    """Ray tasks: on the cluster at ``address`` ("auto" or "HOST:PORT"), else on a local Ray started
    with ``num_cpus`` CPUs (default: the cores) and shut down after; ``max_retries`` re-runs after a
    worker death."""

    address: str | None = None
    num_cpus: int | None = None
    max_retries: int = 1

    def __post_init__(self) -> None:
        import_ray()  # fail at the option, before any run
        if self.address is not None and self.num_cpus is not None:
            raise SuiteError("with --ray-address the cluster's CPUs set the parallelism; leave out --jobs")

    def run(self, items: list[Task], order: list[int], out: str | None, fn: Callable[[Task, str | None], Result],
            finish: Callable[[int, Result], None]) -> None:
        """Run the tasks as Ray tasks; see :class:`Backend`."""

        def done(k: int, value: tuple[Result, dict[str, bytes]]) -> None:
            result, files = value
            if out is not None:
                unpack(files, out)  # before the run log names a trace
            finish(order[k], result)

        def failed(k: int, exc: BaseException) -> None:
            task = items[order[k]]
            if worker_died(exc):
                why = RuntimeError(f"worker process died ({type(exc).__name__} after {self.max_retries} "
                                   f"retr{'y' if self.max_retries == 1 else 'ies'})")
                finish(order[k], _crashed(task, why, "WorkerDied"))
            else:  # the task function raised (execute() never does; a custom fn might)
                finish(order[k], _crashed(task, getattr(exc, "cause", None) or exc))

        with ray_session(self.address, self.num_cpus):
            run_remote(functools.partial(in_scratch, fn), [items[i] for i in order], done, failed,
                       num_cpus=1, max_retries=self.max_retries)

    def describe(self) -> str:
        where = self.address or f"local Ray, {self.num_cpus or 'all'} CPUs"
        return f"ray ({where})"


def make_backend(name: str, jobs: int, address: str | None = None, jobs_given: bool = False) -> Backend:
    """The backend ``--backend name`` asks for (a :class:`SuiteError` for a bad combination).

    ``jobs``: the local processes, or the CPUs of a local Ray when ``jobs_given`` (``--jobs``);
    ``address`` only with Ray.
    """
    if name not in BACKENDS:
        raise SuiteError(f"unknown backend {name!r}; choose from {', '.join(BACKENDS)}")
    if name == "local":
        if address is not None:
            raise SuiteError("--ray-address needs --backend ray")
        return LocalBackend(jobs)
    try:
        return RayBackend(address, jobs if jobs_given else None)
    except SuiteError:
        raise
    except ValueError as exc:  # RayMissing
        raise SuiteError(str(exc)) from None

