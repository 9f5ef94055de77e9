"""``report.md`` from a results document: the answer first, then tables per plant and delay.

Everything is computed from the results document alone (:func:`render_report`), so a report can
be regenerated from any ``results.json``; the numbers come from :mod:`benchmarks.suite.scores`
(its docstring defines finished, best lap, vs ref and mean |cte|). Every comparison in the prose
is over one set of tracks, named; every table says in its caption over which runs its mean |cte|
is taken. Agents are whatever the runs name (:func:`~benchmarks.suite.scores.order_agents`);
record fields the report does not know are ignored. Units: s, m, m/s, ms.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any, Iterable

from .robustness import ROBUSTNESS_PLOT, robustness_section, scenario_runs
from .scores import (Cell, Comparison, agent_summary, aggregate, baseline_agent, compare, order_agents,
                     pareto_front, track_fronts)

__all__ = ["aggregate", "render_report", "headline_paragraph", "summary_paragraph", "markdown_table",
           "main_table", "scorecard_table", "summary_table", "comparison_table", "readme_table",
           "highway_paragraph", "highway_table", "external_paragraph", "HEADLINE_PLOT", "LATENCY_PAIR"]

HEADLINE_PLOT = "lap_vs_cte.png"
"""File name of the headline figure (:func:`benchmarks.suite.plots.plot_lap_vs_cte`)."""

LATENCY_PAIR = ("mpc", "mpc_nocomp")
"""The same MPC with latency compensation on and off."""


def _fmt(value: float | None, digits: int = 2, suffix: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{suffix}"


def _pm(value: float | None, sd: float | None, digits: int = 2, suffix: str = "", sign: bool = False) -> str:
    """``"1.23 ± 0.04 s"``; without ``sd`` just the value; ``sign``: a leading + on positives."""
    if value is None or not math.isfinite(value):
        return "-"
    text = f"{value:+.{digits}f}" if sign else f"{value:.{digits}f}"
    return text + (f" ± {sd:.{digits}f}" if sd is not None else "") + suffix


def _n(count: int, noun: str, plural: str | None = None) -> str:
    return f"{count} {noun if count == 1 else plural or noun + 's'}"


def _all(count: int) -> str:
    """"all 7 tracks", "the one track"."""
    return "the one track" if count == 1 else f"all {count} tracks"


def _names(tracks: Iterable[str]) -> str:
    tracks = list(tracks)
    return ", ".join(tracks) if len(tracks) <= 8 else ", ".join(tracks[:8]) + ", ..."


def markdown_table(header: list[str], rows: Iterable[list[str]], align: str | None = None) -> str:
    """A GitHub-flavoured Markdown table; ``align`` is one of "l"/"r" per column."""
    rows = list(rows)
    align = align or "l" + "r" * (len(header) - 1)
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _laps(cell: Cell) -> str:
    """Laps completed of the laps asked, and how the cell ended when it did not finish."""
    if cell.errored:
        return "error"
    text = f"{cell.laps_completed}/{cell.laps_target}"
    pct = f"{100 * cell.completion:.0f}%"
    if cell.off_track:
        text += f" off@{pct}"
    elif cell.stalled:
        text += f" stalled@{pct}"
    elif cell.laps_completed < cell.laps_target:
        text += f" ({pct})"
    if cell.seeds > 1 and not cell.finished:
        text += f", {cell.finished_seeds}/{cell.seeds} seeds finished"
    return text


def _lap_text(cell: Cell) -> str:
    """Best lap and vs ref of a cell, "no lap" when no seed finished."""
    if cell.best_lap_time is None or cell.over_reference is None:
        return "no lap"
    return (f"{_pm(cell.best_lap_time, cell.best_lap_sd, 2, ' s')} "
            f"({_pm(cell.over_reference, cell.over_reference_sd, 1, '%', sign=True)})")


def scorecard_table(cells: dict[tuple, Cell], plant: str, delay: float, agents: list[str],
                    tracks: list[str]) -> str:
    """Tracks as rows, agents as columns; a cell is "best lap s (vs ref) · mean/max |cte| m · laps"."""
    rows = []
    for t in tracks:
        refs = [c.reference_lap_time for a in agents if (c := cells.get((plant, delay, t, a))) and c.reference_lap_time]
        row = [t, _fmt(refs[0] if refs else None, 1)]
        for a in agents:
            c = cells.get((plant, delay, t, a))
            if c is None:
                row.append("-")
            elif c.errored:
                row.append("error")
            else:
                row.append(f"{_lap_text(c)} · {_pm(c.mean_abs_cte, c.mean_abs_cte_sd)}/{_fmt(c.max_abs_cte, 2)} m"
                           f" · {_laps(c)}")
        rows.append(row)
    return markdown_table(["track", "ref lap (s)"] + agents, rows, "lr" + "r" * len(agents))


def main_table(cells: dict[tuple, Cell], plant: str, delay: float, agents: list[str], tracks: list[str]) -> str:
    """Tracks x agents, one row per pair: best lap (s, % over reference), |cte|, laps, solve times."""
    rows = []
    for t in tracks:
        for a in agents:
            c = cells.get((plant, delay, t, a))
            if c is None:
                continue
            rows.append([
                t, _fmt(c.reference_lap_time, 1), a,
                "error" if c.errored else _pm(c.best_lap_time, c.best_lap_sd, 2),
                _pm(c.over_reference, c.over_reference_sd, 1, "%", sign=True),
                _pm(c.mean_abs_cte, c.mean_abs_cte_sd, 2), _fmt(c.max_abs_cte, 2), _laps(c),
                "-" if c.solve_median is None else f"{c.solve_median:.3f} / {_fmt(c.solve_p99, 3)}",
            ])
    header = ["track", "ref lap (s)", "agent", "best lap (s)", "vs ref", "mean abs cte (m)",
              "max abs cte (m)", "laps", "solve ms (median / p99)"]
    return markdown_table(header, rows, "lrlrrrrrr")


def summary_table(cells: dict[tuple, Cell], plant: str, delay: float, agents: list[str], tracks: list[str]) -> str:
    """Agents as rows, each over the tracks it finished: vs ref and mean |cte| (mean ± sd across
    them), worst |cte|; laps over every track."""
    rows = []
    for a in agents:
        s = agent_summary(cells, plant, delay, a, tracks)
        if not s.tracks:
            continue
        rows.append([a, f"{len(s.finished)}/{len(s.tracks)}",
                     _pm(s.over_reference, s.over_reference_sd, 1, "%", sign=True),
                     _pm(s.mean_abs_cte, s.mean_abs_cte_sd, 2), _fmt(s.worst_abs_cte, 2),
                     f"{s.laps_completed}/{s.laps_target}"])
    header = ["agent", "tracks finished", "best lap vs ref", "mean abs cte (m)", "worst abs cte (m)",
              "laps (all tracks)"]
    return markdown_table(header, rows)


def _change(c: Comparison) -> str:
    if c.lap_change is None:
        return "-"
    if abs(c.lap_change) < 0.05:
        return "as fast (within 0.1%)"
    return f"{abs(c.lap_change):.1f}% {'slower' if c.lap_change > 0 else 'faster'}"


def _than(c: Comparison, base: str) -> str:
    """"10.8% slower than mpc's", "as fast as mpc's (within 0.1%)"."""
    text = _change(c)
    return f"as fast as {base}'s (within 0.1%)" if text.startswith("as fast") else f"{text} than {base}'s"


def comparison_table(cells: dict[tuple, Cell], plant: str, delay: float, agents: list[str],
                     tracks: list[str], base: str) -> str | None:
    """Every other agent against ``base`` on the tracks both finished."""
    rows = []
    for a in agents:
        if a == base:
            continue
        c = compare(cells, plant, delay, a, base, tracks)
        missed = len(c.only_b)
        rows.append([a, f"{len(c.tracks)}/{len(tracks)}", _change(c), _fmt(c.cte_a, 2), _fmt(c.cte_b, 2),
                     _fmt(c.cte_ratio, 2, "x"), f"{missed} ({_names(c.only_b)})" if missed else "0"])
    if not rows:
        return None
    header = ["agent", "tracks both finished", f"best lap against {base}", "mean abs cte (m)",
              f"{base}'s mean abs cte (m)", "ratio", f"tracks {base} finished and it did not"]
    return markdown_table(header, rows)


def _challenger(agents: list[str], base: str) -> str | None:
    """The learned policy the headline compares with the baseline: ``ppo``, else the first PPO agent."""
    if "ppo" in agents and base != "ppo":
        return "ppo"
    return next((a for a in agents if a.startswith("ppo") and a != base), None)


def _pair_sentence(c: Comparison, n_tracks: int) -> str:
    """"``a`` against ``b`` on the k tracks both finished (...): ..."."""
    if not c.tracks:
        return f"{c.a} and {c.b} finished no track in common."
    where = _names(c.tracks) if len(c.tracks) < n_tracks else "all of them"
    text = (f"{c.a} against {c.b} on the {_n(len(c.tracks), 'track')} both finished ({where}): best lap "
            f"{_change(c)} on average, mean |cte| {_fmt(c.cte_a, 2)} m against {_fmt(c.cte_b, 2)} m "
            f"({_fmt(c.cte_ratio, 2)} times {c.b}'s)")
    if c.only_b:
        text += f"; {c.a} did not finish {_n(len(c.only_b), 'track')} {c.b} finished ({_names(c.only_b)})"
    if c.only_a:
        text += f"; {c.b} did not finish {_n(len(c.only_a), 'track')} {c.a} finished ({_names(c.only_a)})"
    return text + "."


def _front_sentence(cells: dict[tuple, Cell], plant: str, delay: float, agents: list[str], tracks: list[str]) -> str:
    """The Pareto front of the agents that finished every track, and per track."""
    full = {a: agent_summary(cells, plant, delay, a, tracks) for a in agents}
    complete = {a: (s.over_reference, s.mean_abs_cte) for a, s in full.items()
                if s.tracks and len(s.finished) == len(tracks) and s.over_reference is not None
                and s.mean_abs_cte is not None}
    fronts = track_fronts(cells, plant, delay, agents, tracks)
    counts: dict[str, int] = defaultdict(int)
    for front in fronts.values():
        for a in front:
            counts[a] += 1
    parts = []
    if complete:
        front = pareto_front(complete)
        others = [a for a in complete if a not in front]
        parts.append(f"Pareto front of lap time against mean |cte| among the agents that finished "
                     f"{_all(len(tracks))} (their means over them): **{', '.join(front)}**"
                     + (f" (beaten on both by it: {', '.join(others)})" if others and len(front) == 1 else
                        f" (off the front: {', '.join(others)})" if others else "") + ".")
    else:
        parts.append(f"No agent finished {_all(len(tracks))}, so there is no front over all of them.")
    if counts:
        ranked = sorted(counts.items(), key=lambda kv: (-kv[1], agents.index(kv[0])))
        parts.append("On the front of each track (among the agents that finished it): "
                     + ", ".join(f"{a} on {v} of {len(tracks)}" for a, v in ranked) + ".")
    return " ".join(parts)


def summary_paragraph(cells: dict[tuple, Cell], plant: str, delay: float, agents: list[str],
                      tracks: list[str]) -> str:
    """What the numbers say, generated from them: each comparison over one named set of tracks."""
    out: list[str] = []
    n = len(tracks)
    sums = {a: agent_summary(cells, plant, delay, a, tracks) for a in agents}
    done = [f"{a} {len(s.finished)}/{len(s.tracks)}"
            + (f" (not {_names(t for t in s.tracks if t not in s.finished)})" if 0 < len(s.finished) < len(s.tracks)
               else "") for a, s in sums.items() if s.tracks and len(s.errored) < len(s.tracks)]
    out.append(f"On the {plant} plant with {delay * 1000:.0f} ms actuation delay, tracks finished (every lap of "
               f"every seed, on the track): " + "; ".join(done) + ".")
    broken = [a for a, s in sums.items() if s.tracks and len(s.errored) == len(s.tracks)]
    if broken:
        out.append(f"Every run of {', '.join(broken)} failed with an error (see the Failures section).")
    wins: dict[str, list[str]] = defaultdict(list)
    contested = 0
    for t in tracks:
        cand = [(c.best_lap_time, a) for a in agents if (c := cells.get((plant, delay, t, a))) and c.finished
                and c.best_lap_time is not None]
        if cand:
            contested += 1
            wins[min(cand)[1]].append(t)
    if wins:
        ranked = sorted(wins.items(), key=lambda kv: -len(kv[1]))
        out.append("Fastest lap among the agents that finished each track: "
                   + ", ".join(f"{a} on {len(ts)} of {contested}" + (f" ({_names(ts)})" if len(ts) <= 2 else "")
                               for a, ts in ranked) + ".")
    base = baseline_agent(agents)
    challenger = _challenger(agents, base)
    if challenger:
        out.append(_pair_sentence(compare(cells, plant, delay, challenger, base, tracks), n))
    on, off = LATENCY_PAIR
    if on in agents and off in agents:
        c = compare(cells, plant, delay, off, on, tracks)
        s_on = sums[on]
        text = (f"Latency compensation on ({on}) against off ({off}), on the {_n(len(c.tracks), 'track')} both "
                f"finished" + (f" ({_names(c.tracks)})" if c.tracks else ""))
        if c.tracks:
            text += (f": off is {_change(c)} with {_fmt(c.cte_ratio, 2)} times the mean |cte| "
                     f"({_fmt(c.cte_a, 2)} m against {_fmt(c.cte_b, 2)} m)")
        text += (f"; without it the MPC did not finish {len(c.only_b)} of the {len(s_on.finished)} tracks "
                 f"{on} finished" + (f" ({_names(c.only_b)})" if c.only_b else "") + ".")
        out.append(text)
    out.append(_front_sentence(cells, plant, delay, agents, tracks))
    return " ".join(out)


def headline_paragraph(document: dict[str, Any]) -> str:
    """The report's first paragraph: the MPC against the learned policy, lap speed and cte, at the
    suite's first plant and delay, over the tracks both finished."""
    main = scenario_runs(r for r in document.get("runs", []) if r.get("kind", "main") == "main")
    if not main:
        return "No run of the main grid finished, so there is nothing to compare yet."
    cells = aggregate(main)
    agents = order_agents(r["agent"] for r in main)
    tracks = list(dict.fromkeys(r["track"] for r in main))
    plant = main[0]["plant"]
    delay = float(main[0]["delay"])
    seeds = max(c.seeds for c in cells.values())
    base = baseline_agent(agents)
    challenger = _challenger(agents, base)
    setup = (f"**The answer** ({plant} plant, {delay * 1000:.0f} ms actuation delay, {_n(len(tracks), 'track')}, "
             f"{_n(seeds, 'seed')} each):")
    s_base = agent_summary(cells, plant, delay, base, tracks)
    if challenger is None:
        lines = [setup, f"{base} finished {len(s_base.finished)} of {len(s_base.tracks)} tracks; no learned policy "
                        "was in this suite to compare with."]
    else:
        s_ch = agent_summary(cells, plant, delay, challenger, tracks)
        c = compare(cells, plant, delay, challenger, base, tracks)
        lines = [setup, f"{base} finished {len(s_base.finished)} of {len(s_base.tracks)} tracks and {challenger} "
                        f"{len(s_ch.finished)} of {len(s_ch.tracks)}."]
        if c.tracks:
            lines.append(f"On the {_n(len(c.tracks), 'track')} both finished, {challenger}'s best lap is "
                         f"{_than(c, base)} on average and its mean |cte| is {_fmt(c.cte_ratio, 1)} times "
                         f"{base}'s ({_fmt(c.cte_a, 2)} m against {_fmt(c.cte_b, 2)} m)"
                         + (f"; {challenger} did not finish {_names(c.only_b)}" if c.only_b else "")
                         + (f"; {base} did not finish {_names(c.only_a)}" if c.only_a else "") + ".")
        else:
            lines.append(f"They finished no track in common.")
    lines.append(_front_sentence(cells, plant, delay, agents, tracks))
    return " ".join(lines)


