"""End-to-end PPO training throughput and where the time goes, and SB3's DummyVecEnv for scale.

    python benchmarks/ppo_throughput.py                          # task scratch, ~2 min
    python benchmarks/ppo_throughput.py --task dynamic --steps 2e6 --n-envs 256 512

Each row times ``PPO.learn`` (rollouts + updates, one torch thread) with the hyperparameters of
``agents/configs/ppo.yaml`` (``--task``, default ``scratch``) on its training track pool, after
one warm-up update. The breakdown is measured apart, per env step: "sim" steps the same VecEnv
(simulation, policy features, VecNormalize) with random actions, "forward" is the policy's
action and value pass on a batch of ``n_envs`` observations, "update" one call of PPO's
``train()`` (all epochs over one rollout) divided by the rollout's samples.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any, Sequence

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from agents.train_ppo import load_config, make_model, make_training_env


def _config(task: str, vec_env: str, n_envs: int, n_steps: int | None, sets: Sequence[str] = ()) -> dict[str, Any]:
    cfg = load_config(task=task, sets=sets)
    cfg["run"]["delay_choices"] = cfg["run"]["delay_choices"] if vec_env == "batched" else None
    cfg["run"]["vec_env"] = vec_env
    cfg["run"]["n_envs"] = n_envs
    if n_steps is not None:
        cfg["ppo"]["n_steps"] = n_steps
    samples = n_envs * cfg["ppo"]["n_steps"]
    cfg["ppo"]["batch_size"] = min(cfg["ppo"]["batch_size"], samples)
    return cfg


def measure(task: str, vec_env: str, n_envs: int, steps: float, n_steps: int | None = None,
            sets: Sequence[str] = ()) -> dict[str, Any]:
    """PPO env-steps/s (learn) and the per-step cost of simulation, policy forward and update
    (``sets``: overrides as `agents.train_ppo`'s ``--set``)."""
    import torch

    torch.set_num_threads(1)
    cfg = _config(task, vec_env, n_envs, n_steps, sets)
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
    obs = torch.as_tensor(venv.normalize_obs(venv.get_original_obs()), dtype=torch.float32)
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(20):
            model.policy(obs)
    forward = (time.perf_counter() - t0) / 20 / n_envs
    t0 = time.perf_counter()
    model.train()  # one update on the last rollout (all epochs)
    update = (time.perf_counter() - t0) / per_update
    venv.close()
    return {"vec_env": vec_env, "n_envs": n_envs, "n_steps": cfg["ppo"]["n_steps"],
            "batch_size": cfg["ppo"]["batch_size"], "n_epochs": cfg["ppo"]["n_epochs"],
            "steps": updates * per_update, "wall_s": wall, "ppo_rate": updates * per_update / wall,
            "env_rate": env_rate, "sim_us": 1e6 / env_rate, "forward_us": 1e6 * forward, "update_us": 1e6 * update}


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="scratch", help="entry of agents/configs/ppo.yaml (default %(default)s)")
    p.add_argument("--steps", type=float, default=1e6, help="timed env steps for the batched VecEnv")
    p.add_argument("--dummy-steps", type=float, default=1.2e5, help="timed env steps for the DummyVecEnv")
    p.add_argument("--n-envs", type=int, nargs="+", default=None, help="batched VecEnv sizes (default: the task's)")
    p.add_argument("--no-dummy", action="store_true", help="skip the DummyVecEnv baseline")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override as in train_ppo, e.g. --set run.edge_features=true (repeatable)")
    args = p.parse_args(argv)
    sizes = args.n_envs or [int(load_config(task=args.task)["run"]["n_envs"])]
    rows = [measure(args.task, "batched", n, args.steps, sets=args.set) for n in sizes]
    if not args.no_dummy:
        rows.append(measure(args.task, "dummy", 8, args.dummy_steps, n_steps=512))
    print(f"task {args.task} {' '.join('--set ' + s for s in args.set)}; per env step, us: sim = simulation + features + VecNormalize, forward = policy, "
          "update = PPO train() / samples")
    print("| VecEnv | envs | n_steps | batch | epochs | timed steps | PPO env-steps/s | sim us | forward us | "
          "update us | sim + forward + update us | env only steps/s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        name = "batched (BatchedSB3VecEnv)" if r["vec_env"] == "batched" else "SB3 DummyVecEnv"
        parts = r["sim_us"] + r["forward_us"] + r["update_us"]
        print(f"| {name} | {r['n_envs']} | {r['n_steps']} | {r['batch_size']} | {r['n_epochs']} | {r['steps']:,} | "
              f"{r['ppo_rate']:,.0f} | {r['sim_us']:.1f} | {r['forward_us']:.1f} | {r['update_us']:.1f} | "
              f"{parts:.1f} | {r['env_rate']:,.0f} |")
    return rows


if __name__ == "__main__":
    main()
