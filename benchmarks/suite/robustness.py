"""The robustness section of the report: each agent in each scenario against its own nominal run.

Runs carry ``scenario`` (:mod:`mpc_gym.scenarios`; a run without one is nominal). Per agent and
scenario, over the tracks of the main grid (first plant and delay, seed 0 and up pooled):

* **finished**: tracks on which every run of the agent completed its laps (no error, no off-track);
* **best lap** and **mean |cte|** relative to the same agent's nominal run on the same track
  (the mean over the tracks where both finished of the ratio scenario / nominal: 1.00 is no
  change, 1.10 is 10 % slower or 10 % more error);
* **crash rate**: the fraction of runs that left the track.

:func:`robustness_section` writes the table and names, per scenario, the agent that degrades
least; :func:`plot_robustness` draws the figure. The main tables of the report keep to the
nominal runs (:func:`scenario_runs`). ``python -m benchmarks.suite.robustness`` runs the ablation
of the default MPC's online delay and grip estimates (:func:`ablation_records`): with and without.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from agents.mpc import STEADY_GRIP

from .scores import _mean, run_finished
from .spec import comma_names

__all__ = ["NOMINAL", "scenario_of", "scenario_runs", "RobustCell", "robustness_cells", "robustness_table",
           "least_degraded", "robustness_section", "plot_robustness", "ROBUSTNESS_PLOT", "ABLATION_VARIANTS",
           "ablation_records", "ablation_table", "main"]

NOMINAL = "nominal"
ROBUSTNESS_PLOT = "robustness.png"


def scenario_of(run: dict[str, Any]) -> str:
    """The scenario of a run record (``"nominal"`` for records written before scenarios existed)."""
    return run.get("scenario") or NOMINAL


def scenario_runs(runs: Iterable[dict[str, Any]], scenario: str | None = None) -> list[dict[str, Any]]:
    """The runs of one scenario: ``scenario``, else nominal, else the first scenario of ``runs``
    (so a suite of wet runs only still fills the main tables)."""
    runs = list(runs)
    names = list(dict.fromkeys(scenario_of(r) for r in runs))
    if scenario is None:
        scenario = NOMINAL if NOMINAL in names or not names else names[0]
    return [r for r in runs if scenario_of(r) == scenario]


@dataclass(frozen=True)
class RobustCell:
    """One agent in one scenario over the tracks of the grid."""

    agent: str
    scenario: str
    tracks: int
    """Tracks with a run of this agent in this scenario."""
    finished: int
    """Tracks on which every run completed its laps."""
    lap_ratio: float | None
    """Mean over tracks finished here and in nominal of best lap / nominal best lap (None: no such track)."""
    cte_ratio: float | None
    """The same for mean |cte|."""
    crash_rate: float
    """Fraction of runs that left the track."""
    errors: int
    """Runs that ended with an error."""


def _grid(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    main = [r for r in runs if r.get("kind", "main") == "main"]
    if not main:
        return []
    plant, delay = main[0]["plant"], float(main[0]["delay"])
    return [r for r in main if r["plant"] == plant and float(r["delay"]) == delay]


def robustness_cells(runs: list[dict[str, Any]]) -> list[RobustCell]:
    """Every (agent, scenario) cell of the main grid, agents and scenarios in the order of ``runs``."""
    grid = _grid(runs)
    by: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in grid:
        by.setdefault((r["agent"], scenario_of(r), r["track"]), []).append(r)

    def summary(rs: list[dict[str, Any]]) -> tuple[bool, float | None, float | None]:
        done = all(run_finished(r) for r in rs)
        laps = [r["best_lap_time"] for r in rs if r.get("best_lap_time") is not None]
        ctes = [r["mean_abs_cte"] for r in rs if r.get("mean_abs_cte") is not None]
        return done, _mean(laps), _mean(ctes)

    agents = list(dict.fromkeys(r["agent"] for r in grid))
    scenarios = list(dict.fromkeys(scenario_of(r) for r in grid))
    tracks = list(dict.fromkeys(r["track"] for r in grid))
    out = []
    for a in agents:
        for sc in scenarios:
            here = [t for t in tracks if (a, sc, t) in by]
            if not here:
                continue
            lap_r, cte_r, finished = [], [], 0
            for t in here:
                done, lap, cte = summary(by[(a, sc, t)])
                finished += done
                if (a, NOMINAL, t) in by:
                    n_done, n_lap, n_cte = summary(by[(a, NOMINAL, t)])
                    if done and n_done and lap and n_lap:
                        lap_r.append(lap / n_lap)
                        if cte is not None and n_cte:
                            cte_r.append(cte / n_cte)
            rs = [r for t in here for r in by[(a, sc, t)]]
            out.append(RobustCell(a, sc, len(here), finished, _mean(lap_r), _mean(cte_r),
                                  sum(1 for r in rs if r.get("off_track")) / len(rs),
                                  sum(1 for r in rs if r.get("error"))))
    return out


def _load(values: Any) -> str:
    """A load average triple as "1.2, 3.4, 5.6" (or "?")."""
    try:
        return ", ".join(f"{float(v):.1f}" for v in values)
    except (TypeError, ValueError):
        return "?"


def _ratio(x: float | None) -> str:
    return "–" if x is None else f"{x:.2f}"


def robustness_table(cells: list[RobustCell]) -> str:
    """A markdown table: one row per agent, one column per scenario; a cell is
    ``finished/tracks · lap ratio · cte ratio · crash %``."""
    from .report import markdown_table

    agents = list(dict.fromkeys(c.agent for c in cells))
    scenarios = list(dict.fromkeys(c.scenario for c in cells))
    at = {(c.agent, c.scenario): c for c in cells}
    rows = []
    for a in agents:
        row = [a]
        for sc in scenarios:
            c = at.get((a, sc))
            if c is None:
                row.append("")
                continue
            text = f"{c.finished}/{c.tracks} · {_ratio(c.lap_ratio)} · {_ratio(c.cte_ratio)} · {100 * c.crash_rate:.0f}%"
            row.append(text + (f" ({c.errors} err)" if c.errors else ""))
        rows.append(row)
    return markdown_table(["agent", *scenarios], rows)


def least_degraded(cells: list[RobustCell], scenario: str) -> RobustCell | None:
    """The agent that degrades least in ``scenario``: most tracks finished, then the fewest crashes,
    then the smallest lap-time ratio, then the smallest |cte| ratio (None without a cell)."""
    here = [c for c in cells if c.scenario == scenario]
    if not here:
        return None

    def key(c: RobustCell) -> tuple:
        return (-c.finished / max(c.tracks, 1), c.crash_rate, c.lap_ratio if c.lap_ratio is not None else math.inf,
                c.cte_ratio if c.cte_ratio is not None else math.inf)

    return min(here, key=key)


def robustness_section(document: dict[str, Any], plots: list[str] | None = None) -> list[str]:
    """The report's lines for the robustness section (empty unless some run is not nominal)."""
    from mpc_gym.scenarios import SCENARIOS

    runs = document.get("runs", [])
    if all(scenario_of(r) == NOMINAL for r in runs):
        return []
    cells = robustness_cells(runs)
    scenarios = list(dict.fromkeys(c.scenario for c in cells))
    grid = _grid(runs)
    lines = ["", "## Robustness scenarios", "",
             f"Each agent in each scenario against its own nominal run ({grid[0]['plant']} plant, delay "
             f"{float(grid[0]['delay']):.2f} s, {len({r['track'] for r in grid})} tracks): tracks finished / tracks · "
             "best lap relative to nominal · mean |cte| relative to nominal (both over the tracks finished in the "
             "scenario and in nominal) · crash (off-track) rate. The scenarios (`mpc_gym.scenarios`):", ""]
    for sc in scenarios:
        lines.append(f"- **{sc}**: {SCENARIOS[sc].description if sc in SCENARIOS else 'unknown scenario'}")
    lines += ["", robustness_table(cells), ""]
    said = []
    for sc in scenarios:
        if sc == NOMINAL:
            continue
        best = least_degraded(cells, sc)
        if best is None:
            continue
        if best.finished == 0:
            said.append(f"in **{sc}** no agent finished a track")
            continue
        lap = f", best lap x{best.lap_ratio:.2f}" if best.lap_ratio is not None else ""
        said.append(f"in **{sc}** {best.agent} ({best.finished}/{best.tracks} finished{lap})")
    if said:
        lines += ["Least degraded (most tracks finished, fewest crashes, then the smallest lap-time ratio): "
                  + "; ".join(said) + "."]
    realtime = [r for r in runs if scenario_of(r) == "realtime" and (r.get("added_delay") or {}).get("compute_mean_ms")]
    if realtime:
        parts = []
        for a in dict.fromkeys(r["agent"] for r in realtime):
            rs = [r for r in realtime if r["agent"] == a]
            ms = _mean([r["added_delay"]["compute_mean_ms"] for r in rs])
            steps = _mean([r["added_delay"]["compute_mean_steps"] for r in rs])
            parts.append(f"{a} {ms:.1f} ms ({steps:.1f} physics steps)")
        env = document.get("environment", {})
        lines += ["", "Realtime: mean measured compute time per step, and the delay it added: " + ", ".join(parts)
                  + f" (wall clock, --jobs {env.get('jobs', '?')} on {env.get('cores', '?')} cores, load average "
                  f"{_load(env.get('load_average_at_start'))} at the start: on a loaded machine "
                  "the wall clock includes waiting for a core)."]
    if ROBUSTNESS_PLOT in (plots or []):
        lines += ["", f"![robustness per agent and scenario]({ROBUSTNESS_PLOT})", "",
                  "Left: best lap relative to the agent's nominal run (mean over tracks finished in both); "
                  "right: tracks finished out of those driven. Blank: nothing to compare."]
    return lines