def readme_table(document: dict[str, Any], descriptions: dict[str, str] | None = None) -> str:
    """The README's table at the first plant and delay: per agent over the tracks it finished, and
    against the baseline agent (``mpc``) on the tracks both finished."""
    main = scenario_runs(r for r in document.get("runs", []) if r.get("kind", "main") == "main")
    cells = aggregate(main)
    agents = order_agents(r["agent"] for r in main)
    tracks = list(dict.fromkeys(r["track"] for r in main))
    plant, delay = main[0]["plant"], float(main[0]["delay"])
    base = baseline_agent(agents)
    rows = []
    for a in agents:
        s = agent_summary(cells, plant, delay, a, tracks)
        note = (descriptions or {}).get(a)
        c = compare(cells, plant, delay, a, base, tracks)
        against = "-" if a == base else (
            f"{_change(c)}, {_fmt(c.cte_ratio, 1)}x the \\|cte\\| ({len(c.tracks)})" if c.tracks else "no common track")
        rows.append([f"`{a}`" + (f" ({note})" if note else ""), f"{len(s.finished)}/{len(s.tracks)}",
                     _pm(s.over_reference, None, 1, "%", sign=True), _fmt(s.mean_abs_cte, 2),
                     _fmt(s.worst_abs_cte, 2), against])
    return markdown_table(["agent", "tracks finished", "best lap vs ref", "mean \\|cte\\| (m)", "worst \\|cte\\| (m)",
                           f"against `{base}` on the tracks both finished (how many)"], rows)


