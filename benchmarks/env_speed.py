"""Steps per second of the environment, side by side in one run.

    python benchmarks/env_speed.py [--seconds 3]

Prints, for the single env (through gymnasium.make, kinematic and dynamic plants), the batched
simulation at 256 envs (env-steps/s), and highway-env's racetrack-v0 (Kinematics observation,
no other vehicles) as the reference. Each figure is the median of several timed repeats.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import gymnasium as gym
import numpy as np

import mpc_gym  # noqa: F401
from mpc_gym.vector import BatchedTrackSim


def _rate(run_chunk, steps_per_chunk: int, seconds: float, repeats: int = 5) -> float:
    """Median steps/s over ``repeats`` timed windows of about ``seconds / repeats`` each."""
    run_chunk()  # warm-up
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = 0
        while time.perf_counter() - t0 < seconds / repeats:
            run_chunk()
            n += steps_per_chunk
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def single_env_rate(plant: str, seconds: float) -> float:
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

    return _rate(chunk, 100, seconds)


def batched_rate(plant: str, num_envs: int, seconds: float) -> float:
    sim = BatchedTrackSim(num_envs, "lakeside", plant=plant, seed=0)
    sim.reset()
    rng = np.random.default_rng(0)
    actions = np.column_stack([rng.uniform(-0.05, 0.05, num_envs), rng.uniform(0.2, 0.4, num_envs)])

    def chunk() -> None:
        for _ in range(10):
            _, _, term, trunc, _ = sim.step(actions)
            done = term | trunc
            if done.any():
                sim.reset(done)

    return _rate(chunk, 10 * num_envs, seconds)


def highway_racetrack_rate(seconds: float) -> float:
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

    return _rate(chunk, 10, seconds)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per figure")
    parser.add_argument("--num-envs", type=int, default=256)
    args = parser.parse_args(argv)
    rows = [
        ("single env, kinematic", single_env_rate("kinematic", args.seconds), 20_000),
        ("single env, dynamic", single_env_rate("dynamic", args.seconds), 10_000),
        (f"batched {args.num_envs} envs, kinematic", batched_rate("kinematic", args.num_envs, args.seconds), None),
        (f"batched {args.num_envs} envs, dynamic", batched_rate("dynamic", args.num_envs, args.seconds), 500_000),
        (f"batched {4 * args.num_envs} envs, dynamic", batched_rate("dynamic", 4 * args.num_envs, args.seconds), None),
        ("highway-env racetrack-v0", highway_racetrack_rate(args.seconds), None),
    ]
    reference = rows[-1][1]
    print(f"{'what':34s} {'steps/s':>12s} {'target':>10s} {'x highway-env':>14s}")
    for name, rate, target in rows:
        tgt = f"{target:,}" if target else "-"
        print(f"{name:34s} {rate:12,.0f} {tgt:>10s} {rate / reference:14.0f}")


if __name__ == "__main__":
    main()
