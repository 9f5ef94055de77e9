"""Where a policy chooses to drive in a steady corner, and how hard it holds that place.

    python benchmarks/ppo_bias.py --policies agents/policies/ppo agents/policies/ppo_robust
    python benchmarks/ppo_bias.py --policies runs/W1-s0 --allow-pickle --tracks circle oval

For each policy and track (dynamic plant, 0.1 s delay by default) the policy drives two laps
from the start line, deterministically. Printed per track: the mean signed cross-track error
over the last two thirds of the drive (m, positive left; on the circle and the oval every corner
turns left, so positive is the inside), the mean |cte|, and the mean speed. Then, at the end of
the drive, the car is moved sideways by ``+-shift`` m in the observation only (its pose, nothing
else) and the change of the steering command is printed, per metre: the policy's gain on its
lateral place. A large gain at a non-zero steady offset says the policy holds that offset on
purpose (it is where it wants to be), not for want of a correction.
"""

from __future__ import annotations

import argparse
from typing import Sequence

import gymnasium as gym
import numpy as np

import mpc_gym  # noqa: F401  (registers the env)
from agents.evaluation import run_episode
from agents.ppo import PPOAgent


def shifted(obs: dict[str, np.ndarray], shift: float) -> dict[str, np.ndarray]:
    """The observation of the car moved ``shift`` m to its left (its pose only), m."""
    out = dict(obs)
    x, y, psi = (float(v) for v in obs["pose"])
    out["pose"] = np.array([x - shift * np.sin(psi), y + shift * np.cos(psi), psi], dtype=obs["pose"].dtype)
    return out


def probe(policy: str, track: str, delay: float, shift: float, allow_pickle: bool) -> dict[str, float]:
    """Steady signed and absolute cte (m), speed (m/s), laps, and the steering gain (1/m) on ``track``."""
    env = gym.make("mpc_gym/TrackFollow-v0", track=track, delay=delay, plant="dynamic", laps=2)
    def load() -> PPOAgent:
        return PPOAgent.load(policy, env=env, allow_pickle=allow_pickle)

    agent = load()
    last: dict[str, object] = {}

    def keep(env, agent, obs, info) -> None:
        last["obs"] = obs

    record, trace = run_episode(agent, env, seed=0, on_step=keep)
    tail = slice(len(trace["cte"]) // 3, None)
    cte = trace["cte"][tail]
    gains = []
    if "obs" in last:
        obs = last["obs"]
        for sign in (1.0, -1.0):
            agent_copy = load()  # fresh command history: both probes see the same past
            agent_copy.reset()
            base, _ = agent_copy.predict(obs, deterministic=True)
            agent_copy.reset()
            moved, _ = agent_copy.predict(shifted(obs, sign * shift), deterministic=True)
            gains.append(float(moved[0] - base[0]) / (sign * shift))
    env.close()
    return {"laps": record["laps_completed"], "signed": float(np.mean(cte)), "abs": float(np.mean(np.abs(cte))),
            "speed": float(np.mean(trace["speed"][tail])),
            "gain_left": gains[0] if gains else float("nan"), "gain_right": gains[1] if gains else float("nan")}


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policies", nargs="+", required=True, help="policy folders (or run folders with --allow-pickle)")
    p.add_argument("--allow-pickle", action="store_true", help="let --policies be training run folders (only your own)")
    p.add_argument("--tracks", nargs="+", default=["circle", "oval", "lakeside"])
    p.add_argument("--delay", type=float, default=0.1, help="actuation delay, s")
    p.add_argument("--shift", type=float, default=0.2, help="sideways move of the probe, m")
    args = p.parse_args(argv)
    print("| policy | track | laps | signed cte (m) | mean abs cte (m) | speed (m/s) | steer gain, moved left / right (1/m) |")
    print("|---|---|---:|---:|---:|---:|---|")
    for policy in args.policies:
        for track in args.tracks:
            r = probe(policy, track, args.delay, args.shift, args.allow_pickle)
            print(f"| {policy} | {track} | {r['laps']} | {r['signed']:+.3f} | {r['abs']:.3f} | {r['speed']:.1f} | "
                  f"{r['gain_left']:+.3f} / {r['gain_right']:+.3f} |")


if __name__ == "__main__":
    main()
