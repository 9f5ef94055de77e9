"""The batched simulation behind Gymnasium's `VectorEnv` interface.

`TrackFollowVectorEnv` is ``num_envs`` copies of `TrackFollowEnv` stepped together in NumPy by
`mpc_gym.vector.BatchedTrackSim`; ``import mpc_gym`` registers it as the vector entry point of
``mpc_gym/TrackFollow-v0``::

    envs = gym.make_vec("mpc_gym/TrackFollow-v0", num_envs=64, track="lakeside", delay=0.1)

(``vectorization_mode="vector_entry_point"`` is the default then; ``"sync"`` gives a
`SyncVectorEnv` of single envs with the same observations and info keys, slower.)
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import action_space, observation_space
from .task import DEFAULT_DELAY
from .track import Track
from .vector import BatchedTrackSim

__all__ = ["TrackFollowVectorEnv"]


class TrackFollowVectorEnv(VectorEnv):
    """
    ## Description
    ``num_envs`` independent cars, each exactly `TrackFollowEnv` (same physics, delay line,
    rewards, episode ends and lap timing, to 1e-9), simulated as one batch.

    ## Spaces
    `single_observation_space` is the single env's `Dict` (waypoints, widths, pose, speed, steering,
    throttle, SI units) and `observation_space` the same `Dict` with a leading ``num_envs`` axis:
    the raw observation rather than the PPO features, so that any agent of the single env
    (the MPC, pure pursuit) drives it and observations compare one to one with the single env's;
    the flat policy features need each car's command history, which is
    `mpc_gym.sb3_vec_env.BatchedSB3VecEnv`'s job. `single_action_space` is `Box(-1, 1, (2,),
    float32)`, `action_space` its batch (num_envs, 2).

    ## Autoreset
    `AutoresetMode.NEXT_STEP` (Gymnasium's default, declared in ``metadata["autoreset_mode"]``):
    the step that ends a car's episode returns its last observation; on the next `step` that
    car's action is ignored, it restarts and returns its first observation with reward 0,
    ``terminated = truncated = False``.

    ## Starting State
    As the single env's: on the start line at rest, unless ``randomize_start`` (each car draws a
    random start at each of its resets, as ``reset(options={"randomize": True})``).
    ``reset(options=)`` takes "randomize" or per-car arrays (or scalars) "s", "n", "heading",
    "speed" for that reset only; autoresets use the constructor's rule. ``reset(seed=)`` seeds
    the one generator of every draw once; later resets continue its stream.

    ## Info
    A dict of arrays (num_envs,), the keys of a `SyncVectorEnv` of single envs (with its ``_key``
    masks, all True: every car has every key): ``s``, ``cte``, ``epsi``, ``speed``, ``lap``, ``lap_times``
    (object array of lists, s), ``off_track``, ``time``, ``rewards`` (dict of arrays), plus
    ``last_lap_time`` (s, NaN before the first lap).

    ## Arguments
    ``num_envs``; ``track`` (one track spec or a sequence: car i drives ``track[i % len]``), the
    single env's ``plant``, ``delay`` (s, or one per car), ``laps`` and keywords (``control_dt``,
    ``steer_delay``, ``vehicle``, ...), and the batch's ``randomize_start``, ``resample_tracks``,
    ``delay_choices`` (see `BatchedTrackSim`). No rendering: render one car with the single env.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        track: str | Track | Sequence[str | Track] = "lakeside",
        plant: str = "dynamic",
        delay: float | Sequence[float] = DEFAULT_DELAY,
        laps: int = 3,
        render_mode: str | None = None,
        *,
        randomize_start: bool = False,
        seed: int | None = None,
        **sim_kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"TrackFollowVectorEnv does not render (got render_mode={render_mode!r}); use "
                             "gym.make_vec(..., vectorization_mode='sync', render_mode=...) or the single env")
        self.sim = BatchedTrackSim(num_envs, track, plant=plant, delay=delay, laps=laps,
                                   randomize_start=randomize_start, seed=seed, observe_widths=True, **sim_kwargs)
        """The batched simulation (per-car state, tracks, delays, lap timer)."""
        self.task = self.sim.task
        """What an agent may know about the task (`mpc_gym.task.TaskSpec`, the largest per-car delay)."""
        self.num_envs = self.sim.num_envs
        self.single_observation_space = observation_space(self.task)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.single_action_space = action_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset every car; returns (observations, info). ``seed`` and ``options``: see the class docstring."""
        super().reset(seed=seed)
        obs = self.sim.reset(options=options, seed=seed)
        self._autoreset[:] = False
        return obs, self._info(self.sim.info())

    def step(self, actions: np.ndarray):
        """Step every car by one control period: (observations, rewards, terminations, truncations, info)."""
        obs, reward, terminated, truncated, info = self.sim.step(actions)
        restart = self._autoreset
        if restart.any():
            obs = self.sim.reset(restart)
            fresh = self.sim.info()
            info = {k: np.where(restart, fresh[k], v) for k, v in info.items()}
            reward = np.where(restart, 0.0, reward)
            terminated = terminated & ~restart
            truncated = truncated & ~restart
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, self._info(info)

    def _info(self, flat: dict[str, np.ndarray]) -> dict[str, Any]:
        """The simulation's flat info in the layout of a `SyncVectorEnv` of single envs."""
        info: dict[str, Any] = {k: v for k, v in flat.items() if not k.startswith("reward_")}
        info["rewards"] = self._with_masks({k[len("reward_"):]: v for k, v in flat.items() if k.startswith("reward_")})
        lap_times = np.empty(self.num_envs, dtype=object)
        for i, times in enumerate(self.sim.lap_times):
            lap_times[i] = list(times)
        info["lap_times"] = lap_times
        return self._with_masks(info)

    def _with_masks(self, info: dict[str, Any]) -> dict[str, Any]:
        """Add Gymnasium's ``_key`` masks (which cars have ``key``): every car has every key."""
        return {**info, **{f"_{k}": np.ones(self.num_envs, dtype=bool) for k in info}}
