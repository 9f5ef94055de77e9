"""Train several PPO seeds at once: ``python -m agents.train_ppo ... --seeds 0,1,2 [--backend ray]``.

Each seed is one ordinary :func:`agents.train_ppo.main` run, with the same options plus
``--seed N``, into its own folder ``ROOT/seed<N>`` (``ROOT``: ``--out``, default
``runs/ppo-<task>-seeds-<time>``). With ``--backend local`` the seeds train in parallel worker
processes on this machine (one per core at most); with ``--backend ray`` each is a Ray task of
one CPU (``--ray-address auto|HOST:PORT``, else a local Ray with the cores), retried once when
its worker dies, and its folder comes back through Ray's object store, so the nodes need no
shared filesystem. When all have finished, the seed table (best evaluation score, when it was
reached, steps, wall time, speed) is printed and written to ``ROOT/seeds.md``; a seed that
failed has its error in the table and the command exits 1.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Sequence

import yaml

__all__ = ["parse_seeds", "seed_argv", "train_seeds", "seed_table", "main_seeds", "SEEDS_FILE"]

SEEDS_FILE = "seeds.md"
"""The seed table, written in the root folder."""

_OWN = ("--seeds", "--backend", "--ray-address", "--seed", "--out")
"""Options the fan-out sets per seed (removed from the command line it passes on)."""


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``; a ``ValueError`` for anything but distinct whole numbers >= 0."""
    try:
        seeds = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--seeds takes comma-separated whole numbers, e.g. 0,1,2; got {text!r}") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds needs distinct seeds >= 0, e.g. 0,1,2; got {text!r}")
    return seeds


def seed_argv(argv: Sequence[str], seed: int) -> list[str]:
    """The command line of one seed: ``argv`` without the fan-out's own options (:data:`_OWN`, as
    ``--opt value`` or ``--opt=value``), plus ``--seed seed``; the folder is added where it runs."""
    out: list[str] = []
    skip = False
    for token in argv:
        if skip:
            skip = False
            continue
        name = token.split("=", 1)[0]
        if name in _OWN:
            skip = "=" not in token
            continue
        out.append(token)
    return [*out, "--seed", str(seed)]


def _train_into(argv: list[str], folder: str) -> dict[str, Any]:
    """One seed: ``train_ppo.main(argv --out folder)``; returns its ``summary.yaml``."""
    from agents.train_ppo import main

    run_dir = main([*argv, "--out", str(folder)])
    return yaml.safe_load((Path(run_dir) / "summary.yaml").read_text())


def train_seeds(argv: Sequence[str], seeds: Sequence[int], root: str | Path, backend: str = "local",
                address: str | None = None, jobs: int | None = None,
                train: Callable[[list[str], str], dict[str, Any]] = _train_into) -> list[dict[str, Any]]:
    """Train ``seeds`` with the options ``argv`` into ``root/seed<N>``; one row per seed, in ``seeds``
    order: ``{"seed", "folder", "summary" (summary.yaml) or None, "error" or None}``.

    ``train(argv, folder)`` trains one seed (default: :func:`agents.train_ppo.main`); ``jobs`` caps
    the local processes (default: the cores). A seed folder that exists and is not empty is a
    ``ValueError`` (nothing is started), so no earlier run is overwritten.
    """
    root = Path(root)
    folders = {s: root / f"seed{s}" for s in seeds}
    taken = [str(f) for f in folders.values() if f.is_dir() and any(f.iterdir())]
    if taken:
        raise ValueError(f"seed folder(s) {', '.join(taken)} already hold a run; give another --out")
    rows = {s: {"seed": s, "folder": str(folders[s]), "summary": None, "error": None} for s in seeds}
    items = [(s, seed_argv(argv, s)) for s in seeds]
    root.mkdir(parents=True, exist_ok=True)
    if backend == "ray":
        from agents.cluster import in_scratch, ray_session, run_remote, unpack, worker_died

        def done(k: int, value: tuple[dict[str, Any], dict[str, bytes]]) -> None:
            summary, files = value
            unpack(files, folders[items[k][0]])
            rows[items[k][0]]["summary"] = summary

        def failed(k: int, exc: BaseException) -> None:
            cause = getattr(exc, "cause", None) or exc
            rows[items[k][0]]["error"] = (f"WorkerDied: worker process died ({type(exc).__name__} after 1 retry)"
                                          if worker_died(exc) else f"{type(cause).__name__}: {cause}")

        with ray_session(address):
            run_remote(functools.partial(in_scratch, train), [a for _, a in items], done, failed)
    elif backend == "local":
        workers = max(1, min(len(items), jobs or os.cpu_count() or 1))
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(train, a, str(folders[s])): s for s, a in items}
            for future in as_completed(futures):
                try:
                    rows[futures[future]]["summary"] = future.result()
                except Exception as exc:  # noqa: BLE001 - a failed seed is a row, not a crash
                    rows[futures[future]]["error"] = f"{type(exc).__name__}: {exc}"
    else:
        raise ValueError(f"unknown backend {backend!r}; choose local or ray")
    return [rows[s] for s in seeds]


