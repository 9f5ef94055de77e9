"""Choose a training run's checkpoint on the training tracks: ``python -m agents.ppo_select RUN [RUN ...]``.

Training keeps the checkpoint with the best in-training score over a few evaluation tracks and 2
laps (``run.eval_tracks``). This is the wider rule the policy card uses: every checkpoint of the
run (``RUN/checkpoints/model_<steps>.zip``, saved at each evaluation) drives every *training* track
(by default the built-ins, the lake track and the training circuits of :mod:`agents.tracksets`;
never the held-out ones) for 3 laps at the training delay, on the batched simulation, and the
checkpoint with the most tracks driven cleanly (every lap completed) wins, ties broken by the
training score (:func:`agents.train_ppo.eval_score`) and then by the earlier step. With
``--scenarios nominal,wet,puddle`` each track is driven under each of those robustness scenarios
(every car under it: `mpc_gym.randomization.Randomization.from_scenario`) and clean tracks are
counted over all of them: a choice for a policy that must also drive in the wet. Writes
``RUN/selection.csv`` (one row per checkpoint) and prints the choice and the command that exports it.

The checkpoints are SB3 pickles of your own run: they are loaded with ``allow_pickle`` (see
:meth:`agents.ppo.PPOAgent.load`); select only runs you trust.
"""

from __future__ import annotations

import argparse
import csv
import re
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

DEFAULT_GROUPS = ("builtin", "lake", "train_circuits")
"""Track groups of :mod:`agents.tracksets` a checkpoint is chosen on: the training tracks."""


def run_checkpoints(run_dir: Path) -> list[int]:
    """The step counts of a run's saved checkpoints, ascending (ValueError when it has none)."""
    found = sorted(int(m.group(1)) for p in (run_dir / "checkpoints").glob("model_*.zip")
                   if (m := re.fullmatch(r"model_(\d+)\.zip", p.name)))
    if not found:
        raise ValueError(f"{run_dir} has no checkpoints/model_<steps>.zip: is it a training run folder "
                         f"(python -m agents.train_ppo --out RUN)?")
    return found


def top_checkpoints(run_dir: Path, count: int) -> list[int]:
    """The step counts of the ``count`` saved checkpoints with the best in-training score, ascending.

    Scores come from ``RUN/eval.csv`` (one row per evaluation, as training writes it); a
    checkpoint without a row there is skipped. ``count`` must be at least 1.
    """
    if count < 1:
        raise ValueError(f"the number of checkpoints to evaluate must be >= 1, got {count}")
    saved = set(run_checkpoints(run_dir))
    with open(run_dir / "eval.csv", newline="") as fh:
        scores = {int(r["timesteps"]): float(r["score"]) for r in csv.DictReader(fh)}
    ranked = sorted((s for s in scores if s in saved), key=lambda s: (-scores[s], s))
    return sorted(ranked[:count])


def evaluate_checkpoint(run_dir: Path, steps: int, tracks: Sequence[str], laps: int, ref: dict[str, float],
                        delay: float | None = None, scenarios: Sequence[str] = ("nominal",)) -> dict[str, Any]:
    """Drive checkpoint ``steps`` of ``run_dir`` on ``tracks`` under each of ``scenarios``; its selection row.

    The row counts clean tracks over every scenario (``clean_tracks`` of ``tracks`` = tracks x scenarios, and
    ``clean_<scenario>`` per scenario when there are several); ``score`` is the mean training score over the
    scenarios; ``failed`` names ``track`` (or ``track@scenario``) where a lap was missed.
    ``ref``: the tracks' reference lap times, s (:func:`agents.train_ppo.reference_times`, computed once per run).
    """
    from agents.evaluation import evaluate_batched
    from agents.ppo import PPOAgent
    from agents.train_ppo import eval_score

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the allow_pickle warning: our own run, said above
        agent = PPOAgent.load(run_dir, batch=len(tracks), allow_pickle=True, checkpoint=steps)
    run = agent.config["run"]
    delay = float(run["delay"] if delay is None else delay)
    agent.set_delay(delay)
    row: dict[str, Any] = {"steps": int(steps), "clean_tracks": 0, "tracks": 0, "off_track": 0, "stalled": 0}
    scores, failed = [], []
    for scenario in scenarios:
        results = evaluate_batched(agent.act_batch, agent.reset, list(tracks), plant=run["plant"], delay=delay,
                                   laps=laps, scenario=None if scenario == "nominal" else scenario)
        clean = sum(r["laps_completed"] >= laps for r in results)
        if len(scenarios) > 1:
            row[f"clean_{scenario}"] = clean
        row["clean_tracks"] += clean
        row["tracks"] += len(results)
        row["off_track"] += sum(bool(r["off_track"]) for r in results)
        row["stalled"] += sum(bool(r["stalled"]) for r in results)
        scores.append(eval_score(results, ref))
        failed += [r["track"] if len(scenarios) == 1 else f"{r['track']}@{scenario}"
                   for r in results if r["laps_completed"] < laps]
    row["score"] = round(float(np.mean(scores)), 4)
    row["failed"] = " ".join(failed)
    return row


