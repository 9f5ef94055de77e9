"""Drive the contouring MPC (``mpcc``) around tracks and print its racing figures.

    python benchmarks/mpcc_quality.py                          # every track, 0.1 s, 3 laps
    python benchmarks/mpcc_quality.py --tracks oval Budapest --delay 0.2
    python benchmarks/mpcc_quality.py --tracks oval --set N=15 --set contour=5

Every row: laps completed, best lap (s), its ratio to the quasi-steady-state lap along the centre
line and along the car's racing line (``mpc_gym.reference_lap_time``, ``line="centre"`` and
``"racing"``), the time with part of the car over the edges (``track_limit_time``, s), the
closest the body came to an edge (``min_edge_margin``, m), whether it went off track, and the
solver's median/p99 solve time (ms) with its not-converged/fallback counts. The last line gives
the medians of both ratios over the tracks that lapped. ``--set NAME=VALUE`` overrides a field of
:class:`agents.mpcc.MPCCConfig` or of its :class:`agents.mpcc.ContouringWeights` (floats or ints).
Runs go one after the other in this process (one core).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from dataclasses import fields, replace
from typing import Any

from pathlib import Path

import gymnasium as gym
import numpy as np

import mpc_gym  # noqa: F401  (registers the environment)
from agents.evaluation import run_episode, start_options
from agents.mpcc import ContouringWeights, MPCCAgent, MPCCConfig
from mpc_gym.env import edge_margin
from mpc_gym.reference import reference_lap_time
from mpc_gym.task import DEFAULT_DELAY
from mpc_gym.track_library import list_tracks


def config_with(overrides: list[str]) -> MPCCConfig:
    """The default :class:`MPCCConfig` with ``NAME=VALUE`` overrides (config or weight fields)."""
    cfg = MPCCConfig()
    weights: dict[str, float] = {}
    top: dict[str, Any] = {}
    config_names = {f.name: f for f in fields(MPCCConfig)}
    weight_names = {f.name for f in fields(ContouringWeights)}
    for item in overrides:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set takes NAME=VALUE, got {item!r}")
        if name in weight_names:
            weights[name] = float(value)
        elif name in config_names:
            current = getattr(cfg, name)
            top[name] = type(current)(value) if isinstance(current, (int, float)) and not isinstance(current, bool) \
                else value
        else:
            raise ValueError(f"--set {name}: not a field of MPCCConfig or ContouringWeights")
    if weights:
        top["contouring_weights"] = replace(cfg.contouring_weights, **weights)
    return replace(cfg, **top)


def mpcc_run(track: str, config: MPCCConfig, delay: float = DEFAULT_DELAY, laps: int = 3,
             seed: int = 0, trace_dir: str | None = None) -> dict[str, Any]:
    """One episode of ``laps`` laps of ``track`` on the dynamic plant; the record plus both
    references (s). With ``trace_dir`` the episode's trace and the edge margin per step (m) are
    saved there as ``<track>.npz``."""
    env = gym.make("mpc_gym/TrackFollow-v0", track=track, plant="dynamic", delay=delay, laps=laps)
    try:
        agent = MPCCAgent.for_env(env, config)
        record, trace = run_episode(agent, env, seed=seed, options=start_options(seed))
        if trace_dir is not None:
            base = env.unwrapped
            margin = edge_margin(base.track, trace["s"], trace["cte"], 0.5 * base.task.vehicle.width)
            np.savez(Path(trace_dir) / f"{track}.npz", edge_margin=margin, **trace)
        base = env.unwrapped
        centre = float(reference_lap_time(base.track, base.task.vehicle))
        racing = float(reference_lap_time(base.track, base.task.vehicle, line="racing"))
    finally:
        env.close()
    return {**record, "centre_ref": centre, "racing_ref": racing}


def _num(value: float | None) -> float:
    return math.nan if value is None else float(value)


HEADER = ("| track | laps | best lap s | / centre | / racing | limit time s | min margin m | off | "
          "solve med ms | p99 ms | not conv / fallback |")


def row(track: str, r: dict[str, Any]) -> str:
    """One markdown row of an :func:`mpcc_run` record."""
    best = _num(r["best_lap_time"])
    solve = r["solve_ms"] or {}
    raw = r["solver"] or {}
    return (f"| {track} | {r['laps_completed']} | {best:.2f} | {best / r['centre_ref']:.3f} | "
            f"{best / r['racing_ref']:.3f} | {_num(r['track_limit_time']):.2f} | {_num(r['min_edge_margin']):.2f} | "
            f"{'YES' if r['off_track'] else 'no'} | {_num(solve.get('median')):.3f} | {_num(solve.get('p99')):.3f} | "
            f"{raw.get('not_converged', 0)}/{raw.get('fallbacks', 0)} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", nargs="*", default=None, help="track names (default: every listed track)")
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--delay", type=float, default=DEFAULT_DELAY, help="s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--trace-dir", default=None, help="save each run's trace as <track>.npz here")
    args = ap.parse_args(argv)
    try:
        cfg = config_with(args.set)
    except ValueError as e:
        ap.error(str(e))
    print(HEADER)
    print("|" + "---|" * 11, flush=True)
    centre, racing, clean, n = [], [], 0, 0
    for track in args.tracks or list_tracks():
        r = mpcc_run(track, cfg, args.delay, args.laps, args.seed, args.trace_dir)
        print(row(track, r), flush=True)
        n += 1
        if r["best_lap_time"] is not None:
            centre.append(r["best_lap_time"] / r["centre_ref"])
            racing.append(r["best_lap_time"] / r["racing_ref"])
        clean += r["laps_completed"] == args.laps and r["track_limit_time"] == 0.0
    if centre:
        print(f"\nmedian / centre {statistics.median(centre):.3f}, median / racing {statistics.median(racing):.3f}, "
              f"clean {clean}/{n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
