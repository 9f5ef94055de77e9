"""PPO side: the batched SB3 VecEnv, a smoke training run, PPOAgent loading and its errors.

Training runs hold SB3's pickles; the agent loads the data-only folder ``export_policy`` writes
(tests/test_ppo_loading.py covers that no code runs at load)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from mpc_gym.env import TrackFollowEnv
from mpc_gym.sb3_vec_env import BatchedSB3VecEnv, make_single_vec_env
from mpc_gym.wrappers import DelayFeatureObservation, feature_size

torch.set_num_threads(1)
D = feature_size(20, 2)


def pursuit(features: np.ndarray) -> np.ndarray:
    """A crude driver on the features: steer at the 4th car-frame point, mild throttle."""
    x, y = features[:, 3 + 2 * 3], features[:, 3 + 2 * 3 + 1]
    steer = np.clip(2.0 * np.arctan2(y, x), -1, 1)
    return np.stack([steer, np.full_like(steer, 0.3)], axis=1).astype(np.float32)


def test_batched_vec_env_shapes():
    venv = BatchedSB3VecEnv(6, ["circle", "oval"], procedural=1, seed=0)
    obs = venv.reset()
    assert obs.shape == (6, D) and obs.dtype == np.float32
    assert venv.observation_space.shape == (D,) and venv.action_space.shape == (2,)
    venv.step_async(np.zeros((6, 2), np.float32))
    obs, rew, done, infos = venv.step_wait()
    assert obs.shape == (6, D) and rew.shape == (6,) and done.shape == (6,) and done.dtype == bool
    assert isinstance(infos, list) and len(infos) == 6 and all(isinstance(i, dict) for i in infos)


def test_auto_reset_with_terminal_observation():
    """Off track: terminated, not truncated; time limit: TimeLimit.truncated; both auto-reset."""
    venv = BatchedSB3VecEnv(3, ["circle"], seed=0, randomize_start=False, max_time=2.0)
    venv.reset()
    hard_right = np.tile(np.array([[-1.0, 1.0]], np.float32), (3, 1))
    hard_right[2] = [0.0, 0.0]  # this one stays on track and hits the 2 s limit
    ended = {}
    for _ in range(40):
        obs, _, done, infos = venv.step(hard_right)
        for i in np.flatnonzero(done):
            ended.setdefault(i, (infos[i], obs[i].copy()))
    assert set(ended) == {0, 1, 2}
    for i in (0, 1):
        info, first = ended[i]
        assert info["TimeLimit.truncated"] is False
        assert info["terminal_observation"].shape == (D,)
        assert not np.allclose(info["terminal_observation"], first)
        assert np.all(first[-4:] == 0.0)  # fresh episode: empty command history
    assert ended[2][0]["TimeLimit.truncated"] is True


def test_track_refresh_truncates_cars_on_the_replaced_track():
    venv = BatchedSB3VecEnv(8, [], procedural=2, refresh_every=5, seed=0)
    venv.reset()
    old = venv.sim.tracks[0]
    cut = []
    for _ in range(5):
        _, _, done, infos = venv.step(np.zeros((8, 2), np.float32))
        cut.append(done.copy())
    assert venv.sim.tracks[0] is not old
    assert cut[-1].any() and all(infos[i]["TimeLimit.truncated"] for i in np.flatnonzero(cut[-1]))


def test_batched_vec_env_matches_the_single_env_step_for_step():
    start = {"s": 50.0, "n": 0.5, "heading": 0.02, "speed": 8.0}
    venv = BatchedSB3VecEnv(1, ["lakeside"], seed=0, randomize_start=False)
    venv.reset()
    obs_b = venv.sim.reset(options={k: np.array([v]) for k, v in start.items()})
    from mpc_gym.wrappers import policy_features

    f_b = policy_features(obs_b, venv.history.commands)
    single = DelayFeatureObservation(TrackFollowEnv("lakeside"))
    f_s, _ = single.reset(options=start)
    np.testing.assert_allclose(f_b[0], f_s, atol=1e-6)
    for _ in range(150):
        a = pursuit(f_b)
        f_b, r_b, d_b, _ = venv.step(a)
        f_s, r_s, term, trunc, _ = single.step(a[0])
        np.testing.assert_allclose(f_b[0], f_s, atol=1e-5)
        assert r_b[0] == pytest.approx(r_s, abs=1e-5)
        assert bool(d_b[0]) == (term or trunc)


def test_dummy_vec_env_fallback():
    venv = make_single_vec_env(2, {"plant": "dynamic"}, tracks=["circle", "oval"])
    obs = venv.reset()
    assert obs.shape == (2, D)
    obs, rew, done, infos = venv.step(np.zeros((2, 2), np.float32))
    assert obs.shape == (2, D) and rew.shape == (2,)
    venv.close()


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    from agents.train_ppo import main

    out = tmp_path_factory.mktemp("ppo") / "smoke"
    main(["--task", "smoke", "--out", str(out), "--timesteps", "256"])
    return out


@pytest.fixture(scope="module")
def smoke_policy(smoke_run, tmp_path_factory) -> Path:
    from agents.ppo import export_policy

    return export_policy(smoke_run, tmp_path_factory.mktemp("ppo") / "policy")


def test_smoke_training_saves_every_artifact(smoke_run):
    for name in ("model.zip", "vecnormalize.pkl", "config.yaml", "command.txt", "progress.csv",
                 "eval.csv", "learning_curve.png", "final_model.zip", "summary.yaml"):
        assert (smoke_run / name).is_file(), name
    cfg = yaml.safe_load((smoke_run / "config.yaml").read_text())
    assert cfg["wrapper"]["slots"] == 2 and cfg["task"] == "smoke"
    assert "--task smoke" in (smoke_run / "command.txt").read_text()


def test_reloaded_agent_acts_on_the_env(smoke_policy):
    from agents.ppo import PPOAgent

    env = TrackFollowEnv("circle")
    agent = PPOAgent.load(smoke_policy, env=env)
    obs, _ = env.reset(seed=0)
    agent.reset()
    for k in range(20):
        action, state = agent.predict(obs, episode_start=np.array([k == 0]))
        assert action.shape == (2,) and np.all(np.abs(action) <= 1) and state is None
        obs, *_ = env.step(action)
    np.testing.assert_array_equal(agent.history.commands[0, -1], action)


def test_load_errors(smoke_policy, tmp_path):
    from agents.ppo import PPOAgent

    with pytest.raises(FileNotFoundError, match="does not exist"):
        PPOAgent.load(tmp_path / "nowhere")
    broken = tmp_path / "broken"
    shutil.copytree(smoke_policy, broken)
    (broken / "obs_stats.npz").unlink()
    with pytest.raises(FileNotFoundError, match="obs_stats.npz"):
        PPOAgent.load(broken)
    with pytest.raises(ValueError, match="waypoints"):
        PPOAgent.load(smoke_policy, env=TrackFollowEnv("circle", waypoint_count=10))
    with pytest.raises(ValueError, match="pending"):
        PPOAgent.load(smoke_policy, env=TrackFollowEnv("circle", delay=0.2))
    mismatched = tmp_path / "mismatched"
    shutil.copytree(smoke_policy, mismatched)
    cfg = yaml.safe_load((mismatched / "config.yaml").read_text())
    cfg["wrapper"]["slots"] = 4
    (mismatched / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match="observation space"):
        PPOAgent.load(mismatched)


def test_resolved_config_reruns_as_is(smoke_run):
    from agents.train_ppo import load_config

    saved = yaml.safe_load((smoke_run / "config.yaml").read_text())
    cfg = load_config(smoke_run / "config.yaml")
    assert cfg["task"] == "smoke" and all(cfg[k] == saved[k] for k in ("run", "ppo", "policy"))


def test_config_rejects_unknown_keys():
    from agents.train_ppo import load_config

    cfg = load_config(task="dynamic", sets=["ppo.n_epochs=7", "run.reward_weights.cte=0.1"])
    assert cfg["ppo"]["n_epochs"] == 7 and cfg["run"]["reward_weights"]["cte"] == 0.1
    with pytest.raises(KeyError, match="n_epoch"):
        load_config(task="dynamic", sets=["ppo.n_epoch=7"])
    with pytest.raises(ValueError, match="unknown task"):
        load_config(task="nope")


def test_pursuit_driver_laps_the_circle_through_the_delay():
    """The behaviour-cloning teacher sees only the observation and its pending commands."""
    from agents.ppo_pretrain import teacher_actions
    from mpc_gym.vector import BatchedTrackSim
    from mpc_gym.wrappers import CommandHistory

    sim = BatchedTrackSim(2, ["circle", "oval"], delay=0.1, randomize_start=False, resample_tracks=False, laps=1)
    obs = sim.reset()
    hist = CommandHistory(2, sim.task.pending_slots)
    laps = np.full(2, -1)
    for _ in range(2000):
        a = teacher_actions(obs, hist.commands, sim.task)
        assert a.shape == (2, 2) and a.dtype == np.float32
        hist.push(a)
        obs, _, term, trunc, info = sim.step(a)
        assert not term.any()
        laps = np.where((laps < 0) & trunc, info["lap"], laps)  # each car's laps when its episode ends
        if np.all(laps >= 0):
            break
    assert np.all(laps == 1)


def test_smoke_run_behaviour_cloned_and_dagger(smoke_run):
    summary = yaml.safe_load((smoke_run / "summary.yaml").read_text())
    # 8 cars x (8 cloning steps + 4 DAgger steps)
    assert summary["bc_samples"] == 8 * (8 + 4) and np.isfinite(summary["bc_loss"])


def test_batched_vec_env_with_random_delays_matches_the_wrapper():
    """Per-car delay as a feature: each car's features are the single-env wrapper's at its delay."""
    from mpc_gym.wrappers import DELAY_SCALE

    venv = BatchedSB3VecEnv(6, ["circle"], delay_choices=[0.0, 0.1, 0.3], slots=6, delay_feature=True, seed=2)
    obs = venv.reset()
    assert obs.shape == (6, feature_size(20, 6, True))
    delays = venv.sim.delays.copy()
    np.testing.assert_allclose(obs[:, -1], delays / DELAY_SCALE, rtol=1e-6)
    sim = venv.sim
    starts = {"s": sim.s.copy(), "n": sim.cte.copy(), "speed": sim.state[3].copy(),
              "heading": sim.state[2] - sim.track_heading}
    singles = []
    for i in range(6):
        env = DelayFeatureObservation(TrackFollowEnv("circle", delay=float(delays[i])), slots=6, delay_feature=True)
        env.reset(options={k: float(v[i]) for k, v in starts.items()})
        singles.append(env)
    rng = np.random.default_rng(1)
    for _ in range(12):
        a = rng.uniform(-0.3, 0.6, (6, 2)).astype(np.float32)
        venv.step_async(a)
        obs, _, done, _ = venv.step_wait()
        assert not done.any()
        for i, env in enumerate(singles):
            f, *_ = env.step(a[i])
            np.testing.assert_allclose(obs[i], f, atol=1e-5)


def test_pursuit_driver_through_per_car_delays():
    from agents.ppo_pretrain import teacher_actions
    from mpc_gym.vector import BatchedTrackSim
    from mpc_gym.wrappers import CommandHistory

    sim = BatchedTrackSim(3, "oval", delay=[0.0, 0.15, 0.3], randomize_start=False, laps=1)
    obs = sim.reset()
    hist = CommandHistory(3, 6)
    for _ in range(1200):
        a = teacher_actions(obs, hist.commands, sim.task, sim.delays)
        hist.push(a)
        obs, _, term, trunc, info = sim.step(a)
        assert not term.any()
        if trunc.all():
            break
    assert np.all(info["lap"] == 1)


def test_delay_feature_agent_takes_the_env_delay_and_rejects_longer_ones():
    from agents.ppo import PPOAgent

    cfg = {"run": {"delay": 0.1}, "wrapper": {"waypoint_count": 20, "slots": 6, "delay_feature": True,
                                              "control_dt": 0.05, "waypoint_spacing": 5.0}}
    agent = PPOAgent(None, None, cfg)
    agent.check_env(TrackFollowEnv("circle", delay=0.25))
    assert agent.delays[0] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="needs 7 pending commands; the policy holds 6"):
        agent.check_env(TrackFollowEnv("circle", delay=0.35))


# From scratch: no cloning, no teacher --------------------------------------------------------------
TINY_SCRATCH = ["run.n_envs=8", "run.procedural=1", "run.refresh_every=0", "run.train_tracks=[circle, oval]",
                "run.eval_tracks=[circle]", "run.eval_laps=1", "run.eval_freq=256", "run.max_wall_s=null",
                "ppo.n_steps=32", "ppo.batch_size=64", "ppo.n_epochs=1", "policy.net_arch={pi: [8], vf: [8]}"]


def test_scratch_config_has_no_teacher_and_no_heldout_circuit():
    from agents.tracksets import HELDOUT_CIRCUITS, UNSEEN_PROCEDURAL
    from agents.train_ppo import load_config

    cfg = load_config(task="scratch")
    run = cfg["run"]
    assert run["pretrain"]["enabled"] is False
    used = set(run["train_tracks"]) | set(run["eval_tracks"])
    assert not used & set(HELDOUT_CIRCUITS) and not used & set(UNSEEN_PROCEDURAL)
    assert max(run["delay_choices"]) == 0.3 and run["max_pending"] == 6   # one policy for the 0-0.3 s sweep


def test_the_shipped_policies_are_the_scratch_recipes():
    # `python -m agents.train_ppo --task scratch --seed S` is the command of the shipped policy's card
    # (`scratch_gsde` of `ppo_gsde`'s): the task must resolve to the config that policy was trained with,
    # the seed aside (the card's rule chose it)
    import yaml

    from agents.ppo import POLICY_DIR
    from agents.train_ppo import load_config

    for folder, task in (("ppo", "scratch"), ("ppo_gsde", "scratch_gsde")):
        shipped = yaml.safe_load((POLICY_DIR / folder / "config.yaml").read_text())
        recipe = load_config(task=task)
        for section in ("run", "ppo", "policy"):
            # a key added since (run.steer_accel, run.predicted_features) must be off in the recipe, None or
            # False, where an older config lacks it
            added = set(recipe[section]) - set(shipped[section])
            assert all(recipe[section][k] in (None, False) for k in added), (folder, section, added)
            mine = {k: shipped[section].get(k, recipe[section][k]) for k in recipe[section] if k != "seed"}
            assert set(shipped[section]) <= set(recipe[section])
            assert mine == {k: v for k, v in recipe[section].items() if k != "seed"}, (folder, section)
    recipe = load_config(task="scratch")
    assert recipe["ppo"]["use_sde"] is True and recipe["run"]["steer_accel"] == 15.0
    assert load_config(task="scratch_white")["ppo"]["use_sde"] is False


def test_a_task_extends_another_and_loops_are_refused(tmp_path):
    from agents.train_ppo import load_config

    fast, base = load_config(task="scratch_fast"), load_config(task="scratch_white")
    assert fast["run"]["reward_weights"]["offset"] == 0.04 and fast["run"]["reward_weights"]["off_track"] == 200.0
    assert fast["run"]["reward_weights"]["progress"] == base["run"]["reward_weights"]["progress"]  # merged, not replaced
    assert fast["run"]["train_tracks"] == base["run"]["train_tracks"] and fast["ppo"] == base["ppo"]
    assert "extends" not in fast and fast["task"] == "scratch_fast"
    def differs(task: dict, base: dict) -> set[tuple[str, str]]:
        return {(section, key) for section in ("run", "ppo", "policy") for key in base[section]
                if task[section][key] != base[section][key]}

    pace, scratch = load_config(task="scratch_pace"), load_config(task="scratch_gsde")
    assert pace["ppo"]["ent_coef"] == 0.02 and scratch["ppo"]["ent_coef"] == 0.0
    assert pace["ppo"]["use_sde"] is True and pace["run"]["reward_weights"] == scratch["run"]["reward_weights"]
    assert differs(pace, scratch) == {("ppo", "ent_coef"), ("run", "total_timesteps")}   # the bonus, nothing else
    accel = load_config(task="scratch")   # the shipped recipe: scratch_gsde with the steering map and a bonus
    assert differs(accel, scratch) == {("run", "steer_accel"), ("run", "total_timesteps"), ("ppo", "ent_coef")}
    assert accel["run"]["steer_accel"] == 15.0 and accel["ppo"]["ent_coef"] == 0.01
    race = load_config(task="race")["run"]["reward_weights"]
    assert race["limits"] == 1.0 and race["tracking"] == 0.0 and race["offset"] == 0.0   # the whole width free
    loop = tmp_path / "loop.yaml"
    loop.write_text("default: {run: {seed: 0}, ppo: {}, policy: {}}\na: {extends: b}\nb: {extends: a}\n")
    with pytest.raises(ValueError, match="loop: a -> b -> a"):
        load_config(loop, task="a")
    loop.write_text("default: {run: {seed: 0}, ppo: {}, policy: {}}\na: {extends: nowhere}\n")
    with pytest.raises(ValueError, match="extends 'nowhere'"):
        load_config(loop, task="a")


def test_scratch_smoke_training_saves_reloads_and_acts(tmp_path):
    from agents.ppo import PPOAgent, export_policy
    from agents.train_ppo import main

    out = tmp_path / "scratch"
    main(["--task", "scratch", "--out", str(out), "--timesteps", "512", *sum((["--set", s] for s in TINY_SCRATCH), [])])
    summary = yaml.safe_load((out / "summary.yaml").read_text())
    assert "bc_samples" not in summary and summary["timesteps"] >= 512       # no cloning happened
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["wrapper"]["delay_feature"] is True and cfg["wrapper"]["slots"] == 6
    env = TrackFollowEnv("circle", delay=0.25)
    agent = PPOAgent.load(export_policy(out, tmp_path / "policy"), env=env)  # takes the env's delay
    obs, _ = env.reset(seed=0)
    for k in range(10):
        action, _ = agent.predict(obs, episode_start=np.array([k == 0]))
        assert action.shape == (2,) and np.all(np.abs(action) <= 1)
        obs, *_ = env.step(action)


@pytest.mark.parametrize("sde", [False, True], ids=["gaussian", "gSDE"])
def test_reloaded_policy_gives_the_same_actions_as_before_saving(tmp_path, sde):
    """gSDE's noise parameters are a (hidden, action) matrix: the loader must rebuild that shape too."""
    from agents.ppo import PPOAgent, export_policy
    from agents.train_ppo import load_config, make_model, make_training_env, wrapper_config

    # the scratch task explores with gSDE; the white-noise case switches it off
    extra = ["ppo.use_sde=true", "ppo.sde_sample_freq=4", "policy.log_std_init=-2.5"] if sde else ["ppo.use_sde=false"]
    cfg = load_config(task="scratch", sets=[*TINY_SCRATCH, *extra])
    venv = make_training_env(cfg)
    model = make_model(cfg, venv)
    assert model.use_sde is sde and model.policy.log_std.dim() == (2 if sde else 1)
    model.learn(512)
    cfg["wrapper"] = wrapper_config(cfg["run"])
    before = PPOAgent(model, venv.obs_rms, cfg, clip_obs=venv.clip_obs, epsilon=venv.epsilon)
    model.save(tmp_path / "model.zip")
    venv.save(tmp_path / "vecnormalize.pkl")
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    env = TrackFollowEnv("oval", delay=0.1)
    after = PPOAgent.load(export_policy(tmp_path, tmp_path / "policy"), env=env)
    before.set_delay(0.1)
    obs, _ = env.reset(seed=3, options={"randomize": True})
    for k in range(30):
        a0, _ = before.predict(obs, episode_start=np.array([k == 0]))
        a1, _ = after.predict(obs, episode_start=np.array([k == 0]))
        np.testing.assert_array_equal(a0, a1)
        obs, _, terminated, truncated, _ = env.step(a0)
        if terminated or truncated:
            break
    assert k >= 5


