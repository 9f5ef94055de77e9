"""The commands still in the delay line, and the car predicted through the delay with them.

Every agent that compensates the actuation delay does the same two things, written once here:

1. :func:`acting_commands` - from the last K commands sent (a :class:`mpc_gym.wrappers.CommandHistory`,
   control resolution, oldest first) the command acting on each channel at every physics step of
   the coming delay, per car, with steering and throttle delays of their own;
2. :func:`predict_through_delay` - roll a model of :mod:`mpc_gym.vehicle` (the very functions the
   environment integrates) forward through those commands, for a batch of cars (``NUMPY_OPS``;
   a batch of one takes the plain-float path of ``SCALAR_OPS``, same functions, faster).

Timing (the environment's delay line, :mod:`mpc_gym.delay`): a command sent ``j`` control periods
ago acts from ``delay - j * control_dt`` from now on, so at ``tau`` from now the command acting on
a channel of delay ``d`` is the one sent ``j = ceil((d - tau) / control_dt)`` periods ago; before
the first command the line holds the neutral 0. Past the channel's delay the command being
computed now acts, which is not known yet: the prediction holds the last one sent.

Units: seconds, metres, radians; commands normalised like the environment's actions.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .delay import delay_steps
from .task import TaskSpec
from .vehicle import NUMPY_OPS, SCALAR_OPS, kinematic_rhs, rk2_step

__all__ = ["channel_delays", "acting_commands", "predict_through_delay", "observed_after_delay"]


def channel_delays(task: TaskSpec, delays: np.ndarray | float | None, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """Steering and throttle delays of each of ``batch`` cars in physics steps, two (batch,) ints.

    ``delays`` None takes the task's two delays; a number or (batch,) array (s) sets both channels
    of each car (the batched simulation's per-car delays, ``BatchedTrackSim.delays``).
    """
    if delays is None:
        return np.full(batch, task.steer_steps), np.full(batch, task.throttle_steps)
    d = np.broadcast_to(np.asarray(delays, dtype=float), (batch,))
    values, index = np.unique(d, return_inverse=True)  # a few distinct delays among many cars
    steps = np.array([delay_steps(float(v), task.physics_dt) for v in values], dtype=np.int64)[index.reshape(-1)]
    return steps, steps.copy()


def acting_commands(pending: np.ndarray, steer_steps: np.ndarray, throttle_steps: np.ndarray,
                    substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Commands acting at each physics step of the coming delay, and where a car's delay has run out.

    ``pending`` (n, K, 2): each car's last K commands sent, oldest first; ``steer_steps`` and
    ``throttle_steps`` (n,): each car's delays in physics steps; ``substeps``: physics steps per
    control period. Returns ``commands`` (n, T, 2) and ``live`` (n, T) bool, ``T`` the longest
    delay in steps: ``live[i, k]`` while step k lies within car i's longer delay. ValueError when
    K cannot hold the commands a delay needs (``ceil(delay / control_dt)``).
    """
    pend = np.asarray(pending, dtype=float)
    n, k_slots = pend.shape[0], pend.shape[1]
    lags = np.stack((np.asarray(steer_steps, dtype=np.int64).reshape(n),
                     np.asarray(throttle_steps, dtype=np.int64).reshape(n)), axis=1)  # (n, 2)
    horizon = int(lags.max()) if lags.size else 0
    need = -(-lags.max(initial=0) // substeps)
    if need > k_slots:
        raise ValueError(f"a delay of {lags.max()} physics steps needs the last {need} commands; the history "
                         f"holds {k_slots}: build it with at least {need} slots (TaskSpec.pending_slots)")
    k = np.arange(horizon)[None, :, None]  # (1, T, 1)
    remaining = lags[:, None, :] - k  # (n, T, 2) physics steps until the channel's delay runs out
    j = np.maximum(1, -(-remaining // substeps))  # periods ago the acting command was sent
    idx = np.clip(k_slots - j, 0, max(k_slots - 1, 0))
    if k_slots:
        values = pend[np.arange(n)[:, None, None], idx, np.arange(2)[None, None, :]]
    else:
        values = np.zeros((n, horizon, 2))
    commands = np.where(j <= k_slots, values, 0.0)
    live = np.arange(horizon)[None, :] < lags.max(axis=1)[:, None]
    return commands, live


def predict_through_delay(state: np.ndarray, pending: np.ndarray, task: TaskSpec, *,
                          delays: np.ndarray | float | None = None, rhs: Callable[..., tuple] = kinematic_rhs,
                          steer_model: Callable[[Any, Any], Any] | None = None) -> np.ndarray:
    """The states (n, nx) of n cars when the delay has run out, from ``state`` (n, nx) now.

    ``rhs(state, delta, throttle, vehicle, ops)`` is a model of :mod:`mpc_gym.vehicle`
    (default :func:`~mpc_gym.vehicle.kinematic_rhs`, state ``(x, y, psi, v)``), integrated with
    the plant's :func:`~mpc_gym.vehicle.rk2_step` at ``task.physics_dt`` through the commands of
    :func:`acting_commands` (``pending`` (n, K, 2), ``delays`` as in :func:`channel_delays`);
    the speed (state index 3) is clamped at zero as the plants do. ``steer_model(delta, ops)``
    maps the steering angle (rad) before the model sees it (e.g. the classic small-angle model).
    Each car stops at the end of its own delay.
    """
    x = np.asarray(state, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"state must be (n, nx), got shape {x.shape}")
    n = x.shape[0]
    steer_steps, throttle_steps = channel_delays(task, delays, n)
    commands, live = acting_commands(pending, steer_steps, throttle_steps, task.substeps)
    veh, dt = task.vehicle, task.physics_dt
    if n == 1:  # plain floats: the same functions, an order of magnitude faster than (1,) arrays
        s = tuple(float(q) for q in x[0])
        for k in range(int(live[0].sum())):
            delta = float(commands[0, k, 0]) * veh.max_steer
            if steer_model is not None:
                delta = steer_model(delta, SCALAR_OPS)
            s = rk2_step(rhs, s, delta, float(commands[0, k, 1]), dt, veh, SCALAR_OPS)
            s = s[:3] + (max(s[3], 0.0),) + s[4:]
        return np.array([s])
    s = tuple(x[:, i] for i in range(x.shape[1]))
    for k in range(commands.shape[1]):
        delta = commands[:, k, 0] * veh.max_steer
        if steer_model is not None:
            delta = steer_model(delta, NUMPY_OPS)
        nxt = rk2_step(rhs, s, delta, commands[:, k, 1], dt, veh, NUMPY_OPS)
        nxt = nxt[:3] + (np.maximum(nxt[3], 0.0),) + nxt[4:]
        s = tuple(np.where(live[:, k], a, b) for a, b in zip(nxt, s))
    return np.stack(s, axis=1)


def observed_after_delay(obs: dict[str, np.ndarray], pending: np.ndarray, task: TaskSpec,
                         delays: np.ndarray | float | None = None) -> np.ndarray:
    """The kinematic state ``(x, y, psi, v)`` (n, 4) of n observed cars when the delay has run out.

    ``obs`` is a batch of the environment's observations (``pose`` (n, 3), ``speed`` (n, 1));
    ``pending`` (n, K, 2) their last commands sent, oldest first; ``delays`` as in
    :func:`channel_delays`. The prediction every delay-compensating agent makes, on the task's
    nominal car (:func:`predict_through_delay` with the kinematic bicycle).
    """
    pose = np.asarray(obs["pose"], dtype=float)
    speed = np.asarray(obs["speed"], dtype=float).reshape(-1, 1)
    return predict_through_delay(np.concatenate([pose, speed], axis=1), pending, task, delays=delays)
