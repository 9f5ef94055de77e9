"""Choosing a run's checkpoint on the training tracks (agents.ppo_select) and exporting it."""

import csv
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A smoke training run with a checkpoint at each of its evaluations (every 256 steps)."""
    from agents.train_ppo import main

    out = tmp_path_factory.mktemp("pposelect") / "smoke"
    main(["--task", "smoke", "--out", str(out), "--timesteps", "768", "--set", "run.pretrain.enabled=false"])
    return out


def test_every_checkpoint_is_evaluated_and_the_best_row_chosen(smoke_run: Path) -> None:
    from agents.ppo_select import best_row, run_checkpoints, select

    steps = run_checkpoints(smoke_run)
    assert len(steps) >= 2 and steps == sorted(steps)
    chosen = select(smoke_run, ["circle", "oval"], laps=1, progress=False)
    with open(smoke_run / "selection.csv") as fh:
        rows = [{k: (v if k == "failed" else float(v)) for k, v in r.items()} for r in csv.DictReader(fh)]
    assert [int(r["steps"]) for r in rows] == steps
    assert all(r["tracks"] == 2 and 0 <= r["clean_tracks"] <= 2 for r in rows)
    assert chosen["steps"] == best_row(rows)["steps"]


def test_scenarios_count_clean_tracks_over_each_of_them(smoke_run: Path) -> None:
    """Two scenarios: twice the tracks, a clean count per scenario that sums to the total, and the nominal
    scenario's count is the nominal selection's (the same checkpoint, the same deterministic drive)."""
    from agents.ppo_select import evaluate_checkpoint, run_checkpoints
    from agents.train_ppo import reference_times

    tracks, first = ["circle", "oval"], run_checkpoints(smoke_run)[0]
    ref = reference_times(tracks)
    both = evaluate_checkpoint(smoke_run, first, tracks, 1, ref, scenarios=("nominal", "wet"))
    alone = evaluate_checkpoint(smoke_run, first, tracks, 1, ref)
    assert both["tracks"] == 4 and alone["tracks"] == 2
    assert both["clean_nominal"] + both["clean_wet"] == both["clean_tracks"]
    assert both["clean_nominal"] == alone["clean_tracks"]
    assert all(name.endswith(("@nominal", "@wet")) for name in both["failed"].split())


def test_the_cli_refuses_unknown_and_realtime_scenarios(smoke_run: Path) -> None:
    from agents.ppo_select import main

    for bad in ("nominal,dry", "realtime", ","):
        with pytest.raises(SystemExit):
            main([str(smoke_run), "--scenarios", bad])


def test_top_checkpoints_are_the_best_scored_saved_ones(tmp_path: Path) -> None:
    from agents.ppo_select import top_checkpoints

    (tmp_path / "checkpoints").mkdir()
    for steps in (100, 200, 300, 400):
        (tmp_path / "checkpoints" / f"model_{steps}.zip").write_bytes(b"")
    rows = "timesteps,score\n100,0.5\n200,1.2\n300,0.9\n400,1.2\n500,9.0\n"  # 500: no checkpoint saved
    (tmp_path / "eval.csv").write_text(rows)
    assert top_checkpoints(tmp_path, 2) == [200, 400]
    assert top_checkpoints(tmp_path, 3) == [200, 300, 400]
    assert top_checkpoints(tmp_path, 10) == [100, 200, 300, 400]
    with pytest.raises(ValueError, match=">= 1"):
        top_checkpoints(tmp_path, 0)


def test_best_row_prefers_clean_tracks_then_score_then_the_earlier_step() -> None:
    from agents.ppo_select import best_row

    rows = [{"steps": 1, "clean_tracks": 3, "score": 0.9}, {"steps": 2, "clean_tracks": 4, "score": 0.1},
            {"steps": 3, "clean_tracks": 4, "score": 0.5}, {"steps": 4, "clean_tracks": 4, "score": 0.5}]
    assert best_row(rows)["steps"] == 3


def test_an_exported_checkpoint_acts_as_the_checkpoint(smoke_run: Path, tmp_path: Path) -> None:
    from agents.ppo import PPOAgent, export_policy
    from agents.ppo_select import run_checkpoints

    first = run_checkpoints(smoke_run)[0]
    dest = export_policy(smoke_run, tmp_path / "policy", steps=first)
    exported = PPOAgent.load(dest)
    with pytest.warns(UserWarning, match="allow_pickle"):
        original = PPOAgent.load(smoke_run, allow_pickle=True, checkpoint=first)
    probe = np.random.default_rng(1).normal(0.0, 2.0, (64, original.policy.observation_space.shape[0]))
    probe = probe.astype(np.float32)
    a, _ = exported.policy.predict(probe, deterministic=True)
    b, _ = original.policy.predict(probe, deterministic=True)
    np.testing.assert_array_equal(a, b)
    # the checkpoint asked for, not the run's best (their weights differ after training steps)
    weights = {k: v for k, v in original.policy.state_dict().items()}
    last = run_checkpoints(smoke_run)[-1]
    with pytest.warns(UserWarning):
        later = PPOAgent.load(smoke_run, allow_pickle=True, checkpoint=last)
    assert any(not np.array_equal(weights[k].numpy(), v.numpy()) for k, v in later.policy.state_dict().items())


def test_a_checkpoint_needs_allow_pickle_and_must_exist(smoke_run: Path) -> None:
    from agents.ppo import PPOAgent

    with pytest.raises(ValueError, match="allow_pickle"):
        PPOAgent.load(smoke_run, checkpoint=256)
    with pytest.raises(FileNotFoundError, match="model_999.zip"), pytest.warns(UserWarning):
        PPOAgent.load(smoke_run, allow_pickle=True, checkpoint=999)


def test_choosing_on_heldout_circuits_is_refused(smoke_run: Path) -> None:
    from agents.ppo_select import main

    with pytest.raises(SystemExit):
        main([str(smoke_run), "--groups", "heldout"])
