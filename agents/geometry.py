"""The agents' geometry: frames, curvature, the braking speed profile and the waypoint path.

One module for what every agent re-typed before: the car-frame transform and polyline curvature
(from :mod:`mpc_gym.geometry`, which the observation wrappers share), the curvature-limited
speed profile with a braking backward pass (:func:`braking_speed_profile`; not to be confused with
:func:`mpc_gym.reference.speed_profile`, the lap-time yardstick), the car-frame :class:`Path` the
MPC samples its targets from, and the cubic fit of the classic controller.

Everything here is plain NumPy and tolerant of degenerate input (fewer than four points,
duplicates, points behind the car, a path that turns past vertical in the car frame): it returns
something sensible instead of raising, because it runs in the middle of an episode.
Units: metres, radians, m/s, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

from mpc_gym.geometry import polyline_curvature, to_car_frame, to_world_frame
from mpc_gym.task import TaskSpec

__all__ = [
    "to_car_frame",
    "to_world_frame",
    "polyline_curvature",
    "along_heading",
    "rear_axle_offset",
    "braking_speed_profile",
    "clean_polyline",
    "Path",
    "fit_poly3",
]


def along_heading(x: float | np.ndarray, y: float | np.ndarray, psi: float | np.ndarray,
                  distance: float) -> tuple:
    """The point ``distance`` m ahead of ``(x, y)`` along the heading ``psi`` (negative: behind)."""
    if np.ndim(psi) == 0:
        return x + distance * math.cos(psi), y + distance * math.sin(psi)
    return x + distance * np.cos(psi), y + distance * np.sin(psi)


def rear_axle_offset(task: TaskSpec) -> float:
    """Distance from the rear axle forward to the observed pose point, m: the centre of gravity's
    ``lr`` on the dynamic plant (its state lives there), 0 on the kinematic one (rear axle)."""
    return task.vehicle.lr if task.plant == "dynamic" else 0.0


def braking_speed_profile(s: np.ndarray, kappa: np.ndarray, v_max: float, a_lat: float, a_brake: float,
                          v_end: float | None = None, a_grip: float | None = None) -> np.ndarray:
    """Speed limit at arc lengths ``s`` (..., M) m of curvature ``kappa`` (..., M) 1/m, in m/s.

    ``min(v_max, sqrt(a_lat / |kappa|))``, capped at ``v_end`` at the last point when given (what
    lies beyond is unknown), then a backward pass so that braking at ``a_brake`` m/s^2 reaches
    every later limit in time: ``v_i <= sqrt(v_{i+1}^2 + 2 a_brake (s_{i+1} - s_i))``.
    With ``a_grip`` (m/s^2) braking shares a friction circle with cornering: the deceleration
    available is ``min(a_brake, sqrt(a_grip^2 - (v^2 kappa)^2))`` (at least 1 m/s^2).
    ``a_lat`` and ``a_grip`` may be arrays shaped as ``kappa`` (grip that changes along the road).
    Leading axes are a batch.
    """
    kappa = np.abs(np.asarray(kappa, dtype=float))
    v = np.minimum(v_max, np.sqrt(a_lat / np.maximum(kappa, 1e-9)))
    if a_grip is not None:
        a_grip = np.broadcast_to(np.asarray(a_grip, dtype=float), kappa.shape)
    if v_end is not None:
        v[..., -1] = np.minimum(v[..., -1], v_end)
    ds = np.diff(np.asarray(s, dtype=float), axis=-1)
    for i in range(v.shape[-1] - 2, -1, -1):
        decel = a_brake
        if a_grip is not None:
            a_y = v[..., i + 1] ** 2 * kappa[..., i + 1]
            g = a_grip[..., i + 1]
            decel = np.minimum(a_brake, np.sqrt(np.maximum(g * g - a_y * a_y, 1.0)))
        v[..., i] = np.minimum(v[..., i], np.sqrt(v[..., i + 1] ** 2 + 2.0 * decel * ds[..., i]))
    return v


def clean_polyline(points: np.ndarray, min_step: float = 1e-3) -> np.ndarray:
    """Drop non-finite rows and points closer than ``min_step`` m to their predecessor."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return p
    keep = [0]
    for i in range(1, len(p)):
        if np.hypot(*(p[i] - p[keep[-1]])) >= min_step:
            keep.append(i)
    return p[keep]


