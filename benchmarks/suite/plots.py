"""PNG plots of a benchmark run (matplotlib, Agg backend, no display needed).

* ``lap_vs_cte.png``, the headline: best lap over the reference (%) against mean |cte| (m, log),
  a point per agent and track, an aggregate per agent with its spread, the Pareto front;
* ``overview.png``: per track and agent, best lap over the reference (%, symmetric log scale, so
  no single slow agent sets it) and mean |cte| (m, log);
* ``paths_<track>.png``: the track's edges, its centre line and racing line
  (:func:`mpc_gym.racing_line`) with every agent's driven path, where each left the track (x) or
  stalled (o), and a zoom on the tightest corner;
* ``cte_speed_<track>.png``: cross-track error and speed along s (m) over each agent's last
  completed lap (a run without one: its partial lap, labelled so);
* ``delay_sweep.png``: best lap (s) and mean |cte| (m) against the actuation delay (s).

Input is a results document and its folder (for the ``traces/*.npz`` the runs point to). Every
agent the runs name is drawn, in a colour and marker of its own (:func:`agent_styles`); the numbers
come from :mod:`benchmarks.suite.scores`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from .scores import Cell, agent_summary, aggregate, order_agents, pareto_front

__all__ = ["make_plots", "plot_lap_vs_cte", "plot_paths", "plot_cte_speed", "plot_delay_sweep", "plot_overview",
           "AGENT_COLOURS", "agent_styles", "zoom_half_width"]

AGENT_COLOURS = {"mpc": "#1f77b4", "mpc_udacity": "#9467bd", "mpc_nocomp": "#8c564b", "mpcc": "#e377c2",
                 "ppo": "#d62728", "ppo_bc": "#ff7f0e", "ppo_race": "#bcbd22", "pure_pursuit": "#2ca02c"}
"""Fixed colour per known agent (tab10 colours far apart), so every plot reads the same."""

_SPARE_COLOURS = ("#17becf", "#7f7f7f", "#000000", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173",
                  "#3182bd", "#e6550d", "#31a354", "#756bb1")
"""Colours for agents not in :data:`AGENT_COLOURS`, given out in the order the agents appear."""

_MARKERS = ("o", "s", "D", "^", "v", "P", "X", "*", "<", ">", "h", "p")


def agent_styles(agents: list[str]) -> dict[str, tuple[str, str]]:
    """``{agent: (colour, marker)}``: the fixed colour of a known agent, a spare one (distinct from
    every fixed colour) for the others, and a marker of its own per agent (cycling after 12)."""
    spare = iter(_SPARE_COLOURS)
    out = {}
    for i, a in enumerate(agents):
        colour = AGENT_COLOURS.get(a) or next(spare, None) or f"C{i % 10}"
        out[a] = (colour, _MARKERS[i % len(_MARKERS)])
    return out


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in name)


def _trace(folder: Path, run: dict[str, Any]) -> dict[str, np.ndarray] | None:
    name = run.get("trace_file")
    if not name or not (folder / name).is_file():
        return None
    with np.load(folder / name) as data:
        return {k: data[k].astype(float) for k in data.files}


def _grid(runs: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], str | None, float | None]:
    """The main grid's runs at its first plant and delay, and those two."""
    from .robustness import scenario_runs

    grid = scenario_runs(r for r in runs if r.get("kind", "main") == "main")  # robustness runs: their own figure
    if not grid:
        return [], None, None
    plant, delay = grid[0]["plant"], float(grid[0]["delay"])
    return [r for r in grid if r["plant"] == plant and float(r["delay"]) == delay], plant, delay


def _main_runs(document: dict[str, Any]) -> list[dict[str, Any]]:
    """One run per (track, agent) of the main grid: seed 0 (the lowest) at the first plant and delay."""
    runs, _, _ = _grid(document.get("runs", []))
    seen, out = set(), []
    for r in sorted((r for r in runs if r.get("error") is None), key=lambda r: r.get("seed", 0)):
        if (r["track"], r["agent"]) not in seen:
            seen.add((r["track"], r["agent"]))
            out.append(r)
    return sorted(out, key=lambda r: runs.index(r))


