"""The policy card's tables: the racing columns count what the issue asks (zero limit time where the baseline has none)."""

from __future__ import annotations

from benchmarks.ppo_card import tables


def _record(laps: int, best: float | None, cte: float, over: float) -> dict:
    return {"laps_completed": laps, "best_lap_time": best, "mean_abs_cte": cte, "track_limit_time": over}


def test_racing_columns_count_clean_runs_only_where_the_baseline_is_clean():
    baseline = {"a": _record(3, 50.0, 0.5, 0.0), "b": _record(3, 60.0, 0.5, 0.0), "c": _record(3, 40.0, 0.5, 1.2)}
    seed = {"a": _record(3, 55.0, 1.0, 0.0), "b": _record(3, 66.0, 1.0, 0.5), "c": _record(3, 44.0, 1.0, 0.3)}
    text = tables({"g": ["a", "b", "c"]}, baseline, [seed], laps=3, baseline="mpcc", limits=True)
    summary = text.splitlines()[2]
    # a: clean on both; b: 0.5 s over (counts against it); c: the baseline itself is over (not counted)
    assert summary.startswith("| g | 3 | 3/3 (100%) | 3/3 | 3/3 | 2.00 | 1.10 |")
    assert summary.endswith(" 1/2 | 0.80 |")
    assert "mpcc best lap (s)" in text and "| b | 60.00 | 0.500 | 3 | 66.00 | 1.000 | 0.00 | 0.50 |" in text


def test_tracking_tables_have_no_racing_columns():
    rec = {"a": _record(3, 50.0, 0.1, 0.0)}
    text = tables({"g": ["a"]}, rec, [rec], laps=3)
    assert "limit time" not in text and "MPC best lap (s)" in text


def test_a_cache_written_by_another_configuration_of_the_baseline_is_not_read(tmp_path):
    import json

    from benchmarks.ppo_card import _cached_mpc, baseline_config

    config = baseline_config("mpc")
    assert "MPCConfig(" in config and "grip_map=True" in config
    path = tmp_path / "cache.json"
    records = {"a": _record(3, 50.0, 0.1, 0.0)}
    path.write_text(json.dumps({"agent": "mpc", "config": config, "delay": 0.1, "laps": 3, "mpc": records}))
    assert _cached_mpc(path, ["a"], 0.1, 3, "mpc", config) == records
    assert _cached_mpc(path, ["a"], 0.1, 3, "mpc", config.replace("grip_map=True", "grip_map=False")) is None
    assert _cached_mpc(path, ["a", "b"], 0.1, 3, "mpc", config) is None  # a track it does not hold
    path.write_text(json.dumps({"agent": "mpc", "delay": 0.1, "laps": 3, "mpc": records}))  # written before configs
    assert _cached_mpc(path, ["a"], 0.1, 3, "mpc", config) is None


def test_learning_curves_read_the_evaluation_cte_and_accept_older_runs(tmp_path):
    """benchmarks/ppo_curves.py: the fourth panel is the evaluation's mean |cte|, where eval.csv has it."""
    from benchmarks.ppo_curves import curve_series, plot_runs

    new, old = tmp_path / "new", tmp_path / "old"
    for run, header, rows in ((new, "timesteps,mean_progress,off_track,mean_cte", ["1000000,0.5,2,0.9", "2000000,1.0,0,0.4"]),
                              (old, "timesteps,mean_progress,off_track", ["1000000,0.2,3"])):
        run.mkdir()
        (run / "eval.csv").write_text("\n".join([header, *rows]) + "\n")
        (run / "progress.csv").write_text("time/total_timesteps,rollout/ep_rew_mean\n1000,-5.0\n2000000,3.0\n")
    series = curve_series(new)
    assert series["cte"] == ([1.0, 2.0], [0.9, 0.4]) and series["off_track"] == ([1.0, 2.0], [2.0, 0.0])
    assert series["return"] == ([0.001, 2.0], [-5.0, 3.0])
    assert curve_series(old)["cte"] == ([], []) and curve_series(old)["completion"] == ([1.0], [0.2])
    assert plot_runs([new, old], ["new", "old"], tmp_path / "curves.png").stat().st_size > 0
