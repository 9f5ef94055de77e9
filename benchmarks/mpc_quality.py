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
import sys
from dataclasses import replace
from typing import Any

import gymnasium as gym

import mpc_gym  # noqa: F401  (registers the environment)
from agents.evaluation import run_episode
from agents.mpc import MPCAgent, MPCConfig
from mpc_gym.reference import reference_lap_time
from mpc_gym.task import DEFAULT_DELAY
from mpc_gym.track_library import BUILTIN_TRACKS, list_tracks, track_name


def mpc_run(track: Any, config: MPCConfig | None = None, plant: str = "dynamic", delay: float = DEFAULT_DELAY,
            laps: int = 3, seed: int = 0) -> dict[str, Any]:
    """Drive ``laps`` laps of ``track`` with the MPC from the start line at rest, on the centre line.

    Returns :func:`agents.evaluation.run_episode`'s record (no stall check: the episode ends at
    ``laps`` laps, off track or the env's time limit) plus ``reference_lap_time`` (s, the same
    car's quasi-steady-state lap, ``mpc_gym.reference_lap_time``) and ``best_lap_ratio``.
    """
    env = gym.make("mpc_gym/TrackFollow-v0", track=track, plant=plant, delay=delay, laps=laps)
    try:
        agent = MPCAgent.for_env(env, config)
        record, _ = run_episode(agent, env, seed=seed, options={}, stall_time=None)
        base = env.unwrapped
        ref = float(reference_lap_time(base.track, base.task.vehicle))
    finally:
        env.close()
    best = record["best_lap_time"]
    return {**record, "reference_lap_time": ref, "best_lap_ratio": best / ref if best is not None else math.nan}


def switch_configs() -> list[tuple[str, MPCConfig]]:
    """The default, then the default with one improvement over the classic preset reverted."""
    d = MPCConfig.default()
    classic = MPCConfig.udacity()
    return [
        ("default", d),
        ("- path target", replace(d, target="poly3")),
        ("- speed profile", replace(d, speed_profile=False, ref_v=classic.ref_v)),
        ("- grip limit", replace(d, lateral_accel_limit=False)),
        ("- throttle map", replace(d, longitudinal="classic")),
        ("- exact tan(delta)", replace(d, small_angle=True)),
        ("- tyre slip", replace(d, tyre_slip=False)),
        ("- tuned weights", replace(d, weights=classic.weights, steer_rate_speed=0.0)),
        ("classic (udacity)", classic),
    ]


def default_tracks() -> list[str]:
    """lakeside, then the circuits shipped in the package (the lake track, the TUM circuits)."""
    return ["lakeside", *(t for t in list_tracks() if t not in BUILTIN_TRACKS)]


def _num(value: float | None) -> float:
    return math.nan if value is None else float(value)


def print_row(label: str, track: str, r: dict[str, Any]) -> None:
    """One markdown row of an :func:`mpc_run` record."""
    solve = r["solve_ms"] or {}
    solver = r["solver"] or {}
    print(f"| {label:<22} | {track_name(track):<22} | {r['laps_completed']} | {_num(r['best_lap_time']):8.2f} | "
          f"{r['reference_lap_time']:8.2f} | {r['best_lap_ratio']:5.3f} | {r['mean_abs_cte']:5.3f} | "
          f"{r['max_abs_cte']:5.2f} | {'YES' if r['off_track'] else 'no':>3} | {_num(solve.get('median')):5.3f} | "
          f"{_num(solve.get('p99')):5.3f} | {solver.get('failures', 0)}/{solver.get('fallbacks', 0)} |", flush=True)


HEADER = ("| config                 | track                  | laps | best lap s | ref lap s | ratio | mean|cte| m "
          "| max|cte| m | off | solve med ms | p99 ms | fail/fallback |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", nargs="*", default=None, help="built-in names or CSV paths")
    ap.add_argument("--presets", nargs="*", default=["default", "udacity"], choices=["default", "udacity"])
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--plant", default="dynamic")
    ap.add_argument("--delay", type=float, default=DEFAULT_DELAY, help="s")
    ap.add_argument("--ablation", action="store_true", help="latency compensation on/off at 0.1 s and 0.2 s")
    ap.add_argument("--switches", action="store_true", help="the default with each improvement switched back")
    args = ap.parse_args(argv)
    tracks = args.tracks if args.tracks else default_tracks()
    print(HEADER)
    print("|" + "---|" * 12)
    if args.switches:
        for track in tracks:
            for label, cfg in switch_configs():
                print_row(label, track, mpc_run(track, cfg, args.plant, args.delay, args.laps))
        return 0
    if args.ablation:
        runs = [("default comp on 0.1s", MPCConfig.default(), 0.1),
                ("default comp OFF 0.1s", MPCConfig.default(latency_compensation=False), 0.1),
                ("default comp on 0.2s", MPCConfig.default(), 0.2),
                ("default comp OFF 0.2s", MPCConfig.default(latency_compensation=False), 0.2)]
        for track in tracks:
            for label, cfg, delay in runs:
                print_row(label, track, mpc_run(track, cfg, args.plant, delay, args.laps))
        return 0
    for track in tracks:
        for preset in args.presets:
            cfg = MPCConfig.default() if preset == "default" else MPCConfig.udacity()
            print_row(preset, track, mpc_run(track, cfg, args.plant, args.delay, args.laps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
