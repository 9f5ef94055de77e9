"""PPO seeds against the MPC, per track and per track group: the tables of a policy card.

    python benchmarks/ppo_card.py --policies runs/scratch-s0 runs/scratch-s1 runs/scratch-s2 --allow-pickle
    python benchmarks/ppo_card.py --policies agents/policies/ppo --groups heldout procedural --laps 2
    python benchmarks/ppo_card.py --policies agents/policies/ppo_race --against mpcc \
        --groups builtin lake train_circuits heldout --mpc-cache mpcc_cache.json      # the racing card

Every policy folder drives every track of the groups (``agents.tracksets``) at once on the batched
simulation, from the start line at rest, with the delay given (default 0.1 s); the default MPC
drives the same tracks in the single environment (same physics, same start). Printed in markdown:
per track, the MPC's best lap and mean |cte|, and the PPO seeds' clean laps, best lap and mean
|cte| as mean +- standard deviation over the seeds; per group, the share of (track, seed) runs with
at least 2 and 3 clean laps, and the medians over tracks of PPO/MPC mean |cte| and best lap.
A "clean lap" is a completed lap: leaving the track ends the episode. ``--against`` names the
baseline agent of the registry (default ``mpc``; ``mpcc`` for a racing policy); the tables then
add the time with part of the car over the edges (``track_limit_time``, s): per group, the PPO
runs with none of it on the tracks where the baseline laps every lap with none, and its sum.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Sequence

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from agents.tracksets import track_group
from mpc_gym.task import DEFAULT_DELAY

DEFAULT_GROUPS = ("builtin", "lake", "train_circuits", "heldout", "procedural")


def ppo_records(policy: str | Path, tracks: Sequence[str], delay: float, laps: int,
                allow_pickle: bool = False) -> list[dict[str, Any]]:
    """One evaluation record per track for the policy folder ``policy`` (batched simulation);
    ``allow_pickle`` lets it be a training run folder (see :meth:`agents.ppo.PPOAgent.load`)."""
    from agents.evaluation import evaluate_batched
    from agents.ppo import PPOAgent

    agent = PPOAgent.load(policy, batch=len(tracks), allow_pickle=allow_pickle)
    agent.set_delay(delay)
    plant = agent.config["run"]["plant"]
    return list(evaluate_batched(agent.act_batch, agent.reset, tracks, plant=plant, delay=delay, laps=laps))


def _baseline_one(args: tuple[str, str, float, int]) -> dict[str, Any]:
    import gymnasium as gym

    import mpc_gym  # noqa: F401  (registers the env id in a worker process)
    from agents.evaluation import run_episode
    from agents.registry import make_agent

    agent, track, delay, laps = args
    env = gym.make("mpc_gym/TrackFollow-v0", track=track, delay=delay, laps=laps)
    record, _ = run_episode(make_agent(agent, env), env, seed=0)
    env.close()
    return dict(record, track=track)


def baseline_config(agent: str = "mpc") -> str:
    """The configuration of the registry's ``agent`` as text (its ``config``'s repr; "" for an agent
    without one): a cache of its records written under another configuration is stale."""
    import gymnasium as gym

    import mpc_gym  # noqa: F401  (registers the env id)
    from agents.registry import make_agent

    env = gym.make("mpc_gym/TrackFollow-v0", track="circle")
    try:
        return repr(getattr(make_agent(agent, env), "config", ""))
    finally:
        env.close()


def mpc_records(tracks: Sequence[str], delay: float, laps: int, jobs: int, agent: str = "mpc") -> list[dict[str, Any]]:
    """The baseline ``agent``'s record per track (single env, start line at rest), ``jobs`` processes."""
    work = [(agent, t, delay, laps) for t in tracks]
    if jobs <= 1:
        return [_baseline_one(w) for w in work]
    with ProcessPoolExecutor(jobs) as pool:
        return list(pool.map(_baseline_one, work))


def _pm(values: Sequence[float], fmt: str) -> str:
    vals = [v for v in values if v is not None and np.isfinite(v)]
    if not vals:
        return "-"
    if len(vals) == 1:
        return format(vals[0], fmt)
    return f"{format(float(np.mean(vals)), fmt)} ± {format(float(np.std(vals)), fmt)}"


