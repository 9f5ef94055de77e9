"""PNG plots of a benchmark run (matplotlib, Agg backend, no display needed).

* ``paths_<track>.png``: the track's edges with every agent's driven path;
* ``cte_speed_<track>.png``: cross-track error and speed along s (m) over each agent's last lap;
* ``delay_sweep.png``: best lap (s) and mean |cte| (m) against the actuation delay (s);
* ``overview.png``: best lap over the reference (%) per track and agent.

Input is a results document and its folder (for the ``traces/*.npz`` the runs point to).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["make_plots", "plot_paths", "plot_cte_speed", "plot_delay_sweep", "plot_overview", "AGENT_COLOURS"]

AGENT_COLOURS = {"mpc": "#1f77b4", "mpc_udacity": "#9467bd", "mpc_nocomp": "#17becf", "ppo": "#d62728",
                 "ppo_bc": "#ff7f0e", "pure_pursuit": "#2ca02c"}
"""Fixed colour per agent, so every plot reads the same."""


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


def _main_runs(document: dict[str, Any]) -> list[dict[str, Any]]:
    """One run per (track, agent) of the main grid: seed 0 at the first delay of the suite."""
    runs = [r for r in document.get("runs", []) if r.get("kind", "main") == "main" and r.get("error") is None]
    if not runs:
        return []
    first_delay = float(runs[0]["delay"])
    plant = runs[0]["plant"]
    seen, out = set(), []
    for r in runs:
        key = (r["track"], r["agent"])
        if float(r["delay"]) == first_delay and r["plant"] == plant and key not in seen:
            seen.add(key)
            out.append(r)
    return out


def plot_paths(folder: Path, track_spec: str, label: str, runs: list[dict[str, Any]]) -> Path | None:
    """Track edges and every agent's path on one track; beside it, a zoom on the tightest corner
    (a box of ``max(60 m, 5 R)`` around the point of largest curvature), where the lines differ."""
    from mpc_gym.track_library import make_track

    plt = _plt()
    track = make_track(track_spec)
    traces = [(r, _trace(folder, r)) for r in runs]
    traces = [(r, tr) for r, tr in traces if tr is not None]
    if not traces:
        return None
    left, right = track.edges(spacing=max(track.length / 4000.0, 0.25))
    centre = track.position(np.linspace(0, track.length, 2000))
    s_grid = np.linspace(0.0, track.length, 4000, endpoint=False)
    s_tight = float(s_grid[np.argmax(np.abs(track.curvature(s_grid)))])
    radius = 1.0 / max(abs(float(track.curvature(s_tight))), 1e-6)
    half = max(30.0, 2.5 * radius)
    cx, cy = (float(c) for c in track.position(s_tight))
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12, 6), gridspec_kw={"width_ratios": [1.6, 1]})
    for axis, lw in ((ax, 0.9), (zoom, 1.6)):
        axis.plot(left[:, 0], left[:, 1], color="0.35", lw=1.0)
        axis.plot(right[:, 0], right[:, 1], color="0.35", lw=1.0)
        axis.plot(centre[:, 0], centre[:, 1], color="0.7", lw=0.6, ls="--",
                  label="centre line" if axis is ax else None)
        for r, tr in traces:
            tag = r["agent"] + (" (off track)" if r.get("off_track") else "")
            axis.plot(tr["x"], tr["y"], lw=lw, color=AGENT_COLOURS.get(r["agent"]), alpha=0.85,
                      label=tag if axis is ax else None)
            if r.get("off_track"):
                axis.plot(tr["x"][-1], tr["y"][-1], "x", color=AGENT_COLOURS.get(r["agent"]), ms=9, mew=2)
        axis.set_aspect("equal")
        axis.set_xlabel("x (m)")
    start = track.position(0.0)
    ax.plot(*start, marker="s", color="k", ms=5, label="start")
    ax.add_patch(plt.Rectangle((cx - half, cy - half), 2 * half, 2 * half, fill=False, ec="k", lw=0.8, ls=":"))
    zoom.set_xlim(cx - half, cx + half)
    zoom.set_ylim(cy - half, cy + half)
    zoom.set_title(f"tightest corner (R = {radius:.0f} m, s = {s_tight:.0f} m)", fontsize=10)
    ax.set_ylabel("y (m)")
    ax.set_title(f"{label}: driven paths ({traces[0][0]['plant']} plant, delay {traces[0][0]['delay']:.2f} s)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    out = folder / f"paths_{_safe(label)}.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _last_lap(tr: dict[str, np.ndarray], length: float, laps: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Arc length (m) and trace samples of the last completed lap (the whole trace without one)."""
    d = tr["distance"]
    if laps >= 1:
        sel = (d >= (laps - 1) * length) & (d < laps * length)
        if np.count_nonzero(sel) > 10:
            return d[sel] - (laps - 1) * length, {k: v[sel] for k, v in tr.items()}
    return d, tr


