"""``report.md`` from a results document: tables per plant and delay, a generated summary.

Everything is computed from the results document alone (:func:`render_report`), so a report can
be regenerated from any ``results.json``. Cells aggregate the seeds of an (agent, track): best
lap = fastest over seeds, mean |cte| = mean over seeds, max |cte| = worst, completion = mean.
Units: s, m, m/s, ms.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from typing import Any, Iterable

__all__ = ["aggregate", "render_report", "summary_paragraph", "markdown_table", "main_table", "external_paragraph"]


def _fmt(value: float | None, digits: int = 2, suffix: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}{suffix}"


def markdown_table(header: list[str], rows: Iterable[list[str]], align: str | None = None) -> str:
    """A GitHub-flavoured Markdown table; ``align`` is one of "l"/"r" per column."""
    rows = list(rows)
    align = align or "l" + "r" * (len(header) - 1)
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def aggregate(runs: list[dict[str, Any]]) -> dict[tuple, dict[str, Any]]:
    """Cells keyed by (plant, delay, track, agent): seeds folded (see the module docstring)."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        groups[(r["plant"], float(r["delay"]), r["track"], r["agent"])].append(r)
    cells: dict[tuple, dict[str, Any]] = {}
    for key, rs in groups.items():
        ok = [r for r in rs if r.get("error") is None]
        bests = [r["best_lap_time"] for r in ok if r.get("best_lap_time") is not None]
        refs = [r["reference_lap_time"] for r in rs if r.get("reference_lap_time")]
        best = min(bests) if bests else None
        ref = refs[0] if refs else None
        laps_target = rs[0].get("laps") or 0
        cells[key] = {
            "runs": len(rs),
            "errors": [r["error"] for r in rs if r.get("error")],
            "best_lap_time": best,
            "reference_lap_time": ref,
            "over_reference": (100.0 * (best / ref - 1.0)) if best is not None and ref else None,
            "mean_abs_cte": statistics.fmean(r["mean_abs_cte"] for r in ok) if ok else None,
            "max_abs_cte": max(r["max_abs_cte"] for r in ok) if ok else None,
            "completion": statistics.fmean((r.get("completion") or 0.0) for r in ok) if ok else 0.0,
            "laps_completed": sum(r["laps_completed"] for r in ok),
            "laps_target": laps_target * len(rs),
            "off_track": sum(1 for r in ok if r.get("off_track")),
            "stalled": sum(1 for r in ok if r.get("stalled")),
            "mean_speed": statistics.fmean(r["mean_speed"] for r in ok) if ok else None,
            "solve_median": _median([(r.get("solve_ms") or {}).get("median") for r in ok]),
            "solve_p99": _max([(r.get("solve_ms") or {}).get("p99") for r in ok]),
            "solve_max": _max([(r.get("solve_ms") or {}).get("max") for r in ok]),
            "failures": sum(int(r.get("failures") or 0) for r in ok),
        }
    return cells