def _ending(run: dict[str, Any]) -> str | None:
    """"off track" / "stalled" / None: how a run that did not finish ended."""
    if run.get("off_track"):
        return "off track"
    if run.get("stalled"):
        return "stalled"
    return None


def _pct_axis(ax: Any, axis: str = "y") -> None:
    """Symmetric-log percentage axis (linear within ±2 %), ticks as "+5%"."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    getattr(ax, f"set_{axis}scale")("symlog", linthresh=2.0, linscale=0.6)
    ticks = [-50, -20, -10, -5, -2, 0, 2, 3, 5, 10, 20, 30, 50, 100, 200, 500]
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_locator(FixedLocator(ticks))
    target.set_minor_locator(NullLocator())
    target.set_major_formatter(FuncFormatter(lambda v, _: f"{v:+.0f}%" if v else "0%"))


def _cte_axis(ax: Any, axis: str = "x") -> None:
    """Log axis of |cte| in m, ticks as plain numbers."""
    from matplotlib.ticker import FuncFormatter

    getattr(ax, f"set_{axis}scale")("log")
    target = ax.xaxis if axis == "x" else ax.yaxis
    target.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))


def plot_lap_vs_cte(folder: Path, runs: list[dict[str, Any]]) -> Path | None:
    """The headline: best lap over the reference (%) against mean |cte| (m, log axis).

    A small marker per (agent, track) the agent finished (mean over its seeds), an x in a band
    above for each it did not finish (at the mean |cte| of its runs), a large marker per agent at
    its mean over the tracks it finished with ± one standard deviation across them as error bars
    (hollow when it did not finish every track), and a dashed line through the Pareto front of the
    agents that finished every track, named on the plot.
    """
    grid, plant, delay = _grid(runs)
    cells = aggregate(grid)
    if not cells:
        return None
    agents = order_agents(r["agent"] for r in grid)
    tracks = list(dict.fromkeys(r["track"] for r in grid))
    styles = agent_styles(agents)
    done = [c for c in cells.values() if c.finished and c.over_reference is not None and c.mean_abs_cte]
    if not done:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9.5, 6.2))
    top = max(c.over_reference for c in done)
    dnf_y = max(10.0, top * 2.2)
    ctes = [c.mean_abs_cte for c in cells.values() if c.mean_abs_cte]
    complete: dict[str, tuple[float, float]] = {}
    labels: list[tuple[str, float, float, str]] = []
    seeds = max(c.seeds for c in cells.values())
    for a in agents:
        colour, marker = styles[a]
        mine = [cells[(plant, delay, t, a)] for t in tracks if (plant, delay, t, a) in cells]
        fin = [c for c in mine if c in done]
        dnf = [c for c in mine if c not in done and c.mean_abs_cte]
        ax.scatter([c.mean_abs_cte for c in fin], [c.over_reference for c in fin], s=22, color=colour,
                   marker=marker, alpha=0.55, lw=0)
        ax.scatter([c.mean_abs_cte for c in dnf], [dnf_y] * len(dnf), s=40, color=colour, marker="x", lw=1.6)
        s = agent_summary(cells, plant, delay, a, tracks)
        label = f"{a} ({len(s.finished)}/{len(s.tracks)} finished)"
        if s.over_reference is None or not s.mean_abs_cte:
            ax.scatter([], [], color=colour, marker=marker, label=label)
            continue
        x, y = s.mean_abs_cte, s.over_reference
        xerr = None if s.mean_abs_cte_sd is None else [[min(s.mean_abs_cte_sd, 0.9 * x)], [s.mean_abs_cte_sd]]
        yerr = None if s.over_reference_sd is None else [[s.over_reference_sd], [s.over_reference_sd]]
        full = len(s.finished) == len(s.tracks)
        ax.errorbar([x], [y], xerr=xerr, yerr=yerr, fmt=marker, ms=11, color=colour, mec=colour,
                    mfc=colour if full else "white", mew=2, elinewidth=1.2, capsize=3, label=label, zorder=5)
        labels.append((a, x, y, colour))
        if full:
            complete[a] = (y, x)
    front = pareto_front(complete)
    if front:
        pts = sorted((complete[a][1], complete[a][0]) for a in front)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "k--", lw=1.0, zorder=4,
                label="Pareto front (all tracks finished): " + ", ".join(front))
        if len(pts) == 1:
            ax.scatter([pts[0][0]], [pts[0][1]], s=260, facecolors="none", edgecolors="k", lw=1.0, zorder=4)
    ax.axhline(dnf_y * 0.72, color="0.6", lw=0.8, ls=":")
    ax.text(0.01, dnf_y, "did not finish", transform=ax.get_yaxis_transform(), va="center", fontsize=8,
            color="0.35")
    _cte_axis(ax, "x")
    _pct_axis(ax, "y")
    low = min(c.over_reference for c in done)
    ax.set_ylim(0.6 * low if low > 2.0 else min(-1.0, 1.3 * low), dnf_y * 1.5)
    ax.set_xlim(min(ctes) / 1.6, max(ctes) * 1.6)
    _label_points(ax, labels)
    ax.set_xlabel("mean |cross-track error| (m, log scale; closer to the line: further left)")
    ax.set_ylabel("best lap over the reference lap (%; faster: further down)")
    ax.set_title(f"Lap time against cross-track error: {plant} plant, {1000 * delay:.0f} ms delay, "
                 f"{len(tracks)} track{'s' if len(tracks) != 1 else ''}, {seeds} seed{'s' if seeds != 1 else ''}",
                 fontsize=11)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    out = folder / "lap_vs_cte.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _label_points(ax: Any, labels: list[tuple[str, float, float, str]]) -> None:
    """Name each aggregate point beside it, moving a name up until it clears the names before it."""
    fig = ax.figure
    fig.canvas.draw()
    placed: list[tuple[float, float, float, float]] = []
    for name, x, y, colour in labels:
        px, py = ax.transData.transform((x, y))
        w, h = 7.0 * len(name) + 4, 13.0
        dy = 6.0
        while any(px + 8 < bx + bw and bx < px + 8 + w and py + dy < by + bh and by < py + dy + h
                  for bx, by, bw, bh in placed) and dy < 120:
            dy += 12.0
        placed.append((px + 8, py + dy, w, h))
        ax.annotate(name, (x, y), xytext=(8, dy), textcoords="offset points", fontsize=9, color=colour,
                    fontweight="bold", zorder=6)


def zoom_half_width(radius: float, extent: float) -> float:
    """Half the side of the corner zoom, m: ``max(30, 2.5 R)`` around the corner, but at most a
    fifth of the track's larger extent ``extent`` (m), so the box never covers half the track."""
    return min(max(30.0, 2.5 * radius), 0.2 * extent)


