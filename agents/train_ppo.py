"""Train PPO on mpc_gym/TrackFollow-v0 with the batched simulation.

    python -m agents.train_ppo                                   # default task, config defaults
    python -m agents.train_ppo --timesteps 2e6 --seed 1 --out runs/ppo-s1
    python -m agents.train_ppo --task kinematic --delay 0.12
    python -m agents.train_ppo --set ppo.n_epochs=5 --set run.reward_weights.cte=0.05
    python -m agents.train_ppo --task scratch --set run.randomization.mu=[0.6,1.0] \
        --set run.randomization.delay_offsets=[-0.05,0,0.05,0.1]      # domain randomisation
    python -m agents.train_ppo --config agents/policies/ppo/config.yaml   # re-run a resolved config

Hyperparameters come from ``agents/configs/ppo.yaml`` (``default`` deep-merged with the task
entry, then the command line). Each run folder holds ``model.zip`` + ``vecnormalize.pkl`` (the
best evaluation so far), ``final_model.zip`` + ``final_vecnormalize.pkl``, ``config.yaml`` (the
resolved config), ``command.txt``, ``progress.csv`` (SB3 logger), ``eval.csv`` (deterministic
laps on the evaluation tracks), ``learning_curve.png`` and ``summary.yaml`` (wall time, speed).
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any, Sequence

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np
import yaml

__all__ = ["CONFIG_PATH", "load_config", "wrapper_config", "make_training_env", "make_model", "train", "main"]

CONFIG_PATH = Path(__file__).resolve().parent / "configs" / "ppo.yaml"
"""The default hyperparameter file."""


# Config -------------------------------------------------------------------------------------------
def deep_merge(base: dict[str, Any], override: dict[str, Any], path: str = "") -> dict[str, Any]:
    """``base`` updated by ``override``, recursively; unknown keys raise (typos fail loudly)."""
    out = copy.deepcopy(base)
    for key, value in (override or {}).items():
        where = f"{path}{key}"
        if key not in out:
            raise KeyError(f"unknown config key {where!r}; known here: {sorted(out)}")
        if isinstance(out[key], dict) and isinstance(value, dict) and key not in ("net_arch",):
            out[key] = deep_merge(out[key], value, where + ".")
        else:
            out[key] = copy.deepcopy(value)
    return out


def _task_chain(doc: dict[str, Any], task: str, path: str | Path, seen: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """A task's entries to merge over ``default``, the task it ``extends`` (if any) first."""
    if task in seen:
        raise ValueError(f"{path}: tasks extend each other in a loop: {' -> '.join(seen + (task,))}")
    if task not in doc or task == "default":
        raise ValueError(f"{path}: task {seen[-1]!r} extends {task!r}, which is not a task there")
    entry = dict(doc[task] or {})
    parent = entry.pop("extends", None)
    return ([] if parent is None else _task_chain(doc, str(parent), path, seen + (task,))) + [entry]


def load_config(path: str | Path = CONFIG_PATH, task: str = "dynamic",
                sets: Sequence[str] = ()) -> dict[str, Any]:
    """The resolved config: ``default`` <- ``task`` entry <- ``sets`` ("a.b.c=value", YAML value).

    A task entry with ``extends: <other task>`` is that task's entry with its own keys merged over.
    """
    doc = yaml.safe_load(Path(path).read_text())
    if isinstance(doc, dict) and "default" not in doc and {"run", "ppo", "policy"} <= set(doc):
        # A resolved config saved by a run (config.yaml of a run or policy folder): use as is.
        base = {k: doc[k] for k in ("run", "ppo", "policy")}
        doc = {"default": base, doc.get("task", task): {}}
        task = next(k for k in doc if k != "default")
    if "default" not in doc:
        raise ValueError(f"{path} has no 'default' entry")
    if task not in doc:
        raise ValueError(f"unknown task {task!r}; {path} defines {sorted(k for k in doc if k != 'default')}")
    cfg = doc["default"]
    for entry in _task_chain(doc, task, path):
        cfg = deep_merge(cfg, entry)
    for item in sets:
        if "=" not in item:
            raise ValueError(f"--set needs key.path=value, got {item!r}")
        key, raw = item.split("=", 1)
        node: dict[str, Any] = {}
        leaf = node
        parts = key.strip().split(".")
        for p in parts[:-1]:
            leaf[p] = {}
            leaf = leaf[p]
        leaf[parts[-1]] = yaml.safe_load(raw)
        cfg = deep_merge(cfg, node)
    cfg["task"] = task
    return cfg


