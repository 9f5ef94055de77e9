"""Checks of the waypoints and widths a :class:`mpc_gym.track.Track` is built from (m).

Each function raises a ``ValueError`` that says what was wrong and how to fix it, before
anything is fitted. Messages name a waypoint by its label: ``"waypoint <i>"`` (counting from
0, as the array does) unless the caller gives ``labels`` (:meth:`Track.from_csv` passes
``"line <k>"``, the file line as an editor shows it):

* :func:`as_waypoints`: ``(N, 2)`` finite real points;
* :func:`as_width`: a scalar or one strictly positive, finite width per waypoint;
* :func:`repeat_mask`: which points are not repeats (consecutive duplicates, a repeated closing point);
* :func:`drop_repeats`: those repeats removed, then at least 4 distinct, non-collinear points required;
* :func:`check_fold_backs`: no waypoint where the path turns back on itself;
* :func:`check_closed`: the last point is near the first (a file that stops short is an open path).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..checks import real_array
from ..geometry import segment_turns

__all__ = ["as_waypoints", "as_width", "repeat_mask", "drop_repeats", "check_fold_backs", "check_closed",
           "FOLD_BACK_TURN", "OPEN_GAP_RATIO"]

FOLD_BACK_TURN = 135.0
"""A waypoint where the path turns by more than this (degrees) folds back: the next segment
heads back within 45 degrees of the way the path came. A square's corners turn 90, a
triangle's 120; the shipped circuits' waypoints turn at most 44."""

OPEN_GAP_RATIO = 3.0
"""A path is open when its last point is farther from its first than this many times the
median spacing of the points, and farther than any two consecutive points are apart."""

_REPEAT_TOL = 1e-3
"""Points closer than this share of the median spacing to the previous point are repeats."""


def _label(labels: Sequence[str] | None, i: int) -> str:
    return f"waypoint {i}" if labels is None else labels[i]


def as_waypoints(xy: np.ndarray | Sequence[Sequence[float]], labels: Sequence[str] | None = None) -> np.ndarray:
    """Waypoints as a new float ``(N, 2)`` array, m; rejects other shapes, non-numbers and NaN/inf."""
    pts = real_array(xy, "track waypoints")
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"track waypoints must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise ValueError(f"track {_label(labels, bad)} is not finite ({pts[bad].tolist()}); remove or fix it")
    return pts


def as_width(value: float | Sequence[float] | np.ndarray, n_points: int, which: str,
             labels: Sequence[str] | None = None) -> np.ndarray:
    """Validate a width argument (scalar or one per waypoint) and return it per waypoint, m."""
    arr = real_array(value, which)
    if arr.ndim == 0:
        arr = np.full(n_points, float(arr))
    elif arr.shape != (n_points,):
        raise ValueError(
            f"{which} must be a scalar or have one value per waypoint ({n_points}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{which} contains NaN or inf (at {_label(labels, bad)}); give finite widths in metres")
    if np.any(arr <= 0.0):
        bad = int(np.flatnonzero(arr <= 0.0)[0])
        raise ValueError(
            f"{which} must be strictly positive (m), got {arr[bad]!r} at {_label(labels, bad)}; "
            "every point of the track needs road on both sides of the centre line"
        )
    return arr


def repeat_mask(pts: np.ndarray) -> np.ndarray:
    """Bool mask of the points to keep: not a repeat of the previous one, not a repeated closing point.

    Points closer than 0.1 % of the median spacing to the previous one count as repeats (they
    would only put a kink in the curve), and so do trailing points that close onto the first.
    """
    keep = np.ones(len(pts), dtype=bool)
    if len(pts) < 2:
        return keep
    gaps = np.hypot(*np.diff(pts, axis=0).T)
    positive = gaps[gaps > 0.0]
    tol = _REPEAT_TOL * float(np.median(positive)) if len(positive) else 0.0
    keep[1:] = gaps > tol
    kept = np.flatnonzero(keep)
    k = len(kept) - 1
    while k > 0 and math.hypot(*(pts[kept[k]] - pts[0])) <= tol:
        keep[kept[k]] = False
        k -= 1
    return keep


def drop_repeats(pts: np.ndarray, wl: np.ndarray,
                 wr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Drop repeats (:func:`repeat_mask`); check what is left can be a loop.

    Returns the kept points, their widths and their indices in the input; raises if fewer
    than 4 distinct points remain or they are collinear.
    """
    n_in = len(pts)
    index = np.flatnonzero(repeat_mask(pts))
    pts, wl, wr = pts[index], wl[index], wr[index]
    if len(pts) < 4:
        raise ValueError(
            f"a closed track needs at least 4 distinct waypoints, got {len(pts)} "
            f"(from {n_in} given, after dropping repeated points)"
        )
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise ValueError("track waypoints are collinear: a closed loop needs points that enclose an area")
    return pts, wl, wr, index


def check_fold_backs(pts: np.ndarray, labels: Sequence[str] | None = None) -> None:
    """ValueError at the first waypoint of the closed loop ``pts`` (distinct points) that folds back.

    A fold-back turns by more than `FOLD_BACK_TURN` degrees at one waypoint; the curve through
    it would loop or cusp there (and smoothing would only hide that the data go backwards).
    """
    # The turn at each point of the loop: the polyline from the last point round to the first.
    _, turns, _ = segment_turns(np.concatenate([pts[-1:], pts, pts[:1]]))
    turn = np.degrees(np.abs(turns))
    if np.any(turn > FOLD_BACK_TURN):
        i = int(np.flatnonzero(turn > FOLD_BACK_TURN)[0])
        raise ValueError(
            f"the centre line folds back at {_label(labels, i)} ({pts[i, 0]:g}, {pts[i, 1]:g}): it turns by "
            f"{turn[i]:.0f} degrees there (more than {FOLD_BACK_TURN:g}), so the path goes back the way it "
            "came; remove or reorder the points that go backwards"
        )


def check_closed(pts: np.ndarray, labels: Sequence[str] | None = None) -> None:
    """ValueError if the path ``pts`` (distinct points) is open: see `OPEN_GAP_RATIO`."""
    gaps = np.hypot(*np.diff(pts, axis=0).T)
    spacing = float(np.median(gaps))
    end_gap = math.hypot(*(pts[-1] - pts[0]))
    if end_gap > OPEN_GAP_RATIO * spacing and end_gap > float(gaps.max()):
        raise ValueError(
            f"the path looks open: its last point ({_label(labels, len(pts) - 1)}) is {end_gap:.1f} m from its "
            f"first ({_label(labels, 0)}), while the points are {spacing:.1f} m apart (median; the widest gap "
            f"between consecutive points is {gaps.max():.1f} m). Add the missing points, or pass close=True "
            "(Track.from_csv(path, close=True), make_track(path, close=True)) to join the ends with a straight"
        )