def _no_limits(record: dict[str, Any], laps: int) -> bool:
    """Every lap asked for, with no time over the track limits."""
    return record["laps_completed"] >= laps and not (record.get("track_limit_time") or 0.0) > 0.0


def _limit_times(records: Sequence[dict[str, Any]]) -> str:
    """Each record's time over the track limits (s), " / "-separated."""
    return " / ".join(f"{r.get('track_limit_time') or 0.0:.2f}" for r in records)


def tables(groups: dict[str, list[str]], mpc: dict[str, dict], ppo: list[dict[str, dict]], laps: int,
           baseline: str = "MPC", limits: bool = False) -> str:
    """Markdown: a summary table over groups, then one table per group (``baseline`` the name of the
    agent in ``mpc``; ``limits``: the track-limit columns)."""
    b = baseline
    head = ("| group | tracks | PPO runs with >= 2 clean laps | with >= 3 | "
            f"{b} tracks with all laps | median PPO/{b} mean abs cte | median PPO/{b} best lap |")
    rule = "|---|---:|---:|---:|---:|---:|---:|"
    if limits:
        head += f" PPO runs with no limit time where {b} has none | PPO limit time (s) |"
        rule += "---:|---:|"
    out = [head, rule]
    detail: list[str] = []
    for name, tracks in groups.items():
        runs = [(t, seed[t]) for t in tracks for seed in ppo]
        two = sum(r["laps_completed"] >= 2 for _, r in runs)
        three = sum(r["laps_completed"] >= 3 for _, r in runs)
        mpc_full = sum(mpc[t]["laps_completed"] >= laps for t in tracks)
        cte_ratio, lap_ratio = [], []
        for t in tracks:
            m = mpc[t]
            for seed in ppo:
                r = seed[t]
                if r["laps_completed"] >= 1 and m["best_lap_time"]:
                    cte_ratio.append(r["mean_abs_cte"] / m["mean_abs_cte"])
                    lap_ratio.append(r["best_lap_time"] / m["best_lap_time"])
        med = lambda v: f"{np.median(v):.2f}" if v else "-"  # noqa: E731
        row = (f"| {name} | {len(tracks)} | {two}/{len(runs)} ({100 * two / len(runs):.0f}%) | "
               f"{three}/{len(runs)} | {mpc_full}/{len(tracks)} | {med(cte_ratio)} | {med(lap_ratio)} |")
        if limits:
            fair = [(t, r) for t, r in runs if _no_limits(mpc[t], laps)]
            clean = sum(_no_limits(r, laps) for _, r in fair)
            over = sum(r.get("track_limit_time") or 0.0 for _, r in runs)
            row += f" {clean}/{len(fair)} | {over:.2f} |"
        out.append(row)
        detail += ["", f"**{name}** ({laps} laps asked; PPO: mean ± std over {len(ppo)} seeds, best lap over "
                   "the seeds that lapped)", "",
                   f"| track | {b} best lap (s) | {b} mean abs cte (m) | PPO clean laps per seed | PPO best lap (s) | "
                   "PPO mean abs cte (m) |" + (f" {b} limit time (s) | PPO limit time per seed (s) |" if limits else ""),
                   "|---|---:|---:|---|---:|---:|" + ("---:|---|" if limits else "")]
        for t in tracks:
            m = mpc[t]
            rs = [seed[t] for seed in ppo]
            mlap = f"{m['best_lap_time']:.2f}" if m["best_lap_time"] else "-"
            detail.append(f"| {t} | {mlap} | {m['mean_abs_cte']:.3f} | "
                          f"{' / '.join(str(r['laps_completed']) for r in rs)} | "
                          f"{_pm([r['best_lap_time'] for r in rs if r['best_lap_time']], '.2f')} | "
                          f"{_pm([r['mean_abs_cte'] for r in rs], '.3f')} |"
                          + (f" {m.get('track_limit_time') or 0.0:.2f} | {_limit_times(rs)} |" if limits else ""))
    return "\n".join(out + detail)