# Building blocks ----------------------------------------------------------------------------------
def wrapper_kwargs(run: dict[str, Any]) -> dict[str, Any]:
    """Observation layout of a run: pending slots, the delay feature (randomised delay only), the
    edge feature (``run.edge_features``: the track widths at the waypoints), the motion feature
    (``run.motion_features``: how speed, cte and epsi changed since the previous observation) and the
    after-delay feature (``run.predicted_features``: speed, cte and epsi of the car predicted through its delay).

    With ``run.delay_choices`` the delay is a feature and the slots are ``run.max_pending``
    (default: enough for the largest choice); otherwise ceil(delay / control_dt) slots, no delay feature.
    """
    return {**_pending_layout(run), "edge_feature": bool(run.get("edge_features", False)),
            "motion_feature": bool(run.get("motion_features", False)),
            "predicted_feature": bool(run.get("predicted_features", False))}


def _pending_layout(run: dict[str, Any]) -> dict[str, Any]:
    """Pending slots and the delay feature of a run (`wrapper_kwargs`)."""
    from mpc_gym.task import CONTROL_DT
    from mpc_gym.wrappers import pending_slots

    choices = run.get("delay_choices")
    if choices is None:
        slots = pending_slots(float(run["delay"]), CONTROL_DT)
        if run.get("max_pending") is not None:
            slots = max(slots, int(run["max_pending"]))
        return {"slots": slots, "delay_feature": False}
    need = pending_slots(max([float(run["delay"])] + [float(d) for d in choices]), CONTROL_DT)
    slots = need if run.get("max_pending") is None else int(run["max_pending"])
    if slots < need:
        raise ValueError(f"run.max_pending={slots} cannot hold the {need} commands of a {max(choices)} s delay")
    return {"slots": slots, "delay_feature": True}


def wrapper_config(run: dict[str, Any]) -> dict[str, Any]:
    """The ``wrapper`` section a policy folder's config.yaml carries: observation layout and clock."""
    from mpc_gym.task import CONTROL_DT, WAYPOINT_COUNT, WAYPOINT_SPACING

    return {"waypoint_count": WAYPOINT_COUNT, "waypoint_spacing": WAYPOINT_SPACING, "control_dt": CONTROL_DT,
            **wrapper_kwargs(run)}


