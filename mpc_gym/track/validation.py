"""Checks of the waypoints and widths a :class:`mpc_gym.track.Track` is built from (m).

Each function raises a ``ValueError`` that says what was wrong and how to fix it, before
anything is fitted:

* :func:`as_waypoints`: ``(N, 2)`` finite points;
* :func:`as_width`: a scalar or one strictly positive, finite width per waypoint;
* :func:`drop_repeats`: consecutive duplicates and a repeated closing point removed, then at
  least 4 distinct, non-collinear points required.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["as_waypoints", "as_width", "drop_repeats"]


def as_waypoints(xy: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """Waypoints as a new float ``(N, 2)`` array, m; rejects other shapes and NaN/inf."""
    pts = np.array(xy, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"track waypoints must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise ValueError(f"track waypoint {bad} is not finite ({pts[bad].tolist()}); remove or fix it")
    return pts


def as_width(value: float | Sequence[float] | np.ndarray, n_points: int, which: str) -> np.ndarray:
    """Validate a width argument (scalar or one per waypoint) and return it per waypoint, m."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n_points, float(arr))
    elif arr.shape != (n_points,):
        raise ValueError(
            f"{which} must be a scalar or have one value per waypoint ({n_points}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{which} contains NaN or inf; give finite widths in metres")
    if np.any(arr <= 0.0):
        bad = int(np.flatnonzero(arr <= 0.0)[0])
        raise ValueError(
            f"{which} must be strictly positive (m), got {arr[bad]!r} at waypoint {bad}; "
            "every point of the track needs road on both sides of the centre line"
        )
    return arr


def drop_repeats(pts: np.ndarray, wl: np.ndarray,
                 wr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop consecutive duplicates and a repeated closing point; check what is left is a loop.

    Points closer than 0.1 % of the median spacing to the previous one count as repeats (they
    would only put a kink in the curve). Returns the kept points and their widths; raises if
    fewer than 4 distinct points remain or they are collinear.
    """
    n_in = len(pts)
    if n_in >= 2:
        gaps = np.hypot(*np.diff(pts, axis=0).T)
        positive = gaps[gaps > 0.0]
        tol = 1e-3 * float(np.median(positive)) if len(positive) else 0.0
        keep = np.ones(n_in, dtype=bool)
        keep[1:] = gaps > tol
        pts, wl, wr = pts[keep], wl[keep], wr[keep]
        while len(pts) > 1 and math.hypot(*(pts[-1] - pts[0])) <= tol:
            pts, wl, wr = pts[:-1], wl[:-1], wr[:-1]
    if len(pts) < 4:
        raise ValueError(
            f"a closed track needs at least 4 distinct waypoints, got {len(pts)} "
            f"(from {n_in} given, after dropping repeated points)"
        )
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise ValueError("track waypoints are collinear: a closed loop needs points that enclose an area")
    return pts, wl, wr