def plot_robustness(folder: Path, runs: list[dict[str, Any]]) -> Path | None:
    """Two heat maps, agents x scenarios: lap-time ratio to nominal and share of tracks finished."""
    if all(scenario_of(r) == NOMINAL for r in runs):
        return None
    import numpy as np

    from .plots import _plt

    cells = robustness_cells(runs)
    if not cells:
        return None
    agents = list(dict.fromkeys(c.agent for c in cells))
    scenarios = list(dict.fromkeys(c.scenario for c in cells))
    lap = np.full((len(agents), len(scenarios)), np.nan)
    done = np.full_like(lap, np.nan)
    for c in cells:
        i, j = agents.index(c.agent), scenarios.index(c.scenario)
        lap[i, j] = np.nan if c.lap_ratio is None else c.lap_ratio
        done[i, j] = c.finished / max(c.tracks, 1)
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(4 + 1.6 * len(scenarios), 2.0 + 0.5 * len(agents)), squeeze=False)
    for ax, data, title, fmt, cmap, lim in ((axes[0, 0], lap, "best lap / nominal", "{:.2f}", "RdYlGn_r", (0.9, 1.3)),
                                            (axes[0, 1], done, "tracks finished", "{:.0%}", "RdYlGn", (0.0, 1.0))):
        ax.imshow(np.ma.masked_invalid(data), cmap=cmap, vmin=lim[0], vmax=lim[1], aspect="auto")
        ax.set_xticks(range(len(scenarios)), scenarios, rotation=30, ha="right")
        ax.set_yticks(range(len(agents)), agents)
        ax.set_title(title)
        for i in range(len(agents)):
            for j in range(len(scenarios)):
                if np.isfinite(data[i, j]):
                    ax.text(j, i, fmt.format(data[i, j]), ha="center", va="center", fontsize=8)
    fig.tight_layout()
    path = Path(folder) / ROBUSTNESS_PLOT
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# The ablation of the MPC's online estimates ----------------------------------------------------------------
ABLATION_VARIANTS: dict[str, dict[str, Any]] = {
    "grip_map": {"adapt_delay": True, "adapt_grip": True, "grip_estimator": "model", "grip_ellipse": True,
                 "grip_map": True, "grip_prior": 0.6, "grip_explore": 0.2},
    "grip_model": {"adapt_delay": True, "adapt_grip": True, "grip_estimator": "model", "grip_ellipse": True,
                   "grip_map": False},
    "adaptive": {"adapt_delay": True, "adapt_grip": True, **STEADY_GRIP},
    "fixed": {"adapt_delay": False, "adapt_grip": False, **STEADY_GRIP},
}
"""The default MPC (``grip_map``: the model-based grip estimate, the friction-circle throttle and a
map of the road driven, road not yet driven planned at 0.6 of the nominal grip and road driven
before at the least grip estimated there, at most 0.2 more per earlier visit:
:class:`agents.grip_map.GripMap`), without the map (``grip_model``), the earlier default with the
steady-state grip estimate and no friction circle (``adaptive``), and that without its online delay
and grip estimates (``fixed``)."""


