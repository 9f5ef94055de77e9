"""The trained PPO policy as an agent: ``PPOAgent.load(folder).predict(obs)``.

The agent takes the environment's raw ``Dict`` observation, exactly like the MPC agent, and keeps
its own pending-command history (:class:`mpc_gym.wrappers.CommandHistory`) to build the
:func:`mpc_gym.wrappers.policy_features` vector the policy was trained on; the observation is
normalised with the run's saved ``VecNormalize`` statistics (``training=False``).

A policy folder is data, and loading it runs no code from it:

- ``policy.pt``: the SB3 ``ActorCriticPolicy``'s state dict (tensors only), read with
  ``torch.load(weights_only=True)``; the network is rebuilt from ``config.yaml`` and the state
  dict loaded strictly;
- ``obs_stats.npz``: the observation statistics ``mean``, ``var``, ``count``, ``clip_obs`` and
  ``epsilon`` (:class:`ObservationStats`), read with ``np.load(allow_pickle=False)``;
- ``config.yaml``: the resolved training config (``yaml.safe_load``): ``run`` (plant, delay, ...),
  ``policy`` (``net_arch``, ``activation_fn`` by name, ``log_std_init``, ``ortho_init``,
  ``bounded_mean``: :func:`policy_spec`) and
  ``wrapper`` (waypoints, spacing, control period, pending slots, whether the delay is a feature).

A training run folder (``python -m agents.train_ppo``) holds SB3's ``model.zip`` and
``vecnormalize.pkl`` instead, which are pickles: unpickling runs whatever code the file names.
:func:`export_policy` (``python -m agents.ppo export RUN DEST``) turns a run you trust into a
policy folder; ``PPOAgent.load(run, allow_pickle=True)`` reads a run directly, with a warning::

    env = gymnasium.make("mpc_gym/TrackFollow-v0", track="lakeside")
    agent = PPOAgent.load("agents/policies/ppo", env=env)
    obs, info = env.reset(seed=0)
    action, _ = agent.predict(obs)

An unusable observation (NaN/inf, a missing key, a wrong shape) is not acted on: that car gets the
fallback command (the previous steering for :data:`FALLBACK_HOLD` s, then straight, braking with
:data:`FALLBACK_BRAKE`), counted in :attr:`PPOAgent.fallbacks` and reported by ``solve_stats()``.

:func:`agents.evaluation.evaluate_batched` drives many tracks at once on the batched simulation (same physics) and
returns per-track laps, best lap, mean |cte| and off-track, for training-time evaluation.
"""

from __future__ import annotations

import math
import pickle
import shutil
import sys
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from mpc_gym.checks import finite_number
from mpc_gym.task import CONTROL_DT, DEFAULT_DELAY, WAYPOINT_SPACING, TaskSpec
from mpc_gym.vehicle import VehicleParams
from mpc_gym.wrappers import (CommandHistory, feature_size, features_space, path_feedforward_curvature, pending_slots,
                              steering_for_lateral_accel)

__all__ = ["PPOAgent", "ObservationStats", "POLICY_DIR", "DEFAULT_POLICY", "BC_POLICY", "RACE_POLICY", "export_policy",
           "build_policy", "policy_spec", "FALLBACK_BRAKE", "FALLBACK_HOLD", "main"]

POLICY_DIR = Path(__file__).resolve().parent / "policies"
"""Where shipped policies live."""
DEFAULT_POLICY = POLICY_DIR / "ppo"
"""The shipped policy: PPO from scratch (dynamic plant, any delay 0-0.3 s; see its README)."""
BC_POLICY = POLICY_DIR / "ppo_bc"
"""The warm-started variant: behaviour cloning of the pursuit driver, then PPO (see its README)."""
RACE_POLICY = POLICY_DIR / "ppo_race"
"""The racing policy: PPO from scratch on progress and track limits only (task ``race``; see its README)."""

POLICY_FILE = "policy.pt"
"""A policy folder's network weights: the SB3 policy's state dict (tensors only)."""
STATS_FILE = "obs_stats.npz"
"""A policy folder's observation statistics (:class:`ObservationStats`)."""
CONFIG_FILE = "config.yaml"
"""The resolved training config (policy folder and training run alike)."""
MODEL_FILE = "model.zip"
"""A training run's SB3 model (a pickle-bearing zip: read only with ``allow_pickle`` or by export)."""
NORM_FILE = "vecnormalize.pkl"
"""A training run's pickled ``VecNormalize`` (read only with ``allow_pickle`` or by export)."""
CARD_FILES = ("command.txt", "eval.csv", "learning_curve.png", "summary.yaml")
"""Files of a training run that :func:`export_policy` copies as they are."""