def make_training_env(cfg: dict[str, Any], stats: str | Path | None = None):
    """The normalised training VecEnv (VecNormalize over VecMonitor over the chosen VecEnv).

    ``stats``: a run's saved normalisation statistics to continue from (``--resume``).
    """
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from mpc_gym.rewards import RewardWeights

    from mpc_gym.randomization import Randomization

    run = cfg["run"]
    weights = RewardWeights(**run["reward_weights"])
    randomization = Randomization.from_config(run.get("randomization"))  # absent in older run configs: off
    if run["vec_env"] == "batched":
        from mpc_gym.sb3_vec_env import BatchedSB3VecEnv

        venv = BatchedSB3VecEnv(
            int(run["n_envs"]), run["train_tracks"], procedural=int(run["procedural"]),
            refresh_every=int(run["refresh_every"]), seed=int(run["seed"]), plant=run["plant"],
            delay=float(run["delay"]), laps=int(run["laps"]), reward_weights=weights,
            delay_choices=run.get("delay_choices"), resample_tracks=not run.get("balance_tracks", False),
            stall_time=run.get("stall_time"), recovery_starts=float(run.get("recovery_starts", 0.0)),
            profile_starts=bool(run.get("profile_starts", False)), randomization=randomization,
            steer_accel=run.get("steer_accel"), steer_feedforward=bool(run.get("steer_feedforward", False)),
            **wrapper_kwargs(run),
        )
    elif run["vec_env"] in ("dummy", "subproc"):
        if run.get("delay_choices") is not None:
            raise ValueError("run.delay_choices (randomised delay) needs run.vec_env: batched")
        if run.get("stall_time") is not None:
            raise ValueError("run.stall_time (the training stall rule) needs run.vec_env: batched")
        if run.get("recovery_starts", 0.0):
            raise ValueError("run.recovery_starts (slow starts across the road) needs run.vec_env: batched")
        if run.get("profile_starts", False):
            raise ValueError("run.profile_starts (start speeds up to the reference lap's) needs run.vec_env: batched")
        if randomization.active:
            raise ValueError("run.randomization (domain randomisation) needs run.vec_env: batched")
        if run.get("edge_features", False):
            raise ValueError("run.edge_features (the track widths as features) needs run.vec_env: batched")
        if run.get("steer_accel") is not None:
            raise ValueError("run.steer_accel (the steering action as a lateral acceleration) needs run.vec_env: batched")
        if run.get("steer_feedforward", False):
            raise ValueError("run.steer_feedforward (the path's curvature added to the steering) needs run.vec_env: "
                             "batched and run.steer_accel")
        if run.get("motion_features", False):
            raise ValueError("run.motion_features (how the car moved since its previous observation) needs "
                             "run.vec_env: batched")
        if run.get("predicted_features", False):
            raise ValueError("run.predicted_features (the car predicted through its delay) needs run.vec_env: batched")
        from mpc_gym.sb3_vec_env import make_single_vec_env

        tracks = list(run["train_tracks"]) + [f"random:{100_000 + i}" for i in range(int(run["procedural"]))]
        venv = make_single_vec_env(
            int(run["n_envs"]), {"plant": run["plant"], "delay": float(run["delay"]), "laps": int(run["laps"]),
                                 "reward_weights": weights},
            tracks=tracks, subproc=run["vec_env"] == "subproc", seed=int(run["seed"]),
        )
    else:
        raise ValueError(f"run.vec_env must be batched, dummy or subproc, got {run['vec_env']!r}")
    norm = run["normalize"]
    if stats is not None:
        normalized = VecNormalize.load(str(stats), VecMonitor(venv))
        normalized.training = True
        return normalized
    return VecNormalize(VecMonitor(venv), norm_obs=bool(norm["norm_obs"]), norm_reward=bool(norm["norm_reward"]),
                        clip_obs=float(norm["clip_obs"]), gamma=float(cfg["ppo"]["gamma"]))


def learning_rate_schedule(cfg: dict[str, Any]) -> Any:
    """``ppo.learning_rate`` as SB3 takes it: a number (constant), a function of the progress
    remaining (linear decay to 0 at the end of ``run.total_timesteps``) or a
    :class:`agents.ppo_schedules.KLAdaptiveLR` (``adaptive``: adapted to ``ppo.adaptive_kl``)."""
    schedule = cfg["ppo"].get("lr_schedule", "constant")
    lr0 = float(cfg["ppo"]["learning_rate"])
    if schedule == "linear":
        return lambda progress_remaining: lr0 * progress_remaining
    if schedule == "constant":
        return lr0
    if schedule == "adaptive":
        from agents.ppo_schedules import KLAdaptiveLR

        target = cfg["ppo"].get("adaptive_kl")
        if target is None:
            raise ValueError("ppo.lr_schedule: adaptive needs ppo.adaptive_kl (the target KL per update, e.g. 0.01)")
        return KLAdaptiveLR(lr0, float(target))
    raise ValueError(f"ppo.lr_schedule must be constant, linear or adaptive, got {schedule!r}")


def make_model(cfg: dict[str, Any], venv: Any, tensorboard: str | None = None):
    """An SB3 PPO with the config's arguments (activation and schedule resolved by name)."""
    from stable_baselines3 import PPO

    ppo = dict(cfg["ppo"])
    learning_rate = learning_rate_schedule(cfg)
    del ppo["lr_schedule"], ppo["learning_rate"]
    ppo.pop("adaptive_kl", None)  # a schedule setting, not a PPO argument (absent in older run configs)
    from agents.ppo import policy_spec

    policy_class, pol = policy_spec(cfg["policy"])  # the loader rebuilds the network the same way
    return PPO(policy_class, venv, learning_rate=learning_rate, policy_kwargs=pol, seed=int(cfg["run"]["seed"]),
               device="cpu", verbose=0, tensorboard_log=tensorboard, **ppo)


def reference_times(tracks: Sequence[str]) -> dict[str, float]:
    from mpc_gym.reference import reference_lap_time
    from mpc_gym.track_library import make_track

    return {t: float(reference_lap_time(make_track(t))) for t in tracks}


