"""Write a screenshot of the environment: a short drive, the reference ahead and a predicted path.

    python benchmarks/render_demo.py                      # docs/screenshot.png: the MPC on "lakeside"
    python benchmarks/render_demo.py --track technical --camera track --out /tmp/shot.png
    python benchmarks/render_demo.py --agent pursuit      # no MPC: the pure-pursuit baseline drives
    python benchmarks/render_demo.py --time               # ms per rgb_array frame, both cameras

With ``--agent mpc`` (default) the car is driven by ``agents.mpc.MPCAgent`` and its overlays
(predicted path in green, fitted reference) are drawn. With ``--agent pursuit`` a pure-pursuit
baseline (``agents.pure_pursuit``) drives and the green "prediction" is the kinematic model rolled forward 1.5 s under
the current command. Both go through ``env.unwrapped.set_overlay``, the API any agent can use.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import numpy as np

from mpc_gym.render import PREDICTION_COLOUR

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless: no window is ever opened


def pursuit_driver(env: Any, target_speed: float) -> Any:
    """The project's pure-pursuit baseline, capped at ``target_speed`` m/s."""
    from dataclasses import replace

    from agents.pure_pursuit import PurePursuitAgent, PurePursuitConfig

    return PurePursuitAgent.for_env(env, replace(PurePursuitConfig(), v_max=target_speed))


def predicted_path(obs: dict[str, np.ndarray], action: np.ndarray, vehicle: Any, horizon: float = 1.5) -> np.ndarray:
    """(P, 2) kinematic rollout of ``action`` held for ``horizon`` s from the observed pose, m."""
    from mpc_gym.vehicle import SCALAR_OPS, kinematic_step

    state = (*(float(c) for c in obs["pose"]), float(obs["speed"][0]))
    dt = 0.1
    points = [state[:2]]
    for _ in range(int(round(horizon / dt))):
        state = kinematic_step(state, float(action[0]) * vehicle.max_steer, float(action[1]), dt, vehicle, SCALAR_OPS)
        points.append(state[:2])
    return np.asarray(points, dtype=float)


def write_screenshot(
    out: str | Path = "docs/screenshot.png",
    *,
    track: Any = "lakeside",
    steps: int = 280,
    camera: str = "follow",
    size: tuple[int, int] = (800, 600),
    target_speed: float = 20.0,
    agent: str = "mpc",
) -> Path:
    """Drive ``steps`` control steps (`mpc_gym.task.CONTROL_DT` each) and save the last frame as a PNG; returns its path.

    ``agent``: ``"mpc"`` (agents.mpc.MPCAgent) or ``"pursuit"`` (pure pursuit at ``target_speed`` m/s).
    """
    if agent not in ("mpc", "pursuit"):
        raise ValueError(f"agent must be 'mpc' or 'pursuit', got {agent!r}")
    import gymnasium as gym
    import pygame

    import mpc_gym  # noqa: F401  (registers the environment)

    env = gym.make("mpc_gym/TrackFollow-v0", track=track, render_mode="rgb_array", render_size=size, camera=camera)
    base = env.unwrapped
    vehicle = base.vehicle
    obs, _ = env.reset(seed=0)
    mpc = None
    if agent == "mpc":
        from agents.mpc import MPCAgent

        mpc = MPCAgent.for_env(env)
        driver = mpc
    else:
        driver = pursuit_driver(env, target_speed)
    action = np.zeros(2, dtype=np.float32)
    for _ in range(steps):
        action, _ = driver.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    if mpc is not None:
        for name, (points, colour) in mpc.overlays().items():
            base.set_overlay(name, points, colour)
    else:
        base.set_overlay("prediction", predicted_path(obs, action, vehicle), PREDICTION_COLOUR)
    frame = env.render()
    env.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pygame.image.save(pygame.image.frombuffer(frame.tobytes(), (frame.shape[1], frame.shape[0]), "RGB"), str(out))
    return out


def time_frames(track: Any = "lakeside", frames: int = 400, size: tuple[int, int] = (800, 600)) -> dict[str, float]:
    """Mean milliseconds per ``env.render()`` (``rgb_array``) frame of each camera on a drive.

    Frames of a real drive (trail, 20 reference points, a 16-point prediction overlay); only the
    ``render`` calls are timed, the first ones (which build the tile cache) included.
    """
    import time

    import gymnasium as gym

    import mpc_gym  # noqa: F401

    result = {}
    for camera in ("follow", "track"):
        env = gym.make("mpc_gym/TrackFollow-v0", track=track, render_mode="rgb_array", render_size=size, camera=camera)
        base = env.unwrapped
        vehicle = base.vehicle
        driver = pursuit_driver(env, 15.0)
        obs, _ = env.reset(seed=0)
        elapsed = 0.0
        for _ in range(frames):
            action, _ = driver.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            base.set_overlay("prediction", predicted_path(obs, action, vehicle), PREDICTION_COLOUR)
            start = time.perf_counter()
            env.render()
            elapsed += time.perf_counter() - start
            if terminated or truncated:
                obs, _ = env.reset()
                driver.reset()
        env.close()
        result[camera] = elapsed / frames * 1e3
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/screenshot.png", help="PNG to write")
    parser.add_argument("--track", default="lakeside", help="built-in name or CSV path")
    parser.add_argument("--steps", type=int, default=280, help="control steps to drive first (mpc_gym.task.CONTROL_DT each)")
    parser.add_argument("--camera", choices=("follow", "track"), default="follow")
    parser.add_argument("--agent", choices=("mpc", "pursuit"), default="mpc", help="who drives")
    parser.add_argument("--time", action="store_true", help="print ms per rgb_array frame instead")
    args = parser.parse_args()
    if args.time:
        for camera, ms in time_frames(args.track).items():
            print(f"{camera:>6} camera: {ms:.2f} ms per 800x600 rgb_array frame")
        return
    print(write_screenshot(args.out, track=args.track, steps=args.steps, camera=args.camera, agent=args.agent))


if __name__ == "__main__":
    main()