def _median(values: list[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return statistics.median(v) if v else None


def _max(values: list[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return max(v) if v else None


def _completion(cell: dict[str, Any]) -> str:
    if cell["errors"] and cell["runs"] == len(cell["errors"]):
        return "error"
    text = f"{cell['laps_completed']}/{cell['laps_target']}"
    if cell["off_track"]:
        text += f" off@{100 * cell['completion']:.0f}%"
    elif cell.get("stalled"):
        text += f" stalled@{100 * cell['completion']:.0f}%"
    elif cell["laps_completed"] < cell["laps_target"]:
        text += f" ({100 * cell['completion']:.0f}%)"
    return text


def _order(values: Iterable[str], preferred: Iterable[str]) -> list[str]:
    vals = list(dict.fromkeys(values))
    pref = [p for p in preferred if p in vals]
    return pref + [v for v in vals if v not in pref]


def main_table(cells: dict[tuple, dict[str, Any]], plant: str, delay: float, agents: list[str],
               tracks: list[str]) -> str:
    """Tracks x agents, one row per pair: best lap (s, % over reference), |cte|, completion."""
    rows = []
    for t in tracks:
        for a in agents:
            c = cells.get((plant, delay, t, a))
            if c is None:
                continue
            errored = c["errors"] and c["runs"] == len(c["errors"])
            rows.append([
                t, _fmt(c["reference_lap_time"], 1), a,
                "error" if errored else _fmt(c["best_lap_time"], 2),
                _fmt(c["over_reference"], 1, "%") if c["over_reference"] is None else f"{c['over_reference']:+.1f}%",
                _fmt(c["mean_abs_cte"], 2), _fmt(c["max_abs_cte"], 2), _completion(c),
                "-" if c["solve_median"] is None else f"{c['solve_median']:.3f} / {c['solve_p99']:.3f}",
            ])
    header = ["track", "ref lap (s)", "agent", "best lap (s)", "vs ref", "mean abs cte (m)",
              "max abs cte (m)", "laps", "solve ms (median / p99)"]
    return markdown_table(header, rows, "lrlrrrrrr")


def scorecard_table(cells: dict[tuple, dict[str, Any]], plant: str, delay: float, agents: list[str],
                    tracks: list[str]) -> str:
    """Tracks as rows, agents as columns; a cell is "best lap s (vs ref) · mean/max |cte| m · laps"."""
    rows = []
    for t in tracks:
        ref = next((cells[(plant, delay, t, a)]["reference_lap_time"] for a in agents
                    if (plant, delay, t, a) in cells and cells[(plant, delay, t, a)]["reference_lap_time"]), None)
        row = [t, _fmt(ref, 1)]
        for a in agents:
            c = cells.get((plant, delay, t, a))
            if c is None:
                row.append("-")
            elif c["errors"] and c["runs"] == len(c["errors"]):
                row.append("error")
            else:
                lap = (f"{c['best_lap_time']:.2f} s ({c['over_reference']:+.1f}%)"
                       if c["best_lap_time"] is not None and c["over_reference"] is not None else "no lap")
                row.append(f"{lap} · {_fmt(c['mean_abs_cte'], 2)}/{_fmt(c['max_abs_cte'], 2)} m · {_completion(c)}")
        rows.append(row)
    return markdown_table(["track", "ref lap (s)"] + agents, rows, "lr" + "r" * len(agents))


def summary_table(cells: dict[tuple, dict[str, Any]], plant: str, delay: float, agents: list[str],
                  tracks: list[str]) -> str:
    """Agents as rows: tracks finished, mean % over reference, mean and worst |cte|, laps."""
    rows = []
    for a in agents:
        cs = [cells[(plant, delay, t, a)] for t in tracks if (plant, delay, t, a) in cells]
        if not cs:
            continue
        finished = [c for c in cs if c["laps_completed"] >= c["laps_target"] and not c["off_track"]]
        over = [c["over_reference"] for c in finished if c["over_reference"] is not None]
        ctes = [c["mean_abs_cte"] for c in cs if c["mean_abs_cte"] is not None]
        maxes = [c["max_abs_cte"] for c in cs if c["max_abs_cte"] is not None]
        rows.append([
            a, f"{len(finished)}/{len(cs)}",
            f"{statistics.fmean(over):+.1f}%" if over else "-",
            _fmt(statistics.fmean(ctes) if ctes else None, 2), _fmt(max(maxes) if maxes else None, 2),
            f"{sum(c['laps_completed'] for c in cs)}/{sum(c['laps_target'] for c in cs)}",
        ])
    header = ["agent", "tracks finished", "mean best lap vs ref (finished)", "mean abs cte (m)",
              "worst abs cte (m)", "laps"]
    return markdown_table(header, rows)


def summary_paragraph(cells: dict[tuple, dict[str, Any]], plant: str, delay: float, agents: list[str],
                      tracks: list[str]) -> str:
    """A few sentences of what the numbers say, generated from them."""
    def cell(t: str, a: str) -> dict[str, Any] | None:
        return cells.get((plant, delay, t, a))

    def finished(c: dict[str, Any] | None) -> bool:
        return bool(c) and c["laps_completed"] >= c["laps_target"] and not c["off_track"]

    out: list[str] = []
    stats = {}
    for a in agents:
        cs = [cell(t, a) for t in tracks]
        fin = [c for c in cs if finished(c)]
        over = [c["over_reference"] for c in fin if c["over_reference"] is not None]
        ctes = [c["mean_abs_cte"] for c in fin if c["mean_abs_cte"] is not None]
        stats[a] = {"fin": len(fin), "n": sum(1 for c in cs if c), "over": statistics.fmean(over) if over else None,
                    "cte": statistics.fmean(ctes) if ctes else None,
                    "errors": sum(1 for c in cs if c and c["errors"])}
    full = [a for a in agents if stats[a]["n"] and stats[a]["fin"] == stats[a]["n"]]
    out.append(f"On the {plant} plant with {delay * 1000:.0f} ms actuation delay, "
               + (f"{', '.join(full)} finished every lap on all {len(tracks)} tracks" if full
                  else "no agent finished every lap on every track") + ".")
    partial = [f"{a} ({stats[a]['fin']}/{stats[a]['n']})" for a in agents if stats[a]["n"] and a not in full
               and not stats[a]["errors"] == stats[a]["n"]]
    if partial:
        out.append(f"Tracks finished by the others: {', '.join(partial)}.")
    broken = [a for a in agents if stats[a]["n"] and stats[a]["errors"] == stats[a]["n"]]
    if broken:
        out.append(f"Every run of {', '.join(broken)} failed with an error (see the failures section).")
    # Speed: per-track winners among agents that finished.
    wins: dict[str, int] = defaultdict(int)
    for t in tracks:
        cand = [(cell(t, a)["best_lap_time"], a) for a in agents if finished(cell(t, a))
                and cell(t, a)["best_lap_time"] is not None]
        if cand:
            wins[min(cand)[1]] += 1
    if wins:
        ranked = sorted(wins.items(), key=lambda kv: -kv[1])
        out.append("Fastest lap: " + ", ".join(f"{a} on {n} track{'s' if n > 1 else ''}" for a, n in ranked) + ".")
    overs = {a: s["over"] for a, s in stats.items() if s["over"] is not None}
    if overs:
        out.append("Best laps against the quasi-steady-state reference, averaged over the tracks each finished: "
                   + ", ".join(f"{a} {v:+.1f}%" for a, v in sorted(overs.items(), key=lambda kv: kv[1])) + ".")
    ctes = {a: s["cte"] for a, s in stats.items() if s["cte"] is not None}
    if ctes:
        best = min(ctes, key=ctes.get)
        out.append(f"Closest to the centre line on the tracks each finished: {best} (mean |cte| {ctes[best]:.2f} m); "
                   + ", ".join(f"{a} {v:.2f} m" for a, v in sorted(ctes.items(), key=lambda kv: kv[1]) if a != best) + ".")
    if "mpc" in stats and "mpc_nocomp" in stats and stats["mpc"]["cte"] and stats["mpc_nocomp"]["cte"]:
        m, n = stats["mpc"], stats["mpc_nocomp"]
        ratio = n["cte"] / m["cte"]
        out.append(f"Switching the MPC's latency compensation off changes its mean |cte| by a factor {ratio:.2f} "
                   f"and tracks finished from {m['fin']} to {n['fin']} of {m['n']}.")
    if "mpc" in stats and "ppo" in stats and stats["ppo"]["n"] and not stats["ppo"]["errors"] == stats["ppo"]["n"]:
        pairs = [(cell(t, "ppo"), cell(t, "mpc")) for t in tracks]
        both = [(p, m) for p, m in pairs if finished(p) and finished(m)]
        if both:
            lap = statistics.fmean(p["best_lap_time"] / m["best_lap_time"] for p, m in both)
            cte = statistics.fmean(p["mean_abs_cte"] / max(m["mean_abs_cte"], 1e-9) for p, m in both)
            faster = "faster" if lap < 1 else "slower"
            out.append(f"PPO against the MPC on the {len(both)} tracks both finished: best lap {abs(lap - 1) * 100:.1f}% "
                       f"{faster} on average, mean |cte| {cte:.2f} times the MPC's.")
    return " ".join(out)


def sweep_table(runs: list[dict[str, Any]], plant: str, track: str, agents: list[str]) -> str | None:
    """Delay sweep on one track: agents as rows, delays as columns, "best lap s / mean |cte| m"."""
    sel = [r for r in runs if r["plant"] == plant and r["track"] == track and r["agent"] in agents
           and r.get("kind") == "sweep"]
    delays = sorted({float(r["delay"]) for r in sel})
    if not delays:
        return None
    rows = []
    for a in agents:
        row = [a]
        for d in delays:
            rs = [r for r in sel if r["agent"] == a and float(r["delay"]) == d]
            if not rs:
                row.append("-")
                continue
            r = rs[0]
            if r.get("error"):
                row.append("error")
            elif r.get("best_lap_time") is None:
                row.append(f"off@{100 * (r.get('completion') or 0):.0f}%")
            else:
                row.append(f"{r['best_lap_time']:.1f} / {r['mean_abs_cte']:.2f}"
                           + (" off" if r.get("off_track") else ""))
        rows.append(row)
    return markdown_table(["agent"] + [f"{d:.2f} s" for d in delays], rows)


def _load(values: Any) -> str:
    return "/".join(f"{v:.1f}" for v in values) if values else "?"


def solver_table(runs: list[dict[str, Any]]) -> str | None:
    """Solve times per agent over all its runs: medians of the run medians and p99s, worst max (ms),
    solves that fell back to the shifted plan or braking, and the solver's name."""
    rows = []
    for a in dict.fromkeys(r["agent"] for r in runs):
        rs = [r for r in runs if r["agent"] == a and r.get("error") is None and r.get("solve_ms")]
        if not rs:
            continue
        med = _median([r["solve_ms"].get("median") for r in rs])
        p99 = _median([r["solve_ms"].get("p99") for r in rs])
        mx = _max([r["solve_ms"].get("max") for r in rs])
        solves = sum(int((r.get("solver") or {}).get("solves") or 0) for r in rs)
        name = next(((r.get("solver") or {}).get("solver") for r in rs if (r.get("solver") or {}).get("solver")), "-")
        rows.append([a, str(name), str(solves), _fmt(med, 3), _fmt(p99, 3), _fmt(mx, 3),
                     str(sum(int(r.get("failures") or 0) for r in rs))])
    if not rows:
        return None
    return markdown_table(["agent", "solver", "solves", "median ms", "p99 ms (median of runs)", "worst max ms",
                           "fallbacks"], rows, "llrrrrr")


def sweep_paragraph(runs: list[dict[str, Any]], agents: list[str]) -> str:
    """Which delays each sweep agent still laps cleanly, and how its error grows."""
    sweep = [r for r in runs if r.get("kind") == "sweep"]
    parts = []
    for a in agents:
        rs = sorted((r for r in sweep if r["agent"] == a), key=lambda r: r["delay"])
        if not rs:
            continue
        if all(r.get("error") for r in rs):
            parts.append(f"{a} failed with an error at every delay")
            continue
        clean = [r for r in rs if r.get("error") is None and r.get("best_lap_time") is not None
                 and not r.get("off_track")]
        if not clean:
            parts.append(f"{a} completed no clean lap at any delay")
            continue
        delays = ", ".join(f"{r['delay']:.2f}" for r in clean)
        lo, hi = clean[0], clean[-1]
        if lo is hi:
            parts.append(f"{a} lapped cleanly only at {delays} s (mean |cte| {lo['mean_abs_cte']:.2f} m)")
        else:
            parts.append(f"{a} lapped cleanly at {delays} s (mean |cte| {lo['mean_abs_cte']:.2f} m at "
                         f"{lo['delay']:.2f} s, {hi['mean_abs_cte']:.2f} m at {hi['delay']:.2f} s)")
    return ("In the delay sweep, " + "; ".join(parts) + ".") if parts else ""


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


def render_report(document: dict[str, Any], plots: list[str] | None = None) -> str:
    """The whole ``report.md`` for a results document; ``plots`` are PNG names beside it."""
    runs = document.get("runs", [])
    env = document.get("environment", {})
    suite = document.get("suite", {})
    vehicle = document.get("vehicle", {})
    preferred = ("mpc", "mpc_udacity", "mpc_nocomp", "ppo", "ppo_bc", "pure_pursuit")
    main = [r for r in runs if r.get("kind", "main") == "main"]
    cells = aggregate(main)
    agents = _order((r["agent"] for r in main), preferred)
    tracks = list(dict.fromkeys(r["track"] for r in main))
    lines = ["# mpc-gym benchmark report", ""]
    v = env.get("versions", {})
    lines.append(f"Command: `{env.get('command', 'python benchmarks/run_benchmark.py')}`  ")
    lines.append(f"Suite: {suite.get('name', '?')}, {len(runs)} runs, {env.get('jobs', '?')} processes, "
                 f"wall time {_fmt(env.get('wall_time'), 1)} s, started {env.get('started', '?')}  ")
    lines.append(f"Versions: mpc-gym {v.get('mpc-gym', '?')} (commit {v.get('mpc-gym commit', '?')}), gymnasium {v.get('gymnasium', '?')}, "
                 f"casadi {v.get('casadi', '?')}, stable-baselines3 {v.get('stable-baselines3', '?')}, "
                 f"highway-env {v.get('highway-env', '?')}, Python {v.get('python', '?')}; "
                 f"{env.get('cores', '?')} cores ({env.get('platform', '')})  ")
    lines.append(f"Car: mu {vehicle.get('mu')}, top speed {vehicle.get('top_speed')} m/s, max accel "
                 f"{vehicle.get('max_accel')} m/s^2, max brake {vehicle.get('max_brake')} m/s^2, wheelbase "
                 f"{vehicle.get('wheelbase')} m, mass {vehicle.get('mass')} kg  ")
    laps = suite.get("laps", "?")
    start = ("1 lap from a standing start (its time includes the start)" if laps == 1
             else f"{laps} laps from a standing start (the best lap is a flying lap)")
    lines.append(f"Episodes: {start}, "
                 f"{suite.get('seeds', 1)} seed(s) of the start offset; 'vs ref' is the best lap over the "
                 "quasi-steady-state centre-line lap of the same car (`mpc_gym.reference_lap_time`), "
                 "'laps' counts laps completed (off@x%: left the track after x% of the distance; stalled@x%: no progress for 30 s).")
    if env.get("interrupted"):
        lines += ["", f"**Interrupted** by {env['interrupted']} after {len(runs)} of {suite.get('runs', '?')} runs: "
                  "the tables hold the runs that finished. Finish the suite with "
                  "`python benchmarks/run_benchmark.py --resume <this folder>`."]
    for note in suite.get("notes", []) or []:
        lines += ["", f"Note: {note}"]
    for plant in _order((r["plant"] for r in main), ("dynamic", "kinematic")):
        for delay in sorted({float(r["delay"]) for r in main if r["plant"] == plant}):
            lines += ["", f"## {plant.capitalize()} plant, delay {delay:.2f} s", ""]
            lines.append(summary_paragraph(cells, plant, delay, agents, tracks))
            lines += ["", "Per track: best lap (over the reference lap) · mean / max |cte| · laps completed.", "",
                      scorecard_table(cells, plant, delay, agents, tracks), "",
                      "Per agent, over the tracks:", "", summary_table(cells, plant, delay, agents, tracks), "",
                      "<details><summary>All figures, one row per track and agent</summary>", "",
                      main_table(cells, plant, delay, agents, tracks), "", "</details>"]
    sweep = [r for r in runs if r.get("kind") == "sweep"]
    if sweep:
        track = sweep[0]["track"]
        sagents = _order((r["agent"] for r in sweep), preferred)
        table = sweep_table(runs, sweep[0]["plant"], track, sagents)
        if table:
            lines += ["", f"## Delay sweep on {track} ({sweep[0]['plant']} plant)", "",
                      "Best lap (s) / mean |cte| (m) against the actuation delay.", "",
                      sweep_paragraph(runs, sagents), "", table]
    solver = solver_table(runs)
    if solver:
        lines += ["", "## Solve times", "",
                  "Wall time of each solve, measured by the agent around its solver call, over every run, "
                  f"with {env.get('jobs', '?')} benchmark processes on {env.get('cores', '?')} cores (load average "
                 f"{_load(env.get('load_average_at_start'))} at the start, {_load(env.get('load_average'))} at the end): "
                 "when processes outnumber cores, p99 and max include preemption by the scheduler; the "
                 "MPC's own speed benchmark (`benchmarks/mpc_speed.py`) gives the figures on a quiet core.",
                  "", solver]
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
        lines.append("Not run in this suite.")
    errors = [r for r in runs if r.get("error")]
    other = [(what, c) for what, cs in (("highway-env check", checks), ("GIF", document.get("media") or []))
             for c in cs if c.get("error")]
    if errors or other:
        lines += ["", "## Failures", ""]
        seen: dict[str, list[str]] = defaultdict(list)
        for r in errors:
            seen[r["error"]].append(f"{r['agent']}/{r['track']}/{r['delay']:.2f}s/seed {r.get('seed', 0)}")
        for what, c in other:
            seen[c["error"]].append(f"{what} of {c.get('agent', '?')}")
        for err, where in seen.items():
            lines.append(f"- `{err[:300]}` in {len(where)} run(s): {', '.join(where[:6])}"
                         + (" ..." if len(where) > 6 else ""))
    media = [m for m in document.get("media") or [] if m.get("file")]
    if plots or media:
        lines += ["", "## Plots", ""]
        for p in plots or []:
            lines.append(f"![{p}]({p})")
        for m in media:
            lines += ["", f"One lap of {m.get('agent', 'the MPC')} with its predicted path (green) and reference "
                      "(yellow):", "", f"![{m['file']}]({m['file']})"]
    return "\n".join(lines) + "\n"
