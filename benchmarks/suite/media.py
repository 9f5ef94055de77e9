"""A GIF of one lap of an agent with the centre line ahead (yellow) and, for the MPC, its
predicted path (green) and the path it tracks (orange) drawn over it, named in the legend.

Frames come from the environment's own ``render_mode="rgb_array"`` renderer with its compact HUD
(one strip at the bottom, so the HUD covers little of the small frame); the overlays are
set every step through ``env.unwrapped.set_overlay`` from the agent's world-frame
``predicted_path`` / ``target_path`` (or its ``overlays()``). Written with Pillow.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["lap_gif", "set_agent_overlays"]



def set_agent_overlays(env: Any, agent: Any) -> None:
    """Copy an agent's predicted path (green) and target path (orange) onto the env's overlays."""
    from mpc_gym.render import PREDICTION_COLOUR, TARGET_COLOUR

    base = env.unwrapped
    overlays = getattr(agent, "overlays", None)
    if callable(overlays):
        for name, (pts, colour) in overlays().items():
            if len(pts):
                base.set_overlay(name, pts, colour)
        return
    for attr, name, colour in (("predicted_path", "prediction", PREDICTION_COLOUR),
                                ("target_path", "target", TARGET_COLOUR)):
        pts = getattr(agent, attr, None)
        if pts is not None and len(pts):
            base.set_overlay(name, np.asarray(pts), colour)


def lap_gif(out_dir: Path, track: str = "lakeside", agent: str = "mpc", plant: str = "dynamic",
            delay: float = 0.1, every: int = 4, size: tuple[int, int] = (480, 360)) -> Path:
    """Drive one lap of ``track`` with ``agent`` and write ``out_dir/<agent>_lap.gif``.

    One frame every ``every`` control steps (``task.control_dt`` each), played back in real time.
    """
    import gymnasium as gym
    from PIL import Image

    import mpc_gym  # noqa: F401
    from agents.evaluation import run_episode
    from agents.registry import make_agent

    env = gym.make("mpc_gym/TrackFollow-v0", track=track, plant=plant, delay=delay, laps=1,
                   render_mode="rgb_array", render_size=size, render_hud="compact")
    frames: list[Any] = []
    counter = {"k": 0}

    def on_step(e: Any, a: Any, obs: dict, info: dict) -> None:
        counter["k"] += 1
        if counter["k"] % every:
            return
        set_agent_overlays(e, a)
        frame = e.render()
        if frame is not None:
            frames.append(Image.fromarray(np.asarray(frame)).convert("P", palette=Image.ADAPTIVE, colors=96))

    control_dt = env.unwrapped.task.control_dt
    try:
        policy = make_agent(agent, env)
        run_episode(policy, env, seed=0, on_step=on_step)
    finally:
        env.close()
    if not frames:
        raise RuntimeError("the renderer produced no frames")
    out = Path(out_dir) / f"{agent}_lap.gif"
    partial = out.with_name(f".{out.name}.part")  # renamed when complete: an interrupt leaves no half GIF
    frames[0].save(partial, format="GIF", save_all=True, append_images=frames[1:],
                   duration=int(1000 * control_dt * every), loop=0, optimize=True)
    os.replace(partial, out)
    return out
