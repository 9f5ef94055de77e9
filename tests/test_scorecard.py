"""The scorecard (issue 11): scores over seeds, same-track comparisons, the Pareto front, the
report's sentences and captions, the headline figure, and agents or fields the report has never seen."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from benchmarks.suite.plots import AGENT_COLOURS, agent_styles, plot_lap_vs_cte, plot_overview, zoom_half_width
from benchmarks.suite.report import headline_paragraph, readme_table, render_report, summary_paragraph
from benchmarks.suite.results import validate_results
from benchmarks.suite.scores import aggregate, agent_summary, compare, pareto_front, run_finished, track_fronts


def run(agent: str, track: str, best: float | None, cte: float, *, seed: int = 0, ref: float = 100.0,
        laps: int = 3, off: bool = False, stalled: bool = False, delay: float = 0.1, **extra) -> dict:
    """A run record: ``best`` None means it did not finish (stalled unless ``off``)."""
    finished = best is not None
    rec = {"agent": agent, "track": track, "plant": "dynamic", "delay": delay, "seed": seed, "laps": laps,
           "kind": "main", "laps_completed": laps if finished else 0,
           "lap_times": [best + 5.0, best, best + 0.5] if finished else [], "best_lap_time": best,
           "reference_lap_time": ref, "mean_speed": 20.0, "mean_abs_cte": cte, "rms_cte": cte * 1.2,
           "max_abs_cte": cte * 4, "off_track": off, "stalled": stalled or (not finished and not off),
           "completion": 1.0 if finished else 0.3, "solve_ms": None, "failures": 0, "error": None,
           "track_length": 1000.0}
    rec.update(extra)
    return rec


def doc(runs: list[dict], seeds: int = 1) -> dict:
    return {"version": 1, "vehicle": {"mu": 1.0, "top_speed": 44.7, "max_accel": 5.0, "max_brake": 8.0},
            "suite": {"name": "custom: --seeds 2", "seeds": seeds, "laps": 3, "runs": len(runs)},
            "environment": {"command": "pytest", "jobs": 1, "cores": 2}, "runs": runs}


# Three tracks: mpc finishes all, ppo two (not "c"), mpc_nocomp one (only "a"); a new agent
# "mpcc" with fields the report does not know finishes all and is faster but less precise.
RUNS = [
    run("mpc", "a", 105.0, 0.10), run("mpc", "b", 110.0, 0.10), run("mpc", "c", 120.0, 0.20),
    run("ppo", "a", 115.5, 0.50), run("ppo", "b", 121.0, 0.30), run("ppo", "c", None, 2.0),
    run("mpc_nocomp", "a", 105.0, 0.40), run("mpc_nocomp", "b", None, 1.0, off=True),
    run("mpc_nocomp", "c", None, 1.5),
    *[run("mpcc", t, b, 0.3, track_limit_time=0.5, min_edge_margin=-0.2, racing_reference_lap_time=90.0)
      for t, b in (("a", 95.0), ("b", 99.0), ("c", 108.0))],
]


def test_a_run_finishes_only_with_every_lap_on_the_track():
    assert run_finished(run("mpc", "a", 100.0, 0.1))
    assert not run_finished(run("mpc", "a", None, 0.1))
    assert not run_finished({**run("mpc", "a", 100.0, 0.1), "off_track": True})
    assert not run_finished({**run("mpc", "a", 100.0, 0.1), "error": "boom"})


def test_cells_fold_seeds_into_mean_and_spread():
    runs = [run("mpc", "a", 100.0 + k, 0.1 * (k + 1), seed=k) for k in range(3)]
    (cell,) = aggregate(runs).values()
    assert cell.seeds == 3 and cell.finished
    assert cell.best_lap_time == pytest.approx(101.0) and cell.best_lap_sd == pytest.approx(1.0)
    assert cell.over_reference == pytest.approx(1.0) and cell.over_reference_sd == pytest.approx(1.0)
    assert cell.mean_abs_cte == pytest.approx(0.2) and cell.mean_abs_cte_sd == pytest.approx(0.1)
    # One seed of three stalls: the cell did not finish; its lap is the two finished seeds'.
    runs[2] = run("mpc", "a", None, 0.9, seed=2)
    (cell,) = aggregate(runs).values()
    assert not cell.finished and cell.finished_seeds == 2
    assert cell.best_lap_time == pytest.approx(100.5)
    assert cell.mean_abs_cte == pytest.approx((0.1 + 0.2 + 0.9) / 3)


def test_comparisons_are_over_the_tracks_both_finished():
    cells = aggregate(RUNS)
    c = compare(cells, "dynamic", 0.1, "ppo", "mpc", ["a", "b", "c"])
    assert c.tracks == ("a", "b") and c.only_b == ("c",) and c.only_a == ()
    assert c.lap_change == pytest.approx(10.0)  # 115.5/105 and 121/110: both +10 %
    assert c.cte_a == pytest.approx(0.4) and c.cte_b == pytest.approx(0.1) and c.cte_ratio == pytest.approx(4.0)
    s = agent_summary(cells, "dynamic", 0.1, "ppo", ["a", "b", "c"])
    assert s.finished == ("a", "b") and s.mean_abs_cte == pytest.approx(0.4)  # its finished tracks only
    assert s.over_reference == pytest.approx((15.5 + 21.0) / 2)


def test_pareto_front():
    pts = {"slow_precise": (50.0, 0.05), "fast_sloppy": (5.0, 1.0), "beaten": (60.0, 1.2), "middle": (10.0, 0.3),
           "twin": (10.0, 0.3)}
    assert pareto_front(pts) == ["slow_precise", "fast_sloppy", "middle", "twin"]
    assert pareto_front({"only": (1.0, 1.0)}) == ["only"]
    fronts = track_fronts(aggregate(RUNS), "dynamic", 0.1, ["mpc", "ppo", "mpc_nocomp", "mpcc"], ["a", "b", "c"])
    assert fronts["c"] == ["mpc", "mpcc"]  # ppo and mpc_nocomp did not finish c
    assert "ppo" not in fronts["a"]


def test_the_prose_names_the_set_of_tracks_of_each_comparison():
    cells = aggregate(RUNS)
    agents, tracks = ["mpc", "mpc_nocomp", "mpcc", "ppo"], ["a", "b", "c"]
    text = summary_paragraph(cells, "dynamic", 0.1, agents, tracks)
    assert "ppo against mpc on the 2 tracks both finished (a, b): best lap 10.0% slower" in text
    assert "0.40 m against 0.10 m (4.00 times mpc's)" in text
    assert "ppo did not finish 1 track mpc finished (c)" in text
    assert ("Latency compensation on (mpc) against off (mpc_nocomp), on the 1 track both finished (a): off is "
            "as fast (within 0.1%) with 4.00 times the mean |cte|") in text
    assert "without it the MPC did not finish 2 of the 3 tracks mpc finished (b, c)" in text
    # Front over the agents that finished all three (mpc, mpcc): both on it (mpcc faster, mpc closer).
    assert "finished all 3 tracks (their means over them): **mpc, mpcc**" in text
    # No sentence averages agents over different track sets.
    assert "averaged over the tracks each finished" not in text


def test_report_opens_with_the_answer_and_states_its_definitions():
    d = doc(RUNS)
    assert validate_results(d) == []
    text = render_report(d, ["lap_vs_cte.png", "overview.png"])
    first = text.split("\n\n")[1]
    assert first.startswith("**The answer** (dynamic plant, 100 ms actuation delay, 3 tracks, 1 seed each)")
    assert "On the 2 tracks both finished, ppo's best lap is 10.0% slower than mpc's" in first
    assert text.index("lap_vs_cte.png") < text.index("Command:")  # the headline figure right after it
    assert "Suite: custom: --seeds 2" in text
    # Every table states over which runs its mean |cte| is taken.
    assert "over the tracks **it finished**" in text and "**both finished**" in text
    assert "of **every run, finished or not**" in text
    # A new agent and unknown fields: shown, not a crash.
    assert "| mpcc |" in text and "track_limit_time" not in text
    assert "mpcc" in readme_table(d)


def test_seeds_show_mean_and_spread_and_say_how_many():
    runs = [run(a, t, b + k, 0.1 + 0.01 * k, seed=k) for k in range(2)
            for a, t, b in (("mpc", "a", 100.0), ("ppo", "a", 110.0))]
    text = render_report(doc(runs, seeds=2))
    assert "each table cell rests on 2 run(s)" in text and "± their standard deviation" in text
    assert "100.50 ± 0.71 s" in text  # mpc's best laps 100 and 101
    assert "2 seeds each" in headline_paragraph(doc(runs, seeds=2))


def test_headline_and_overview_plots_draw_any_agent(tmp_path: Path):
    runs = RUNS + [run("brand_new", t, 130.0, 0.05) for t in ("a", "b", "c")]
    assert plot_lap_vs_cte(tmp_path, runs).name == "lap_vs_cte.png"
    assert plot_overview(tmp_path, runs).name == "overview.png"
    assert plot_lap_vs_cte(tmp_path, []) is None


def test_every_agent_gets_its_own_colour_and_marker():
    names = list(AGENT_COLOURS) + [f"agent_{k}" for k in range(8)]
    styles = agent_styles(names)
    assert len({c for c, _ in styles.values()}) == len(names)
    assert styles["mpc"][0] != styles["mpc_nocomp"][0]
    assert len({m for _, m in list(styles.values())[:12]}) == 12


@pytest.mark.parametrize("radius, extent", [(20.0, 430.0), (50.0, 110.0), (1000.0, 300.0), (5.0, 2000.0)])
def test_corner_zoom_never_covers_half_the_track(radius: float, extent: float):
    half = zoom_half_width(radius, extent)
    assert (2 * half) ** 2 <= 0.25 * extent ** 2
    assert half == min(max(30.0, 2.5 * radius), 0.2 * extent)


def test_report_of_errors_only_and_nan_free():
    runs = [{**run("ppo", "a", None, 0.0), "mean_abs_cte": None, "max_abs_cte": None, "error": "FileNotFoundError"}]
    text = render_report(doc(runs))
    assert "Every run of ppo failed with an error" in text
    assert not re.search(r"\bnan\b", text)
    assert math.isfinite(len(text))