def plot_paths(folder: Path, track_spec: str, label: str, runs: list[dict[str, Any]]) -> Path | None:
    """Track edges, centre line, racing line and every agent's path on one track, with where a run
    left the track (x) or stalled (o); beside it, a zoom on the tightest corner (see :func:`zoom_half_width`)."""
    from mpc_gym.raceline import racing_line
    from mpc_gym.track_library import make_track

    plt = _plt()
    track = make_track(track_spec)
    traces = [(r, _trace(folder, r)) for r in runs]
    traces = [(r, tr) for r, tr in traces if tr is not None]
    if not traces:
        return None
    styles = agent_styles(order_agents(r["agent"] for r, _ in traces))
    left, right = track.edges(spacing=max(track.length / 4000.0, 0.25))
    centre = track.position(np.linspace(0, track.length, 2000))
    line = racing_line(track)  # the line the racing agents aim for (cached per track)
    racing = line.position(np.linspace(0, line.length, 2000))
    s_grid = np.linspace(0.0, track.length, 4000, endpoint=False)
    s_tight = float(s_grid[np.argmax(np.abs(track.curvature(s_grid)))])
    radius = 1.0 / max(abs(float(track.curvature(s_tight))), 1e-6)
    edges = np.vstack([left, right])
    extent = float(np.max(edges.max(axis=0) - edges.min(axis=0)))
    half = zoom_half_width(radius, extent)
    cx, cy = (float(c) for c in track.position(s_tight))
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12.5, 6.2), gridspec_kw={"width_ratios": [1.6, 1]})
    for axis, lw in ((ax, 1.0), (zoom, 1.8)):
        axis.plot(left[:, 0], left[:, 1], color="0.35", lw=1.0)
        axis.plot(right[:, 0], right[:, 1], color="0.35", lw=1.0)
        axis.plot(centre[:, 0], centre[:, 1], color="0.7", lw=0.6, ls="--",
                  label="centre line" if axis is ax else None)
        axis.plot(racing[:, 0], racing[:, 1], color="0.15", lw=0.8, ls=":",
                  label="racing line" if axis is ax else None)
        for r, tr in traces:
            colour = styles[r["agent"]][0]
            ending = _ending(r)
            tag = r["agent"] + (f" ({ending} at {100 * (r.get('completion') or 0):.0f}%)" if ending else "")
            axis.plot(tr["x"], tr["y"], lw=lw, color=colour, alpha=0.9, label=tag if axis is ax else None)
            if ending:
                axis.plot(tr["x"][-1], tr["y"][-1], "x" if ending == "off track" else "o", color=colour, ms=10,
                          mew=2.2, mfc="none", zorder=6)
        axis.set_aspect("equal")
        axis.set_xlabel("x (m)")
    start = track.position(0.0)
    ax.plot(*start, marker="s", color="k", ms=5, label="start", ls="none")
    ax.plot([], [], "x", color="0.2", mew=2, ms=8, ls="none", label="left the track")
    ax.plot([], [], "o", color="0.2", mfc="none", mew=2, ms=8, ls="none", label="stalled")
    ax.add_patch(plt.Rectangle((cx - half, cy - half), 2 * half, 2 * half, fill=False, ec="k", lw=0.8, ls=":"))
    zoom.set_xlim(cx - half, cx + half)
    zoom.set_ylim(cy - half, cy + half)
    zoom.set_title(f"tightest corner (dotted box; R = {radius:.0f} m, s = {s_tight:.0f} m)", fontsize=10)
    ax.set_ylabel("y (m)")
    fig.suptitle(f"{label}: driven paths ({traces[0][0]['plant']} plant, delay {traces[0][0]['delay']:.2f} s, "
                 f"seed {traces[0][0].get('seed', 0)})", fontsize=12)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, framealpha=0.9)
    fig.tight_layout()
    out = folder / f"paths_{_safe(label)}.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _last_lap(tr: dict[str, np.ndarray], length: float, laps: int) -> tuple[np.ndarray, dict[str, np.ndarray], bool]:
    """Arc length (m) and trace samples of the last completed lap, and True; the whole trace and
    False when there is none (a partial lap)."""
    d = tr["distance"]
    if laps >= 1:
        sel = (d >= (laps - 1) * length) & (d < laps * length)
        if np.count_nonzero(sel) > 10:
            return d[sel] - (laps - 1) * length, {k: v[sel] for k, v in tr.items()}, True
    return d, tr, False