FALLBACK_BRAKE = -0.5
"""Throttle of the fallback command (brakes at half the maximum deceleration), normalised."""
FALLBACK_HOLD = 0.5
"""How long the fallback keeps the previous command's steering before steering straight, s."""

_EXPORT_HINT = "re-export the training run with `python -m agents.ppo export RUN DEST`"


# The files of a policy folder ------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ObservationStats:
    """The running observation statistics a policy was trained with (SB3 ``VecNormalize``).

    The policy sees ``clip((f - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` of the
    feature vector ``f`` (:func:`mpc_gym.wrappers.policy_features`, dimensionless).
    """

    mean: np.ndarray
    """Per-feature mean, (features,) float64."""
    var: np.ndarray
    """Per-feature variance, (features,) float64, >= 0."""
    count: float
    """Samples the statistics were estimated from (SB3's running count)."""
    clip_obs: float
    """Bound of the normalised features, > 0."""
    epsilon: float
    """Added to the variance before the square root, > 0."""

    @classmethod
    def from_vecnormalize(cls, vecnorm: Any) -> "ObservationStats":
        """The statistics of an SB3 ``VecNormalize`` (or anything with its ``obs_rms``, ``clip_obs``, ``epsilon``)."""
        rms = vecnorm.obs_rms
        return cls(np.array(rms.mean, dtype=np.float64), np.array(rms.var, dtype=np.float64), float(rms.count),
                   float(vecnorm.clip_obs), float(vecnorm.epsilon))

    def save(self, path: str | Path) -> None:
        """Write ``path`` (``.npz``, plain arrays: no pickles)."""
        np.savez(path, mean=np.asarray(self.mean, np.float64), var=np.asarray(self.var, np.float64),
                 count=np.float64(self.count), clip_obs=np.float64(self.clip_obs), epsilon=np.float64(self.epsilon))

    @classmethod
    def load(cls, path: str | Path, features: int) -> "ObservationStats":
        """Read ``path`` with ``np.load(allow_pickle=False)`` and check it holds ``features`` statistics.

        ValueError naming the file and what was expected when it is not such a file.
        """
        path = Path(path)
        keys = ("mean", "var", "count", "clip_obs", "epsilon")
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [k for k in keys if k not in data.files]
                if missing:
                    raise ValueError(f"it lacks {missing} (expected arrays {list(keys)})")
                values = {k: np.asarray(data[k]) for k in keys}
        except Exception as exc:  # noqa: BLE001 - a bad file, whatever numpy says: name it and the fix
            raise ValueError(f"{path} is not an observation-statistics file: {exc}; {_EXPORT_HINT}") from exc
        for k in keys:
            if values[k].dtype.kind not in "fiu":
                raise ValueError(f"{path}: {k} has dtype {values[k].dtype}, expected numbers; {_EXPORT_HINT}")
        mean, var = values["mean"].astype(np.float64), values["var"].astype(np.float64)
        if mean.shape != (features,) or var.shape != (features,):
            raise ValueError(f"{path}: mean and var have shape {mean.shape} and {var.shape}, the policy's config "
                             f"describes ({features},) features; {_EXPORT_HINT}")
        scalars = {k: values[k] for k in ("count", "clip_obs", "epsilon")}
        if any(v.shape != () for v in scalars.values()):
            raise ValueError(f"{path}: count, clip_obs and epsilon must be scalars, got shapes "
                             f"{ {k: v.shape for k, v in scalars.items()} }; {_EXPORT_HINT}")
        count, clip_obs, epsilon = (float(scalars[k]) for k in ("count", "clip_obs", "epsilon"))
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)):
            raise ValueError(f"{path}: mean and var must be finite and var >= 0; {_EXPORT_HINT}")
        if not (math.isfinite(count) and clip_obs > 0 and epsilon > 0 and math.isfinite(clip_obs)):
            raise ValueError(f"{path}: need finite count, clip_obs > 0 and epsilon > 0, got {count}, {clip_obs}, "
                             f"{epsilon}; {_EXPORT_HINT}")
        return cls(mean, var, count, clip_obs, epsilon)


def policy_spec(policy: Mapping[str, Any]) -> tuple[type, dict[str, Any]]:
    """The SB3 policy class and ``policy_kwargs`` a config's ``policy`` section describes.

    ``activation_fn`` is resolved by name (tanh, relu, elu); ``bounded_mean: true`` selects
    :class:`agents.ppo_policy.BoundedMeanPolicy`, else SB3's ``ActorCriticPolicy`` (``MlpPolicy``).
    Only these classes can be named: a config cannot make the loader import anything else.
    ValueError for an unknown activation name.
    """
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    activations = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU}
    kwargs = dict(policy)
    name = kwargs.pop("activation_fn", "tanh")
    if name not in activations:
        raise ValueError(f"policy.activation_fn must be one of {tuple(activations)}, got {name!r}")
    kwargs["activation_fn"] = activations[name]
    policy_class: type = ActorCriticPolicy
    if kwargs.pop("bounded_mean", False):
        from agents.ppo_policy import BoundedMeanPolicy

        policy_class = BoundedMeanPolicy
    return policy_class, kwargs


