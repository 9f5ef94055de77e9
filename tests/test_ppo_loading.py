"""Loading a PPO policy runs no code from its folder; the plant check; unusable observations.

A policy folder is data: ``policy.pt`` (the SB3 policy's state dict, ``torch.load(weights_only=True)``),
``obs_stats.npz`` (``np.load(allow_pickle=False)``) and ``config.yaml`` (``yaml.safe_load``). The
planted files below run code when unpickled (they write a marker file); loading must not create it.
"""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import warnings
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from agents.registry import shipped_policies
from mpc_gym.env import TrackFollowEnv

torch.set_num_threads(1)


class _Planted:
    """Unpickling this runs code: it writes ``marker`` (what a malicious policy file would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return exec, (f"open({self.marker!r}, 'w').write('code ran')",)


def planted_pickle(marker: Path) -> bytes:
    return pickle.dumps(_Planted(marker))


def plant_model_zip(genuine: Path, dest: Path, marker: Path) -> None:
    """A copy of SB3's ``genuine`` model.zip whose cloudpickled ``data`` entries run code when decoded."""
    with zipfile.ZipFile(genuine) as src, zipfile.ZipFile(dest, "w") as out:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                payload = base64.b64encode(planted_pickle(marker)).decode()
                for value in data.values():
                    if isinstance(value, dict) and ":serialized:" in value:
                        value[":serialized:"] = payload
                content = json.dumps(data).encode()
            out.writestr(item, content)


def try_load(folder: Path, **kwargs: Any) -> Any:
    """``PPOAgent.load(folder)``, or the exception it raised."""
    from agents.ppo import PPOAgent

    try:
        return PPOAgent.load(folder, **kwargs)
    except Exception as exc:  # noqa: BLE001 - the tests look at what happened
        return exc


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A training run folder of the smoke task (SB3 model.zip + vecnormalize.pkl, the legacy layout)."""
    from agents.train_ppo import main

    out = tmp_path_factory.mktemp("ppoload") / "smoke"
    main(["--task", "smoke", "--out", str(out), "--timesteps", "256"])
    return out


@pytest.fixture(scope="module")
def safe_policy(smoke_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke run exported as a shippable policy folder."""
    from agents.ppo import export_policy

    return export_policy(smoke_run, tmp_path_factory.mktemp("ppoload") / "policy")


def test_the_planted_pickle_runs_code_when_unpickled(tmp_path: Path) -> None:
    """The payload the other tests plant does what it says (so their assertions can fail)."""
    marker = tmp_path / "marker"
    pickle.loads(planted_pickle(marker))
    assert marker.read_text() == "code ran"


# No code runs at load ------------------------------------------------------------------------------
def test_planted_vecnormalize_pkl_is_not_unpickled(safe_policy: Path, tmp_path: Path) -> None:
    from agents.ppo import PPOAgent

    folder, marker = tmp_path / "policy", tmp_path / "marker"
    shutil.copytree(safe_policy, folder)
    (folder / "vecnormalize.pkl").write_bytes(planted_pickle(marker))
    agent = try_load(folder)
    assert not marker.exists(), "PPOAgent.load unpickled vecnormalize.pkl"
    assert isinstance(agent, PPOAgent), agent


def test_planted_model_zip_is_not_decoded(smoke_run: Path, safe_policy: Path, tmp_path: Path) -> None:
    from agents.ppo import PPOAgent

    folder, marker = tmp_path / "policy", tmp_path / "marker"
    shutil.copytree(safe_policy, folder)
    plant_model_zip(smoke_run / "model.zip", folder / "model.zip", marker)
    agent = try_load(folder)
    assert not marker.exists(), "PPOAgent.load decoded the cloudpickled entries of model.zip"
    assert isinstance(agent, PPOAgent), agent


def test_a_legacy_only_folder_is_refused_without_allow_pickle(smoke_run: Path, tmp_path: Path) -> None:
    folder, marker = tmp_path / "legacy", tmp_path / "marker"
    folder.mkdir()
    shutil.copy2(smoke_run / "config.yaml", folder / "config.yaml")
    plant_model_zip(smoke_run / "model.zip", folder / "model.zip", marker)
    (folder / "vecnormalize.pkl").write_bytes(planted_pickle(marker))
    result = try_load(folder)
    assert not marker.exists(), "PPOAgent.load ran code from a legacy folder without allow_pickle"
    assert isinstance(result, ValueError), result
    assert "allow_pickle" in str(result) and "python -m agents.ppo export" in str(result)


