"""The trained PPO policy as an agent: ``PPOAgent.load(folder).predict(obs)``.

The agent takes the environment's raw ``Dict`` observation, exactly like the MPC agent, and keeps
its own pending-command history (:class:`mpc_gym.wrappers.CommandHistory`) to build the
:func:`mpc_gym.wrappers.policy_features` vector the policy was trained on; the observation is
normalised with the run's saved ``VecNormalize`` statistics (``training=False``).

A policy folder holds ``model.zip`` (SB3 PPO), ``vecnormalize.pkl`` and ``config.yaml`` (the
resolved training config: plant, delay, control period, waypoints, pending slots and whether the
delay is a feature)::

    env = gymnasium.make("mpc_gym/TrackFollow-v0", track="lakeside")
    agent = PPOAgent.load("agents/policies/ppo", env=env)
    obs, info = env.reset(seed=0)
    action, _ = agent.predict(obs)

:func:`agents.evaluation.evaluate_batched` drives many tracks at once on the batched simulation (same physics) and
returns per-track laps, best lap, mean |cte| and off-track, for training-time evaluation.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from mpc_gym.task import CONTROL_DT, DEFAULT_DELAY, WAYPOINT_SPACING
from mpc_gym.wrappers import CommandHistory, feature_size, pending_slots, policy_features

__all__ = ["PPOAgent", "POLICY_DIR", "DEFAULT_POLICY", "BC_POLICY", "export_policy"]

POLICY_DIR = Path(__file__).resolve().parent / "policies"
"""Where shipped policies live."""
DEFAULT_POLICY = POLICY_DIR / "ppo"
"""The shipped policy: PPO from scratch (dynamic plant, any delay 0-0.3 s; see its README)."""
BC_POLICY = POLICY_DIR / "ppo_bc"
"""The warm-started variant: behaviour cloning of the pursuit driver, then PPO (see its README)."""

MODEL_FILE = "model.zip"
NORM_FILE = "vecnormalize.pkl"
CONFIG_FILE = "config.yaml"


class PPOAgent:
    """A trained SB3 PPO policy acting on the raw ``Dict`` observation of ``TrackFollow-v0``."""

    def __init__(self, model: Any, obs_rms: Any, config: dict[str, Any], clip_obs: float = 10.0,
                 epsilon: float = 1e-8, batch: int = 1) -> None:
        self.model = model
        self.obs_rms = obs_rms
        self.config = config
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        wrap = config["wrapper"]
        self.waypoint_count = int(wrap["waypoint_count"])
        self.slots = int(wrap["slots"])
        self.delay_feature = bool(wrap.get("delay_feature", False))
        self.control_dt = float(wrap.get("control_dt", CONTROL_DT))
        self.history = CommandHistory(batch, self.slots)
        self.delays = np.full(batch, float(config.get("run", {}).get("delay", DEFAULT_DELAY)))

    def set_delay(self, delay: float | np.ndarray) -> None:
        """The actuation delay (s; scalar or per batch row) the agent drives with (delay-feature policies).

        `check_env` sets it from the env; ValueError when it needs more pending slots than held.
        """
        d = np.broadcast_to(np.asarray(delay, dtype=float), (self.history.batch,)).copy()
        need = max(pending_slots(float(v), self.control_dt) for v in d)
        if need > self.slots:
            raise ValueError(f"env delay {float(np.max(d))} s needs {need} pending commands; the policy holds {self.slots}")
        self.delays = d

    # Loading ----------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path = DEFAULT_POLICY, env: Any = None, batch: int = 1) -> "PPOAgent":
        """Load a policy folder (or a ``model.zip`` inside one); check it against ``env`` if given.

        Raises FileNotFoundError naming the missing file, ValueError when the policy's observation
        or action space does not match its config or ``env`` (waypoints, delay, action shape).
        """
        import torch
        from stable_baselines3 import PPO

        torch.set_num_threads(1)
        folder = Path(path)
        if folder.suffix == ".zip":
            folder = folder.parent
        if not folder.is_dir():
            raise FileNotFoundError(f"policy folder {folder} does not exist; train one with `python -m agents.train_ppo`")
        for name in (MODEL_FILE, NORM_FILE, CONFIG_FILE):
            if not (folder / name).is_file():
                raise FileNotFoundError(f"policy folder {folder} lacks {name} (expected {MODEL_FILE}, {NORM_FILE}, {CONFIG_FILE})")
        config = yaml.safe_load((folder / CONFIG_FILE).read_text())
        if not isinstance(config, dict) or "wrapper" not in config:
            raise ValueError(f"{folder / CONFIG_FILE} is not a resolved PPO run config (no 'wrapper' section)")
        model = PPO.load(folder / MODEL_FILE, device="cpu")
        with open(folder / NORM_FILE, "rb") as fh:
            vecnorm = pickle.load(fh)
        wrap = config["wrapper"]
        expected = feature_size(int(wrap["waypoint_count"]), int(wrap["slots"]), bool(wrap.get("delay_feature", False)))
        shape = tuple(model.observation_space.shape or ())
        if shape != (expected,):
            raise ValueError(f"policy observation space {shape} does not match the wrapper config "
                             f"({expected} features for {wrap['waypoint_count']} waypoints, {wrap['slots']} slots, "
                             f"delay feature {bool(wrap.get('delay_feature', False))})")
        if tuple(model.action_space.shape or ()) != (2,):
            raise ValueError(f"policy action space {model.action_space} is not Box(-1, 1, (2,))")
        if tuple(vecnorm.obs_rms.mean.shape) != (expected,):
            raise ValueError(f"{NORM_FILE} statistics have shape {vecnorm.obs_rms.mean.shape}, the policy expects ({expected},)")
        agent = cls(model, vecnorm.obs_rms, config, clip_obs=vecnorm.clip_obs, epsilon=vecnorm.epsilon, batch=batch)
        if env is not None:
            agent.check_env(env)
        return agent

    def check_env(self, env: Any) -> None:
        """ValueError unless ``env`` has this policy's observation layout, delay and action space
        (read from its task contract, ``env.unwrapped.task``)."""
        task = env.unwrapped.task
        if task.waypoint_count != self.waypoint_count:
            raise ValueError(f"env gives {task.waypoint_count} waypoints, the policy was trained with {self.waypoint_count}; "
                             f"make the env with waypoint_count={self.waypoint_count}")
        spacing = float(self.config["wrapper"].get("waypoint_spacing", WAYPOINT_SPACING))
        if abs(task.waypoint_spacing - spacing) > 1e-9:
            raise ValueError(f"env waypoint_spacing {task.waypoint_spacing} m, policy trained with {spacing} m")
        if task.pending_slots > self.slots:
            raise ValueError(f"env delay {task.delay} s needs {task.pending_slots} pending commands; "
                             f"the policy holds {self.slots}")
        if abs(task.control_dt - float(self.config["wrapper"]["control_dt"])) > 1e-9:
            raise ValueError(f"env control_dt {task.control_dt} s, policy trained at {self.config['wrapper']['control_dt']} s")
        act = env.action_space
        if tuple(act.shape) != (2,) or not (np.all(act.low == -1) and np.all(act.high == 1)):
            raise ValueError(f"env action space {act} is not the policy's Box(-1, 1, (2,))")
        if self.delay_feature:
            if not task.equal_delays:
                raise ValueError("this policy takes one delay as a feature; the env's steering and throttle delays differ")
            self.set_delay(task.delay)

    # Acting -----------------------------------------------------------------------------------
    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the pending commands (call at every env reset)."""
        self.history.reset(mask)

    def features(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Normalised policy input for a batched observation dict, (batch, features) float32."""
        if self.delay_feature:
            f = policy_features(obs, self.history.commands, self.delays, self.control_dt)
        else:
            f = policy_features(obs, self.history.commands)
        z = (f - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def act_batch(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        """Actions (batch, 2) for a batched observation; records them as pending commands.

        ValueError when the observation's batch differs from the agent's (``load(..., batch=n)``).
        """
        n = np.asarray(obs["pose"]).shape[0]
        if n != self.history.batch:
            raise ValueError(f"agent built for batch {self.history.batch}, got {n} observations; "
                             f"load it with PPOAgent.load(path, batch={n})")
        action, _ = self.model.predict(self.features(obs), deterministic=deterministic)
        action = np.clip(np.asarray(action, dtype=np.float32).reshape(-1, 2), -1.0, 1.0)
        self.history.push(action)
        return action

    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action (2,) float32 for one raw observation, (n, 2) for a batch of n (SB3 / MPC-agent
        signature); ValueError when n differs from the agent's batch.

        ``episode_start`` (a bool, or one per car) clears those cars' pending commands first, as
        ``reset()`` does.
        """
        batched = np.asarray(observation["pose"]).ndim == 2
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (self.history.batch,))
            if starts.any():
                self.reset(starts.copy())
        if batched:
            return self.act_batch({k: np.asarray(v, dtype=float) for k, v in observation.items()}, deterministic), state
        batch = {k: np.asarray(v, dtype=float)[None] for k, v in observation.items()}
        return self.act_batch(batch, deterministic)[0], state