def _cached_mpc(path: Path | None, tracks: Sequence[str], delay: float, laps: int,
                agent: str = "mpc", config: str | None = None) -> dict[str, dict] | None:
    """The ``agent``'s records of ``path`` when it covers ``tracks`` at ``delay`` s and ``laps`` and was
    written by the agent's configuration ``config`` (:func:`baseline_config`; None: not checked), else
    None (a cache without an agent is the MPC's; one without a configuration is stale)."""
    if path is None or not path.is_file():
        return None
    doc = json.loads(path.read_text())
    if (doc.get("delay") != delay or doc.get("laps") != laps or doc.get("agent", "mpc") != agent
            or not set(tracks) <= set(doc.get("mpc", {}))):
        return None
    if config is not None and doc.get("config") != config:
        print(f"{path}: written by another configuration of {agent}: running it again")
        return None
    return doc["mpc"]


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policies", nargs="+", default=[], help="policy or run folders (one per seed)")
    p.add_argument("--allow-pickle", action="store_true",
                   help="let --policies be training run folders (their model.zip + vecnormalize.pkl are "
                        "unpickled, which runs any code in them: only your own runs; or export them first "
                        "with python -m agents.ppo export RUN DEST)")
    p.add_argument("--records", nargs="+", type=Path, default=[],
                   help="re-render from --json files of earlier calls (their policies join --policies')")
    p.add_argument("--pick", nargs="+", type=int, default=None,
                   help="with --records: which policies of the joined list to tabulate (0-based)")
    p.add_argument("--groups", nargs="+", default=list(DEFAULT_GROUPS), help="groups of agents.tracksets")
    p.add_argument("--delay", type=float, default=DEFAULT_DELAY, help="actuation delay, s")
    p.add_argument("--laps", type=int, default=3)
    p.add_argument("--against", default="mpc", help="baseline agent of agents.registry (default mpc; mpcc for racing: "
                                                    "the tables then add the track-limit time)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes for the baseline's runs")
    p.add_argument("--json", type=Path, default=None, help="also write every record here")
    p.add_argument("--mpc-cache", type=Path, default=None,
                   help="JSON of the baseline's records: read when it holds every track at this delay and laps "
                        "(and is the --against agent's, in its present configuration), else written")
    args = p.parse_args(argv)
    if not args.policies and not args.records:
        p.error("give --policies and/or --records")
    groups = {g: track_group(g) for g in args.groups}
    tracks = list(dict.fromkeys(t for ts in groups.values() for t in ts))
    t0 = time.time()
    names: list[str] = []
    ppo: list[dict[str, dict]] = []
    for path in args.records:
        doc = json.loads(path.read_text())
        if doc["delay"] != args.delay or doc["laps"] != args.laps:
            raise SystemExit(f"{path} holds delay {doc['delay']} s / {doc['laps']} laps, not {args.delay} / {args.laps}")
        names += doc["policies"]
        ppo += doc["ppo"]
    names += [str(x) for x in args.policies]
    ppo += [{r["track"]: r for r in ppo_records(pol, tracks, args.delay, args.laps, args.allow_pickle)} for pol in args.policies]
    if args.pick is not None:
        names, ppo = [names[i] for i in args.pick], [ppo[i] for i in args.pick]
    t_ppo = time.time() - t0
    config = baseline_config(args.against)
    mpc = _cached_mpc(args.mpc_cache, tracks, args.delay, args.laps, args.against, config)
    if mpc is None:
        mpc = {r["track"]: r for r in mpc_records(tracks, args.delay, args.laps, args.jobs, args.against)}
        if args.mpc_cache:
            args.mpc_cache.write_text(json.dumps({"agent": args.against, "config": config, "delay": args.delay,
                                                  "laps": args.laps, "mpc": mpc}, indent=1, default=float))
    print(f"PPO policies {', '.join(names)}; {len(tracks)} tracks, PPO driven in {t_ppo:.0f} s, {args.against} in "
          f"{time.time() - t0 - t_ppo:.0f} s; delay {args.delay} s, {args.laps} laps\n")
    label = "MPC" if args.against == "mpc" else args.against
    print(tables(groups, mpc, ppo, args.laps, label, limits=args.against != "mpc"))
    result = {"policies": names, "against": args.against, "delay": args.delay, "laps": args.laps,
              "groups": groups, "mpc": mpc, "ppo": ppo}
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=float))
    return result


if __name__ == "__main__":
    main()