def plot_cte_speed(folder: Path, label: str, runs: list[dict[str, Any]]) -> Path | None:
    """Cross-track error and speed along s over each agent's last lap."""
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    drawn = False
    for r in runs:
        tr = _trace(folder, r)
        if tr is None:
            continue
        drawn = True
        s, part = _last_lap(tr, float(r.get("track_length") or 1.0), int(r["laps_completed"]))
        c = AGENT_COLOURS.get(r["agent"])
        ax1.plot(s, part["cte"], lw=0.9, color=c, label=r["agent"])
        ax2.plot(s, part["speed"], lw=0.9, color=c, label=r["agent"])
    if not drawn:
        plt.close(fig)
        return None
    ax1.axhline(0.0, color="0.6", lw=0.6)
    ax1.set_ylabel("cte (m, + left)")
    ax2.set_ylabel("speed (m/s)")
    ax2.set_xlabel("s along the centre line (m), last completed lap")
    ax1.set_title(f"{label}: cross-track error and speed ({runs[0]['plant']} plant, delay {runs[0]['delay']:.2f} s)")
    ax1.legend(loc="upper right", fontsize=8, ncol=3)
    ax1.grid(alpha=0.3)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    out = folder / f"cte_speed_{_safe(label)}.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_delay_sweep(folder: Path, runs: list[dict[str, Any]]) -> Path | None:
    """Best lap and mean |cte| against delay for the sweep's agents (x: off track / no lap)."""
    sweep = [r for r in runs if r.get("kind") == "sweep"]
    if not sweep:
        return None
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    agents = list(dict.fromkeys(r["agent"] for r in sweep))
    for a in agents:
        rs = sorted((r for r in sweep if r["agent"] == a and r.get("error") is None), key=lambda r: r["delay"])
        if not rs:
            continue
        c = AGENT_COLOURS.get(a)
        d = np.array([r["delay"] for r in rs])
        lap = np.array([np.nan if r["best_lap_time"] is None else r["best_lap_time"] for r in rs])
        cte = np.array([r["mean_abs_cte"] for r in rs])
        bad = np.array([bool(r.get("off_track")) or r["best_lap_time"] is None for r in rs])
        ax1.plot(d, lap, "o-", color=c, label=a)
        ax2.plot(d, cte, "o-", color=c, label=a)
        if bad.any():
            ax2.plot(d[bad], cte[bad], "x", color="k", ms=9)
    ax1.set_xlabel("actuation delay (s)")
    ax1.set_ylabel("best lap (s)")
    ax2.set_xlabel("actuation delay (s)")
    ax2.set_ylabel("mean |cte| (m)  (x: no clean lap)")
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
    """Grouped bars: best lap over the reference lap (%) per track and agent."""
    grid = [r for r in runs if r.get("kind", "main") == "main"]
    if not grid:
        return None
    delay, plant = float(grid[0]["delay"]), grid[0]["plant"]
    main = [r for r in grid if r.get("error") is None and r.get("best_lap_ratio") is not None
            and float(r["delay"]) == delay and r["plant"] == plant]
    if not main:
        return None
    plt = _plt()
    tracks = list(dict.fromkeys(r["track"] for r in runs if r.get("kind", "main") == "main"))
    agents = list(dict.fromkeys(r["agent"] for r in runs if r.get("kind", "main") == "main"))
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(tracks) + 2), 4))
    width = 0.8 / max(len(agents), 1)
    top = 0.0
    for j, a in enumerate(agents):
        vals = []
        for t in tracks:
            rs = [r for r in main if r["track"] == t and r["agent"] == a and not r.get("off_track")]
            vals.append(100 * (min(r["best_lap_ratio"] for r in rs) - 1) if rs else np.nan)
        ax.bar(np.arange(len(tracks)) + (j - (len(agents) - 1) / 2) * width, vals, width,
               color=AGENT_COLOURS.get(a), label=a)
        top = max([top] + [v for v in vals if np.isfinite(v)])
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylim(top=1.3 * top + 1.0)
    ax.set_xticks(np.arange(len(tracks)), tracks, rotation=20)
    ax.set_ylabel("best lap over reference (%)")
    ax.set_title(f"Best lap over the quasi-steady-state reference, {plant} plant, {1000 * delay:.0f} ms delay "
                 "(missing bar: no clean lap)")
    ax.legend(fontsize=8, ncol=len(agents), loc="upper center")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    out = folder / "overview.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def make_plots(document: dict[str, Any], folder: str | Path) -> list[str]:
    """Every plot of the document into ``folder``; returns the PNG file names written."""
    folder = Path(folder)
    written: list[Path | None] = [plot_overview(folder, document.get("runs", []))]
    main = _main_runs(document)
    for label in dict.fromkeys(r["track"] for r in main):
        rs = [r for r in main if r["track"] == label]
        written.append(plot_paths(folder, rs[0]["track_spec"], label, rs))
        written.append(plot_cte_speed(folder, label, rs))
    written.append(plot_delay_sweep(folder, document.get("runs", [])))
    return [p.name for p in written if p is not None]
