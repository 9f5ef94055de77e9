"""Run functions as Ray tasks, one CPU each, collecting results as they finish (the optional extra).

The one place the project talks to Ray: the benchmark's Ray backend
(:mod:`benchmarks.suite.backends`) and multi-seed PPO training (:mod:`agents.train_seeds`)
both go through :func:`ray_session` and :func:`run_remote`.

- :func:`ray_session` connects to a cluster (``address="auto"`` or ``"HOST:PORT"``) or, without an
  address, starts a local Ray with this machine's cores; it shuts down only the Ray it started.
- :func:`run_remote` submits ``fn(item)`` per item as a task (``num_cpus`` CPUs, retried
  ``max_retries`` times by Ray when its worker process or node dies) and reports each one as it
  finishes: the value, or the exception that ended it after the retries.
- :func:`in_scratch` runs a function with a fresh folder on the worker and returns the files it
  wrote with its value, and :func:`unpack` writes them on the driver: results come back through
  Ray's object store, so the nodes need no shared filesystem.

Ray is optional: ``pip install -e ".[cluster]"``; without it :func:`import_ray` says so.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Any, Callable, Iterator, Sequence

__all__ = ["CLUSTER_EXTRA", "RayMissing", "import_ray", "ray_session", "run_remote", "in_scratch", "unpack",
           "worker_died"]

CLUSTER_EXTRA = 'pip install -e ".[cluster]"'
"""How to install Ray for this project (the ``cluster`` extra pins the version it is tested with)."""


class RayMissing(ValueError):
    """``--backend ray`` was asked for but Ray is not installed."""


def import_ray() -> Any:
    """The ``ray`` module, or :class:`RayMissing` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RayMissing(f"--backend ray needs Ray, which is not installed: {CLUSTER_EXTRA}") from None
    return ray


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray, connected for the duration of the block; yields the ``ray`` module.

    ``address``: ``"auto"`` (the cluster ``ray start`` left on this machine) or ``"HOST:PORT"`` of a
    head node. Without it a local Ray is started with ``num_cpus`` CPUs (default: the cores). If this
    process is already connected (a test's ``ray.init``), that connection is used and left open.
    The dashboard is not started and worker output is not echoed here (it would break the progress
    bar; it stays in Ray's own logs, ``/tmp/ray/session_latest/logs``).
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    if address is not None and num_cpus is not None:
        raise ValueError("a cluster's CPUs are its own: give num_cpus only for a local Ray (no address)")
    try:
        if address is None:
            # A local Ray serves only this machine: on loopback.
            ray.init(num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                     _node_ip_address="127.0.0.1")
        else:
            ray.init(address=address, log_to_driver=False)
    except Exception as exc:  # noqa: BLE001 - Ray raises bare Exceptions and ConnectionErrors here
        where = f"connect to the Ray cluster at {address}" if address else "start a local Ray"
        raise RuntimeError(f"could not {where}: {exc} (Ray's logs: /tmp/ray/session_latest/logs)") from exc
    try:
        yield ray
    finally:
        ray.shutdown()


def worker_died(exc: BaseException) -> bool:
    """True when ``exc`` (from ``ray.get``) says the task's worker process or node died, not the task's
    own code raised."""
    import ray

    return isinstance(exc, ray.exceptions.RayError) and not isinstance(exc, ray.exceptions.RayTaskError)


def run_remote(fn: Callable[[Any], Any], items: Sequence[Any], on_done: Callable[[int, Any], None],
               on_failed: Callable[[int, BaseException], None], num_cpus: float = 1,
               max_retries: int = 1) -> None:
    """Run ``fn(item)`` for every item as a Ray task; call ``on_done(i, value)`` or
    ``on_failed(i, exception)`` here, as each one finishes, in the order they finish.

    Needs a connected Ray (:func:`ray_session`). Ray retries a task up to ``max_retries`` times when
    its worker dies (a crash in compiled code, the OOM killer, a lost node), never when the function
    raises; the exception ``on_failed`` gets is then Ray's (see :func:`worker_died`) or the
    function's own (``RayTaskError``, its ``cause`` the original). On any exception here (Ctrl-C)
    the tasks still pending are cancelled, their workers killed, and the exception let through.
    """
    import ray

    remote = ray.remote(num_cpus=num_cpus, max_retries=max_retries, retry_exceptions=False)(_apply)
    index = {remote.remote(fn, item): i for i, item in enumerate(items)}
    pending = list(index)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                try:
                    value = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    on_failed(index[ref], exc)
                else:
                    on_done(index[ref], value)
    finally:
        for ref in pending:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - finished meanwhile, or Ray already gone
                pass


def _apply(fn: Callable[[Any], Any], item: Any) -> Any:
    """The Ray task: ``fn(item)`` on a worker (one remote function serves every ``fn``)."""
    return fn(item)


def in_scratch(fn: Callable[..., Any], *args: Any) -> tuple[Any, dict[str, bytes]]:
    """``fn(*args, folder)`` with a fresh temporary ``folder`` (deleted after); returns its value and
    the files it wrote there, ``{relative posix path: bytes}``. Runs on the worker."""
    with tempfile.TemporaryDirectory(prefix="mpc-gym-task-") as tmp:
        value = fn(*args, tmp)
        root = Path(tmp)
        files = {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
    return value, files


def unpack(files: dict[str, bytes], dest: str | Path) -> None:
    """Write the files :func:`in_scratch` returned under ``dest``, each atomically (a partial file,
    then a rename); a path that would leave ``dest`` is a ``ValueError``."""
    dest = Path(dest)
    for name, data in files.items():
        rel = PurePosixPath(name)
        if rel.is_absolute() or ".." in rel.parts:
            raise ValueError(f"refusing to write {name!r} outside {dest}")
        target = dest.joinpath(*rel.parts)
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(f".{target.name}.part")
        partial.write_bytes(data)
        os.replace(partial, target)