def export_policy(run_dir: str | Path, dest: str | Path) -> Path:
    """Copy a run's best model into a small shippable policy folder ``dest``.

    The model is re-saved without the optimizer's moment estimates (a fresh Adam), which halves
    its size; the VecNormalize stats, resolved config, command line, eval log, learning curve and
    summary are copied as they are.
    """
    import shutil

    import torch
    from stable_baselines3 import PPO

    run_dir, dest = Path(run_dir), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    model = PPO.load(run_dir / MODEL_FILE, device="cpu")
    model.policy.optimizer = torch.optim.Adam(model.policy.parameters(), lr=1e-4)
    model.save(dest / MODEL_FILE)
    for name in (NORM_FILE, CONFIG_FILE, "command.txt", "eval.csv", "learning_curve.png", "summary.yaml"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, dest / name)
    return dest


# Command line: per-track evaluation of a policy folder ----------------------------------------------
def _default_tracks(group: str) -> list[str]:
    """Track specs of an evaluation group (see :mod:`agents.tracksets`)."""
    from agents.tracksets import track_group

    return track_group(group)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """``python -m agents.ppo [--policy DIR] [--groups ...] [--laps N]``: a markdown results table."""
    import argparse
    import time

    from mpc_gym.reference import reference_lap_time
    from mpc_gym.track_library import make_track

    p = argparse.ArgumentParser(prog="python -m agents.ppo", description="Drive a PPO policy folder around tracks.")
    p.add_argument("--policy", default=str(DEFAULT_POLICY))
    p.add_argument("--groups", nargs="+", default=["builtin", "lake", "procedural", "tumftm"],
                   help="track groups of agents.tracksets (builtin, lake, train_circuits, heldout, procedural, tumftm)")
    p.add_argument("--tracks", nargs="*", default=None, help="explicit track specs instead of --groups")
    p.add_argument("--laps", type=int, default=3)
    p.add_argument("--plant", default=None, help="default: the policy's training plant")
    p.add_argument("--delay", type=float, default=None, help="s; default: the policy's training delay")
    args = p.parse_args(argv)
    tracks = list(args.tracks) if args.tracks else [t for g in args.groups for t in _default_tracks(g)]
    probe = PPOAgent.load(args.policy)
    plant = args.plant or probe.config["run"]["plant"]
    delay = float(args.delay if args.delay is not None else probe.config["run"]["delay"])
    agent = PPOAgent.load(args.policy, batch=len(tracks))
    if agent.delay_feature:
        agent.set_delay(delay)
    elif pending_slots(delay, agent.control_dt) > agent.slots:
        raise ValueError(f"delay {delay} s needs {pending_slots(delay, agent.control_dt)} pending commands; "
                         f"the policy holds {agent.slots}")
    from agents.evaluation import evaluate_batched

    t0 = time.time()
    results = evaluate_batched(agent.act_batch, agent.reset, tracks, plant=plant, delay=delay, laps=args.laps)
    print(f"policy {args.policy}: plant {plant}, delay {delay} s, {args.laps} laps, {time.time() - t0:.1f} s")
    print("| track | laps | best lap (s) | reference (s) | ratio | mean abs cte (m) | max abs cte (m) | off track |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for r in results:
        ref = reference_lap_time(make_track(r["track"]))
        r["reference"] = float(ref)
        best = r["best_lap_time"] or float("nan")
        print(f"| {r['track']} | {r['laps_completed']} | {best:.2f} | {ref:.2f} | {best / ref:.3f} | "
              f"{r['mean_abs_cte']:.2f} | {r['max_abs_cte']:.2f} | {'yes' if r['off_track'] else 'no'} |")
    return results


if __name__ == "__main__":
    main()
