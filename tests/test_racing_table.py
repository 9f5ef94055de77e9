"""The report's racing table (benchmarks/suite/racing.py): ratios to both references, track limits, clean tracks."""

from __future__ import annotations

import pytest

from benchmarks.suite.racing import racing_cells, racing_section, racing_summary, racing_table
from benchmarks.suite.report import render_report
from tests.test_scorecard import doc, run

RUNS = [
    run("mpc", "a", 105.0, 0.1, ref=100.0, racing_reference_lap_time=90.0, track_limit_time=0.0, min_edge_margin=1.5),
    run("mpc", "b", 110.0, 0.1, ref=100.0, racing_reference_lap_time=88.0, track_limit_time=0.0, min_edge_margin=1.2),
    run("mpcc", "a", 90.0, 0.9, ref=100.0, racing_reference_lap_time=90.0, track_limit_time=0.0, min_edge_margin=0.3),
    run("mpcc", "b", 92.4, 0.9, ref=100.0, racing_reference_lap_time=88.0, track_limit_time=0.4, min_edge_margin=-0.2),
]


def test_cells_give_both_ratios_the_limit_time_and_cleanliness():
    cells = racing_cells(RUNS)
    a, b = cells[("dynamic", 0.1, "a", "mpcc")], cells[("dynamic", 0.1, "b", "mpcc")]
    assert a.over_centre == pytest.approx(0.90) and a.over_racing == pytest.approx(1.0)
    assert b.over_racing == pytest.approx(92.4 / 88.0) and b.min_edge_margin == pytest.approx(-0.2)
    assert a.clean and not b.clean  # 0.4 s over the limits on b


def test_seeds_sum_the_limit_time_and_keep_the_worst_margin():
    runs = [run("mpcc", "a", 90.0 + k, 0.5, seed=k, racing_reference_lap_time=90.0, track_limit_time=0.1 * k,
                min_edge_margin=0.5 - k) for k in range(3)]
    (cell,) = racing_cells(runs).values()
    assert cell.track_limit_time == pytest.approx(0.3) and cell.min_edge_margin == pytest.approx(-1.5)
    assert cell.over_racing == pytest.approx(91.0 / 90.0)  # the mean best lap over the racing line's


def test_summary_takes_medians_and_counts_clean_tracks():
    cells = racing_cells(RUNS)
    text = racing_summary(cells, "dynamic", 0.1, ["mpc", "mpcc"], ["a", "b"])
    mpcc = next(line for line in text.splitlines() if line.startswith("| mpcc"))
    cols = [c.strip() for c in mpcc.strip("|").split("|")]
    assert float(cols[1]) == pytest.approx((0.90 + 0.924) / 2, abs=1e-3)
    assert float(cols[2]) == pytest.approx((1.0 + 92.4 / 88.0) / 2, abs=1e-3)
    assert cols[3] == "1/2" and float(cols[4]) == pytest.approx(0.4)


def test_a_run_that_did_not_finish_has_no_ratio_and_old_results_have_no_table():
    runs = [run("mpcc", "a", None, 2.0, off=True, racing_reference_lap_time=90.0, track_limit_time=3.0,
                min_edge_margin=-2.0)]
    (cell,) = racing_cells(runs).values()
    assert cell.over_centre is None and cell.over_racing is None and not cell.clean
    old = [run("mpc", "a", 105.0, 0.1)]  # no racing fields at all
    assert racing_table(racing_cells(old), "dynamic", 0.1, ["mpc"], ["a"]) is None
    assert racing_section(old, "dynamic", 0.1) == []


def test_report_has_the_racing_table_next_to_the_tracking_one():
    text = render_report(doc(RUNS))
    assert text.index("All figures, one row per track and agent") < text.index("Racing: best lap over")
    assert "| b | mpcc | 92.40 | 0.924 | 1.050 | 0.4 | -0.20 | 3/3 |" in text