def _sweep_cell(c: Cell | None) -> str:
    if c is None:
        return "-"
    if c.errored:
        return "error"
    if c.best_lap_time is None:
        return f"{'off' if c.off_track else 'stalled' if c.stalled else 'no lap'}@{100 * c.completion:.0f}%"
    return (f"{_pm(c.best_lap_time, c.best_lap_sd, 1)} / {_pm(c.mean_abs_cte, c.mean_abs_cte_sd, 2)}"
            + ("" if c.finished else f" ({c.finished_seeds}/{c.seeds} seeds)"))


def sweep_table(runs: list[dict[str, Any]], plant: str, track: str, agents: list[str]) -> str | None:
    """Delay sweep on one track: agents as rows, delays as columns, "best lap s / mean |cte| m"."""
    sel = [r for r in runs if r["plant"] == plant and r["track"] == track and r["agent"] in agents
           and r.get("kind") == "sweep"]
    delays = sorted({float(r["delay"]) for r in sel})
    if not delays:
        return None
    cells = aggregate(sel)
    rows = [[a] + [_sweep_cell(cells.get((plant, d, track, a))) for d in delays] for a in agents]
    return markdown_table(["agent"] + [f"{d:.2f} s" for d in delays], rows)


def sweep_paragraph(runs: list[dict[str, Any]], agents: list[str]) -> str:
    """Which delays each sweep agent finishes (every seed), and how its error grows."""
    sweep = [r for r in runs if r.get("kind") == "sweep"]
    cells = aggregate(sweep)
    parts = []
    for a in agents:
        cs = sorted((c for c in cells.values() if c.agent == a), key=lambda c: c.delay)
        if not cs:
            continue
        if all(c.errored for c in cs):
            parts.append(f"{a} failed with an error at every delay")
            continue
        clean = [c for c in cs if c.finished]
        if not clean:
            parts.append(f"{a} finished at no delay")
            continue
        delays = ", ".join(f"{c.delay:.2f}" for c in clean)
        lo, hi = clean[0], clean[-1]
        if lo is hi:
            parts.append(f"{a} finished only at {delays} s (mean |cte| {lo.mean_abs_cte:.2f} m)")
        else:
            parts.append(f"{a} finished at {delays} s (mean |cte| {lo.mean_abs_cte:.2f} m at "
                         f"{lo.delay:.2f} s, {hi.mean_abs_cte:.2f} m at {hi.delay:.2f} s)")
    return ("In the delay sweep, " + "; ".join(parts) + ".") if parts else ""