def eval_score(results: list[dict[str, Any]], ref: dict[str, float]) -> float:
    """Higher is better: mean progress, minus one per off-track fraction, plus 0.5 x speed ratio."""
    prog = np.mean([r["completion"] for r in results])
    off = np.mean([r["off_track"] for r in results])
    speed = np.mean([ref[r["track"]] / r["best_lap_time"] if r["best_lap_time"] and not r["off_track"] else 0.0
                     for r in results])
    return float(prog - off + 0.5 * speed)


def _make_callbacks(cfg: dict[str, Any], run_dir: Path, venv: Any, total: int):
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    from agents.evaluation import evaluate_batched
    from agents.ppo import PPOAgent

    run = cfg["run"]
    tracks = list(run["eval_tracks"])
    ref = reference_times(tracks)

    class TrainCallback(BaseCallback):
        """tqdm progress bar + periodic deterministic laps on the eval tracks, keeping the best."""

        def __init__(self) -> None:
            super().__init__()
            self.bar = None
            self.next_eval = int(run["eval_freq"])
            self.best = -math.inf
            self.best_step = 0
            self.rows: list[dict[str, Any]] = []
            self.t0 = time.time()
            self.ended = 0    # episodes ended in this rollout
            self.crashed = 0  # of which off track or stalled (terminated, not truncated)
            self.stalled = 0  # of which stalled (run.stall_time)

        def _on_training_start(self) -> None:
            freq = int(run["eval_freq"])
            self.next_eval = (self.num_timesteps // freq + 1) * freq  # a resumed run goes on from its step count
            self.bar = tqdm(total=total, unit="step", unit_scale=True, smoothing=0.05, mininterval=2.0,
                            desc=f"PPO {cfg['task']} seed {run['seed']}")
            if run.get("pretrain", {}).get("enabled", False):
                self.evaluate()  # the behaviour-cloned actor is a candidate too

        def _on_rollout_start(self) -> None:
            self.ended = self.crashed = self.stalled = 0

        def _on_rollout_end(self) -> None:
            self.logger.record("rollout/episodes_ended", self.ended)
            self.logger.record("rollout/off_track_share", self.crashed / max(self.ended, 1))
            self.logger.record("rollout/stall_share", self.stalled / max(self.ended, 1))

        def _on_step(self) -> bool:
            dones = self.locals["dones"]
            if dones.any():
                ends = np.flatnonzero(dones)
                self.ended += len(ends)
                infos = self.locals["infos"]
                self.crashed += sum(not infos[i].get("TimeLimit.truncated", False) for i in ends)
                self.stalled += sum(infos[i].get("stalled", False) for i in ends)
            self.bar.update(self.num_timesteps - self.bar.n)
            if self.num_timesteps >= self.next_eval:
                self.next_eval += int(run["eval_freq"])
                self.evaluate()
            budget = run.get("max_wall_s")
            return budget is None or time.time() - self.t0 < float(budget)  # False stops the training

        def _on_training_end(self) -> None:
            self.evaluate()
            self.bar.close()

        def evaluate(self) -> None:
            if self.bar is not None:  # laps on every evaluation track: seconds without a step counted
                self.bar.set_postfix_str(f"evaluating {len(tracks)} tracks, {run['eval_laps']} laps ...", refresh=True)
            agent = PPOAgent(self.model, venv.obs_rms, cfg, clip_obs=venv.clip_obs, epsilon=venv.epsilon,
                             batch=len(tracks))
            agent.set_delay(float(run["delay"]))
            results = evaluate_batched(agent.act_batch, agent.reset, tracks, plant=run["plant"],
                                       delay=float(run["delay"]), laps=int(run["eval_laps"]))
            score = eval_score(results, ref)
            row: dict[str, Any] = {
                "timesteps": self.num_timesteps, "wall_s": round(time.time() - self.t0, 1), "score": round(score, 4),
                "mean_progress": round(float(np.mean([r["completion"] for r in results])), 4),
                "off_track": int(sum(r["off_track"] for r in results)),
                "mean_cte": round(float(np.mean([r["mean_abs_cte"] for r in results])), 3),
            }
            for r in results:
                row[f"lap:{r['track']}"] = round(r["best_lap_time"], 2) if r["best_lap_time"] else float("nan")
            self.rows.append(row)
            for key in ("score", "mean_progress", "off_track", "mean_cte"):
                self.logger.record(f"eval/{key}", row[key])
            with open(run_dir / "eval.csv", "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
                writer.writeheader()
                writer.writerows(self.rows)
            ckpt = run_dir / "checkpoints"
            ckpt.mkdir(exist_ok=True)
            self.model.save(ckpt / f"model_{self.num_timesteps}.zip")
            venv.save(ckpt / f"vecnormalize_{self.num_timesteps}.pkl")
            if score > self.best:
                self.best = score
                self.best_step = self.num_timesteps
                self.model.save(run_dir / "model.zip")
                venv.save(run_dir / "vecnormalize.pkl")
            self.bar.set_postfix(score=f"{score:.3f}", best=f"{self.best:.3f}", off=row["off_track"])
            plot_learning_curve(run_dir)

    cfg["wrapper"] = wrapper_config(run)
    return TrainCallback()


def plot_learning_curve(run_dir: Path) -> None:
    """learning_curve.png: training episode reward and the deterministic evaluation score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    prog = run_dir / "progress.csv"
    if prog.is_file() and prog.stat().st_size:
        df = pd.read_csv(prog)
        if "rollout/ep_rew_mean" in df:
            axes[0].plot(df["time/total_timesteps"], df["rollout/ep_rew_mean"])
    axes[0].set(xlabel="env steps", ylabel="training episode return", title="training")
    ev = run_dir / "eval.csv"
    if ev.is_file():
        de = pd.read_csv(ev)
        axes[1].plot(de["timesteps"], de["score"], "o-", label="score")
        axes[1].plot(de["timesteps"], de["mean_progress"], "s--", label="mean progress")
        axes[1].legend()
    axes[1].set(xlabel="env steps", title="deterministic laps on eval tracks")
    fig.tight_layout()
    fig.savefig(run_dir / "learning_curve.png", dpi=80)
    plt.close(fig)


# Entry points -------------------------------------------------------------------------------------
def resume_files(path: str | Path) -> tuple[Path, Path]:
    """(model, normalisation statistics) to resume from: a run folder's final ones, its best
    (``RUN/model.zip``) or a checkpoint (``RUN/checkpoints/model_<steps>.zip``)."""
    path = Path(path)
    if path.is_dir():
        pair = (path / "final_model.zip", path / "final_vecnormalize.pkl")
    elif path.parent.name == "checkpoints" and path.name.startswith("model_"):
        pair = (path, path.with_name(path.name.replace("model_", "vecnormalize_").replace(".zip", ".pkl")))
    else:
        pair = (path, path.with_name("vecnormalize.pkl"))
    for f in pair:
        if not f.is_file():
            raise FileNotFoundError(f"cannot resume from {path}: {f} does not exist")
    return pair


def train(cfg: dict[str, Any], run_dir: str | Path, command: str | None = None,
          resume: str | Path | None = None) -> Path:
    """Train with a resolved config into ``run_dir``; returns the folder.

    ``resume``: a finished run folder to continue (its final model and statistics) up to
    ``run.total_timesteps`` steps in all, for another ``run.max_wall_s``; no pretraining then. The
    config's learning-rate schedule and PPO coefficients (``ent_coef``, ``vf_coef``, ``gamma``,
    ``gae_lambda``, ``n_epochs``) replace the saved model's.
    """
    import torch
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed

    run = cfg["run"]
    if run.get("log_std_ceiling") is not None and cfg["ppo"].get("use_sde"):
        # gSDE's log std is a (hidden, action) matrix: an element-wise cap would bound each hidden
        # feature's weight in the noise, not the action noise the ceiling is written in
        raise ValueError("run.log_std_ceiling caps the action noise's log std and cannot be used with ppo.use_sde "
                         "(gSDE's noise is a matrix over the hidden features); drop one of them")
    if run.get("steer_accel") is not None and (run.get("pretrain") or {}).get("enabled", False) and resume is None:
        # the pursuit driver's labels are steering commands, not the lateral-acceleration shares the policy outputs
        raise ValueError("run.steer_accel (the steering action as a lateral acceleration) cannot be used with "
                         "run.pretrain (behaviour cloning of steering commands); set run.pretrain.enabled=false "
                         "or drop run.steer_accel")
    torch.set_num_threads(int(run.get("torch_threads", 1)))
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    set_random_seed(int(run["seed"]))
    total = int(float(run["total_timesteps"]))
    if resume is not None:
        from stable_baselines3 import PPO

        from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule

        model_file, stats_file = resume_files(resume)
        venv = make_training_env(cfg, stats=stats_file)
        lr = learning_rate_schedule(cfg)  # the resumed run's own schedule, or the one --set gives
        model = PPO.load(model_file, env=venv, device="cpu",
                         custom_objects={"learning_rate": lr, "lr_schedule": FloatSchedule(lr) if callable(lr)
                                                                       else ConstantSchedule(lr)})
        # the config's PPO coefficients hold for the continued run (the saved ones are the old run's): a resumed
        # run may change its entropy bonus or discount, e.g. to polish a policy
        for key in ("ent_coef", "vf_coef", "gamma", "gae_lambda", "n_epochs"):
            if key in cfg["ppo"]:
                setattr(model, key, type(getattr(model, key))(cfg["ppo"][key]))
        model.rollout_buffer.gamma, model.rollout_buffer.gae_lambda = model.gamma, model.gae_lambda
        total = max(total - int(model.num_timesteps), 1)
        run["pretrain"] = {**(run.get("pretrain") or {}), "enabled": False}
        cfg["resumed_from"] = {"run": str(resume), "model": str(model_file), "timesteps": int(model.num_timesteps)}
    else:
        venv = make_training_env(cfg)
        model = make_model(cfg, venv)
    model.set_logger(configure(str(run_dir), ["csv"]))
    callback = _make_callbacks(cfg, run_dir, venv, total)
    callbacks: list[Any] = [callback]
    from agents.ppo_schedules import KLAdaptiveCallback, LogStdCeiling, LogStdCeilingCallback

    adaptive = KLAdaptiveCallback.find(model)
    if adaptive is not None:
        callbacks.append(KLAdaptiveCallback(adaptive))
    ceiling = LogStdCeiling.from_config(run.get("log_std_ceiling"))
    if ceiling is not None:
        callbacks.append(LogStdCeilingCallback(ceiling))
    pre = run.get("pretrain") or {}
    bc_info: dict[str, Any] = {}
    t_pre = time.time()
    if pre.get("enabled", False):
        from agents.ppo_pretrain import behaviour_clone, collect_demonstrations, make_freeze_callback

        # A quiet phase before the progress bar starts: say what it does and how long it took.
        print(f"behaviour cloning: {int(pre['steps'])} steps of demonstrations x {venv.num_envs} cars, "
              f"{int(pre['epochs'])} epochs, {int(pre.get('dagger_iterations', 0))} DAgger rounds ...",
              file=sys.stderr, flush=True)
        feats, acts = collect_demonstrations(venv, int(pre["steps"]), noise=float(pre["noise"]), seed=int(run["seed"]))
        loss = behaviour_clone(model, feats, acts, venv.obs_rms, epochs=int(pre["epochs"]),
                               batch_size=int(cfg["ppo"]["batch_size"]), lr=float(pre["lr"]),
                               clip_obs=venv.clip_obs, seed=int(run["seed"]))
        if int(pre.get("dagger_iterations", 0)) > 0:
            from agents.ppo_pretrain import dagger

            feats, acts, loss = dagger(model, venv, feats, acts, iterations=int(pre["dagger_iterations"]),
                                       steps=int(pre["dagger_steps"]), student_share=float(pre["student_share"]),
                                       epochs=int(pre["epochs"]), batch_size=int(cfg["ppo"]["batch_size"]),
                                       lr=float(pre["lr"]), clip_obs=venv.clip_obs, seed=int(run["seed"]))
        bc_info = {"bc_samples": int(len(acts)), "bc_loss": round(loss, 5), "bc_wall_s": round(time.time() - t_pre, 1)}
        print(f"behaviour cloning: done in {bc_info['bc_wall_s']} s ({bc_info['bc_samples']} samples, loss "
              f"{bc_info['bc_loss']})", file=sys.stderr, flush=True)
        callbacks.append(make_freeze_callback(int(pre["critic_updates"])))
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    (run_dir / "command.txt").write_text((command or "python -m agents.train_ppo") + "\n")
    t0 = time.time()
    start_steps = int(model.num_timesteps) if resume is not None else 0  # a resumed model counts its run's steps
    model.learn(total_timesteps=total, callback=callbacks, reset_num_timesteps=resume is None)
    wall = time.time() - t_pre
    model.save(run_dir / "final_model.zip")
    venv.save(run_dir / "final_vecnormalize.pkl")
    if not (run_dir / "model.zip").is_file():
        model.save(run_dir / "model.zip")
        venv.save(run_dir / "vecnormalize.pkl")
    learn_wall = time.time() - t0
    summary = {"wall_time_s": round(wall, 1), "timesteps": int(model.num_timesteps),
               "steps_per_s": round((model.num_timesteps - start_steps) / learn_wall, 1), "best_score": float(callback.best),
               "best_timesteps": int(callback.best_step), **bc_info}
    (run_dir / "summary.yaml").write_text(yaml.safe_dump(summary, sort_keys=False))
    plot_learning_curve(run_dir)
    venv.close()
    return run_dir


def _run_folder(resume: str | Path) -> Path:
    """The run folder of a ``--resume`` path (the folder, or the run holding a model file)."""
    path = Path(resume)
    if path.is_dir():
        return path
    return path.parent.parent if path.parent.name == "checkpoints" else path.parent


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agents.train_ppo", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=None,
                   help=f"hyperparameter YAML (default: {CONFIG_PATH}, or the resumed run's config.yaml)")
    p.add_argument("--task", default="dynamic", help="entry of the YAML merged over 'default'")
    p.add_argument("--timesteps", type=float, help="total env steps (overrides run.total_timesteps)")
    p.add_argument("--seed", type=int, help="run.seed")
    p.add_argument("--plant", choices=["dynamic", "kinematic"], help="run.plant")
    p.add_argument("--delay", type=float, help="run.delay, s")
    p.add_argument("--n-envs", type=int, help="run.n_envs")
    p.add_argument("--vec-env", choices=["batched", "dummy", "subproc"], help="run.vec_env")
    p.add_argument("--out", help="run folder (default runs/ppo-<task>-s<seed>-<time>)")
    p.add_argument("--resume", help="continue a run: its folder (final model), RUN/model.zip (best) or a "
                   "checkpoint RUN/checkpoints/model_<steps>.zip; its config unless --config is given (with --set: "
                   "the learning rate and ppo.ent_coef, vf_coef, gamma, gae_lambda, n_epochs take the new values)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any config key, e.g. ppo.n_epochs=5 (value parsed as YAML); repeatable")
    p.add_argument("--seeds", help="train these seeds at once, e.g. 0,1,2, each in OUT/seed<N>, and print a "
                   "seed table (agents.train_seeds)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="with --seeds: parallel local processes, or Ray tasks (pip install -e \".[cluster]\")")
    p.add_argument("--ray-address", help="with --backend ray: auto, or the head's HOST:PORT (default: a local Ray)")
    return p


def main(argv: Sequence[str] | None = None) -> Path:
    args = build_parser().parse_args(argv)
    if args.seeds is not None:
        from agents.train_seeds import main_seeds

        return main_seeds(args, list(sys.argv[1:] if argv is None else argv))
    if args.backend != "local" or args.ray_address is not None:
        raise ValueError("--backend and --ray-address go with --seeds (one run trains in this process)")
    sets = list(args.set)
    for flag, key in (("timesteps", "run.total_timesteps"), ("seed", "run.seed"), ("plant", "run.plant"),
                      ("delay", "run.delay"), ("n_envs", "run.n_envs"), ("vec_env", "run.vec_env")):
        value = getattr(args, flag)
        if value is not None:
            sets.append(f"{key}={int(value) if flag == 'timesteps' else value}")
    config = args.config or (_run_folder(args.resume) / "config.yaml" if args.resume else CONFIG_PATH)
    cfg = load_config(config, args.task, sets)
    out = args.out or f"runs/ppo-{args.task}-s{cfg['run']['seed']}-{time.strftime('%Y%m%d-%H%M%S')}"
    argv_list = list(sys.argv[1:] if argv is None else argv)
    command = "python -m agents.train_ppo " + shlex.join(argv_list)
    run_dir = train(cfg, out, command.strip(), resume=args.resume)
    print(f"run folder: {run_dir}")
    print((Path(run_dir) / "summary.yaml").read_text())
    return run_dir


if __name__ == "__main__":
    main()
