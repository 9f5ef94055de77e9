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


def test_log_std_ceiling_is_linear_between_its_step_counts():
    from agents.ppo_schedules import LogStdCeiling

    cap = LogStdCeiling(start=-1.0, end=-3.0, from_steps=1000, to_steps=3000)
    assert cap(0) == -1.0 and cap(1000) == -1.0
    assert cap(2000) == pytest.approx(-2.0) and cap(2500) == pytest.approx(-2.5)
    assert cap(3000) == -3.0 and cap(10**9) == -3.0
    for bad in ({"start": -3.0, "end": -1.0, "from_steps": 0, "to_steps": 10},
                {"start": -1.0, "end": -2.0, "from_steps": 10, "to_steps": 10}):
        with pytest.raises(ValueError, match="LogStdCeiling"):
            LogStdCeiling(**bad)
    with pytest.raises(ValueError, match="missing"):
        LogStdCeiling.from_config({"start": -1.0})


def test_training_caps_the_policy_noise(tmp_path):
    """A smoke run under a ceiling below the initial log std: every logged ceiling holds on the policy."""
    import pandas as pd

    from agents.train_ppo import load_config, train

    cfg = load_config(task="smoke", sets=["run.total_timesteps=1024", "run.pretrain.enabled=false",
                                          "policy.log_std_init=0.0",
                                          "run.log_std_ceiling={start: -1.0, end: -2.0, from_steps: 0, to_steps: 1024}"])
    train(cfg, tmp_path)
    df = pd.read_csv(tmp_path / "progress.csv")
    caps = df["train/log_std_ceiling"].dropna().to_numpy()
    assert len(caps) >= 2 and caps[0] == pytest.approx(-1.0) and caps[-1] < caps[0]
    from stable_baselines3 import PPO

    state = PPO.load(tmp_path / "final_model.zip", device="cpu").policy.state_dict()
    # The initial 0.0 was clamped to the first ceiling; PPO's last update moves it by at most a few lr steps.
    assert float(state["log_std"].max()) < -0.9
