"""Stable-Baselines3 VecEnvs: the batched simulation in one process, and the classic fallback.

`BatchedSB3VecEnv` drives `mpc_gym.vector.BatchedTrackSim` (all cars in NumPy) behind SB3's
`VecEnv` interface, with the flat observation of :func:`mpc_gym.wrappers.policy_features`:

* auto-reset: a car whose episode ended is reset at once; the returned observation is the new
  episode's first one, ``info["terminal_observation"]`` the last one of the ended episode;
* ``info["TimeLimit.truncated"]`` is True when an episode was cut (laps done, time limit or a
  track refresh) rather than terminated (off track), so PPO bootstraps through it;
* optionally (``stall_time``, s) a car that gains less than 1 m along the track in that long is
  terminated with the off-track penalty (`mpc_gym.stall`), as if it had left the road: standing
  still must not be a refuge from the risk of a crash (its ``info["stalled"]`` is True);
* the agents' own last commands (`CommandHistory`) are kept per car and cleared on reset;
* optionally (``steer_accel``, m/s^2) the policy's steering action is a lateral-acceleration demand,
  ``share * steer_accel``, turned into the steering command at each car's observed speed
  (:func:`mpc_gym.wrappers.steering_for_lateral_accel`); the pending commands the policy sees are the
  steering commands sent, as everywhere;
* optionally a rolling pool of procedural tracks: every ``refresh_every`` steps one procedural
  track of the pool is replaced by a fresh seed and the cars on it are truncated and restarted.

`make_single_vec_env` builds SB3's `DummyVecEnv`/`SubprocVecEnv` over the wrapped single env.
This module imports stable-baselines3; the rest of `mpc_gym` does not need it.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from .checks import finite_number
from .stall import StallWatch
from .track import Track
from .track_library import make_track
from .vector import BatchedTrackSim
from .wrappers import (CommandHistory, DelayFeatureObservation, features_space, pending_slots,
                       path_feedforward_curvature, steering_for_lateral_accel)

__all__ = ["BatchedSB3VecEnv", "make_single_vec_env"]


class BatchedSB3VecEnv(VecEnv):
    """SB3 VecEnv over `BatchedTrackSim`; ``sim_kwargs`` go to the simulation (plant, delay, ...).

    ``tracks``: fixed track specs. ``procedural``: how many "random:<seed>" tracks to add, drawn
    from ``seed`` on; with ``refresh_every`` > 0 one of them is replaced every that many steps.
    ``slots``: pending-command slots (default ceil(delay / control_dt)). ``delay_feature``: the
    layout for one policy across delays (each car's own delay as a feature, its older slots
    zeroed; see `mpc_gym.wrappers`), e.g. with ``delay_choices`` (per-car random delay) and
    ``slots`` = max_pending. ``edge_feature``: the track widths at the waypoints as features too (the
    simulation then observes them). ``motion_feature``: the motion features too (how speed, cte and epsi
    changed since each car's previous observation, `mpc_gym.wrappers`). ``predicted_feature``: the after-delay
    features too (each car's speed, cte and epsi predicted to the end of its told delay, `mpc_gym.wrappers`).
    ``steer_accel``: the steering action's lateral acceleration at full deflection, m/s^2 (None: the action is
    the steering command itself); ``steer_feedforward`` adds the path's curvature where the command acts to that
    demand (`mpc_gym.wrappers.path_feedforward_curvature`: the action 0 follows the path). ``stall_time``: the
    stall window, s (None: no stall rule). Domain randomisation is the simulation's (``randomization=``,
    `mpc_gym.randomization.Randomization`): the delay feature and the pending slots keep each car's told delay
    (``sim.delays``), as a policy is told it on a real car.
    """

    def __init__(
        self,
        num_envs: int,
        tracks: Sequence[str | Track] = ("lakeside",),
        *,
        procedural: int = 0,
        refresh_every: int = 0,
        slots: int | None = None,
        delay_feature: bool = False,
        edge_feature: bool = False,
        motion_feature: bool = False,
        predicted_feature: bool = False,
        seed: int = 0,
        stall_time: float | None = None,
        steer_accel: float | None = None,
        steer_feedforward: bool = False,
        **sim_kwargs: Any,
    ) -> None:
        self._next_track_seed = 100_000 + 1000 * int(seed)
        fixed = [make_track(t) for t in tracks]
        proc = [self._new_procedural() for _ in range(int(procedural))]
        pool = fixed + proc
        if not pool:
            raise ValueError("need at least one track (tracks or procedural > 0)")
        self._proc_slots = list(range(len(fixed), len(pool)))
        self._refresh_cursor = 0
        self.refresh_every = int(refresh_every)
        sim_kwargs.setdefault("randomize_start", True)
        sim_kwargs.setdefault("resample_tracks", len(pool) > 1)
        self.edge_feature = bool(edge_feature)
        if self.edge_feature:
            sim_kwargs["observe_widths"] = True
        self.sim = BatchedTrackSim(num_envs, pool, seed=seed, **sim_kwargs)
        need = pending_slots(max(self.sim.delay, self.sim.steer_delay, self.sim.throttle_delay), self.sim.control_dt)
        self.slots = need if slots is None else int(slots)
        if self.slots < need:
            raise ValueError(f"slots={self.slots} < {need} commands in a {self.sim.delay} s pipeline")
        self.history = CommandHistory(num_envs, self.slots)
        self.delay_feature = bool(delay_feature)
        self.motion_feature = bool(motion_feature)
        self.predicted_feature = bool(predicted_feature)
        obs_space = features_space(self.sim.waypoint_count, self.slots, self.delay_feature, self.edge_feature,
                                   self.motion_feature, self.predicted_feature)
        act_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        super().__init__(num_envs, obs_space, act_space)
        self._stall = None
        if stall_time is not None:
            stall_time = finite_number(stall_time, "stall_time", "s", positive=True)
            self._stall = StallWatch.for_time(num_envs, stall_time, self.sim.control_dt)
        self.steer_accel = None if steer_accel is None else finite_number(steer_accel, "steer_accel", "m/s^2",
                                                                          positive=True)
        self.steer_feedforward = bool(steer_feedforward)
        if self.steer_feedforward and self.steer_accel is None:
            raise ValueError("steer_feedforward adds the path's curvature to a lateral-acceleration steering action; "
                             "it needs steer_accel (e.g. 15.0)")
        self._speed = np.zeros(num_envs)  # each car's observed speed, m/s (the steering map's)
        self._curvature = np.zeros(num_envs)  # each car's feedforward curvature, 1/m (0 without steer_feedforward)
        self._actions: np.ndarray | None = None
        self._steps = 0
        self.render_mode = None

    def _new_procedural(self) -> Track:
        while True:
            spec = f"random:{self._next_track_seed}"
            self._next_track_seed += 1
            try:
                return make_track(spec)
            except ValueError:  # a seed whose design does not close cleanly: take the next one
                continue

    def features(self, obs: dict[str, np.ndarray], rows: np.ndarray | None = None) -> np.ndarray:
        """The policy features of a (batched) raw observation of the cars ``rows`` (all when None); they become
        those cars' previous features (the motion features' reference)."""
        delays = None
        if self.delay_feature:
            delays = self.sim.delays if rows is None else self.sim.delays[rows]
        return self.history.features(obs, delays, self.sim.control_dt, self.edge_feature, self.motion_feature, rows,
                                     predict_on=self.sim.task if self.predicted_feature else None)

    # VecEnv API -------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every car. A seed from `seed` (SB3 semantics: it applies at the next reset, once) re-seeds
        the simulation's one rng with ``seeds[0]``; without one the stream continues, so each reset
        draws new starts. Options from `set_options` (one dict for all cars) go to `BatchedTrackSim.reset`.
        """
        options = self._options[0]
        same = (o.keys() == options.keys() and all(np.array_equal(o[k], options[k]) for k in o) for o in self._options)
        if not all(same):
            raise ValueError("BatchedSB3VecEnv.set_options takes one dict for every car (the cars share one reset); "
                             "for per-car starts pass arrays, e.g. set_options({'s': np.array([...])})")
        obs = self.sim.reset(options=options or None, seed=self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        self.history.reset()
        if self._stall is not None:
            self._stall.reset()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._observe(obs)
        return self.features(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = self.commands(actions)

    def commands(self, actions: np.ndarray) -> np.ndarray:
        """The commands (num_envs, 2) sent for the policy's ``actions``: the same, or with ``steer_accel`` the
        steering column turned from a lateral-acceleration share into a steering command at each car's
        observed speed."""
        commands = np.asarray(actions, dtype=float).reshape(self.num_envs, 2).copy()
        if self.steer_accel is not None:
            veh = self.sim.vehicle
            commands[:, 0] = steering_for_lateral_accel(np.clip(commands[:, 0], -1.0, 1.0), self._speed,
                                                        self.steer_accel, veh.wheelbase, veh.max_steer, self._curvature)
        return commands

    def _observe(self, obs: dict[str, np.ndarray], rows: np.ndarray | None = None) -> None:
        """Keep what the steering map of the next commands reads from the observation of the cars ``rows`` (all
        when None; ``obs`` is theirs): the speed and, with ``steer_feedforward``, the path's curvature where
        their next command acts (each car's told delay)."""
        at = slice(None) if rows is None else rows
        self._speed[at] = np.asarray(obs["speed"], dtype=float).reshape(-1)
        if self.steer_feedforward:
            told = self.sim.delays[at]
            told = np.where(np.isfinite(told), told, self.sim.steer_delay)  # NaN: channels differ, steering's
            self._curvature[at] = path_feedforward_curvature(obs["waypoints"], self._speed[at], told,
                                                             self.sim.control_dt)

    def step_wait(self):
        actions = self._actions
        obs, reward, terminated, truncated, info = self.sim.step(actions)
        self.history.push(actions)
        self._steps += 1
        truncated = truncated.copy()
        if self.refresh_every > 0 and self._proc_slots and self._steps % self.refresh_every == 0:
            k = self._proc_slots[self._refresh_cursor % len(self._proc_slots)]
            self._refresh_cursor += 1
            self.sim.replace_track(k, self._new_procedural())
            truncated |= self.sim.track_index == k
        stalled = np.zeros(self.num_envs, dtype=bool)
        if self._stall is not None:
            stalled = self._stall.update(self.sim.distance) & ~(terminated | truncated)
            if stalled.any():
                reward = reward - self.sim.reward_weights.off_track * stalled
                terminated = terminated | stalled
        features = self.features(obs)
        self._observe(obs)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = features[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i]["lap"] = int(info["lap"][i])
                if stalled[i]:
                    infos[i]["stalled"] = True
            new_obs = self.sim.reset(done)
            self.history.reset(done)
            if self._stall is not None:
                self._stall.reset(done)
            fresh = self.features({k: v[done] for k, v in new_obs.items()}, done)
            features[done] = fresh
            self._observe({k: v[done] for k, v in new_obs.items()}, done)
        return features, reward.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        value = None if attr_name == "render_mode" else getattr(self.sim, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.sim, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError("BatchedSB3VecEnv has no per-env objects; call methods on .sim")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)


def make_single_vec_env(
    n_envs: int,
    env_kwargs: dict[str, Any] | None = None,
    *,
    tracks: Sequence[str] | None = None,
    subproc: bool = False,
    randomize: bool = True,
    seed: int = 0,
) -> VecEnv:
    """SB3 `DummyVecEnv` (or `SubprocVecEnv`) of ``n_envs`` wrapped single envs.

    Env i drives ``tracks[i % len(tracks)]`` (default: ``env_kwargs["track"]`` or "lakeside");
    ``randomize`` starts each episode at a random state (reset option "randomize").
    """
    kwargs = dict(env_kwargs or {})
    specs = list(tracks) if tracks else [kwargs.pop("track", "lakeside")]
    kwargs.pop("track", None)

    def factory(i: int) -> Callable[[], gym.Env]:
        def make() -> gym.Env:
            import mpc_gym  # noqa: F401  (registers the id in a subprocess)

            env = gym.make("mpc_gym/TrackFollow-v0", track=specs[i % len(specs)], **kwargs)
            env = DelayFeatureObservation(env, reset_options={"randomize": True} if randomize else None)
            return env
        return make

    fns = [factory(i) for i in range(n_envs)]
    venv: VecEnv = SubprocVecEnv(fns) if subproc else DummyVecEnv(fns)
    venv.seed(seed)
    return venv
