"""Policy folders resolve from any working directory; errors never ask to train a policy that ships."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import agents.ppo as ppo_module
from agents.ppo import BC_POLICY, DEFAULT_POLICY, POLICY_DIR, PPOAgent
from agents.registry import _policy_folder, default_ppo_policy, resolve_policy, shipped_policies


def test_shipped_policies_are_listed():
    assert {"ppo", "ppo_bc"} <= set(shipped_policies())


def test_a_shipped_name_or_relative_path_resolves_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_policy("ppo") == DEFAULT_POLICY
    assert resolve_policy("ppo_bc") == BC_POLICY
    assert resolve_policy("agents/policies/ppo_bc") == BC_POLICY          # relative to the project root
    assert resolve_policy("agents/policies/ppo/policy.pt") == DEFAULT_POLICY  # a file names its folder
    assert resolve_policy(BC_POLICY) == BC_POLICY                           # absolute
    with pytest.warns(FutureWarning, match="now called ppo_bc"):
        assert resolve_policy("ppo_dynamic") == BC_POLICY                    # the earlier name
    assert isinstance(PPOAgent.load("ppo_bc"), PPOAgent)


def test_a_folder_in_the_working_directory_comes_first(tmp_path, monkeypatch):
    (tmp_path / "ppo").mkdir()
    monkeypatch.chdir(tmp_path)
    assert resolve_policy("ppo") == (tmp_path / "ppo").resolve()


def test_a_missing_folder_names_the_places_and_the_shipped_policies(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError) as info:
        PPOAgent.load("no_such_policy")
    text = str(info.value)
    assert "does not exist" in text and str(tmp_path / "no_such_policy") in text
    assert "ppo, ppo_bc" in text
    with pytest.raises(FileNotFoundError, match="empty policy path"):
        resolve_policy("  ")


def test_env_variable_takes_a_name(monkeypatch):
    monkeypatch.setenv("MPC_GYM_PPO_POLICY", "ppo_bc")
    assert default_ppo_policy() == BC_POLICY
    monkeypatch.delenv("MPC_GYM_PPO_POLICY")
    assert default_ppo_policy() == DEFAULT_POLICY


def test_a_shipped_policy_missing_its_weights_is_an_incomplete_copy_not_a_training_job(tmp_path, monkeypatch):
    shipped = tmp_path / "policies"
    shutil.copytree(POLICY_DIR / "ppo", shipped / "ppo")
    (shipped / "ppo" / "policy.pt").unlink()
    monkeypatch.setattr(ppo_module, "POLICY_DIR", shipped)
    with pytest.raises(FileNotFoundError) as info:
        _policy_folder(shipped / "ppo")
    assert "incomplete" in str(info.value) and "train" not in str(info.value)
    mine = tmp_path / "mine"
    mine.mkdir()
    with pytest.raises(FileNotFoundError, match="export"):
        _policy_folder(mine)
    assert Path(resolve_policy(str(mine))) == mine