def _layout(wrap: Mapping[str, Any]) -> tuple[int, int, bool, bool, bool, bool]:
    """The feature layout of a ``wrapper`` section: waypoints, pending slots, delay feature, edge feature,
    motion feature, after-delay (predicted) feature (the last four absent in older policies: off)."""
    return (int(wrap["waypoint_count"]), int(wrap["slots"]), bool(wrap.get("delay_feature", False)),
            bool(wrap.get("edge_feature", False)), bool(wrap.get("motion_feature", False)),
            bool(wrap.get("predicted_feature", False)))


def _features_of(config: Mapping[str, Any]) -> int:
    """Length of the feature vector the config's ``wrapper`` section describes."""
    return feature_size(*_layout(config["wrapper"]))


def build_policy(config: Mapping[str, Any]) -> Any:
    """A fresh SB3 actor-critic policy (CPU, eval mode) with the network ``config`` describes.

    Observation space: :func:`mpc_gym.wrappers.features_space` of the ``wrapper`` section; action
    space ``Box(-1, 1, (2,), float32)``; class and network from the ``policy`` section
    (:func:`policy_spec`; with ``ppo.use_sde`` the gSDE noise parameters), as the training builds them. ValueError when the section holds an argument SB3 does not take.
    """
    from gymnasium import spaces

    wrap = config["wrapper"]
    obs_space = features_space(*_layout(wrap))
    act_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    policy_class, kwargs = policy_spec(config.get("policy") or {})
    if (config.get("ppo") or {}).get("use_sde"):
        # gSDE's noise parameters are a (latent, action) matrix: the same shape as the training's, or
        # the state dict does not fit (the deterministic action, the mean, does not use them)
        kwargs["use_sde"] = True
    try:
        policy = policy_class(obs_space, act_space, lr_schedule=lambda _: 0.0, **kwargs)
    except TypeError as exc:
        raise ValueError(f"the config's policy section {dict(config.get('policy') or {})} is not a set of SB3 "
                         f"{policy_class.__name__} arguments: {exc}") from exc
    policy.set_training_mode(False)
    return policy


def _read_config(folder: Path) -> dict[str, Any]:
    path = folder / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{folder} lacks {CONFIG_FILE}, the resolved training config that "
                                f"`python -m agents.train_ppo` writes into its run folder and export copies")
    config = yaml.safe_load(path.read_text())
    if not isinstance(config, dict) or not isinstance(config.get("wrapper"), dict):
        raise ValueError(f"{path} is not a resolved PPO run config (no 'wrapper' section)")
    return config


def _load_state_dict(policy: Any, path: Path, config_path: Path) -> None:
    """Load ``path`` (a tensor-only state dict) into ``policy`` strictly; ValueError when it does not fit."""
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - the weights-only unpickler refuses anything but tensors
        raise ValueError(f"{path} is not a tensor-only state dict (torch.load(weights_only=True) refused it: "
                         f"{exc}); {_EXPORT_HINT}") from exc
    if not isinstance(state, Mapping) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                                 for k, v in state.items()):
        raise ValueError(f"{path} holds a {type(state).__name__}, expected a dict of parameter name -> tensor; "
                         f"{_EXPORT_HINT}")
    expected = policy.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [f"{k} {tuple(state[k].shape)} {state[k].dtype} (expected {tuple(v.shape)} {v.dtype})"
             for k, v in expected.items() if k in state and (state[k].shape != v.shape or state[k].dtype != v.dtype)]
    if missing or unexpected or wrong:
        problems = "; ".join(p for p in (f"missing {missing}" if missing else "",
                                         f"unexpected {unexpected}" if unexpected else "",
                                         f"mismatched {wrong}" if wrong else "") if p)
        raise ValueError(f"{path} does not fit the network {config_path} describes (its policy section and the "
                         f"observation space of its wrapper section, {policy.observation_space.shape[0]} features): "
                         f"{problems}; {_EXPORT_HINT}")
    policy.load_state_dict(state, strict=True)


