"""Learning curves of several PPO runs side by side (the variants of a policy card).

    python benchmarks/ppo_curves.py runs/A runs/B --labels A B --out curves.png

Each run folder of ``python -m agents.train_ppo`` holds ``progress.csv`` (SB3's logger: training
episode return) and ``eval.csv`` (deterministic laps on the evaluation tracks every
``run.eval_freq`` steps). Four panels against env steps: the training episode return, the mean
completion of the evaluation laps, the number of evaluation tracks left off track and the
evaluation's mean |cte| (m; runs whose eval.csv predates that column leave the panel empty).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
from typing import Sequence


def _read(path: Path) -> list[dict[str, str]]:
    if not path.is_file() or not path.stat().st_size:
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def curve_series(run: Path) -> dict[str, tuple[list[float], list[float]]]:
    """(x, y) series of one run folder, x in millions of env steps: ``return`` (training episode
    return), ``completion`` and ``off_track`` of the evaluation laps, ``cte`` (their mean |cte|, m;
    only the evaluations whose row has it)."""
    prog = [r for r in _read(run / "progress.csv") if r.get("rollout/ep_rew_mean")]
    ev = _read(run / "eval.csv")
    steps = [float(r["timesteps"]) / 1e6 for r in ev]
    with_cte = [(x, float(r["mean_cte"])) for x, r in zip(steps, ev) if r.get("mean_cte")]
    return {
        "return": ([float(r["time/total_timesteps"]) / 1e6 for r in prog], [float(r["rollout/ep_rew_mean"]) for r in prog]),
        "completion": (steps, [float(r["mean_progress"]) for r in ev]),
        "off_track": (steps, [float(r["off_track"]) for r in ev]),
        "cte": ([x for x, _ in with_cte], [y for _, y in with_cte]),
    }


def plot_runs(runs: Sequence[Path], labels: Sequence[str], out: Path) -> Path:
    """Write the four-panel figure of ``runs`` (run folders) to ``out`` (PNG); returns ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(18, 3.8))
    for run, label in zip(runs, labels):
        series = curve_series(run)
        (line,) = axes[0].plot(*series["return"], lw=1, label=label)
        for ax, key, marker in ((axes[1], "completion", "o-"), (axes[2], "off_track", "s-"), (axes[3], "cte", ".-")):
            ax.plot(*series[key], marker, color=line.get_color(), label=label)
    axes[0].set(xlabel="env steps (M)", ylabel="training episode return", title="training")
    axes[1].set(xlabel="env steps (M)", ylabel="mean completion of the laps", ylim=(0, 1.02),
                title="deterministic evaluation laps")
    axes[2].set(xlabel="env steps (M)", ylabel="evaluation tracks off track", title="deterministic evaluation laps")
    axes[3].set(xlabel="env steps (M)", ylabel="mean |cte| (m)", title="deterministic evaluation laps")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders of agents.train_ppo")
    p.add_argument("--labels", nargs="+", default=None, help="one label per run (default: folder names)")
    p.add_argument("--out", type=Path, default=Path("learning_curves.png"))
    args = p.parse_args(argv)
    labels = args.labels or [r.name for r in args.runs]
    if len(labels) != len(args.runs):
        raise SystemExit(f"--labels needs {len(args.runs)} labels, got {len(labels)}")
    return plot_runs(args.runs, labels, args.out)


if __name__ == "__main__":
    print(main())