def _load(values: Any) -> str:
    return "/".join(f"{v:.1f}" for v in values) if values else "?"


def _median(values: list[float | None]) -> float | None:
    import statistics

    v = [x for x in values if x is not None]
    return statistics.median(v) if v else None


def _max(values: list[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return max(v) if v else None


def solver_table(runs: list[dict[str, Any]]) -> str | None:
    """Solve times per agent over all its runs: medians of the run medians and p99s, worst max (ms),
    solves that fell back to the shifted plan or braking, and the solver variant."""
    rows = []
    for a in order_agents(r["agent"] for r in runs):
        rs = [r for r in runs if r["agent"] == a and r.get("error") is None and r.get("solve_ms")]
        if not rs:
            continue
        med = _median([r["solve_ms"].get("median") for r in rs])
        p99 = _median([r["solve_ms"].get("p99") for r in rs])
        mx = max((r["solve_ms"]["max"] for r in rs if r["solve_ms"].get("max") is not None), default=None)
        solves = sum(int((r.get("solver") or {}).get("solves") or 0) for r in rs)
        names = list(dict.fromkeys(str((r.get("solver") or {}).get("solver")) for r in rs
                                   if (r.get("solver") or {}).get("solver"))) or ["-"]
        rows.append([a, ", ".join(names), str(solves), _fmt(med, 3), _fmt(p99, 3), _fmt(mx, 3),
                     str(sum(int(r.get("failures") or 0) for r in rs))])
    if not rows:
        return None
    return markdown_table(["agent", "solver", "solves", "median ms", "p99 ms (median of runs)", "worst max ms",
                           "fallbacks"], rows, "llrrrrr")


def solver_line(document: dict[str, Any]) -> str | None:
    """The solver variants of the MPC agents and whether they ran compiled (``document["solvers"]``)."""
    info = document.get("solvers")
    if not info or not info.get("variants"):
        return None
    variants = sorted({v for vs in info["variants"].values() for v in vs if v.startswith(("sqp", "ipopt"))})
    if not variants:
        return None
    compiled = all(v.startswith(("sqp_c", "ipopt")) for v in variants)
    text = f"MPC solver: {', '.join(variants)} "
    if compiled:
        text += f"(the compiled fast path, C compiler `{info.get('compiler')}`)"
    else:
        text += (f"(**{info.get('uncompiled_runs', '?')} run(s) used the uncompiled SQP**, "
                 + ("no C compiler found" if info.get("compiler") is None else "compiling failed")
                 + ": their solve times are several times those of the compiled `sqp_c`)")
    return text


def highway_paragraph(checks: list[dict[str, Any]]) -> str:
    """One sentence per agent of the external check."""
    parts = []
    for c in checks:
        if c.get("error"):
            parts.append(f"{c.get('agent')} failed ({str(c['error'])[:120]})")
            continue
        end = "left the road" if c["off_road"] else "stayed on the road"
        parts.append(f"{c['agent']} drove {c['laps']:.2f} laps ({c['progress']:.0f} m) in {c['sim_time']:.0f} s at "
                     f"{c['mean_speed']:.1f} m/s mean with a mean lane-centre error of "
                     f"{c['mean_abs_lane_error']:.2f} m (max {c['max_abs_lane_error']:.2f} m) and {end}")
    return ("On highway-env's racetrack-v0, " + "; ".join(parts) + ".") if parts else ""


def highway_table(checks: list[dict[str, Any]]) -> str:
    """The external check on highway-env's racetrack-v0, one row per agent."""
    rows = []
    for c in checks:
        if c.get("error"):
            rows.append([c.get("agent", "?"), "-", "error: " + str(c["error"])[:80], "-", "-", "-", "-", "-", "-"])
            continue
        laps = c.get("lap_times") or []
        rows.append([c["agent"], f"{c.get('lane', '?')} ({c.get('lane_length', 0):.0f} m)",
                     _fmt(c["mean_abs_lane_error"], 2), _fmt(c["max_abs_lane_error"], 2),
                     f"{c['progress']:.0f} m ({c['laps']:.2f} laps)", _fmt(min(laps) if laps else None, 2),
                     _fmt(c["mean_speed"], 1), "yes" if c["off_road"] else "no", _fmt(c["sim_time"], 1)])
    return markdown_table(["agent", "lane (loop)", "mean abs lane-centre error (m)", "max (m)", "progress",
                           "full lap (s)", "mean speed (m/s)", "left the road", "time (s)"], rows)


def external_paragraph(runs: list[dict[str, Any]]) -> str:
    """A line per external controller (agent ``external=<URL>``, or a run marked ``external``):
    its runs and its wall-clock reply latency, median of the runs' medians and worst p99, ms
    (its "solve ms" in the tables: the controller's time, its own sleep and the round trip)."""
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        if str(r.get("agent", "")).startswith("external=") or r.get("external"):
            groups[r["agent"]].append(r)
    lines = []
    for agent, rs in groups.items():
        lat = [r.get("solve_ms") or {} for r in rs]
        med, p99 = _median([x.get("median") for x in lat]), _max([x.get("p99") for x in lat])
        failed = sum(1 for r in rs if r.get("error"))
        lines.append(f"- `{agent}`: external controller driven over the Udacity simulator's protocol, {len(rs)} run(s)"
                     + (f" ({failed} stopped by an error)" if failed else "")
                     + f"; reply latency (wall clock) median {_fmt(med, 2)} ms, p99 {_fmt(p99, 2)} ms.")
    return "\n".join(lines)


def _seeds_line(cells: dict[tuple, Cell], suite: dict[str, Any]) -> str:
    """How many seeds each figure rests on."""
    counts = sorted({c.seeds for c in cells.values()})
    asked = suite.get("seeds", counts[-1] if counts else 1)
    each = "/".join(str(c) for c in counts) if counts else "0"
    text = (f"Seeds: {asked} asked per agent, track and delay (seed k starts the car at offset k); each table "
            f"cell rests on {each} run(s)")
    if asked > 1:
        text += (": a cell shows the mean over its seeds ± their standard deviation, an agent's figure over "
                 "tracks the mean over its cells ± the standard deviation across tracks")
    else:
        text += "; an agent's figure over tracks is the mean over its cells ± the standard deviation across tracks"
    return text + "."


def _header(document: dict[str, Any], cells: dict[tuple, Cell]) -> list[str]:
    runs = document.get("runs", [])
    env = document.get("environment", {})
    suite = document.get("suite", {})
    vehicle = document.get("vehicle", {})
    v = env.get("versions", {})
    lines = [f"Command: `{env.get('command', 'python benchmarks/run_benchmark.py')}`  ",
             f"Suite: {suite.get('name', '?')}; {_n(len(runs), 'run')} of {suite.get('runs', len(runs))}, "
             f"{env.get('jobs', '?')} processes, wall time {_fmt(env.get('wall_time'), 1)} s, started "
             f"{env.get('started', '?')}"
             + (f" (resumed: {env['resumed']} tasks had finished in an earlier process, its wall time not counted)"
                if env.get("resumed") else "") + "  ",
             f"Versions: mpc-gym {v.get('mpc-gym', '?')} (commit {v.get('mpc-gym commit', '?')}), gymnasium "
             f"{v.get('gymnasium', '?')}, casadi {v.get('casadi', '?')}, stable-baselines3 "
             f"{v.get('stable-baselines3', '?')}, highway-env {v.get('highway-env', '?')}, Python "
             f"{v.get('python', '?')}; {env.get('cores', '?')} cores ({env.get('platform', '')}), load average "
             f"{_load(env.get('load_average_at_start'))} at the start  ",
             f"Car: mu {vehicle.get('mu')}, top speed {vehicle.get('top_speed')} m/s, max accel "
             f"{vehicle.get('max_accel')} m/s^2, max brake {vehicle.get('max_brake')} m/s^2, wheelbase "
             f"{vehicle.get('wheelbase')} m, mass {vehicle.get('mass')} kg  "]
    solver = solver_line(document)
    if solver:
        lines.append(solver + "  ")
    lines.append(_seeds_line(cells, suite) + "  ")
    laps = suite.get("laps", "?")
    start = ("1 lap from a standing start (its time includes the start)" if laps == 1
             else f"{laps} laps from a standing start (the best lap is a flying lap)")
    lines.append(f"Episodes: {start}. A run **finished** when it drove every lap without an error and without "
                 "leaving the track; 'vs ref' is the best lap over the quasi-steady-state centre-line lap of the "
                 "same car (`mpc_gym.reference_lap_time`); 'laps' counts laps completed (off@x%: left the track "
                 "after x% of the distance; stalled@x%: no progress for 30 s).")
    return lines


def render_report(document: dict[str, Any], plots: list[str] | None = None) -> str:
    """The whole ``report.md`` for a results document; ``plots`` are PNG names beside it (the
    headline figure, when among them, comes right after the first paragraph)."""
    runs = document.get("runs", [])
    env = document.get("environment", {})
    suite = document.get("suite", {})
    plots = list(plots or [])
    main = scenario_runs(r for r in runs if r.get("kind", "main") == "main")  # robustness runs: their own section
    cells = aggregate(main)
    agents = order_agents(r["agent"] for r in main)
    tracks = list(dict.fromkeys(r["track"] for r in main))
    lines = ["# mpc-gym benchmark report", "", headline_paragraph(document), ""]
    if HEADLINE_PLOT in plots:
        lines += [f"![lap time against cross-track error, per agent and track]({HEADLINE_PLOT})", "",
                  "Lap time against cross-track error: a small marker per track the agent finished (x: did not "
                  "finish, at the top, at the mean |cte| of its runs), a large one per agent at its mean over the "
                  "tracks it finished with ± one standard deviation across them (hollow: it did not finish them "
                  "all); the dashed line (a ring, when it is one agent) marks the Pareto front of the agents that finished every track.", ""]
    lines += _header(document, cells)
    if env.get("interrupted"):
        lines += ["", f"**Interrupted** by {env['interrupted']} after {len(runs)} of {suite.get('runs', '?')} runs: "
                  "the tables hold the runs that finished. Finish the suite with "
                  "`python benchmarks/run_benchmark.py --resume <this folder>`."]
    for note in suite.get("notes", []) or []:
        lines += ["", f"Note: {note}"]
    for plant in list(dict.fromkeys(sorted((r["plant"] for r in main), key=lambda p: p != "dynamic"))):
        for delay in sorted({float(r["delay"]) for r in main if r["plant"] == plant}):
            base = baseline_agent(agents)
            lines += ["", f"## {plant.capitalize()} plant, delay {delay:.2f} s", "",
                      summary_paragraph(cells, plant, delay, agents, tracks), "",
                      "Per agent, over the tracks **it finished** (best lap vs ref, mean and worst |cte| of "
                      "those tracks only: mean ± standard deviation across them; laps over every track):", "",
                      summary_table(cells, plant, delay, agents, tracks)]
            table = comparison_table(cells, plant, delay, agents, tracks, base)
            if table:
                lines += ["", f"Against {base}, each agent on the tracks **both finished** (best lap: mean over "
                          f"those tracks of the agent's over {base}'s; mean |cte|: means over those tracks):", "",
                          table]
            lines += ["", "Per track: best lap (vs ref) · mean / max |cte| of **every run, finished or not** · laps "
                      "completed.", "", scorecard_table(cells, plant, delay, agents, tracks), "",
                      "<details><summary>All figures, one row per track and agent (mean |cte| of every run)"
                      "</summary>", "", main_table(cells, plant, delay, agents, tracks), "", "</details>"]
            from .racing import racing_section  # the racing table beside the tracking one (imports this module)

            lines += racing_section(main, plant, delay)
    sweep = [r for r in runs if r.get("kind") == "sweep"]
    if sweep:
        track = sweep[0]["track"]
        sagents = order_agents(r["agent"] for r in sweep)
        table = sweep_table(runs, sweep[0]["plant"], track, sagents)
        if table:
            lines += ["", f"## Delay sweep on {track} ({sweep[0]['plant']} plant, {sweep[0].get('laps', '?')} laps)",
                      "", "Best lap (s) / mean |cte| (m) of every run against the actuation delay "
                      "(off@x% / stalled@x%: no lap).", "", sweep_paragraph(runs, sagents), "", table]
    solver = solver_table(runs)
    if solver:
        lines += ["", "## Solve times", "",
                  (solver_line(document) or "") + ". Wall time of each solve, measured by the agent around its "
                  f"solver call, over every run, with {env.get('jobs', '?')} benchmark processes on "
                  f"{env.get('cores', '?')} cores (load average {_load(env.get('load_average_at_start'))} at the "
                  f"start, {_load(env.get('load_average'))} at the end): when processes outnumber cores, p99 and "
                  "max include preemption by the scheduler; the MPC's own speed benchmark "
                  "(`benchmarks/mpc_speed.py`) gives the figures on a quiet core.", "", solver]
    lines += robustness_section(document, plots)
    external = external_paragraph(runs)
    if external:
        lines += ["", "## External controllers", "", external]
    checks = document.get("highway_check") or []
    lines += ["", "## External check: highway-env racetrack-v0", ""]
    if checks:
        lines.append("highway-env's own environment and car model (kinematic bicycle, 5 m, no tyre model), "
                     "not ours: a wrapper delays their continuous action by 100 ms, an adapter turns their "
                     "Kinematics observation (absolute x, y, vx, vy, heading) and lane geometry (centre points "
                     "of the lane the car starts in, every 5 m ahead) into our agent's observation. The lane-"
                     "centre error is highway-env's own `lane.local_coordinates` lateral offset from that lane.")
        lines += ["", highway_paragraph(checks), "", highway_table(checks)]
    else:
        lines.append("Not run in this suite (`--highway` adds it).")
    errors = [r for r in runs if r.get("error")]
    other = [(what, c) for what, cs in (("highway-env check", checks), ("GIF", document.get("media") or []))
             for c in cs if c.get("error")]
    if errors or other:
        lines += ["", "## Failures", ""]
        seen: dict[str, list[str]] = defaultdict(list)
        for r in errors:
            seen[r["error"]].append(f"{r['agent']}/{r['track']}/{float(r['delay']):.2f}s/seed {r.get('seed', 0)}")
        for what, c in other:
            seen[c["error"]].append(f"{what} of {c.get('agent', '?')}")
        for err, where in seen.items():
            lines.append(f"- `{err[:300]}` in {len(where)} run(s): {', '.join(where[:6])}"
                         + (" ..." if len(where) > 6 else ""))
    media = [m for m in document.get("media") or [] if m.get("file")]
    rest = [p for p in plots if p not in (HEADLINE_PLOT, ROBUSTNESS_PLOT)]
    if rest or media:
        lines += ["", "## Plots", ""]
        for p in rest:
            lines.append(f"![{p}]({p})")
        for m in media:
            lines += ["", f"One lap of {m.get('agent', 'the MPC')}" + (f" on {m['track']}" if m.get("track") else "")
                      + ": the centre line ahead in yellow and, for an agent that plans (the MPC), its predicted "
                      "path in green and the path it tracks in orange, each named in the legend at the bottom of "
                      "the frame:", "",
                      f"![{m['file']}]({m['file']})"]
    return "\n".join(lines) + "\n"
