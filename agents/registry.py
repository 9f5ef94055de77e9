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
``ppo_race``       the racing PPO policy: from scratch, progress and track limits only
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
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

__all__ = ["AGENTS", "DESCRIPTIONS", "make_agent", "agent_names", "default_ppo_policy", "resolve_policy",
           "shipped_policies", "EXTERNAL_PREFIX", "is_external", "external_url"]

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


POLICY_SUFFIXES = (".zip", ".pt", ".npz", ".pkl", ".yaml")
"""A path ending so names a file of a policy folder, and stands for the folder."""


RENAMED = {"ppo_dynamic": "ppo_bc"}
"""Earlier names of shipped policies -> their names now (resolved, with a warning)."""


def shipped_policies() -> list[str]:
    """Names of the policies shipped in :data:`agents.ppo.POLICY_DIR` (``ppo``, ``ppo_bc``, ...)."""
    from agents.ppo import POLICY_DIR

    return sorted(p.name for p in POLICY_DIR.iterdir() if p.is_dir() and not p.name.startswith((".", "_")))


def resolve_policy(path: str | Path) -> Path:
    """The policy folder ``path`` names, from any working directory.

    Tried in order: ``path`` as given (absolute, or relative to the working directory); relative
    to the project root (the folder holding ``agents/``, so ``agents/policies/ppo`` works from
    anywhere); the name of a shipped policy (a folder of :data:`agents.ppo.POLICY_DIR`, e.g.
    ``"ppo"``, ``"ppo_bc"``). A file of a policy folder (``policy.pt``, ``model.zip``, ...) stands
    for its folder. Only the folder's existence is checked here; :meth:`agents.ppo.PPOAgent.load`
    checks its files.

    Raises ``FileNotFoundError`` naming the places tried and the shipped policies.
    """
    from agents.ppo import POLICY_DIR

    if isinstance(path, str) and not path.strip():
        raise FileNotFoundError("empty policy path; give a folder or a shipped policy's name "
                                f"({', '.join(shipped_policies())})")
    given = Path(path).expanduser()
    folder = given.parent if given.suffix in POLICY_SUFFIXES else given
    root = POLICY_DIR.parents[1]
    tried = [folder] if folder.is_absolute() else [Path.cwd() / folder, root / folder, POLICY_DIR / folder]
    for candidate in tried:
        if candidate.is_dir():
            return candidate.resolve() if not folder.is_absolute() else candidate
    if not folder.is_absolute() and str(folder) in RENAMED:
        new = RENAMED[str(folder)]
        warnings.warn(f"the shipped policy {folder} is now called {new}; loading {new}", FutureWarning, stacklevel=2)
        return resolve_policy(new)
    shipped = shipped_policies()
    raise FileNotFoundError(
        f"policy folder {str(path)!r} does not exist: looked in {', '.join(str(t) for t in dict.fromkeys(tried))}. "
        f"The shipped policies are {', '.join(shipped)} (pass the name, from any folder); for your own, "
        "train one (`python -m agents.train_ppo --task smoke` is a one-minute example) and export it with "
        "`python -m agents.ppo export RUN DEST`")


def default_ppo_policy() -> Path:
    """The PPO policy of the ``ppo`` agent: ``$MPC_GYM_PPO_POLICY`` (a folder or a shipped name,
    see :func:`resolve_policy`) or :data:`agents.ppo.DEFAULT_POLICY`.

    Raises ``FileNotFoundError`` naming the folder when it holds no policy.
    """
    from agents.ppo import DEFAULT_POLICY

    env_path = os.environ.get("MPC_GYM_PPO_POLICY")
    return _policy_folder(resolve_policy(env_path) if env_path else DEFAULT_POLICY)


def _policy_folder(folder: Path) -> Path:
    """``folder`` if it holds a policy's weights; else a ``FileNotFoundError`` that, for a shipped
    policy, says the checkout is incomplete (it ships: there is nothing to train)."""
    from agents.ppo import POLICY_DIR, POLICY_FILE

    if (folder / POLICY_FILE).is_file():
        return folder
    if folder.resolve().parent == POLICY_DIR.resolve():
        raise FileNotFoundError(f"the shipped policy {folder.name} lacks {POLICY_FILE} in {folder}: this copy of "
                                f"mpc-gym is incomplete; restore the folder from the repository "
                                f"(`git checkout -- agents/policies/{folder.name}`)")
    raise FileNotFoundError(f"no PPO policy ({POLICY_FILE}) in {folder}; export a training run into it with "
                            f"`python -m agents.ppo export RUN {folder}`, or point MPC_GYM_PPO_POLICY at a "
                            f"policy folder or a shipped policy ({', '.join(shipped_policies())})")


def _ppo(env: Any) -> Any:
    from agents.ppo import PPOAgent

    return PPOAgent.load(default_ppo_policy(), env=env)


def _ppo_bc(env: Any) -> Any:
    from agents.ppo import BC_POLICY, PPOAgent

    return PPOAgent.load(_policy_folder(BC_POLICY), env=env)


def _ppo_race(env: Any) -> Any:
    from agents.ppo import RACE_POLICY, PPOAgent

    return PPOAgent.load(_policy_folder(RACE_POLICY), env=env)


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
    "ppo_race": _ppo_race,
    "pure_pursuit": _pure_pursuit,
}
"""Agent name -> constructor taking the environment it will drive."""

DESCRIPTIONS: dict[str, str] = {
    "mpc": "default MPC",
    "mpc_udacity": "the classic lake-track formulation, 35 mph",
    "mpc_nocomp": "default MPC, latency compensation off",
    "mpcc": "contouring MPC, racing",
    "ppo": "shipped policy, learned from scratch",
    "ppo_bc": "warm-started by cloning pure pursuit",
    "ppo_race": "racing: progress and track limits, learned from scratch",
    "pure_pursuit": "geometric baseline",
}
"""A few words per agent for tables (the README's); an agent without an entry is shown by name."""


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