def _check_layout(policy: Any, stats: ObservationStats, config: Mapping[str, Any], where: Path) -> None:
    """ValueError unless policy, statistics and config agree on the feature vector and the action."""
    count, slots, delay_feature, edge_feature, motion_feature, predicted_feature = _layout(config["wrapper"])
    expected = feature_size(count, slots, delay_feature, edge_feature, motion_feature, predicted_feature)
    shape = tuple(policy.observation_space.shape or ())
    if shape != (expected,):
        raise ValueError(f"{where}: policy observation space {shape} does not match the wrapper config "
                         f"({expected} features for {count} waypoints, {slots} slots, "
                         f"delay feature {delay_feature}, edge feature {edge_feature}, motion feature {motion_feature}, "
                         f"after-delay feature {predicted_feature})")
    act = policy.action_space
    if tuple(act.shape or ()) != (2,) or not (np.all(act.low == -1) and np.all(act.high == 1)):
        raise ValueError(f"{where}: policy action space {act} is not Box(-1, 1, (2,))")
    if tuple(stats.mean.shape) != (expected,):
        raise ValueError(f"{where}: observation statistics have shape {stats.mean.shape}, the policy expects ({expected},)")


def checkpoint_files(folder: Path, steps: int | None = None) -> tuple[Path, Path]:
    """(model, statistics) files of a training run: its best (``model.zip``, ``vecnormalize.pkl``), or
    with ``steps`` the checkpoint saved at that step count (``checkpoints/model_<steps>.zip`` and
    ``checkpoints/vecnormalize_<steps>.pkl``)."""
    if steps is None:
        return folder / MODEL_FILE, folder / NORM_FILE
    return folder / "checkpoints" / f"model_{int(steps)}.zip", folder / "checkpoints" / f"vecnormalize_{int(steps)}.pkl"


def _load_legacy(folder: Path, config: Mapping[str, Any], steps: int | None = None) -> tuple[Any, ObservationStats]:
    """The SB3 policy and statistics of a training run's ``model.zip`` + ``vecnormalize.pkl`` (or of
    its checkpoint at ``steps``, :func:`checkpoint_files`).

    Both are unpickled, which runs any code the files name: only for folders you trust.
    """
    from stable_baselines3 import PPO

    model_file, norm_file = checkpoint_files(folder, steps)
    for path in (model_file, norm_file):
        if not path.is_file():
            raise FileNotFoundError(f"training run {folder} lacks {path.relative_to(folder)} (expected "
                                    f"{model_file.relative_to(folder)}, {norm_file.relative_to(folder)}, {CONFIG_FILE})")
    model = PPO.load(model_file, device="cpu")
    with open(norm_file, "rb") as fh:
        vecnorm = pickle.load(fh)  # noqa: S301 - the caller opted in (allow_pickle / export of its own run)
    stats = ObservationStats.from_vecnormalize(vecnorm)
    _check_layout(model.policy, stats, config, folder)
    return model.policy, stats


def _folder_of(path: str | Path) -> Path:
    """The policy folder ``path`` names, from any working directory (:func:`agents.registry.resolve_policy`)."""
    from .registry import resolve_policy

    return resolve_policy(path)


