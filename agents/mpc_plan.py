"""The previous plan moved forward in time: what the MPC agents start their next solve from.

A plan is made of ``N`` stages of ``dt`` seconds; the agent acts every ``control_dt`` seconds, so
by the next solve the plan made ``age`` solves ago has run ``control_dt * (age + 1) / dt`` stages
(:func:`stages_elapsed`). :func:`shift_plan` reads any per-stage table (controls, speeds, ...)
at those later stages, held at its last row past the end: the warm start of the controls, the
speeds that place the stages along the path, the steering that gives the curvature the car will
drive. Both MPC agents (:mod:`agents.mpc`, :mod:`agents.mpcc`) use these; units as the table's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["stages_elapsed", "shift_plan"]


def stages_elapsed(control_dt: float, plan_age: int, dt: float) -> float:
    """Stages of ``dt`` s a plan made ``plan_age`` solves ago has run at the next solve, one
    control period of ``control_dt`` s after the last (fractional)."""
    return control_dt * (plan_age + 1) / dt


def shift_plan(table: np.ndarray, shift: float, n: int | None = None) -> np.ndarray:
    """``table`` (M,) or (M, k) per stage, read at stages ``0 + shift, ..., n - 1 + shift``
    (linear between stages, the last row held past the end); ``n`` defaults to M rows."""
    t = np.asarray(table, dtype=float)
    idx = np.arange(t.shape[0])
    grid = np.arange(t.shape[0] if n is None else n) + shift
    if t.ndim == 1:
        return np.interp(grid, idx, t)
    return np.column_stack([np.interp(grid, idx, t[:, j]) for j in range(t.shape[1])])
