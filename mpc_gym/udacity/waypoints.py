"""Waypoints both ways: the simulator's six, and this package's observation layout.

The simulator sends six consecutive waypoints of its track per telemetry, starting with the one
behind the car; this package's agents read ``waypoint_count`` centre-line points
``waypoint_spacing`` apart from the car's projection on (:class:`mpc_gym.task.TaskSpec`).

* :class:`SimulatorWaypoints` (the simulator's side): a track's waypoint list and the six the
  simulator would send at an arc length; the lake track's own 70 waypoints, any other track's
  centre line sampled every :data:`SIM_WAYPOINT_SPACING`.
* :class:`WaypointMemory` (the controller's side): the waypoints are fixed points of the track,
  sent again every lap, so the controller remembers which follows which; from the second lap on
  it sees as far ahead as the environment's observation does.
* :func:`resample_ahead`: an interpolating cubic through such points (as the track itself is
  one), sampled in the observation's layout from the car's projection on, continued straight
  along the end tangent beyond the last point.

Units: metres.
"""

from __future__ import annotations

import math

import numpy as np

from ..track import Track, read_waypoint_csv
from ..track.shipped import LAKE_TRACK, shipped_track_file, shipped_track_name

__all__ = ["SIM_POINTS", "SIM_WAYPOINT_SPACING", "SimulatorWaypoints", "WaypointMemory", "resample_ahead"]

SIM_POINTS = 6
"""Waypoints per telemetry: the one behind the car and the five after it."""
SIM_WAYPOINT_SPACING = 16.0
"""Spacing of the waypoints sent for a track without its own list, m (the lake file's mean, 16.2 m)."""
_FINE_STEP = 0.25
"""Step of the arc-length table of :func:`resample_ahead`, m."""
_KEY_DIGITS = 2
"""A waypoint is remembered by its coordinates rounded to this many decimals (cm)."""


def _lake_points() -> np.ndarray:
    from importlib import resources

    with resources.as_file(shipped_track_file(LAKE_TRACK)) as path:
        return np.asarray(read_waypoint_csv(path)[0], dtype=float)


class SimulatorWaypoints:
    """A track's waypoint list, as the simulator holds it, and the six it sends at each step.

    ``points`` (K, 2) m in the direction of travel; default: the lake track's own waypoints when
    ``track`` is the shipped ``lake``, else the centre line every :data:`SIM_WAYPOINT_SPACING`.
    Each point's arc length on ``track`` is measured once.
    """

    def __init__(self, track: Track, points: np.ndarray | None = None) -> None:
        if points is None:
            if track.name == shipped_track_name(LAKE_TRACK):
                points = _lake_points()
            else:
                k = max(SIM_POINTS, int(round(track.length / SIM_WAYPOINT_SPACING)))
                points = track.position(np.arange(k) * track.length / k)
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(pts) < SIM_POINTS or not np.all(np.isfinite(pts)):
            raise ValueError(f"the simulator's waypoint list needs at least {SIM_POINTS} finite points, got {len(pts)}")
        self.track = track
        s = np.array([track.project(float(px), float(py))[0] for px, py in pts]) % track.length
        order = np.argsort(s, kind="stable")
        self.points = pts[order]
        """The waypoints (K, 2) m, ordered along the track."""
        self.s = s[order]
        """Their arc lengths on the track, m, increasing."""

    def around(self, s: float) -> np.ndarray:
        """The :data:`SIM_POINTS` waypoints sent at arc length ``s`` (m): the last one at or behind
        ``s``, then the next ones (wrapping past the start line)."""
        i = int(np.searchsorted(self.s, float(s) % self.track.length, side="right")) - 1  # -1: behind the first
        idx = (i + np.arange(SIM_POINTS)) % len(self.points)
        return self.points[idx]


def _key(point: np.ndarray | tuple[float, float]) -> tuple[float, float]:
    return (round(float(point[0]), _KEY_DIGITS), round(float(point[1]), _KEY_DIGITS))


