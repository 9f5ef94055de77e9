"""Agent names of the benchmark and how to build each one for an environment.

=================  =====================================================================
name               agent
=================  =====================================================================
``mpc``            :class:`agents.mpc.MPCAgent`, default (grip-aware) configuration
``mpc_udacity``    the same agent with the Udacity lake-track preset ``MPCConfig.udacity()``
``mpc_nocomp``     the default MPC with latency compensation switched off
``mpcc``           :class:`agents.mpcc.MPCCAgent`, the contouring MPC racing on the racing line
``ppo``            the shipped PPO policy, learned from scratch, :meth:`agents.ppo.PPOAgent.load`
``ppo_bc``         the warm-started PPO policy (behaviour cloning of pure pursuit, then PPO)
``pure_pursuit``   :class:`agents.pure_pursuit.PurePursuitAgent`, the geometric baseline
``external=URL``   a controller written for the Udacity simulator, listening at ``URL``
                   (``ws://host:port``), driven over its protocol
                   (:class:`mpc_gym.udacity.RemoteController`); one run at a time
=================  =====================================================================

Modules are imported when an agent is built, so a missing or broken agent module fails only
the runs of that agent (with its error), not the benchmark.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

__all__ = ["AGENTS", "make_agent", "agent_names", "default_ppo_policy", "EXTERNAL_PREFIX", "is_external",
           "external_url"]

EXTERNAL_PREFIX = "external="
"""Agent names ``external=<URL>`` name a controller outside this process (see the table above)."""


def is_external(name: str) -> bool:
    """True for an ``external=<URL>`` agent name."""
    return str(name).startswith(EXTERNAL_PREFIX)


def external_url(name: str) -> str:
    """The controller URL of an ``external=<URL>`` name, checked (ValueError naming the form)."""
    from mpc_gym.udacity import controller_url

    if not is_external(name):
        raise ValueError(f"{name!r} is not an external agent; write {EXTERNAL_PREFIX}ws://HOST:PORT")
    return controller_url(str(name)[len(EXTERNAL_PREFIX):])


def _mpc(env: Any) -> Any:
    from agents.mpc import MPCAgent, MPCConfig

    return MPCAgent.for_env(env, MPCConfig.default())


def _mpc_udacity(env: Any) -> Any:
    from agents.mpc import MPCAgent, MPCConfig

    return MPCAgent.for_env(env, MPCConfig.udacity())


def _mpc_nocomp(env: Any) -> Any:
    from agents.mpc import MPCAgent, MPCConfig

    return MPCAgent.for_env(env, replace(MPCConfig.default(), latency_compensation=False))


def _mpcc(env: Any) -> Any:
    from agents.mpcc import MPCCAgent

    return MPCCAgent.for_env(env)


def default_ppo_policy() -> Path:
    """The shipped PPO policy: ``$MPC_GYM_PPO_POLICY`` or :data:`agents.ppo.DEFAULT_POLICY`.

    Raises ``FileNotFoundError`` naming the folder when it holds no policy.
    """
    from agents.ppo import DEFAULT_POLICY

    env_path = os.environ.get("MPC_GYM_PPO_POLICY")
    return _policy_folder(Path(env_path) if env_path else DEFAULT_POLICY)


def _policy_folder(folder: Path) -> Path:
    from agents.ppo import POLICY_FILE

    if not (folder / POLICY_FILE).is_file():
        raise FileNotFoundError(f"no PPO policy ({POLICY_FILE}) in {folder}; train one with "
                                "`python -m agents.train_ppo`, export it with `python -m agents.ppo export RUN DEST` "
                                "and set MPC_GYM_PPO_POLICY=DEST")
    return folder


def _ppo(env: Any) -> Any:
    from agents.ppo import PPOAgent

    return PPOAgent.load(default_ppo_policy(), env=env)


def _ppo_bc(env: Any) -> Any:
    from agents.ppo import BC_POLICY, PPOAgent

    return PPOAgent.load(_policy_folder(BC_POLICY), env=env)


def _pure_pursuit(env: Any) -> Any:
    from agents.pure_pursuit import PurePursuitAgent

    return PurePursuitAgent.for_env(env)


AGENTS: dict[str, Callable[[Any], Any]] = {
    "mpc": _mpc,
    "mpc_udacity": _mpc_udacity,
    "mpc_nocomp": _mpc_nocomp,
    "mpcc": _mpcc,
    "ppo": _ppo,
    "ppo_bc": _ppo_bc,
    "pure_pursuit": _pure_pursuit,
}
"""Agent name -> constructor taking the environment it will drive."""


def agent_names() -> list[str]:
    """The registered agent names, in benchmark order."""
    return list(AGENTS)


def make_agent(name: str, env: Any) -> Any:
    """Build the agent ``name`` for ``env``; ``ValueError`` naming the choices if unknown.

    ``external=<URL>`` connects to that controller (``mpc_gym.udacity.ControllerUnavailable``
    when nothing listens there).
    """
    if is_external(name):
        from mpc_gym.udacity import RemoteController

        return RemoteController.for_env(env, external_url(name))
    try:
        factory = AGENTS[name]
    except KeyError:
        raise ValueError(f"unknown agent {name!r}; choose from {', '.join(AGENTS)} or {EXTERNAL_PREFIX}ws://HOST:PORT") from None
    return factory(env)