class PPOAgent:
    """A trained SB3 PPO policy acting on the raw ``Dict`` observation of ``TrackFollow-v0``.

    ``model`` is the SB3 policy (``ActorCriticPolicy``) or a PPO model holding one (its ``.policy``
    is used; e.g. the model being trained); ``obs_rms`` anything with the per-feature ``mean`` and
    ``var`` (SB3's ``RunningMeanStd``, :class:`ObservationStats`); ``clip_obs`` and ``epsilon`` as in
    ``VecNormalize``; ``batch`` the number of cars driven at once.
    """

    def __init__(self, model: Any, obs_rms: Any, config: dict[str, Any], clip_obs: float = 10.0,
                 epsilon: float = 1e-8, batch: int = 1) -> None:
        self.policy = getattr(model, "policy", model)
        """The SB3 policy: ``predict(features, deterministic=...)`` on normalised features."""
        self.obs_rms = obs_rms
        self.config = config
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        wrap = config["wrapper"]
        (self.waypoint_count, self.slots, self.delay_feature, self.edge_feature, self.motion_feature,
         self.predicted_feature) = _layout(wrap)
        """The feature layout (`_layout`): waypoints, pending slots, whether the delay is a feature, whether
        the policy reads the track widths at the waypoints (the observation's ``widths``), whether it reads how
        the car moved since its previous observation (the history keeps that observation's features), whether
        it reads the car predicted to the end of its delay (on the default car, as the training VecEnv's)."""
        self.control_dt = float(wrap.get("control_dt", CONTROL_DT))
        self.plant: str | None = config.get("run", {}).get("plant")
        """The plant the policy was trained on ("dynamic" / "kinematic"; None when the config does not say)."""
        accel = config.get("run", {}).get("steer_accel")
        self.steer_accel: float | None = (None if accel is None
                                          else finite_number(accel, "config run.steer_accel", "m/s^2", positive=True))
        """The policy's steering action is a lateral-acceleration share of this many m/s^2 (``run.steer_accel``,
        :func:`mpc_gym.wrappers.steering_for_lateral_accel` on the default car, as the training VecEnv's nominal
        car: run configs have no vehicle key); None: it is the steering command."""
        self.steer_feedforward = bool(config.get("run", {}).get("steer_feedforward", False))
        """The path's curvature where the command acts is added to the steering demand (``run.steer_feedforward``,
        :func:`mpc_gym.wrappers.path_feedforward_curvature`, as the training VecEnv does)."""
        if self.steer_feedforward and self.steer_accel is None:
            raise ValueError("config run.steer_feedforward is set but run.steer_accel is not: the feedforward adds to "
                             "a lateral-acceleration steering action; the config is not one train_ppo writes")
        self._car = VehicleParams()
        self.history = CommandHistory(batch, self.slots)
        self.set_delay(float(config.get("run", {}).get("delay", DEFAULT_DELAY)))
        self.fallback_hold_steps = int(round(FALLBACK_HOLD / self.control_dt))
        """Consecutive fallbacks that keep the previous steering (then straight)."""
        self._blind = np.zeros(batch, dtype=np.int64)  # consecutive fallbacks per car
        self.reset_stats()

    def set_delay(self, delay: float | np.ndarray) -> None:
        """The actuation delay (s; scalar or per batch row) the agent drives with (delay-feature policies).

        `check_env` sets it from the env; ValueError when it needs more pending slots than held.
        """
        d = np.broadcast_to(np.asarray(delay, dtype=float), (self.history.batch,)).copy()
        need = max(pending_slots(float(v), self.control_dt) for v in d)
        if need > self.slots:
            raise ValueError(f"env delay {float(np.max(d))} s needs {need} pending commands; the policy holds {self.slots}")
        self.delays = d
        self._prediction_task = TaskSpec.from_delay(float(np.max(d)), vehicle=self._car, control_dt=self.control_dt)
        """The after-delay features' car and timing (per car: `delays`, when the delay is a feature)."""

    # Loading ----------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path = DEFAULT_POLICY, env: Any = None, batch: int = 1,
             allow_pickle: bool = False, checkpoint: int | None = None) -> "PPOAgent":
        """Load a policy folder (``policy.pt``, ``obs_stats.npz``, ``config.yaml``); check it against ``env`` if given.

        No code from the folder runs: the weights go through ``torch.load(weights_only=True)``, the
        statistics through ``np.load(allow_pickle=False)``, the config through ``yaml.safe_load``.
        A training run folder (SB3's ``model.zip`` + ``vecnormalize.pkl``, pickles) loads only with
        ``allow_pickle=True``, with a warning: unpickling runs any code the files name; so does one of
        its checkpoints (``checkpoint``: the env steps of ``checkpoints/model_<steps>.zip``).

        Raises FileNotFoundError naming the missing file, ValueError when a file is not what it should
        be or the policy does not match its config or ``env`` (waypoints, delay, plant, action shape).
        """
        import torch

        torch.set_num_threads(1)
        folder = _folder_of(path)
        config = _read_config(folder)
        safe = [name for name in (POLICY_FILE, STATS_FILE) if (folder / name).is_file()]
        if checkpoint is not None and not allow_pickle:
            raise ValueError(f"checkpoint {checkpoint} of {folder} is a pickled SB3 model: loading it can run "
                             f"arbitrary code; pass allow_pickle=True for your own runs, or export it with "
                             f"`python -m agents.ppo export {folder} DEST --checkpoint {checkpoint}`")
        if checkpoint is None and (safe or not (folder / MODEL_FILE).is_file()):
            for name in (POLICY_FILE, STATS_FILE):
                if name not in safe:
                    raise FileNotFoundError(f"policy folder {folder} lacks {name} (expected {POLICY_FILE}, "
                                            f"{STATS_FILE}, {CONFIG_FILE}); {_EXPORT_HINT}")
            policy = build_policy(config)
            _load_state_dict(policy, folder / POLICY_FILE, folder / CONFIG_FILE)
            stats = ObservationStats.load(folder / STATS_FILE, _features_of(config))
            _check_layout(policy, stats, config, folder)
        elif not allow_pickle:
            raise ValueError(f"{folder} holds a training run's {MODEL_FILE} and {NORM_FILE} but no {POLICY_FILE} / "
                             f"{STATS_FILE}: loading those unpickles them, which can run arbitrary code from the "
                             f"folder. If you trust it (your own training run), convert it once with "
                             f"`python -m agents.ppo export {folder} DEST` and load DEST, or pass allow_pickle=True")
        else:
            warnings.warn(f"loading the pickled {MODEL_FILE} and {NORM_FILE} of {folder} (allow_pickle=True): "
                          f"unpickling can execute arbitrary code from those files; load only folders you trust "
                          f"and convert them with `python -m agents.ppo export {folder} DEST`",
                          UserWarning, stacklevel=2)
            policy, stats = _load_legacy(folder, config, checkpoint)
        agent = cls(policy, stats, config, clip_obs=stats.clip_obs, epsilon=stats.epsilon, batch=batch)
        if env is not None:
            agent.check_env(env)
        return agent

    def check_plant(self, plant: str) -> None:
        """ValueError unless ``plant`` is the one the policy was trained on."""
        if self.plant is not None and plant != self.plant:
            raise ValueError(f"this policy was trained on the {self.plant} plant; the env simulates the {plant} "
                             f"plant. Make the env with plant={self.plant!r}, or use a policy trained on {plant!r}")

    def check_env(self, env: Any) -> None:
        """ValueError unless ``env`` has this policy's plant, observation layout, delay and action space
        (read from its task contract, ``env.unwrapped.task``)."""
        task = env.unwrapped.task
        self.check_plant(task.plant)
        space = getattr(env, "observation_space", None)
        if self.edge_feature and hasattr(space, "spaces") and "widths" not in space.spaces:
            raise ValueError("this policy reads the track widths at the waypoints (edge features); the env's "
                             "observation has no 'widths' entry")
        if task.waypoint_count != self.waypoint_count:
            raise ValueError(f"env gives {task.waypoint_count} waypoints, the policy was trained with {self.waypoint_count}; "
                             f"make the env with waypoint_count={self.waypoint_count}")
        spacing = float(self.config["wrapper"].get("waypoint_spacing", WAYPOINT_SPACING))
        if abs(task.waypoint_spacing - spacing) > 1e-9:
            raise ValueError(f"env waypoint_spacing {task.waypoint_spacing} m, policy trained with {spacing} m")
        if task.pending_slots > self.slots:
            raise ValueError(f"env delay {task.delay} s needs {task.pending_slots} pending commands; "
                             f"the policy holds {self.slots}")
        if abs(task.control_dt - self.control_dt) > 1e-9:
            raise ValueError(f"env control_dt {task.control_dt} s, policy trained at {self.control_dt} s")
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
        if mask is None:
            self._blind[:] = 0
        else:
            self._blind[np.asarray(mask, dtype=bool)] = 0

    def reset_stats(self) -> None:
        """Clear the decision times and the fallback count."""
        self._times: list[float] = []
        self.fallbacks = 0
        """Car-steps given the fallback command because their observation was unusable."""

    def solve_stats(self) -> dict[str, Any]:
        """Decisions since :meth:`reset_stats` (one per :meth:`act_batch` call, for the whole batch):
        their wall time (ms) median/p99/max, and ``fallbacks``, the car-steps whose observation was
        unusable (as :func:`agents.evaluation.solve_summary` reads an agent's solver statistics)."""
        t = np.asarray(self._times) * 1e3
        return {
            "solver": "policy network (torch)",
            "solves": int(len(t)),
            "median_ms": float(np.median(t)) if len(t) else math.nan,
            "p99_ms": float(np.percentile(t, 99)) if len(t) else math.nan,
            "max_ms": float(np.max(t)) if len(t) else math.nan,
            "failures": 0,
            "fallbacks": int(self.fallbacks),
        }

    def features(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Normalised policy input for a batched observation dict, (batch, features) float32."""
        delays = self.delays if self.delay_feature else None
        predict_on = self._prediction_task if self.predicted_feature else None
        f = self.history.features(obs, delays, self.control_dt, self.edge_feature, self.motion_feature,
                                  predict_on=predict_on)
        z = (f - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def usable(self, obs: Mapping[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Which cars' observations can be acted on, (batch,) bool, and the observation as float arrays.

        A car's row is unusable when a value is NaN or infinite; every row is when a key is missing,
        a value is not numeric or has the wrong shape (waypoints (batch, waypoint_count, 2), pose
        (batch, 3), speed/steering/throttle (batch, 1) or (batch,); widths (batch, waypoint_count, 2)
        for a policy with edge features). ValueError only when the pose
        gives another batch size than the agent's (a caller error, not a bad observation).
        """
        n = self.history.batch
        if not isinstance(obs, Mapping):
            raise TypeError(f"observation must be a dict of arrays, got {type(obs).__name__}")
        try:
            shape = np.shape(obs.get("pose"))
        except ValueError:  # ragged: judged (unusable) below
            shape = ()
        if len(shape) == 2 and shape[0] != n:
            raise ValueError(f"agent built for batch {n}, got {shape[0]} observations; "
                             f"load it with PPOAgent.load(path, batch={shape[0]})")
        shapes = {"waypoints": [(n, self.waypoint_count, 2)], "pose": [(n, 3)]}
        shapes.update({k: [(n, 1), (n,)] for k in ("speed", "steering", "throttle")})
        if self.edge_feature:
            shapes["widths"] = [(n, self.waypoint_count, 2)]
        arrays: dict[str, np.ndarray] = {}
        for key, allowed in shapes.items():
            try:
                value = np.asarray(obs[key], dtype=float)
            except (KeyError, TypeError, ValueError):
                return np.zeros(n, dtype=bool), {}
            if value.shape not in allowed:
                return np.zeros(n, dtype=bool), {}
            arrays[key] = value
        ok = np.ones(n, dtype=bool)
        for value in arrays.values():
            ok &= np.isfinite(value.reshape(n, -1)).all(axis=1)
        return ok, arrays

    def _fallback(self, rows: np.ndarray) -> np.ndarray:
        """The fallback command of the cars ``rows`` (bool (batch,)), (rows, 2): the previous
        steering for :data:`FALLBACK_HOLD` s of consecutive fallbacks, then straight; braking."""
        self._blind[rows] += 1
        hold = self._blind[rows] <= self.fallback_hold_steps
        steer = np.where(hold, self.history.last[rows, 0], 0.0)
        self.fallbacks += int(np.count_nonzero(rows))
        return np.stack([steer, np.full_like(steer, FALLBACK_BRAKE)], axis=1)

    def act_batch(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        """Actions (batch, 2) float32 for a batched observation; records them as pending commands.

        Cars whose observation is unusable (:meth:`usable`) get the fallback command and are
        counted in :attr:`fallbacks`; this never raises on an observation dict it can read.
        ValueError when the observation's batch differs from the agent's (``load(..., batch=n)``).
        """
        t0 = time.perf_counter()
        ok, arrays = self.usable(obs)
        action = np.zeros((self.history.batch, 2), dtype=np.float32)
        z = None
        if ok.any():
            if not ok.all():  # unusable rows get a usable row's data, so every row's features are finite
                first = int(np.flatnonzero(ok)[0])
                arrays = {k: np.where(ok.reshape((-1,) + (1,) * (v.ndim - 1)), v, v[first]) for k, v in arrays.items()}
            with np.errstate(all="ignore"):
                z = self.features(arrays)
            ok &= np.isfinite(z).all(axis=1)
        if ok.any():
            if not ok.all():
                z[~ok] = 0.0
            out, _ = self.policy.predict(z, deterministic=deterministic)
            action[:] = np.clip(np.asarray(out, dtype=np.float32).reshape(-1, 2), -1.0, 1.0)
            if self.steer_accel is not None:  # the training VecEnv's map (BatchedSB3VecEnv.commands); every
                # row's speed is finite here (unusable rows carry a usable row's data, and get the fallback below)
                speed = arrays["speed"].reshape(-1)
                bend = (path_feedforward_curvature(arrays["waypoints"], speed, self.delays, self.control_dt)
                        if self.steer_feedforward else 0.0)
                action[:, 0] = steering_for_lateral_accel(action[:, 0], speed, self.steer_accel,
                                                          self._car.wheelbase, self._car.max_steer, bend)
            self._blind[ok] = 0
        if not ok.all():
            action[~ok] = self._fallback(~ok)
            self.history.previous[~ok] = np.nan  # no usable features to take rates from next time
        self.history.push(action)
        self._times.append(time.perf_counter() - t0)
        return action

    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action (2,) float32 for one raw observation, (n, 2) for a batch of n (SB3 / MPC-agent
        signature); ValueError when n differs from the agent's batch. An unusable observation gets
        the fallback command (see :meth:`act_batch`).

        ``episode_start`` (a bool, or one per car) clears those cars' pending commands first, as
        ``reset()`` does.
        """
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (self.history.batch,))
            if starts.any():
                self.reset(starts.copy())
        if _is_batched(observation):
            return self.act_batch(observation, deterministic), state
        batch = {k: np.asarray(v)[None] for k, v in observation.items()}
        return self.act_batch(batch, deterministic)[0], state


def _is_batched(observation: Mapping[str, Any]) -> bool:
    """Whether a raw observation dict has a leading batch axis (judged by the pose, else the waypoints)."""
    if "pose" in observation:
        return np.ndim(observation["pose"]) == 2
    if "waypoints" in observation:
        return np.ndim(observation["waypoints"]) == 3
    return False


def export_policy(run_dir: str | Path, dest: str | Path, steps: int | None = None) -> Path:
    """Write a training run's best model (or its checkpoint at ``steps`` env steps, e.g. the one
    `agents.ppo_select` chose) as a shippable, data-only policy folder ``dest``.

    Reads the run's SB3 ``model.zip`` and ``vecnormalize.pkl``: those are pickles and unpickling
    them runs any code they name, which is fine for your own training output (this is the one
    place that reads them without ``allow_pickle``); export only runs you trust. Writes
    ``policy.pt`` (the policy's state dict, tensors only), ``obs_stats.npz`` and ``config.yaml``,
    and copies the card files (command line, eval log, learning curve, summary) as they are;
    ``dest`` may be ``run_dir`` itself (converts it in place; the pickles stay until you delete
    them). Before returning, the exported folder is loaded as :meth:`PPOAgent.load` does and must
    give bit-identical actions to the run's model on a few hundred feature vectors (ValueError
    otherwise).
    """
    import torch

    run_dir, dest = Path(run_dir), Path(dest)
    config = _read_config(run_dir)
    policy, stats = _load_legacy(run_dir, config, steps)
    dest.mkdir(parents=True, exist_ok=True)
    torch.save({k: v.detach().cpu().clone() for k, v in policy.state_dict().items()}, dest / POLICY_FILE)
    stats.save(dest / STATS_FILE)
    for name in (CONFIG_FILE, *CARD_FILES):
        src = run_dir / name
        if src.is_file() and src.resolve() != (dest / name).resolve():
            shutil.copy2(src, dest / name)
    exported = PPOAgent.load(dest).policy
    probe = np.random.default_rng(0).normal(0.0, 2.0, (256, _features_of(config))).astype(np.float32)
    before, _ = policy.predict(probe, deterministic=True)
    after, _ = exported.predict(probe, deterministic=True)
    if not np.array_equal(before, after):
        raise ValueError(f"the policy exported to {dest} acts differently from {checkpoint_files(run_dir, steps)[0]} "
                         f"(max difference {float(np.max(np.abs(before - after)))}); do not ship it")
    return dest


# Command line: per-track evaluation of a policy folder, and export ----------------------------------
def _default_tracks(group: str) -> list[str]:
    """Track specs of an evaluation group (see :mod:`agents.tracksets`)."""
    from agents.tracksets import track_group

    return track_group(group)


def export_main(argv: Sequence[str]) -> Path:
    """``python -m agents.ppo export RUN DEST``: :func:`export_policy` from the command line."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m agents.ppo export",
                                description="Write a training run's best model (model.zip + vecnormalize.pkl, "
                                            "which are unpickled: export only runs you trust) as a data-only "
                                            "policy folder (policy.pt, obs_stats.npz, config.yaml).")
    p.add_argument("run", help="training run folder (python -m agents.train_ppo --out RUN)")
    p.add_argument("dest", help="policy folder to write (created; may be RUN itself)")
    p.add_argument("--checkpoint", type=int, default=None, metavar="STEPS",
                   help="export RUN/checkpoints/model_STEPS.zip instead of the run's best (see agents.ppo_select)")
    args = p.parse_args(list(argv))
    dest = export_policy(args.run, args.dest, args.checkpoint)
    what = f" checkpoint {args.checkpoint}" if args.checkpoint is not None else ""
    print(f"exported {args.run}{what} -> {dest} ({POLICY_FILE}, {STATS_FILE}, {CONFIG_FILE})")
    return dest


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]] | Path:
    """``python -m agents.ppo [--policy DIR] [--groups ...] [--laps N]``: a markdown results table
    (returns the per-track records); ``python -m agents.ppo export RUN DEST``: :func:`export_policy`
    (returns DEST)."""
    import argparse

    from mpc_gym.reference import reference_lap_time
    from mpc_gym.track_library import make_track

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["export"]:
        return export_main(argv[1:])
    p = argparse.ArgumentParser(prog="python -m agents.ppo", description="Drive a PPO policy folder around tracks. "
                                "`python -m agents.ppo export RUN DEST` turns a training run into a policy folder.")
    p.add_argument("--policy", default=str(DEFAULT_POLICY))
    p.add_argument("--groups", nargs="+", default=["builtin", "lake", "procedural", "tumftm"],
                   help="track groups of agents.tracksets (builtin, lake, train_circuits, heldout, procedural, tumftm)")
    p.add_argument("--tracks", nargs="*", default=None, help="explicit track specs instead of --groups")
    p.add_argument("--laps", type=int, default=3)
    p.add_argument("--plant", default=None, help="default (and the only one accepted): the policy's training plant")
    p.add_argument("--delay", type=float, default=None, help="s; default: the policy's training delay")
    p.add_argument("--allow-pickle", action="store_true",
                   help="load a training run's pickled model.zip + vecnormalize.pkl (runs any code in them: "
                        "only for runs you trust; better export them)")
    args = p.parse_args(argv)
    tracks = list(args.tracks) if args.tracks else [t for g in args.groups for t in _default_tracks(g)]
    agent = PPOAgent.load(args.policy, batch=len(tracks), allow_pickle=args.allow_pickle)
    plant = args.plant or agent.config["run"]["plant"]
    agent.check_plant(plant)
    delay = float(args.delay if args.delay is not None else agent.config["run"]["delay"])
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
