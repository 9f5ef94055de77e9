"""End-to-end PPO training throughput: the batched VecEnv against SB3's DummyVecEnv of 8 envs.

    python benchmarks/ppo_throughput.py                 # both, ~1 min
    python benchmarks/ppo_throughput.py --steps 2e6 --n-envs 256 512

Each row times ``PPO.learn`` (rollouts + updates, one torch thread) with the hyperparameters of
``agents/configs/ppo.yaml`` (task ``dynamic``) on the training track pool, after one warm-up
update; "env only" steps the same VecEnv (VecNormalize included) with random actions.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from agents.train_ppo import load_config, make_model, make_training_env


def _config(vec_env: str, n_envs: int, n_steps: int | None) -> dict[str, Any]:
    cfg = load_config(task="dynamic")
    cfg["run"]["vec_env"] = vec_env
    cfg["run"]["n_envs"] = n_envs
    if n_steps is not None:
        cfg["ppo"]["n_steps"] = n_steps
    samples = n_envs * cfg["ppo"]["n_steps"]
    cfg["ppo"]["batch_size"] = min(cfg["ppo"]["batch_size"], samples)
    return cfg


def measure(vec_env: str, n_envs: int, steps: float, n_steps: int | None = None) -> dict[str, Any]:
    """PPO env-steps/s (learn) and env-only steps/s for one VecEnv setup."""
    import torch

    torch.set_num_threads(1)
    cfg = _config(vec_env, n_envs, n_steps)
    venv = make_training_env(cfg)
    venv.reset()
    rng = np.random.default_rng(0)
    k = max(50, int(20_000 / n_envs))
    t0 = time.perf_counter()
    for _ in range(k):
        venv.step(rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32))
    env_rate = k * n_envs / (time.perf_counter() - t0)
    model = make_model(cfg, venv)
    per_update = n_envs * cfg["ppo"]["n_steps"]
    model.learn(per_update)  # warm-up: first rollout and update
    updates = max(1, round(float(steps) / per_update))
    t0 = time.perf_counter()
    model.learn(updates * per_update, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    venv.close()
    return {"vec_env": vec_env, "n_envs": n_envs, "n_steps": cfg["ppo"]["n_steps"],
            "batch_size": cfg["ppo"]["batch_size"], "n_epochs": cfg["ppo"]["n_epochs"],
            "steps": updates * per_update, "wall_s": wall, "ppo_rate": updates * per_update / wall,
            "env_rate": env_rate}


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=float, default=1e6, help="timed env steps for the batched VecEnv")
    p.add_argument("--dummy-steps", type=float, default=1.2e5, help="timed env steps for the DummyVecEnv")
    p.add_argument("--n-envs", type=int, nargs="+", default=[256], help="batched VecEnv sizes")
    p.add_argument("--no-dummy", action="store_true", help="skip the DummyVecEnv baseline")
    args = p.parse_args(argv)
    rows = [measure("batched", n, args.steps) for n in args.n_envs]
    if not args.no_dummy:
        rows.append(measure("dummy", 8, args.dummy_steps, n_steps=512))
    print("| VecEnv | envs | n_steps | batch | epochs | timed steps | PPO env-steps/s | env only steps/s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        name = "batched (BatchedSB3VecEnv)" if r["vec_env"] == "batched" else "SB3 DummyVecEnv"
        print(f"| {name} | {r['n_envs']} | {r['n_steps']} | {r['batch_size']} | {r['n_epochs']} | {r['steps']:,} | "
              f"{r['ppo_rate']:,.0f} | {r['env_rate']:,.0f} |")
    return rows


if __name__ == "__main__":
    main()
