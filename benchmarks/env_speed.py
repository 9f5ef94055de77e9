"""Steps per second of the environment and of the batched simulation, before and after, in one run.

    python benchmarks/env_speed.py [--seconds 2] [--repeats 7] [--before c4f8ce1 | --before none]

Prints, for the batched simulation (dynamic plant, random starts, cars reset as their episodes
end, as in training): 256 cars on one track, 256 cars over a pool of 16 tracks, and 1024 cars
over every shipped track (27, the shape of the PPO task ``scratch``), each with this checkout's
code ("now") and with the code of the commit ``--before`` (its ``mpc_gym`` loaded from git under
another name, default the commit before the compiled kernel and the stacked track tables).
The variants are timed in turns (round robin, ``--repeats`` windows of ``--seconds`` each) and
every figure is the median of its windows, so background load hits all of them alike; the
ratios are the figures to quote. Then the single env (through gymnasium.make, both plants) and
highway-env's racetrack-v0 (Kinematics observation, no other vehicles) as the reference.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import io
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import types
import warnings
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

import mpc_gym
from mpc_gym import vector

BEFORE = "c4f8ce1"
"""The last commit whose batched simulation looped over physics substeps and track groups in NumPy."""
TARGET_ONE_TRACK = 500_000
"""Env-steps/s the batched simulation must reach at 256 dynamic cars on one track (issue 15)."""
TARGET_POOL_SHARE = 0.8
"""A 16-track pool must run at least this share of the one-track rate (issue 15)."""


def load_before(rev: str) -> types.ModuleType | None:
    """`mpc_gym.vector` as of commit ``rev``, imported as ``mpc_gym_before.vector`` (None if git cannot give it).

    The package's ``__init__`` is not run (it would register the Gymnasium ids a second time); its
    modules import each other relatively, so the old code runs against itself.
    """
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(["git", "-C", str(root), "archive", rev, "mpc_gym"], capture_output=True)
    if proc.returncode != 0:
        print(f"(no 'before' figures: git archive {rev} failed: {proc.stderr.decode().strip()[:200]})")
        return None
    tmp = Path(tempfile.mkdtemp(prefix="env_speed-"))
    atexit.register(shutil.rmtree, tmp, True)
    with tarfile.open(fileobj=io.BytesIO(proc.stdout)) as tar:
        tar.extractall(tmp, filter="data")
    name = "mpc_gym_before"
    pkg = types.ModuleType(name)
    pkg.__path__ = [str(tmp / "mpc_gym")]
    sys.modules[name] = pkg
    return importlib.import_module(f"{name}.vector")


def batched_chunk(module: types.ModuleType, num_envs: int, tracks: Any, steps: int = 10) -> Callable[[], None]:
    """``steps`` steps of a `BatchedTrackSim` of ``module`` (random starts; ended cars reset), as a callable."""
    sim = module.BatchedTrackSim(num_envs, tracks, plant="dynamic", seed=0, resample_tracks=not isinstance(tracks, str))
    sim.reset()
    rng = np.random.default_rng(0)
    actions = np.column_stack([rng.uniform(-0.05, 0.05, num_envs), rng.uniform(0.2, 0.4, num_envs)])

    def chunk() -> None:
        for _ in range(steps):
            _, _, term, trunc, _ = sim.step(actions)
            done = term | trunc
            if done.any():
                sim.reset(done)

    return chunk


def round_robin(chunks: dict[str, tuple[Callable[[], None], int]], seconds: float,
                repeats: int) -> dict[str, tuple[float, float]]:
    """Median steps/s of each ``name: (chunk, steps per chunk)``, timed in turns over ``repeats`` windows:
    (per wall-clock second, per second of this process's CPU time).

    On a loaded machine the wall-clock rate is the share of a core the process got; the CPU-time
    rate is close to what an idle core gives (less the cache and memory bandwidth others take).
    """
    wall: dict[str, list[float]] = {name: [] for name in chunks}
    cpu: dict[str, list[float]] = {name: [] for name in chunks}
    for chunk, _ in chunks.values():
        chunk()  # warm-up (compiles nothing new: kernels are built at construction)
    for _ in range(repeats):
        for name, (chunk, steps) in chunks.items():
            t0, c0 = time.perf_counter(), time.process_time()
            n = 0
            while time.perf_counter() - t0 < seconds:
                chunk()
                n += steps
            wall[name].append(n / (time.perf_counter() - t0))
            cpu[name].append(n / max(time.process_time() - c0, 1e-9))
    return {name: (statistics.median(wall[name]), statistics.median(cpu[name])) for name in chunks}


def single_env_chunk(plant: str) -> Callable[[], None]:
    env = gym.make("mpc_gym/TrackFollow-v0", track="lakeside", plant=plant)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = np.column_stack([rng.uniform(-0.05, 0.05, 1000), rng.uniform(0.2, 0.4, 1000)]).astype(np.float32)
    i = 0

    def chunk() -> None:
        nonlocal i
        for _ in range(100):
            _, _, term, trunc, _ = env.step(actions[i % 1000])
            i += 1
            if term or trunc:
                env.reset()

    return chunk


def highway_chunk() -> Callable[[], None]:
    import highway_env  # noqa: F401

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("racetrack-v0", config={"observation": {"type": "Kinematics"}, "other_vehicles": 0})
        env.reset(seed=0)

    def chunk() -> None:
        for _ in range(10):
            _, _, term, trunc, _ = env.step(np.array([0.0], dtype=np.float32))
            if term or trunc:
                env.reset()

    return chunk


def batched_figures(seconds: float, repeats: int, before: str | None) -> dict[str, tuple[float, float]]:
    """Median env-steps/s (wall clock, CPU time) of the batched workloads, now and (when ``before``) at that commit."""
    names = mpc_gym.list_tracks()
    workloads = {"256 cars, 1 track": (256, "lakeside"), "256 cars, 16 tracks": (256, names[:16]),
                 f"1024 cars, {len(names)} tracks": (1024, names)}
    modules = {"now": vector}
    old = load_before(before) if before else None
    if old is not None:
        modules["before"] = old
    chunks = {}
    for work, (cars, tracks) in workloads.items():
        for label, module in modules.items():
            chunks[f"{work} [{label}]"] = (batched_chunk(module, cars, tracks), 10 * cars)
    return round_robin(chunks, seconds, repeats)


def main(argv: list[str] | None = None) -> dict[str, tuple[float, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="seconds per timed window")
    parser.add_argument("--repeats", type=int, default=7, help="timed windows per figure (the median is shown)")
    parser.add_argument("--before", default=BEFORE, help="commit to compare with ('none': skip), default %(default)s")
    parser.add_argument("--no-single", action="store_true", help="skip the single env and highway-env rows")
    args = parser.parse_args(argv)
    before = None if args.before.lower() == "none" else args.before
    sim = vector.BatchedTrackSim(1, "lakeside")
    fused = "one compiled call per step" if getattr(sim, "_step_kernel", None) is not None else "kernels one by one"
    print(f"physics kernel: {sim.physics.mode} ({fused}); {args.repeats} windows of {args.seconds:g} s per figure, "
          "in turns")
    rates = batched_figures(args.seconds, args.repeats, before)
    for clock, col in (("wall clock", 0), ("CPU time", 1)):
        print(f"\n{'batched, dynamic (per ' + clock + ')':36s} {'now':>11s} {'before':>11s} {'now/before':>11s}")
        works = [k[:-len(" [now]")] for k in rates if k.endswith(" [now]")]
        for work in works:
            now, old = rates[f"{work} [now]"][col], rates.get(f"{work} [before]", (None, None))[col]
            tail = f"{old:11,.0f} {now / old:10.2f}x" if old else f"{'-':>11s} {'-':>11s}"
            print(f"{work:36s} {now:11,.0f} {tail}")
        one, pool = rates["256 cars, 1 track [now]"][col], rates["256 cars, 16 tracks [now]"][col]
        print(f"  256 cars, 1 track: {one:,.0f} env-steps/s (target {TARGET_ONE_TRACK:,}: "
              f"{'met' if one >= TARGET_ONE_TRACK else 'not met'}); 16-track pool / one track: {pool / one:.2f} "
              f"(target {TARGET_POOL_SHARE:.2f}: {'met' if pool >= TARGET_POOL_SHARE * one else 'not met'})", end="")
        if "256 cars, 1 track [before]" in rates:
            print(f", before {rates['256 cars, 16 tracks [before]'][col] / rates['256 cars, 1 track [before]'][col]:.2f}")
        else:
            print()
    if not args.no_single:
        single = round_robin({"single env, kinematic": (single_env_chunk("kinematic"), 100),
                              "single env, dynamic": (single_env_chunk("dynamic"), 100),
                              "highway-env racetrack-v0": (highway_chunk(), 10)}, args.seconds, max(3, args.repeats // 2))
        reference = single["highway-env racetrack-v0"][1]
        print(f"\n{'one environment':32s} {'steps/s (wall)':>15s} {'(CPU time)':>11s} {'x highway-env':>14s}")
        for name, (wall, cpu) in single.items():
            print(f"{name:32s} {wall:15,.0f} {cpu:11,.0f} {cpu / reference:14.0f}")
        rates.update(single)
    return rates


if __name__ == "__main__":
    main()
