"""Plane geometry shared by the observation wrappers and the agents: frames and polyline curvature.

Written once, for one point set or a batch: every function takes arrays with optional leading
batch axes (``points`` (..., M, 2), poses broadcastable to ``points[..., 0, 0]``). Units: metres
and radians; the car frame has x forward and y left of the pose ``(x, y, psi)``.

The agents' geometry (:mod:`agents.geometry`) re-exports these and adds what only agents use.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wrap_angle", "to_car_frame", "to_world_frame", "segment_turns", "polyline_errors", "turn_curvature",
           "polyline_curvature"]


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (a float or an array) to [-pi, pi), rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _pose(x: float | np.ndarray, y: float | np.ndarray, psi: float | np.ndarray) -> tuple[np.ndarray, ...]:
    """The pose as arrays with a trailing axis to broadcast over a point axis."""
    return tuple(np.asarray(q, dtype=float)[..., None] for q in (x, y, psi))


def to_car_frame(points: np.ndarray, x: float | np.ndarray, y: float | np.ndarray,
                 psi: float | np.ndarray) -> np.ndarray:
    """World points (..., M, 2) into the frame at ``(x, y)`` with heading ``psi`` (m, rad).

    ``x``, ``y``, ``psi`` are scalars or arrays of the leading batch shape of ``points``.

    >>> to_car_frame(np.array([[1.0, 1.0]]), 1.0, 0.0, np.pi / 2).round(12)
    array([[ 1., -0.]])
    """
    p = np.asarray(points, dtype=float)
    x0, y0, h = _pose(x, y, psi)
    c, s = np.cos(h), np.sin(h)
    dx, dy = p[..., 0] - x0, p[..., 1] - y0
    return np.stack((c * dx + s * dy, -s * dx + c * dy), axis=-1)


def to_world_frame(points: np.ndarray, x: float | np.ndarray, y: float | np.ndarray,
                   psi: float | np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_car_frame`: car-frame points (..., M, 2) into the world, m."""
    p = np.asarray(points, dtype=float)
    x0, y0, h = _pose(x, y, psi)
    c, s = np.cos(h), np.sin(h)
    return np.stack((x0 + c * p[..., 0] - s * p[..., 1], y0 + s * p[..., 0] + c * p[..., 1]), axis=-1)


def segment_turns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment headings (..., M-1) rad, turns between segments (..., M-2) rad wrapped to
    [-pi, pi), and segment lengths (..., M-1) m (floored at 1 micrometre) of polylines (..., M, 2)."""
    p = np.asarray(points, dtype=float)
    seg = np.diff(p, axis=-2)
    heading = np.arctan2(seg[..., 1], seg[..., 0])
    length = np.maximum(np.hypot(seg[..., 0], seg[..., 1]), 1e-6)
    turn = wrap_angle(np.diff(heading, axis=-1))
    return heading, turn, length


def polyline_errors(points: np.ndarray, x: np.ndarray, y: np.ndarray, psi: np.ndarray,
                    turns: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Signed cross-track and heading errors of poses against polylines read as chains of arcs.

    ``points`` (n, M, 2) m, M >= 3, the polylines (e.g. an observation's waypoints); ``x``, ``y``,
    ``psi`` (n,) m, m, rad, one pose per polyline. Each chord is read as the circular arc through
    its ends that turns by the turn to the next chord (the last chord takes its predecessor's);
    the pose is projected on the nearest chord, then along that arc's tangent once more, so on a
    sampled circle both errors are exact to a millimetre and a milliradian for offsets of metres.
    Returns ``cte`` (n,) m, positive left of the line, and ``epsi`` (n,) rad, ``psi`` less the
    arc's tangent there, wrapped to [-pi, pi). At the first point the tangent is the one
    :func:`mpc_gym.wrappers.policy_features` uses (first chord less half the turn to the next).
    ``turns``: :func:`segment_turns` of ``points`` when the caller has it already (a feature step does).
    """
    p = np.asarray(points, dtype=float)
    heading, turn, length = segment_turns(p) if turns is None else turns
    turn = np.concatenate([turn, turn[:, -1:]], axis=1)  # (n, M-1): each chord's arc turn
    a, d = p[:, :-1], np.diff(p, axis=1)  # chord starts and vectors, (n, M-1, 2)
    px, py = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    rx, ry = px[:, None] - a[..., 0], py[:, None] - a[..., 1]
    u = np.clip((rx * d[..., 0] + ry * d[..., 1]) / length**2, 0.0, 1.0)  # fraction along each chord
    i = np.argmin((rx - u * d[..., 0]) ** 2 + (ry - u * d[..., 1]) ** 2, axis=1)[:, None]
    u, th, ln, h0 = (np.take_along_axis(q, i, axis=1)[:, 0] for q in (u, turn, length, heading))
    ax, ay, dx, dy = (np.take_along_axis(q, i, axis=1)[:, 0] for q in (a[..., 0], a[..., 1], d[..., 0], d[..., 1]))

    def arc(frac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The arc's point (x, y) and tangent heading at ``frac`` of the chord: a left turn's arc
        bows out to the right of its chord by half the turn times the length times frac (1 - frac)."""
        bow = 0.5 * th * ln * frac * (1.0 - frac)
        return (ax + frac * dx + bow * dy / ln, ay + frac * dy - bow * dx / ln, h0 + (frac - 0.5) * th)

    qx, qy, tangent = arc(u)
    u = np.clip(u + ((px - qx) * np.cos(tangent) + (py - qy) * np.sin(tangent)) / ln, 0.0, 1.0)
    qx, qy, tangent = arc(u)
    cte = -(px - qx) * np.sin(tangent) + (py - qy) * np.cos(tangent)
    return cte, wrap_angle(np.asarray(psi, dtype=float) - tangent)


def turn_curvature(turn: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Curvature at the interior points (..., M-2), 1/m, from :func:`segment_turns`' turns (rad)
    and segment lengths (m): each turn over the mean length of its two segments."""
    return turn / (0.5 * (length[..., 1:] + length[..., :-1]))


def polyline_curvature(points: np.ndarray, ends: bool = False) -> np.ndarray:
    """Signed discrete curvature of polylines (..., M, 2), 1/m: the turn at each interior point
    over the mean length of its two segments, (..., M-2); with ``ends`` the first and last
    values are repeated at the end points, (..., M) (zeros when M < 3).

    On a regular polygon inscribed in a circle of radius R (turn ``theta`` per vertex) it reads
    ``theta / (2 R sin(theta / 2))``, 1/R to within ``theta^2 / 24``.
    """
    p = np.asarray(points, dtype=float)
    m = p.shape[-2]
    if m < 3:
        return np.zeros(p.shape[:-2] + ((m if ends else 0),))
    _, turn, length = segment_turns(p)
    kappa = turn_curvature(turn, length)
    if not ends:
        return kappa
    return np.concatenate((kappa[..., :1], kappa, kappa[..., -1:]), axis=-1)