def best_row(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The chosen row: most clean tracks, then the highest score, then the earliest step."""
    return max(rows, key=lambda r: (r["clean_tracks"], r["score"], -r["steps"]))


def select(run_dir: str | Path, tracks: Sequence[str], laps: int = 3, delay: float | None = None,
           progress: bool = True, top: int | None = None, scenarios: Sequence[str] = ("nominal",)) -> dict[str, Any]:
    """Evaluate every checkpoint of ``run_dir`` (or the ``top`` best by in-training score,
    :func:`top_checkpoints`) under each of ``scenarios`` (:func:`evaluate_checkpoint`), write
    ``selection.csv`` there, return the chosen row."""
    from agents.train_ppo import reference_times

    run_dir = Path(run_dir)
    ref = reference_times(list(tracks))  # the same for every checkpoint
    rows = []
    for steps in run_checkpoints(run_dir) if top is None else top_checkpoints(run_dir, top):
        rows.append(evaluate_checkpoint(run_dir, steps, tracks, laps, ref, delay, scenarios))
        if progress:
            r = rows[-1]
            print(f"  {run_dir.name} {steps:>10,}: {r['clean_tracks']}/{r['tracks']} clean, score {r['score']:.3f}"
                  f"{'  failed: ' + r['failed'] if r['failed'] else ''}", flush=True)
    with open(run_dir / "selection.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return best_row(rows)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    from agents.tracksets import track_group

    p = argparse.ArgumentParser(prog="python -m agents.ppo_select", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="training run folders")
    p.add_argument("--groups", nargs="+", default=list(DEFAULT_GROUPS),
                   help="track groups of agents.tracksets to choose on (default: the training tracks)")
    p.add_argument("--laps", type=int, default=3)
    p.add_argument("--delay", type=float, default=None, help="s (default: the run's training delay)")
    p.add_argument("--top", type=int, default=None,
                   help="evaluate only the K checkpoints with the best in-training score (default: every one)")
    p.add_argument("--scenarios", default="nominal",
                   help="comma-separated robustness scenarios of mpc_gym.scenarios to drive each track under, "
                        "clean tracks counted over all of them, e.g. nominal,wet,puddle (not realtime)")
    args = p.parse_args(argv)
    from mpc_gym.scenarios import scenario_names

    scenarios = [name.strip() for name in args.scenarios.split(",") if name.strip()]
    unknown = [name for name in scenarios if name not in scenario_names()]
    if not scenarios or unknown or "realtime" in scenarios:
        p.error(f"--scenarios takes names of {[n for n in scenario_names() if n != 'realtime']} (realtime needs "
                f"the single env), got {args.scenarios!r}")
    if args.laps < 1:
        p.error(f"--laps must be >= 1, got {args.laps}")
    if args.top is not None and args.top < 1:
        p.error(f"--top must be >= 1, got {args.top}")
    if "heldout" in args.groups:
        p.error("choosing on the held-out circuits would make them training data; use the training groups")
    tracks = [t for g in args.groups for t in track_group(g)]
    chosen = []
    for run in args.runs:
        best = select(run, tracks, args.laps, args.delay, top=args.top, scenarios=scenarios)
        chosen.append(dict(best, run=str(run)))
        print(f"{run}: checkpoint {best['steps']} ({best['clean_tracks']}/{best['tracks']} training tracks clean, "
              f"score {best['score']:.3f}); export: python -m agents.ppo export {run} DEST --checkpoint {best['steps']}",
              flush=True)
    return chosen


if __name__ == "__main__":
    main()