def test_allow_pickle_loads_a_legacy_folder_with_a_warning(smoke_run: Path) -> None:
    from agents.ppo import PPOAgent

    with pytest.warns(UserWarning, match="arbitrary code"):
        agent = PPOAgent.load(smoke_run, env=TrackFollowEnv("circle"), allow_pickle=True)
    action, _ = agent.predict(TrackFollowEnv("circle").reset(seed=0)[0])
    assert action.shape == (2,)


def test_a_policy_pt_holding_code_is_refused(safe_policy: Path, tmp_path: Path) -> None:
    folder, marker = tmp_path / "policy", tmp_path / "marker"
    shutil.copytree(safe_policy, folder)
    torch.save({"weights": _Planted(marker)}, folder / "policy.pt")
    result = try_load(folder)
    assert not marker.exists(), "PPOAgent.load ran code from policy.pt"
    assert isinstance(result, ValueError) and "policy.pt" in str(result), result


def test_an_obs_stats_npz_holding_objects_is_refused(safe_policy: Path, tmp_path: Path) -> None:
    folder, marker = tmp_path / "policy", tmp_path / "marker"
    shutil.copytree(safe_policy, folder)
    stats = dict(np.load(folder / "obs_stats.npz"))
    stats["mean"] = np.array([_Planted(marker)], dtype=object)
    np.savez(folder / "obs_stats.npz", **stats)
    result = try_load(folder)
    assert not marker.exists(), "PPOAgent.load unpickled obs_stats.npz"
    assert isinstance(result, ValueError) and "obs_stats.npz" in str(result), result