class WaypointMemory:
    """Which waypoint follows which, learnt from the simulator's frames of consecutive waypoints.

    :meth:`remember` a frame's points (in the order sent); :meth:`chain` walks from a frame's first
    point back over up to ``back`` remembered predecessors and forward over the remembered
    successors, until ``ahead`` m of chord past the first point are covered, the list runs out,
    or it comes round to a point it has already taken (a whole lap).
    """

    def __init__(self) -> None:
        self._next: dict[tuple[float, float], np.ndarray] = {}
        self._prev: dict[tuple[float, float], np.ndarray] = {}

    def __len__(self) -> int:
        return len(set(self._next) | set(self._prev))

    def clear(self) -> None:
        """Forget every waypoint."""
        self._next.clear()
        self._prev.clear()

    def remember(self, points: np.ndarray) -> None:
        """Record the successions of consecutive ``points`` (P, 2) m."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        for a, b in zip(pts[:-1], pts[1:]):
            if _key(a) != _key(b):
                self._next[_key(a)] = b.copy()
                self._prev[_key(b)] = a.copy()

    def chain(self, points: np.ndarray, ahead: float, back: int = 4) -> np.ndarray:
        """``points`` (P, 2) extended by what is remembered around them, (Q, 2) m in order."""
        pts = [p for p in np.asarray(points, dtype=float).reshape(-1, 2)]
        if not pts:
            return np.zeros((0, 2))
        seen = {_key(p) for p in pts}
        before: list[np.ndarray] = []
        p = pts[0]
        for _ in range(back):
            q = self._prev.get(_key(p))
            if q is None or _key(q) in seen:
                break
            before.insert(0, q)
            seen.add(_key(q))
            p = q
        covered = float(np.sum(np.hypot(*np.diff(np.asarray(pts), axis=0).T))) if len(pts) > 1 else 0.0
        p = pts[-1]
        while covered < ahead:
            q = self._next.get(_key(p))
            if q is None or _key(q) in seen:
                break
            covered += float(np.hypot(*(q - p)))
            pts.append(q)
            seen.add(_key(q))
            p = q
        return np.asarray(before + pts)


def _distinct(points: np.ndarray, min_step: float = 1e-3) -> np.ndarray:
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 2:
        return p
    keep = np.concatenate(([True], np.hypot(*np.diff(p, axis=0).T) >= min_step))
    return p[keep]


def _natural_cubic(u: np.ndarray, p: np.ndarray, uu: np.ndarray) -> np.ndarray:
    """The natural cubic spline through points ``p`` (n, 2) at parameters ``u`` (n,), increasing,
    evaluated at ``uu`` (k,): (k, 2). A line for n = 2."""
    n = len(u)
    h = np.diff(u)
    m = np.zeros((n, 2))  # second derivatives; zero at the ends
    if n > 2:
        a = np.zeros((n - 2, n - 2))
        i = np.arange(n - 2)
        a[i, i] = 2.0 * (h[:-1] + h[1:])
        a[i[1:], i[:-1]] = h[1:-1]
        a[i[:-1], i[1:]] = h[1:-1]
        slope = np.diff(p, axis=0) / h[:, None]
        m[1:-1] = np.linalg.solve(a, 6.0 * np.diff(slope, axis=0))
    k = np.clip(np.searchsorted(u, uu, side="right") - 1, 0, n - 2)
    t = (uu - u[k])[:, None]
    hk = h[k][:, None]
    b = (p[k + 1] - p[k]) / hk - hk * (2.0 * m[k] + m[k + 1]) / 6.0
    return p[k] + t * (b + t * (0.5 * m[k] + t * (m[k + 1] - m[k]) / (6.0 * hk)))


def resample_ahead(points: np.ndarray, x: float, y: float, psi: float, count: int, spacing: float) -> np.ndarray:
    """``count`` points (count, 2) m, ``spacing`` m apart along a cubic through ``points``, from the
    projection of the car at ``(x, y)`` on it on.

    ``points`` (P, 2) m in the direction of travel: the natural cubic spline through them in
    chord length (a line through 2), sampled every 0.25 m; beyond its last point the path
    goes on straight along its end tangent. With no usable point the path is the straight line
    ahead of the car along ``psi`` (rad).
    """
    p = _distinct(points)
    if len(p) == 0:
        p = np.array([[x, y], [x + math.cos(psi), y + math.sin(psi)]])
    elif len(p) == 1:
        p = np.vstack((p, p + (math.cos(psi), math.sin(psi))))
    u = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))))
    n = max(2, int(math.ceil(u[-1] / _FINE_STEP)) + 1)
    uu = np.linspace(0.0, u[-1], n)
    fine = _natural_cubic(u, p, uu)
    seg = np.diff(fine, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    s_fine = np.concatenate(([0.0], np.cumsum(seg_len)))
    # The car's projection: the nearest point of the nearest segment.
    l2 = np.maximum(seg_len**2, 1e-12)
    t = np.clip(((x - fine[:-1, 0]) * seg[:, 0] + (y - fine[:-1, 1]) * seg[:, 1]) / l2, 0.0, 1.0)
    foot = fine[:-1] + t[:, None] * seg
    i = int(np.argmin(np.hypot(foot[:, 0] - x, foot[:, 1] - y)))
    s0 = float(s_fine[i] + t[i] * seg_len[i])
    s = s0 + spacing * np.arange(count)
    out = np.column_stack((np.interp(s, s_fine, fine[:, 0]), np.interp(s, s_fine, fine[:, 1])))
    beyond = s > s_fine[-1]
    if np.any(beyond):
        tangent = seg[-1] / max(seg_len[-1], 1e-9)
        out[beyond] = fine[-1] + (s[beyond] - s_fine[-1])[:, None] * tangent
    return out