def ablation_records(tracks: Iterable[str], scenarios: Iterable[str], laps: int = 2,
                     variants: dict[str, dict[str, Any]] = ABLATION_VARIANTS) -> list[dict[str, Any]]:
    """Run the default MPC in each variant (:data:`ABLATION_VARIANTS`) on each track and scenario;
    return the run records (:func:`benchmarks.suite.runner.run_one`) with ``variant`` added."""
    from agents.mpc import MPCAgent, MPCConfig

    from .runner import run_one
    from .spec import RunSpec

    out = []
    for sc in scenarios:
        for track in tracks:
            for name, fields in variants.items():
                def factory(agent: str, env: Any, fields: dict[str, Any] = fields) -> Any:
                    return MPCAgent.for_env(env, MPCConfig.default(**fields))

                rec = run_one(RunSpec("mpc", track, laps=laps, scenario=sc), make_agent=factory)
                out.append({**rec, "variant": name})
    return out


def ablation_table(records: list[dict[str, Any]]) -> str:
    """Markdown: per scenario and track, laps completed · best lap (s) · mean |cte| (m) per variant."""
    from .report import markdown_table

    variants = list(dict.fromkeys(r["variant"] for r in records))
    keys = list(dict.fromkeys((scenario_of(r), r["track"]) for r in records))
    at = {(scenario_of(r), r["track"], r["variant"]): r for r in records}

    def cell(r: dict[str, Any] | None) -> str:
        if r is None:
            return ""
        if r.get("error"):
            return "error"
        lap = "–" if r.get("best_lap_time") is None else f"{r['best_lap_time']:.2f}"
        end = " off" if r.get("off_track") else ""
        return f"{r['laps_completed']}/{r['laps']} · {lap} · {r['mean_abs_cte']:.3f}{end}"

    return markdown_table(["scenario", "track", *variants], [[sc, t, *(cell(at.get((sc, t, v))) for v in variants)]
                                                             for sc, t in keys])


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.suite.robustness [--tracks lake] [--scenarios wet,...] [--laps 2] [--out F.json]``:
    the ablation of the MPC's online estimates, as a markdown table (laps · best lap s · mean |cte| m)."""
    import argparse
    import json

    from mpc_gym.scenarios import ROBUSTNESS_SCENARIOS

    p = argparse.ArgumentParser(prog="python -m benchmarks.suite.robustness", description=main.__doc__)
    p.add_argument("--tracks", default="lake", help="comma-separated tracks (default lake)")
    p.add_argument("--scenarios", default=",".join(ROBUSTNESS_SCENARIOS), help="comma-separated scenarios")
    p.add_argument("--laps", type=int, default=2)
    p.add_argument("--out", type=Path, default=None, help="also write the records to this JSON file")
    p.add_argument("--variants", default=",".join(ABLATION_VARIANTS),
                   help=f"comma-separated variants of {', '.join(ABLATION_VARIANTS)} (default all)")
    args = p.parse_args(argv)
    names = comma_names(args.variants)
    unknown = [v for v in names if v not in ABLATION_VARIANTS]
    if unknown or not names:
        p.error(f"unknown variants {unknown}; choose from {', '.join(ABLATION_VARIANTS)}")
    from mpc_gym.scenarios import get_scenario

    scenarios = comma_names(args.scenarios)
    for s in scenarios:
        try:
            get_scenario(s)
        except ValueError as exc:
            p.error(str(exc))
    records = ablation_records(comma_names(args.tracks), scenarios, args.laps,
                               {v: ABLATION_VARIANTS[v] for v in names})
    if args.out is not None:
        args.out.write_text(json.dumps(records, indent=1, default=str) + "\n")
    print(ablation_table(records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