def _fmt(value: Any, digits: int = 1) -> str:
    return "–" if value is None else (f"{value:.{digits}f}" if isinstance(value, float) else str(value))


def seed_table(rows: Sequence[dict[str, Any]]) -> str:
    """The seed table (Markdown): one row per seed, then the best score's mean ± sd over the seeds
    that finished (the score of :func:`agents.train_ppo.eval_score`: higher is better)."""
    lines = ["| seed | best score | at step | steps | wall time (s) | steps/s | folder |",
             "|---:|---:|---:|---:|---:|---:|:---|"]
    for r in rows:
        s = r["summary"] or {}
        where = r["folder"] if r["error"] is None else f"{r['folder']} · **failed**: `{r['error'][:200]}`"
        lines.append(f"| {r['seed']} | {_fmt(s.get('best_score'), 3)} | {_fmt(s.get('best_timesteps'))} | "
                     f"{_fmt(s.get('timesteps'))} | {_fmt(s.get('wall_time_s'))} | {_fmt(s.get('steps_per_s'))} | "
                     f"{where} |")
    scores = [float(r["summary"]["best_score"]) for r in rows if r["summary"] and r["summary"].get("best_score")
              is not None and math.isfinite(float(r["summary"]["best_score"]))]
    if scores:
        mean = sum(scores) / len(scores)
        sd = math.sqrt(sum((x - mean) ** 2 for x in scores) / (len(scores) - 1)) if len(scores) > 1 else 0.0
        lines += ["", f"Best score over {len(scores)} of {len(rows)} seeds: {mean:.3f} ± {sd:.3f} (sd), "
                      f"range {min(scores):.3f} .. {max(scores):.3f}."]
    return "\n".join(lines)


def main_seeds(args: argparse.Namespace, argv: Sequence[str]) -> Path:
    """``train_ppo --seeds``: check the options, train every seed, print and save the table; exit 1
    when a seed failed. ``args`` is train_ppo's parsed command line, ``argv`` the one typed."""
    seeds = parse_seeds(args.seeds)
    if args.seed is not None:
        raise ValueError("--seeds and --seed exclude each other: list every seed in --seeds")
    if args.resume:
        raise ValueError("--resume continues one run; leave out --seeds")
    if args.ray_address is not None and args.backend != "ray":
        raise ValueError("--ray-address needs --backend ray")
    root = Path(args.out or f"runs/ppo-{args.task}-seeds-{time.strftime('%Y%m%d-%H%M%S')}")
    if args.backend == "ray":
        from agents.cluster import import_ray

        import_ray()  # says how to install it, before any folder is made
    t0 = time.perf_counter()
    rows = train_seeds(argv, seeds, root, backend=args.backend, address=args.ray_address)
    table = seed_table(rows)
    (root / SEEDS_FILE).write_text(f"# PPO seeds\n\n`python -m agents.train_ppo {' '.join(argv)}`, "
                                   f"{args.backend} backend, {time.perf_counter() - t0:.0f} s\n\n{table}\n")
    print(table)
    print(f"seed table: {root / SEEDS_FILE}")
    failed = [r["seed"] for r in rows if r["error"]]
    if failed:
        raise SystemExit(f"{len(failed)} of {len(rows)} seeds failed ({', '.join(map(str, failed))}): see the table")
    return root
