"""Drive the MPC agent around tracks and print lap and cross-track-error figures.

    python benchmarks/mpc_quality.py                       # default + classic, all tracks
    python benchmarks/mpc_quality.py --tracks lakeside circle --presets default
    python benchmarks/mpc_quality.py --ablation            # latency compensation on/off, 0.1/0.2 s
    python benchmarks/mpc_quality.py --switches --tracks lakeside   # default minus one switch each

Every row: best lap (s), the reference lap time of the same car on that track
(``mpc_gym.reference.reference_lap_time``), their ratio, mean and max |cte| (m), off-track, and
the solver's median/p99 solve time (ms).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np

import mpc_gym  # noqa: F401  (registers the environment)
from agents.mpc import MPCAgent, MPCConfig


def reference_time(track: Any, vehicle: Any) -> float:
    """Reference lap time, s (NaN if the environment does not provide it)."""
    try:
        from mpc_gym.reference import reference_lap_time
    except ImportError:
        return math.nan
    return float(reference_lap_time(track, vehicle))


def run_episode(track: Any, config: MPCConfig | None = None, plant: str = "dynamic", delay: float = 0.1,
                laps: int = 3, seed: int = 0) -> dict[str, Any]:
    """Drive ``laps`` laps of ``track`` with the MPC; returns lap and error figures (SI units)."""
    env = gym.make("mpc_gym/TrackFollow-v0", track=track, plant=plant, delay=delay, laps=laps)
    agent = MPCAgent.for_env(env, config)
    obs, info = env.reset(seed=seed)
    agent.reset()
    ctes: list[float] = []
    off_track = False
    t0 = time.perf_counter()
    while True:
        action, _ = agent.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        ctes.append(abs(float(info["cte"])))
        if info.get("off_track"):
            off_track = True
        if terminated or truncated:
            break
    base = env.unwrapped
    ref = reference_time(base.track, base.vehicle)
    laps_done = list(info.get("lap_times", []))
    best = min(laps_done) if laps_done else math.nan
    stats = agent.solve_stats()
    env.close()
    return {
        "laps": len(laps_done),
        "lap_times": laps_done,
        "best_lap": best,
        "ref_lap": ref,
        "ratio": best / ref if laps_done and ref == ref else math.nan,
        "mean_cte": float(np.mean(ctes)) if ctes else math.nan,
        "max_cte": float(np.max(ctes)) if ctes else math.nan,
        "off_track": off_track,
        "sim_time": float(info.get("time", math.nan)),
        "wall": time.perf_counter() - t0,
        "solve_median_ms": stats["median_ms"],
        "solve_p99_ms": stats["p99_ms"],
        "failures": stats["failures"],
        "fallbacks": stats["fallbacks"],
    }


def switch_configs() -> list[tuple[str, MPCConfig]]:
    """The default, then the default with one improvement over the classic preset reverted."""
    d = MPCConfig.default()
    classic = MPCConfig.udacity()
    return [
        ("default", d),
        ("- path reference", replace(d, reference="poly3")),
        ("- speed profile", replace(d, speed_profile=False, ref_v=classic.ref_v)),
        ("- grip limit", replace(d, lateral_accel_limit=False)),
        ("- throttle map", replace(d, longitudinal="classic")),
        ("- exact tan(delta)", replace(d, small_angle=True)),
        ("- tyre slip", replace(d, tyre_slip=False)),
        ("- tuned weights", replace(d, weights=classic.weights, steer_rate_speed=0.0)),
        ("classic (udacity)", classic),
    ]


def default_tracks() -> list[str]:
    """lakeside, then the circuits shipped in the package: the lake track and the 20 TUM circuits."""
    from mpc_gym.track.shipped import SHIPPED_TRACKS

    return ["lakeside", *SHIPPED_TRACKS]


def _name(track: str) -> str:
    return os.path.splitext(os.path.basename(track))[0] if os.sep in track else track


def print_row(label: str, track: str, r: dict[str, Any]) -> None:
    print(f"| {label:<22} | {_name(track):<22} | {r['laps']} | {r['best_lap']:8.2f} | {r['ref_lap']:8.2f} | "
          f"{r['ratio']:5.3f} | {r['mean_cte']:5.3f} | {r['max_cte']:5.2f} | {'YES' if r['off_track'] else 'no':>3} | "
          f"{r['solve_median_ms']:5.3f} | {r['solve_p99_ms']:5.3f} | {r['failures']}/{r['fallbacks']} |", flush=True)


HEADER = ("| config                 | track                  | laps | best lap s | ref lap s | ratio | mean|cte| m "
          "| max|cte| m | off | solve med ms | p99 ms | fail/fallback |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", nargs="*", default=None, help="built-in names or CSV paths")
    ap.add_argument("--presets", nargs="*", default=["default", "udacity"], choices=["default", "udacity"])
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--plant", default="dynamic")
    ap.add_argument("--delay", type=float, default=0.1)
    ap.add_argument("--ablation", action="store_true", help="latency compensation on/off at 0.1 s and 0.2 s")
    ap.add_argument("--switches", action="store_true", help="the default with each improvement switched back")
    args = ap.parse_args(argv)
    tracks = args.tracks if args.tracks else default_tracks()
    print(HEADER)
    print("|" + "---|" * 12)
    if args.switches:
        for track in tracks:
            for label, cfg in switch_configs():
                print_row(label, track, run_episode(track, cfg, args.plant, args.delay, args.laps))
        return 0
    if args.ablation:
        runs = [("default comp on 0.1s", MPCConfig.default(), 0.1),
                ("default comp OFF 0.1s", MPCConfig.default(latency_compensation=False), 0.1),
                ("default comp on 0.2s", MPCConfig.default(), 0.2),
                ("default comp OFF 0.2s", MPCConfig.default(latency_compensation=False), 0.2)]
        for track in tracks:
            for label, cfg, delay in runs:
                print_row(label, track, run_episode(track, cfg, args.plant, delay, args.laps))
        return 0
    for track in tracks:
        for preset in args.presets:
            cfg = MPCConfig.default() if preset == "default" else MPCConfig.udacity()
            print_row(preset, track, run_episode(track, cfg, args.plant, args.delay, args.laps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
