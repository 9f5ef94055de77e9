"""The one evaluation loop for every agent: drive one episode, measure it, return a plain record.

Any agent with stable-baselines3's ``predict(obs, state, episode_start, deterministic)`` works
(the MPC, PPO and pure-pursuit agents of this package, or an SB3 model). The loop reads the
metrics from the environment's ``info`` only (and the pose from the observation, for path
plots), so every agent is measured the same way.

Units: metres, seconds, m/s. A record is a dict of plain Python values (JSON-ready); the
per-step trace is returned beside it as NumPy arrays.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

__all__ = ["start_options", "solve_summary", "run_episode", "TRACE_FIELDS"]

TRACE_FIELDS = ("t", "s", "distance", "cte", "speed", "x", "y", "psi", "steering", "throttle")
"""Per-step trace columns: time (s), arc length (m), unwrapped distance along the centre line
(m), signed cross-track error (m), speed (m/s), pose x, y (m), psi (rad), and the actuators
acting (normalised)."""


def start_options(seed: int, lateral: float = 0.5, heading: float = 0.03) -> dict[str, float]:
    """Reproducible start perturbation for ``env.reset(options=...)`` from ``seed``.

    On the start line at rest, offset sideways uniformly within ``+-lateral`` m and turned within
    ``+-heading`` rad. Seed 0 starts exactly on the centre line.
    """
    if seed == 0:
        return {"s": 0.0, "n": 0.0, "heading": 0.0, "speed": 0.0}
    rng = np.random.default_rng(seed)
    return {"s": 0.0, "n": float(rng.uniform(-lateral, lateral)),
            "heading": float(rng.uniform(-heading, heading)), "speed": 0.0}


def solve_summary(agent: Any) -> tuple[dict[str, float] | None, int, dict[str, Any] | None]:
    """``(solve_ms, failures, raw)`` from an agent's ``solve_stats()`` if it has a solver.

    ``solve_ms`` is ``{"median", "p99", "max"}`` in ms (None for agents without a solver);
    ``failures`` counts the solver fallbacks (shifted plan or safe braking) plus solves that
    reported failure; ``raw`` is the agent's full summary (or None).
    """
    stats_fn = getattr(agent, "solve_stats", None)
    if stats_fn is None:
        return None, 0, None
    raw = stats_fn()
    if not raw or not raw.get("solves"):
        return None, 0, _plain(raw)

    def ms(key: str) -> float | None:
        value = raw.get(key)
        return None if value is None or not math.isfinite(value) else float(value)

    solve_ms = {"median": ms("median_ms"), "p99": ms("p99_ms"), "max": ms("max_ms")}
    fallbacks = int(raw.get("fallbacks", 0)) + int(raw.get("brakes", 0))
    failures = max(fallbacks, int(raw.get("failures", 0)))
    return solve_ms, failures, _plain(raw)


def _plain(value: Any) -> Any:
    """NumPy scalars and containers to plain Python (for JSON)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def run_episode(
    agent: Any,
    env: Any,
    *,
    seed: int = 0,
    options: dict[str, Any] | None = None,
    on_step: Callable[[Any, Any, dict, dict], None] | None = None,
    stall_time: float | None = 30.0,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Drive ``agent`` on ``env`` for one episode; return ``(record, trace)``.

    ``env.reset(seed=seed, options=options or start_options(seed))``, then ``agent.predict``
    (with ``episode_start`` true on the first step, after ``agent.reset()`` when it has one)
    until the episode terminates or truncates. ``on_step(env, agent, obs, info)`` is called after
    every step (rendering, overlays). With ``stall_time`` (s), the episode also ends when the car
    has gained less than 1 m along the track over the last ``stall_time`` seconds (``stalled``).

    The record holds: ``laps_completed``, ``lap_times`` (s), ``best_lap_time`` (s or None),
    ``mean_speed`` (m/s, time average), ``mean_abs_cte``, ``rms_cte``, ``max_abs_cte`` (m),
    ``off_track`` (bool), ``stalled`` (bool), ``completion`` (fraction of ``laps`` laps driven, 0-1), ``distance``
    (m along the centre line), ``sim_time`` (s), ``steps``, ``wall_time`` (s), ``solve_ms``,
    ``failures``, ``solver`` (raw solver statistics or None). The trace has :data:`TRACE_FIELDS`.
    """
    base = env.unwrapped
    if hasattr(agent, "reset"):
        agent.reset()
    if hasattr(agent, "reset_stats"):
        agent.reset_stats()
    obs, info = env.reset(seed=seed, options=options if options is not None else start_options(seed))
    length = float(base.track.length)
    rows: list[tuple[float, ...]] = []
    distance = 0.0
    s_prev = float(info["s"])

    def record_row(o: dict, inf: dict) -> None:
        pose = np.asarray(o["pose"], dtype=float).ravel()
        rows.append((float(inf["time"]), float(inf["s"]), distance, float(inf["cte"]), float(inf["speed"]),
                     pose[0], pose[1], pose[2], float(np.asarray(o["steering"]).ravel()[0]),
                     float(np.asarray(o["throttle"]).ravel()[0])))

    record_row(obs, info)
    episode_start = np.array([True])
    terminated = truncated = stalled = False
    stall_steps = int(round(stall_time / float(base.control_dt))) if stall_time else 0
    wall0 = time.perf_counter()
    while not (terminated or truncated or stalled):
        action, _ = agent.predict(obs, state=None, episode_start=episode_start, deterministic=True)
        episode_start = np.array([False])
        obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32).reshape(2))
        s_now = float(info["s"])
        distance += (s_now - s_prev + 0.5 * length) % length - 0.5 * length
        s_prev = s_now
        record_row(obs, info)
        if on_step is not None:
            on_step(env, agent, obs, info)
        if stall_steps and len(rows) > stall_steps and distance - rows[-1 - stall_steps][2] < 1.0:
            stalled = True
    wall = time.perf_counter() - wall0

    trace = {name: np.asarray(col, dtype=float) for name, col in zip(TRACE_FIELDS, zip(*rows))}
    cte = trace["cte"][1:] if len(rows) > 1 else trace["cte"]
    speed = trace["speed"][1:] if len(rows) > 1 else trace["speed"]
    lap_times = [float(t) for t in info["lap_times"]]
    laps_target = int(getattr(base, "laps", max(len(lap_times), 1)))
    solve_ms, failures, raw = solve_summary(agent)
    record = {
        "laps_completed": int(info["lap"]),
        "lap_times": lap_times,
        "best_lap_time": min(lap_times) if lap_times else None,
        "mean_speed": float(np.mean(speed)),
        "mean_abs_cte": float(np.mean(np.abs(cte))),
        "rms_cte": float(np.sqrt(np.mean(cte**2))),
        "max_abs_cte": float(np.max(np.abs(cte))),
        "off_track": bool(info["off_track"]),
        "stalled": bool(stalled),
        "completion": float(min(max(distance / (laps_target * length), 0.0), 1.0)),
        "distance": float(distance),
        "sim_time": float(info["time"]),
        "steps": len(rows) - 1,
        "wall_time": float(wall),
        "solve_ms": solve_ms,
        "failures": int(failures),
        "solver": raw,
    }
    return record, trace