def test_a_log_std_ceiling_with_gsde_is_refused_before_anything_is_written(tmp_path):
    from agents.train_ppo import load_config, train

    cfg = load_config(task="scratch", sets=[*TINY_SCRATCH, "run.total_timesteps=512", "ppo.use_sde=true",
                                            "run.log_std_ceiling={start: -1.0, end: -2.0, from_steps: 0, to_steps: 512}"])
    with pytest.raises(ValueError, match="log_std_ceiling .* ppo.use_sde"):
        train(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_resume_continues_a_finished_run(tmp_path):
    from agents.train_ppo import main

    first = tmp_path / "first"
    tiny = sum((["--set", s] for s in TINY_SCRATCH), [])
    main(["--task", "scratch", "--out", str(first), "--timesteps", "512", *tiny])
    done = yaml.safe_load((first / "summary.yaml").read_text())["timesteps"]
    second = tmp_path / "second"
    main(["--resume", str(first), "--out", str(second), "--timesteps", str(done + 512)])
    cfg = yaml.safe_load((second / "config.yaml").read_text())
    assert cfg["resumed_from"]["timesteps"] == done and cfg["task"] == "scratch"
    summary = yaml.safe_load((second / "summary.yaml").read_text())
    assert summary["timesteps"] >= done + 512
    # throughput counts the steps of this run only, not those of the run it continued
    assert summary["steps_per_s"] * summary["wall_time_s"] <= 1.05 * (summary["timesteps"] - done) + 1.0
    evals = (second / "eval.csv").read_text().splitlines()[1:]
    assert all(int(row.split(",")[0]) > done for row in evals)   # the step count went on from the first run
    # from the best model, with another learning rate: the loaded model takes it
    from stable_baselines3 import PPO

    third = tmp_path / "third"
    main(["--resume", str(first / "model.zip"), "--out", str(third), "--timesteps", str(done + 512),
          "--set", "ppo.learning_rate=1.0e-5", "--set", "ppo.lr_schedule=constant",
          "--set", "ppo.ent_coef=0.003", "--set", "ppo.gamma=0.97"])
    model = PPO.load(third / "final_model.zip", device="cpu")
    assert model.lr_schedule(1.0) == pytest.approx(1e-5)
    assert (model.ent_coef, model.gamma) == (pytest.approx(0.003), pytest.approx(0.97))   # the new coefficients
    assert all(g["lr"] == pytest.approx(1e-5) for g in model.policy.optimizer.param_groups)


def test_quiet_phases_of_training_say_what_they_do(tmp_path, capsys):
    """Behaviour cloning and the evaluations show up on the terminal (no silent minutes)."""
    from agents.train_ppo import main

    main(["--task", "smoke", "--out", str(tmp_path / "run"), "--timesteps", "256"])
    err = capsys.readouterr().err
    assert "behaviour cloning: 8 steps of demonstrations x 8 cars" in err and "behaviour cloning: done in" in err
    assert "evaluating 1 tracks, 1 laps" in err


def test_a_policy_with_edge_features_trains_reloads_and_reads_the_widths(tmp_path):
    from agents.ppo import PPOAgent, export_policy
    from agents.train_ppo import main

    run = tmp_path / "edges"
    main(["--task", "smoke", "--out", str(run), "--timesteps", "256", "--set", "run.edge_features=true"])
    agent = PPOAgent.load(export_policy(run, tmp_path / "policy"), env=TrackFollowEnv("Spielberg"))
    assert agent.edge_feature and agent.obs_rms.mean.shape == (D + 2 * 20,)
    obs, _ = TrackFollowEnv("Spielberg").reset(seed=0)
    agent.reset()
    action, _ = agent.predict(obs)
    narrow = dict(obs, widths=0.5 * obs["widths"])
    agent.reset()
    assert not np.allclose(agent.predict(narrow)[0], action)  # the widths reach the network
    no_widths = {k: v for k, v in obs.items() if k != "widths"}
    agent.reset()
    assert np.all(np.isfinite(agent.predict(no_widths)[0]))  # an unusable observation: the fallback, no crash


@pytest.mark.parametrize("extra", ["none", "motion", "predicted"])
def test_batched_vec_env_with_motion_or_after_delay_features_matches_the_wrapper(extra):
    """The VecEnv and the single-env wrapper keep the same previous features, across an auto-reset too, and
    predict the car through the delay alike."""
    motion, predicted = extra == "motion", extra == "predicted"
    start = {"s": 50.0, "n": 0.5, "heading": 0.02, "speed": 8.0}
    venv = BatchedSB3VecEnv(1, ["circle"], seed=0, randomize_start=False, motion_feature=motion,
                            predicted_feature=predicted, max_time=3.0)
    single = DelayFeatureObservation(TrackFollowEnv("circle", max_time=3.0), motion_feature=motion,
                                     predicted_feature=predicted)
    assert venv.observation_space.shape == single.observation_space.shape == (D + 3 * (motion or predicted),)
    venv.reset()
    obs_b = venv.sim.reset(options={k: np.array([v]) for k, v in start.items()})
    venv.history.reset()
    f_b = venv.features(obs_b)
    f_s, _ = single.reset(options=start)
    np.testing.assert_allclose(f_b[0], f_s, atol=1e-6)
    if motion:
        np.testing.assert_array_equal(f_s[-3:], 0.0)  # no previous observation yet
    moved = False
    for _ in range(80):
        a = pursuit(f_b)
        f_b, _, d_b, _ = venv.step(a)
        f_s, _, term, trunc, _ = single.step(a[0])
        if term or trunc:
            f_s, _ = single.reset(options=start)
            venv.sim.reset(d_b, options={k: np.array([v]) for k, v in start.items()})
            break
        np.testing.assert_allclose(f_b[0], f_s, atol=1e-5)
        moved |= motion and bool(np.abs(f_s[-3:]).max() > 0.05)
        moved |= predicted and bool(np.abs(f_s[-3:] - f_s[:3]).max() > 0.01)   # the prediction is not the now
    assert moved or extra == "none"


def test_a_policy_with_motion_features_trains_reloads_and_reads_the_motion(tmp_path):
    from agents.ppo import PPOAgent, export_policy
    from agents.train_ppo import main

    run = tmp_path / "motion"
    main(["--task", "smoke", "--out", str(run), "--timesteps", "256", "--set", "run.motion_features=true"])
    agent = PPOAgent.load(export_policy(run, tmp_path / "policy"), env=TrackFollowEnv("oval"))
    assert agent.motion_feature and agent.obs_rms.mean.shape == (D + 3,)
    obs, _ = TrackFollowEnv("oval").reset(seed=0)
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    agent.reset()
    first = agent.features(batch)
    np.testing.assert_array_equal(agent.features(batch), first)  # the same observation again: the same zero rates
    agent.reset()
    agent.features(dict(batch, speed=batch["speed"] + 2.0))
    after_faster = agent.features(batch)  # the same observation after a faster one: a speed rate
    np.testing.assert_array_equal(after_faster[:, :-3], first[:, :-3])
    assert after_faster[0, -3] < first[0, -3] - 1.0
    assert not np.allclose(agent.policy.predict(after_faster, deterministic=True)[0],
                           agent.policy.predict(first, deterministic=True)[0])  # it reaches the network
    agent.reset()
    np.testing.assert_array_equal(agent.features(batch), first)  # reset forgets the previous observation
    assert np.all(np.isfinite(agent.predict(obs)[0]))


def test_a_policy_with_after_delay_features_trains_reloads_and_predicts_through_the_env_delay(tmp_path):
    from agents.ppo import PPOAgent, export_policy
    from agents.train_ppo import main
    from mpc_gym.pipeline import observed_after_delay
    from mpc_gym.wrappers import policy_features

    run = tmp_path / "predicted"
    main(["--task", "smoke", "--out", str(run), "--timesteps", "256", "--set", "run.predicted_features=true"])
    env = TrackFollowEnv("oval", delay=0.1)
    agent = PPOAgent.load(export_policy(run, tmp_path / "policy"), env=env)
    assert agent.predicted_feature and agent.obs_rms.mean.shape == (D + 3,)
    obs, _ = env.reset(seed=0, options={"speed": 20.0})   # moving: the prediction turns with the pending steering
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    agent.reset()
    agent.history.push(np.array([[0.4, 0.5]]))
    agent.history.push(np.array([[0.4, 0.5]]))
    expected = policy_features(batch, agent.history.commands,
                               predicted=observed_after_delay(batch, agent.history.commands, env.unwrapped.task))
    z = (expected - agent.obs_rms.mean) / np.sqrt(agent.obs_rms.var + agent.epsilon)
    np.testing.assert_allclose(agent.features(batch), np.clip(z, -agent.clip_obs, agent.clip_obs), atol=1e-5)
    assert abs(expected[0, -1] - expected[0, 2]) > 0.01   # steering 0.4 pending: the predicted heading has turned
    assert np.all(np.isfinite(agent.predict(obs)[0]))


def test_batched_vec_env_turns_lateral_accel_shares_into_steering_at_the_observed_speed():
    from mpc_gym.wrappers import steering_for_lateral_accel

    venv = BatchedSB3VecEnv(4, ["oval"], seed=0, delay=0.0, steer_accel=15.0,
                            profile_starts=True)   # random starts at speed: the map differs per car
    venv.reset()
    speed = venv.sim.state[3].copy()                                     # no sensor noise: observed = true
    assert np.ptp(speed) > 1.0
    share = np.array([[0.3, 0.0], [-0.5, 0.0], [1.0, 0.0], [0.05, 0.0]], np.float32)
    expected = steering_for_lateral_accel(share[:, 0], speed, 15.0, 2.67, 0.436332)
    np.testing.assert_allclose(venv.commands(share)[:, 0], expected)
    venv.step_async(share)
    obs, *_ = venv.step_wait()
    steer_now = 3 + 2 * 20 + 18                                          # the "actuators" entry: acting now
    np.testing.assert_allclose(obs[:, steer_now], expected, atol=1e-6)   # no delay: it acts at once
    fast = speed > 20.0
    assert fast.any() and np.all(np.abs(expected[fast]) < np.abs(share[fast, 0]))   # smaller angles at speed
    delayed = BatchedSB3VecEnv(4, ["oval"], seed=0, delay=0.1, steer_accel=15.0, profile_starts=True)
    delayed.reset()
    sent = delayed.commands(share)
    delayed.step_async(share)
    delayed.step_wait()
    np.testing.assert_allclose(delayed.history.last, sent)             # the pending commands: what was sent
    plain = BatchedSB3VecEnv(4, ["oval"], seed=0, delay=0.0, profile_starts=True)
    plain.reset()
    np.testing.assert_allclose(plain.commands(share), share)             # without it: the action is the command


def test_a_lateral_accel_policy_reloads_and_acts_through_the_same_map(tmp_path):
    from agents.ppo import PPOAgent, export_policy
    from agents.train_ppo import load_config, main, train
    from mpc_gym.wrappers import steering_for_lateral_accel

    run = tmp_path / "accel"
    main(["--task", "scratch", "--out", str(run), "--timesteps", "512",
          *sum((["--set", s] for s in TINY_SCRATCH), [])])
    env = TrackFollowEnv("oval", delay=0.1)
    agent = PPOAgent.load(export_policy(run, tmp_path / "policy"), env=env)
    assert agent.steer_accel == 15.0
    obs, _ = env.reset(seed=1, options={"randomize": True, "speed": 30.0})
    agent.reset()
    z = agent.features({k: np.asarray(v)[None] for k, v in obs.items()})   # before predict adds its command
    action, _ = agent.predict(obs)
    raw, _ = agent.policy.predict(z, deterministic=True)
    share = np.clip(raw.reshape(-1), -1, 1)
    assert action[0] == pytest.approx(float(steering_for_lateral_accel(share[0], obs["speed"][0], 15.0, 2.67,
                                                                       0.436332)), abs=1e-6)
    assert action[1] == pytest.approx(float(share[1]), abs=1e-6)
    assert abs(share[0]) > 1e-3 and abs(action[0] - share[0]) > 1e-4   # at 30 m/s the map shows: this can fail
    # a bad value in a policy's config is refused where it enters, at load, not at the first step
    bad = tmp_path / "bad"
    shutil.copytree(tmp_path / "policy", bad)
    cfg_bad = yaml.safe_load((bad / "config.yaml").read_text())
    cfg_bad["run"]["steer_accel"] = -3.0
    (bad / "config.yaml").write_text(yaml.safe_dump(cfg_bad))
    with pytest.raises(ValueError, match="run.steer_accel must be a positive number"):
        PPOAgent.load(bad)
    # cloning steering commands into a lateral-acceleration policy is refused before anything is written
    cfg = load_config(task="smoke", sets=["run.steer_accel=15.0"])
    with pytest.raises(ValueError, match="steer_accel .* run.pretrain"):
        train(cfg, tmp_path / "cloned")
    assert not (tmp_path / "cloned").exists()
    with pytest.raises(ValueError, match="steer_accel .* needs run.vec_env: batched"):
        from agents.train_ppo import make_training_env
        make_training_env(load_config(task="smoke", sets=["run.steer_accel=15.0", "run.vec_env=dummy"]))


def test_steering_feedforward_makes_the_zero_action_follow_the_circle():
    """On the 50 m circle (counter-clockwise) the zero share asks for the path's curvature 1/50 m: the steering
    of the kinematic turn atan(L / 50 m) at any speed, and without the feedforward straight ahead."""
    from mpc_gym.vehicle import VehicleParams

    car = VehicleParams()
    with pytest.raises(ValueError, match="needs steer_accel"):
        BatchedSB3VecEnv(2, ["circle"], seed=0, steer_feedforward=True)
    for ff in (False, True):
        venv = BatchedSB3VecEnv(3, ["circle"], seed=0, delay=0.1, steer_accel=15.0, steer_feedforward=ff,
                                profile_starts=True)
        venv.reset()
        cmd = venv.commands(np.zeros((3, 2), np.float32))[:, 0]
        expected = np.arctan(car.wheelbase / 50.0) / car.max_steer if ff else 0.0
        np.testing.assert_allclose(cmd, expected, atol=2e-4)   # the waypoints' discrete curvature: 1/50 to 1e-3


def test_a_feedforward_policy_reloads_and_acts_through_the_same_map(tmp_path):
    from agents.ppo import PPOAgent, export_policy
    from agents.train_ppo import main
    from mpc_gym.wrappers import path_feedforward_curvature, steering_for_lateral_accel

    run = tmp_path / "ff"
    main(["--task", "scratch", "--out", str(run), "--timesteps", "512",
          *sum((["--set", s] for s in TINY_SCRATCH), []), "--set", "run.steer_feedforward=true"])
    env = TrackFollowEnv("circle", delay=0.1)
    agent = PPOAgent.load(export_policy(run, tmp_path / "policy"), env=env)
    assert agent.steer_feedforward
    obs, _ = env.reset(seed=2, options={"randomize": True, "speed": 20.0})
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    agent.reset()
    z = agent.features(batch)
    action, _ = agent.predict(obs)
    share = np.clip(agent.policy.predict(z, deterministic=True)[0].reshape(-1), -1, 1)
    bend = path_feedforward_curvature(batch["waypoints"], obs["speed"], agent.delays, 0.05)
    assert bend[0] == pytest.approx(1 / 50.0, rel=1e-3)   # the circle's curvature reaches the map
    assert action[0] == pytest.approx(float(steering_for_lateral_accel(share[0], obs["speed"][0], 15.0, 2.67,
                                                                       0.436332, bend[0])), abs=1e-6)
