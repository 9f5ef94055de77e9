"""The KL-adaptive learning rate: the rule, its bounds, and that SB3 training feeds it the KL."""

import math

import pytest

from agents.ppo_schedules import KLAdaptiveLR


def test_rule_divides_multiplies_and_holds():
    lr = KLAdaptiveLR(1e-4, target_kl=0.01, factor=2.0, lr_min=1e-6, lr_max=1e-2)
    assert lr.update(0.03) == pytest.approx(5e-5)      # above 2 x target: halved
    assert lr.update(0.004) == pytest.approx(1e-4)     # below target / 2: doubled
    assert lr.update(0.01) == pytest.approx(1e-4)      # inside the band: unchanged
    assert lr.update(0.0199) == pytest.approx(1e-4)
    assert lr.update(float("nan")) == pytest.approx(1e-4)  # no KL logged: unchanged
    assert lr(0.3) == lr(1.0) == pytest.approx(1e-4)   # the progress remaining is ignored


def test_bounds_hold_after_many_updates():
    lr = KLAdaptiveLR(1e-4, target_kl=0.01, lr_min=2e-5, lr_max=3e-4)
    for _ in range(50):
        lr.update(1.0)
    assert lr.lr == pytest.approx(2e-5)
    for _ in range(50):
        lr.update(0.0)
    assert lr.lr == pytest.approx(3e-4)


@pytest.mark.parametrize("kwargs", [{"lr0": 0.0}, {"target_kl": -1.0}, {"factor": 1.0}, {"lr0": 1.0},
                                    {"target_kl": math.inf}])
def test_bad_settings_are_refused(kwargs):
    args = {"lr0": 1e-4, "target_kl": 0.01, **kwargs}
    with pytest.raises(ValueError, match="KLAdaptiveLR"):
        KLAdaptiveLR(args.pop("lr0"), args.pop("target_kl"), **args)


def test_training_adapts_the_rate(tmp_path):
    """A smoke run with the adaptive schedule: the logged rate follows the logged KL by the rule."""
    import pandas as pd

    from agents.train_ppo import load_config, train

    cfg = load_config(task="smoke", sets=["ppo.lr_schedule=adaptive", "ppo.adaptive_kl=1.0e-6",
                                          "ppo.learning_rate=1.0e-4", "run.total_timesteps=1024",
                                          "run.pretrain.enabled=false"])
    train(cfg, tmp_path)
    df = pd.read_csv(tmp_path / "progress.csv").dropna(subset=["train/learning_rate"])
    rates = df["train/learning_rate"].to_numpy()
    assert len(rates) >= 2
    # The KL of any real update is far above 2e-6, so every update divides the rate by 1.5.
    assert rates[1] == pytest.approx(rates[0] / 1.5)
    with pytest.raises(ValueError, match="adaptive_kl"):
        from agents.train_ppo import learning_rate_schedule

        learning_rate_schedule(load_config(task="smoke", sets=["ppo.lr_schedule=adaptive"]))