# The safe layout -----------------------------------------------------------------------------------
def test_export_writes_data_files_only(safe_policy: Path) -> None:
    names = {p.name for p in safe_policy.iterdir()}
    assert {"policy.pt", "obs_stats.npz", "config.yaml"} <= names
    assert not any(n.endswith((".zip", ".pkl")) for n in names), names
    state = torch.load(safe_policy / "policy.pt", weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    with np.load(safe_policy / "obs_stats.npz", allow_pickle=False) as stats:
        assert set(stats.files) == {"mean", "var", "count", "clip_obs", "epsilon"}


def test_exported_policy_acts_bit_identically_to_the_training_run(smoke_run: Path, safe_policy: Path) -> None:
    """The converted folder gives the same actions as SB3's own model.zip + vecnormalize.pkl."""
    from agents.ppo import PPOAgent

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        legacy = PPOAgent.load(smoke_run, batch=4, allow_pickle=True)
    safe = PPOAgent.load(safe_policy, batch=4)
    envs = [TrackFollowEnv(t) for t in ("circle", "oval", "lakeside", "technical")]
    obs = [env.reset(seed=k, options={"randomize": True})[0] for k, env in enumerate(envs)]
    rng = np.random.default_rng(0)
    for k in range(25):
        batch = {key: np.stack([o[key] for o in obs]) for key in obs[0]}
        a_legacy = legacy.act_batch(batch)
        a_safe = safe.act_batch(batch)
        np.testing.assert_array_equal(a_safe, a_legacy)
        # drive with perturbed actions so the observations cover more than one policy's path
        drive = np.clip(a_legacy + rng.normal(0.0, 0.3, a_legacy.shape), -1, 1).astype(np.float32)
        obs = [env.step(drive[i])[0] for i, env in enumerate(envs)]
    np.testing.assert_array_equal(safe.history.commands, legacy.history.commands)


def test_a_bounded_mean_policy_exports_and_loads_as_itself(tmp_path: Path) -> None:
    """``policy.bounded_mean: true`` (agents/ppo_policy.py) is rebuilt as that class, same actions."""
    from agents.ppo import PPOAgent, export_policy
    from agents.ppo_policy import BoundedMeanPolicy
    from agents.train_ppo import load_config, make_model, make_training_env, wrapper_config

    cfg = load_config(task="smoke", sets=["policy.bounded_mean=true"])
    venv = make_training_env(cfg)
    model = make_model(cfg, venv)
    model.learn(256)
    cfg["wrapper"] = wrapper_config(cfg["run"])
    run = tmp_path / "run"
    run.mkdir()
    model.save(run / "model.zip")
    venv.save(run / "vecnormalize.pkl")
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    before = PPOAgent(model, venv.obs_rms, cfg, clip_obs=venv.clip_obs, epsilon=venv.epsilon)
    after = PPOAgent.load(export_policy(run, tmp_path / "policy"))
    assert type(after.policy) is BoundedMeanPolicy
    env = TrackFollowEnv("oval")
    obs, _ = env.reset(seed=2, options={"randomize": True})
    for _ in range(20):
        a0, _ = before.predict(obs)
        np.testing.assert_array_equal(after.predict(obs)[0], a0)
        obs, *_ = env.step(a0)


def test_export_command_line_and_evaluation_usage(smoke_run: Path, tmp_path: Path) -> None:
    from agents.ppo import main

    dest = tmp_path / "exported"
    main(["export", str(smoke_run), str(dest)])
    assert (dest / "policy.pt").is_file() and (dest / "obs_stats.npz").is_file()
    results = main(["--policy", str(dest), "--tracks", "circle", "--laps", "1"])  # the evaluation usage
    assert [r["track"] for r in results] == ["circle"]


def test_export_in_place_converts_a_legacy_folder(smoke_run: Path, tmp_path: Path) -> None:
    from agents.ppo import PPOAgent, export_policy

    folder = tmp_path / "legacy"
    folder.mkdir()
    for name in ("model.zip", "vecnormalize.pkl", "config.yaml", "summary.yaml"):
        shutil.copy2(smoke_run / name, folder / name)
    export_policy(folder, folder)
    assert isinstance(PPOAgent.load(folder), PPOAgent)
    assert (folder / "summary.yaml").is_file()


@pytest.mark.parametrize("name", shipped_policies())  # every folder shipped, as the registry finds them
def test_shipped_policies_are_data_only(name: str) -> None:
    from agents.ppo import POLICY_DIR, PPOAgent

    folder = POLICY_DIR / name
    leftovers = sorted(p.name for p in folder.iterdir() if p.suffix in (".zip", ".pkl"))
    assert not leftovers, f"{folder} still ships {leftovers}"
    agent = PPOAgent.load(folder, env=TrackFollowEnv("lakeside"))
    action, _ = agent.predict(TrackFollowEnv("lakeside").reset(seed=0)[0])
    assert action.shape == (2,) and np.all(np.isfinite(action))


def test_missing_and_mismatched_files_give_clear_errors(safe_policy: Path, tmp_path: Path) -> None:
    from agents.ppo import PPOAgent

    no_stats = tmp_path / "no_stats"
    shutil.copytree(safe_policy, no_stats)
    (no_stats / "obs_stats.npz").unlink()
    with pytest.raises(FileNotFoundError, match=r"obs_stats\.npz.*python -m agents\.ppo export"):
        PPOAgent.load(no_stats)
    short = tmp_path / "short_stats"
    shutil.copytree(safe_policy, short)
    stats = dict(np.load(short / "obs_stats.npz"))
    stats["mean"] = stats["mean"][:-1]
    np.savez(short / "obs_stats.npz", **stats)
    with pytest.raises(ValueError, match=r"obs_stats\.npz.*shape"):
        PPOAgent.load(short)
    wider = tmp_path / "wider"
    shutil.copytree(safe_policy, wider)
    cfg = yaml.safe_load((wider / "config.yaml").read_text())
    cfg["policy"]["net_arch"] = {"pi": [16], "vf": [16]}
    (wider / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match=r"policy\.pt.*config\.yaml"):
        PPOAgent.load(wider)


# The plant -----------------------------------------------------------------------------------------
def test_a_policy_refuses_another_plant(safe_policy: Path) -> None:
    from agents.ppo import PPOAgent

    assert yaml.safe_load((safe_policy / "config.yaml").read_text())["run"]["plant"] == "dynamic"
    PPOAgent.load(safe_policy, env=TrackFollowEnv("circle", plant="dynamic"))
    with pytest.raises(ValueError, match="trained on the dynamic plant.*kinematic"):
        PPOAgent.load(safe_policy, env=TrackFollowEnv("circle", plant="kinematic"))


# Unusable observations -----------------------------------------------------------------------------
def _batch(obs: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {key: np.stack([o[key] for o in obs]) for key in obs[0]}


def test_unusable_rows_get_the_fallback_and_the_others_act(safe_policy: Path) -> None:
    from agents.ppo import FALLBACK_BRAKE, PPOAgent

    envs = [TrackFollowEnv(t) for t in ("circle", "oval", "lakeside")]
    good = _batch([env.reset(seed=1, options={"randomize": True})[0] for env in envs])
    ref, agent = PPOAgent.load(safe_policy, batch=3), PPOAgent.load(safe_policy, batch=3)
    first = agent.act_batch(good)
    np.testing.assert_array_equal(first, ref.act_batch(good))
    bad = {k: v.copy() for k, v in good.items()}
    bad["pose"][1, 0] = np.nan
    action = agent.act_batch(bad)
    expected = ref.act_batch(good)
    np.testing.assert_allclose(action[[0, 2]], expected[[0, 2]], atol=1e-6)
    np.testing.assert_array_equal(action[1], np.array([first[1, 0], FALLBACK_BRAKE], np.float32))
    np.testing.assert_array_equal(agent.history.last[1], action[1])
    assert agent.fallbacks == 1 and ref.fallbacks == 0


def test_single_observation_fallbacks_never_raise_and_straighten_up(safe_policy: Path) -> None:
    from agents.ppo import FALLBACK_BRAKE, FALLBACK_HOLD, PPOAgent

    env = TrackFollowEnv("circle")
    agent = PPOAgent.load(safe_policy, env=env)
    obs, _ = env.reset(seed=0)
    agent.predict(obs, episode_start=True)
    agent.history.commands[0, -1] = [0.4, 0.3]   # the previous command steered left
    broken: list[dict[str, Any]] = [
        {k: v for k, v in obs.items() if k != "waypoints"},                 # missing key
        dict(obs, waypoints=obs["waypoints"][:10]),                          # wrong shape
        dict(obs, speed=np.array([np.inf], np.float32)),                     # inf
        dict(obs, pose=np.array([np.nan, 0.0, 0.0], np.float32)),           # NaN
    ]
    for o in broken:
        action, _ = agent.predict(o)
        np.testing.assert_array_equal(action, np.array([0.4, FALLBACK_BRAKE], np.float32))
    hold = int(round(FALLBACK_HOLD / env.task.control_dt))
    for _ in range(hold):
        action, _ = agent.predict(broken[-1])
    np.testing.assert_array_equal(action, np.array([0.0, FALLBACK_BRAKE], np.float32))
    assert agent.fallbacks == len(broken) + hold
    action, _ = agent.predict(obs)                                           # a good one acts again
    assert action[1] != FALLBACK_BRAKE and agent.fallbacks == len(broken) + hold
    stats = agent.solve_stats()
    assert stats["fallbacks"] == agent.fallbacks and stats["solves"] == len(broken) + hold + 2


class _BlindSteps(gym.ObservationWrapper):
    """NaN in the pose on the given control steps (a sensor dropout)."""

    def __init__(self, env: gym.Env, steps: set[int]) -> None:
        super().__init__(env)
        self.steps, self.k = steps, 0

    def reset(self, **kwargs: Any) -> Any:
        self.k = -1
        return super().reset(**kwargs)

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.k += 1
        if self.k in self.steps:
            observation = dict(observation, pose=np.full(3, np.nan, np.float32))
        return observation


def test_fallbacks_show_up_in_the_episode_record(safe_policy: Path) -> None:
    from agents.evaluation import run_episode
    from agents.ppo import PPOAgent

    env = _BlindSteps(TrackFollowEnv("circle", laps=1, max_time=3.0), {3, 4, 5})
    agent = PPOAgent.load(safe_policy, env=env)
    record, _ = run_episode(agent, env, seed=0)
    assert record["steps"] > 6, record
    assert record["failures"] == 3 and record["solver"]["fallbacks"] == 3