def plot_cte_speed(folder: Path, label: str, runs: list[dict[str, Any]]) -> Path | None:
    """Cross-track error and speed along s over each agent's last completed lap; a run with no
    completed lap shows its partial lap, dotted, labelled "partial" with how it ended."""
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9.5, 6.4), sharex=True)
    styles = agent_styles(order_agents(r["agent"] for r in runs))
    drawn = partial_any = False
    for r in runs:
        tr = _trace(folder, r)
        if tr is None:
            continue
        drawn = True
        s, part, whole = _last_lap(tr, float(r.get("track_length") or 1.0), int(r["laps_completed"]))
        colour = styles[r["agent"]][0]
        tag = r["agent"]
        if not whole:
            partial_any = True
            tag += f" (partial: {_ending(r) or 'ended'} at {s[-1]:.0f} m)" if len(s) else " (partial)"
        ls = "-" if whole else ":"
        ax1.plot(s, part["cte"], lw=1.0 if whole else 1.4, ls=ls, color=colour, label=tag)
        ax2.plot(s, part["speed"], lw=1.0 if whole else 1.4, ls=ls, color=colour, label=tag)
    if not drawn:
        plt.close(fig)
        return None
    ax1.axhline(0.0, color="0.6", lw=0.6)
    ax1.set_ylabel("cte (m, + left)")
    ax2.set_ylabel("speed (m/s)")
    ax2.set_xlabel("s along the centre line (m), last completed lap"
                   + ("; dotted: a partial lap, from the start" if partial_any else ""))
    ax1.set_title(f"{label}: cross-track error and speed ({runs[0]['plant']} plant, delay {runs[0]['delay']:.2f} s)")
    ax1.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    out = folder / f"cte_speed_{_safe(label)}.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_delay_sweep(folder: Path, runs: list[dict[str, Any]]) -> Path | None:
    """Best lap and mean |cte| against delay for the sweep's agents, means over seeds (x on the
    |cte| panel: no finished run at that delay)."""
    sweep = [r for r in runs if r.get("kind") == "sweep"]
    if not sweep:
        return None
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    agents = order_agents(r["agent"] for r in sweep)
    styles = agent_styles(agents)
    cells = aggregate(sweep)
    for a in agents:
        cs = sorted((c for c in cells.values() if c.agent == a and not c.errored), key=lambda c: c.delay)
        if not cs:
            continue
        colour, marker = styles[a]
        d = np.array([c.delay for c in cs])
        lap = np.array([np.nan if c.best_lap_time is None else c.best_lap_time for c in cs])
        cte = np.array([np.nan if c.mean_abs_cte is None else c.mean_abs_cte for c in cs])
        bad = np.array([not c.finished for c in cs])
        ax1.plot(d, lap, marker=marker, ls="-", color=colour, label=a)
        ax2.plot(d, cte, marker=marker, ls="-", color=colour, label=a)
        if bad.any():
            ax2.plot(d[bad], cte[bad], "x", color="k", ms=9)
    ax1.set_xlabel("actuation delay (s)")
    ax1.set_ylabel("best lap (s)")
    ax2.set_xlabel("actuation delay (s)")
    ax2.set_ylabel("mean |cte| (m)  (x: did not finish)")
    ax1.set_title(f"Delay sweep on {sweep[0]['track']}: best lap")
    ax2.set_title("mean |cross-track error|")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = folder / "delay_sweep.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_overview(folder: Path, runs: list[dict[str, Any]]) -> Path | None:
    """Grouped bars per track and agent: best lap over the reference (%, symmetric log scale) and
    mean |cte| (m, log scale); an agent that did not finish a track has no lap bar, an x instead."""
    grid, plant, delay = _grid(runs)
    cells = aggregate(grid)
    if not cells:
        return None
    plt = _plt()
    tracks = list(dict.fromkeys(r["track"] for r in grid))
    agents = order_agents(r["agent"] for r in grid)
    styles = agent_styles(agents)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(max(7.0, 0.22 * len(agents) * len(tracks) + 3.5), 6.8),
                                   sharex=True)
    width = 0.8 / max(len(agents), 1)
    x0 = np.arange(len(tracks))
    for j, a in enumerate(agents):
        xs = x0 + (j - (len(agents) - 1) / 2) * width
        cs: list[Cell | None] = [cells.get((plant, delay, t, a)) for t in tracks]
        lap = [c.over_reference if c is not None and c.finished and c.over_reference is not None else np.nan
               for c in cs]
        cte = [c.mean_abs_cte if c is not None and c.mean_abs_cte else np.nan for c in cs]
        colour = styles[a][0]
        ax1.bar(xs, lap, width, color=colour, label=a)
        miss = [x for x, v, c in zip(xs, lap, cs) if not np.isfinite(v) and c is not None]
        ax1.plot(miss, [0.0] * len(miss), "x", color=colour, ms=7, mew=2)
        ax2.bar(xs, cte, width, color=colour, hatch=None)
        open_ = [(x, v) for x, v, c in zip(xs, cte, cs) if c is not None and not c.finished and np.isfinite(v)]
        if open_:
            ax2.bar([x for x, _ in open_], [v for _, v in open_], width, color="white", edgecolor=colour, lw=1.2)
    ax1.axhline(0, color="k", lw=0.8)
    _pct_axis(ax1, "y")
    ax1.set_ylabel("best lap over reference\n(%, symmetric log)")
    ax1.grid(axis="y", alpha=0.3)
    _cte_axis(ax2, "y")
    ax2.set_ylabel("mean |cte| (m, log)")
    ax2.grid(axis="y", alpha=0.3, which="both")
    ax2.set_xticks(x0, tracks, rotation=20 if len(tracks) > 3 else 0, ha="right" if len(tracks) > 3 else "center")
    handles, labels = ax1.get_legend_handles_labels()
    handles += [ax1.plot([], [], "x", color="0.3", mew=2, ls="none")[0],
                plt.Rectangle((0, 0), 1, 1, fc="white", ec="0.3")]
    labels += ["x: did not finish", "hollow: did not finish"]
    finite = [c.over_reference for c in cells.values() if c.finished and c.over_reference is not None]
    if finite:
        ax1.set_ylim(min(0.0, 1.5 * min(finite)), 1.8 * max(max(finite), 2.0))
    ncol = min(len(labels), 5)
    rows = -(-len(labels) // ncol)
    fig.suptitle(f"Per track: best lap and mean |cte| ({plant} plant, {1000 * delay:.0f} ms delay)", fontsize=12,
                 y=0.99)
    fig.tight_layout()
    fig.subplots_adjust(top=0.93 - 0.035 * rows)
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=ncol,
               bbox_to_anchor=(0.5, 0.955 - 0.035 * rows))
    out = folder / "overview.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def make_plots(document: dict[str, Any], folder: str | Path, progress: bool = False) -> list[str]:
    """Every plot of the document into ``folder`` (a progress bar with ``progress``); returns the
    PNG file names written, the headline first."""
    from tqdm.auto import tqdm

    folder = Path(folder)
    runs = document.get("runs", [])
    jobs: list[Callable[[], Path | None]] = [lambda: plot_lap_vs_cte(folder, runs), lambda: plot_overview(folder, runs)]
    main = _main_runs(document)
    for label in dict.fromkeys(r["track"] for r in main):
        rs = [r for r in main if r["track"] == label]
        jobs.append(lambda rs=rs, label=label: plot_paths(folder, rs[0]["track_spec"], label, rs))
        jobs.append(lambda rs=rs, label=label: plot_cte_speed(folder, label, rs))
    jobs.append(lambda: plot_delay_sweep(folder, runs))
    from .robustness import plot_robustness

    jobs.append(lambda: plot_robustness(folder, runs))
    written = []
    for job in tqdm(jobs, desc="plots", unit="plot", disable=not progress, dynamic_ncols=True):
        written.append(job())
    return [p.name for p in written if p is not None]