class Path:
    """A polyline in the car frame parametrised by arc length ``s`` (m, 0 at its first point).

    With fewer than two usable points it is the straight line ahead of the car. Beyond its ends
    it continues straight along the end headings.
    """

    def __init__(self, points: np.ndarray) -> None:
        p = clean_polyline(points)
        if len(p) < 2:
            start = p[0] if len(p) else np.zeros(2)
            p = np.vstack((start, start + (10.0, 0.0)))
        seg = np.diff(p, axis=0)
        ds = np.hypot(seg[:, 0], seg[:, 1])
        self.points = p
        self.s = np.concatenate(([0.0], np.cumsum(ds)))
        head = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        # Keep the car-frame headings near zero at the start (the car looks along +x).
        head -= 2.0 * math.pi * round(head[0] / (2.0 * math.pi))
        self.segment_heading = head
        # Heading at the points: average of the adjacent segments.
        node = np.empty(len(p))
        node[0], node[-1] = head[0], head[-1]
        node[1:-1] = 0.5 * (head[:-1] + head[1:])
        self.heading = node
        self.length = float(self.s[-1])

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (x, y) and heading at arc lengths ``s`` (extrapolated straight at the ends)."""
        s = np.asarray(s, dtype=float)
        x = np.interp(s, self.s, self.points[:, 0])
        y = np.interp(s, self.s, self.points[:, 1])
        h = np.interp(s, self.s, self.heading)
        before = s < 0.0
        after = s > self.length
        if np.any(before):
            d = s[before]
            x[before] = self.points[0, 0] + d * math.cos(self.heading[0])
            y[before] = self.points[0, 1] + d * math.sin(self.heading[0])
        if np.any(after):
            d = s[after] - self.length
            x[after] = self.points[-1, 0] + d * math.cos(self.heading[-1])
            y[after] = self.points[-1, 1] + d * math.sin(self.heading[-1])
        return x, y, h

    def project(self, x: float, y: float) -> float:
        """Arc length of the point of the polyline nearest to (x, y) (segments and extensions)."""
        a = self.points[:-1]
        seg = np.diff(self.points, axis=0)
        l2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12)
        t = np.einsum("ij,ij->i", (x, y) - a, seg) / l2
        t_in = np.clip(t, 0.0, 1.0)
        # Allow extension before the first and after the last segment.
        t_in[0] = min(t[0], 1.0)
        t_in[-1] = max(t[-1], 0.0) if len(t) > 1 else t[-1]
        foot = a + t_in[:, None] * seg
        d2 = np.einsum("ij,ij->i", foot - (x, y), foot - (x, y))
        i = int(np.argmin(d2))
        return float(self.s[i] + t_in[i] * math.sqrt(l2[i]))

    def curvature(self) -> np.ndarray:
        """Curvature at the points, 1/m (:func:`polyline_curvature` with the end values repeated,
        lightly smoothed with a [1/4, 1/2, 1/4] kernel from five points on)."""
        n = len(self.points)
        kappa = polyline_curvature(self.points, ends=True)
        if n >= 5:
            kernel = np.array([0.25, 0.5, 0.25])
            inner = np.convolve(kappa, kernel, mode="same")
            kappa[1:-1] = inner[1:-1]
        return kappa


def fit_poly3(points: np.ndarray) -> np.ndarray:
    """Least-squares cubic ``y = c0 + c1 x + c2 x^2 + c3 x^3`` to car-frame points, (4,) low first.

    Uses the leading part of the path that still runs forward (x increasing), so a hairpin or a
    path past vertical does not wreck the fit; with fewer than four such points the degree drops
    (a line through two points, a constant through one, y = 0 with none).
    """
    p = clean_polyline(points)
    coeffs = np.zeros(4)
    if len(p) == 0:
        return coeffs
    # Leading monotone part.
    end = 1
    while end < len(p) and p[end, 0] > p[end - 1, 0] + 1e-6:
        end += 1
    p = p[:end]
    deg = min(3, len(p) - 1)
    if deg <= 0:
        coeffs[0] = p[0, 1]
        return coeffs
    scale = max(float(np.max(np.abs(p[:, 0]))), 1.0)
    xs = p[:, 0] / scale
    try:
        c = np.polynomial.polynomial.polyfit(xs, p[:, 1], deg)
    except (np.linalg.LinAlgError, ValueError):
        coeffs[0] = float(np.mean(p[:, 1]))
        return coeffs
    coeffs[: deg + 1] = c / scale ** np.arange(deg + 1)
    if not np.all(np.isfinite(coeffs)):
        return np.zeros(4)
    return coeffs
