"""The :class:`Track`: a closed centre line as a periodic cubic spline in arc length, with widths.

Construction fits the spline (through the checked waypoints of :mod:`.validation`, or near them
after :mod:`.smoothing`); queries evaluate its per-segment cubics directly: position, heading,
curvature, widths, the nearest point (projection, scalar and batched) and points ahead. File
parsing is in :mod:`.formats`. Conventions and input rules: see :mod:`mpc_gym.track`.
"""

from __future__ import annotations

import functools
import math
import operator
import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any, NamedTuple, Sequence

import numpy as np
from scipy.interpolate import CubicSpline, splev, splprep
from scipy.spatial import cKDTree

from ..checks import finite_number
from ..vehicle import VehicleParams
from .formats import read_waypoint_table
from .polyline import polyline_self_intersects
from .smoothing import auto_smoothing, smooth_loop
from .validation import as_waypoints, as_width, check_closed, check_fold_backs, drop_repeats, repeat_mask

__all__ = ["Track", "DEFAULT_MIN_RADIUS"]

DEFAULT_MIN_RADIUS = VehicleParams().wheelbase / math.tan(VehicleParams().max_steer)
"""The tightest radius the default car can turn, L / tan(max_steer) = 2.67 m / tan(25 deg) = 5.73 m:
:meth:`Track.from_csv` refuses a centre line tighter than this (after smoothing)."""

_TABLE_SPACING = 0.5
"""Target spacing of the arc-length lookup table / spline knots, m."""
_NEWTON_TOL = 1e-9
"""Stop the projection's Newton iterations once the step is below this, m."""


class Track:
    """A closed track: smooth centre line parametrised by arc length, with left/right widths.

    Parameters
    ----------
    xy:
        ``(N, 2)`` waypoints of a closed loop in metres, in the direction of travel. A repeated
        closing point is tolerated; exact consecutive duplicates are dropped.
    width_left, width_right:
        Distance from the centre line to the left / right edge, m: a scalar or one value per
        waypoint (interpolated linearly in ``s`` between waypoints).
    name:
        A label (plots, results files).
    smoothing:
        Length scale (m) of a low-pass filter applied to the waypoints before interpolation.
        ``0`` interpolates them exactly (hand-placed waypoints). For noisy surveyed data (GPS
        centre lines) a few metres give a usable curvature: the loop is resampled every ~1 m
        by an interpolating spline and filtered with a periodic second-order smoother
        (Whittaker-Henderson, gain ``1 / (1 + (2 pi l / wavelength)^4)`` roughly), so wiggles
        shorter than ``~2 pi smoothing`` vanish while corners keep their shape.
    radius_floor:
        If given (m), spots where the centre line turns tighter than this are relaxed by
        spreading their turn over the neighbouring metres (total turn preserved, the rest of
        the loop untouched but for a small closing correction). For surveyed files whose
        centre line has kinks tighter than any car can follow.
    point_labels:
        How error messages name each waypoint (default ``"waypoint <i>"``, counting from 0);
        :meth:`from_csv` passes ``"line <k>"``, the line of the file the point is on.

    Attributes
    ----------
    name: str
    length: float
        Arc length of the closed centre line, m.
    clearance: float
        Distance from the centre line (m) within which the nearest centre-line point is
        unique: the smaller of the minimum radius and half the narrowest gap between distant
        parts of the loop (capped at 50 m).
    table_s, table_xy, table_heading, table_curvature, table_width_left, table_width_right:
        The lookup table every ~0.5 m (read-only arrays): arc length (m), centre point (m),
        heading (rad), curvature (1/m), widths (m). Handy for plots and speed profiles.
    smoothing, radius_floor:
        As given.
    """

    def __init__(
        self,
        xy: np.ndarray | Sequence[Sequence[float]],
        width_left: float | Sequence[float] | np.ndarray = 5.0,
        width_right: float | Sequence[float] | np.ndarray = 5.0,
        *,
        name: str = "track",
        smoothing: float = 0.0,
        radius_floor: float | None = None,
        point_labels: Sequence[str] | None = None,
    ) -> None:
        pts = as_waypoints(xy, point_labels)
        n_in = len(pts)
        if point_labels is not None and len(point_labels) != n_in:
            raise ValueError(f"point_labels must name each of the {n_in} waypoints, got {len(point_labels)}")
        wl = as_width(width_left, n_in, "width_left", point_labels)
        wr = as_width(width_right, n_in, "width_right", point_labels)
        smoothing = finite_number(smoothing, "smoothing (a filter length)", "m", non_negative=True)
        if radius_floor is not None:
            radius_floor = finite_number(radius_floor, "radius_floor (or None)", "m", positive=True)
        pts, wl, wr, kept = drop_repeats(pts, wl, wr)
        check_fold_backs(pts, None if point_labels is None else [point_labels[i] for i in kept])
        self.name = str(name)
        self.smoothing = smoothing
        self.radius_floor = radius_floor
        if smoothing > 0.0 or radius_floor is not None:
            fit_pts, w_frac = smooth_loop(pts, smoothing, radius_floor)
        else:
            fit_pts, w_frac = pts, None
        self._build(fit_pts, wl, wr, w_frac)

    # Construction ---------------------------------------------------------------------------
    def _build(self, pts: np.ndarray, wl: np.ndarray, wr: np.ndarray, w_frac: np.ndarray | None) -> None:
        """Fit the track through ``pts``; widths sit at the waypoints, or at fractions
        ``w_frac`` of the length when ``pts`` are preprocessed (smoothed) points."""
        n = len(pts)
        closed = np.vstack([pts, pts[:1]])  # splprep(per=1) wants the closing point repeated
        chord = np.hypot(*np.diff(closed, axis=0).T)
        u_in = np.concatenate([[0.0], np.cumsum(chord)])
        try:
            tck, _ = splprep(closed.T, u=u_in, s=0.0, per=1, k=3, quiet=2)
        except Exception as exc:  # FITPACK raises a bare ValueError/TypeError on odd input
            raise ValueError(f"could not fit a closed spline through the waypoints: {exc}") from exc

        # Arc length of the fitted curve on a fine uniform parameter grid (trapezoid rule).
        n_fine = int(max(16 * n, u_in[-1] / 0.1, 2048))
        u_fine = np.linspace(0.0, u_in[-1], n_fine + 1)
        dx, dy = splev(u_fine, tck, der=1)
        speed = np.hypot(dx, dy)
        if not np.all(np.isfinite(speed)) or speed.min() <= 1e-6 * speed.mean():
            raise ValueError(
                "the fitted centre line is degenerate (it has a cusp or a zero-length part); "
                "check the waypoints for points that fold back on themselves"
            )
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(u_fine))])
        length = float(cum[-1])

        # Resample uniformly in arc length and fit the track spline in s.
        m = max(64, int(math.ceil(length / _TABLE_SPACING)))
        ds = length / m
        s_grid = np.arange(m + 1) * ds
        u_of_s = np.interp(s_grid, cum, u_fine)
        x, y = splev(u_of_s, tck)
        samples = np.column_stack([x, y])
        samples[-1] = samples[0]
        spline = CubicSpline(s_grid, samples, bc_type="periodic")

        # Columns: x0, x1, x2, x3, y0, y1, y2, y3 (value, d/ds, ... on each segment, local
        # offset in m), then 2 x2, 2 y2, 3 x3, 3 y3, 6 x3, 6 y3 so derivatives cost fewer operations.
        c = spline.c  # c[k, i, j]: coefficient of (s - s_i)^(3 - k), axis j, segment i
        cx, cy = c[::-1, :, 0].T, c[::-1, :, 1].T
        self._coef = np.ascontiguousarray(np.concatenate(
            [cx, cy, 2.0 * cx[:, 2:3], 2.0 * cy[:, 2:3], 3.0 * cx[:, 3:4], 3.0 * cy[:, 3:4],
             6.0 * cx[:, 3:4], 6.0 * cy[:, 3:4]], axis=1))
        # Plain-float rows (x0, x1, x2, x3, y0, y1, y2, y3) for the scalar fast path.
        self._coef_list = self._coef[:, :8].tolist()
        self._coef_t = np.ascontiguousarray(self._coef.T)  # rows gather into contiguous arrays
        self.length = length
        self._m = m
        self._ds = ds
        self._inv_ds = 1.0 / ds

        # Widths: waypoint u -> s, then periodic linear interpolation in s.
        s_pts = np.interp(u_in[:-1], u_fine, cum) if w_frac is None else w_frac * length
        order = np.argsort(s_pts)
        self._w_s = s_pts[order]
        self._wl_pts = wl[order]
        self._wr_pts = wr[order]
        self._const_widths = bool(np.all(wl == wl[0]) and np.all(wr == wr[0]))

        # Dense lookup table at the knots (rendering, plots, global search, reference profile).
        s_knots = s_grid[:-1]
        self.table_s = s_knots
        self.table_xy = samples[:-1].copy()
        self.table_heading = self.heading(s_knots)
        self.table_curvature = self.curvature(s_knots)
        self.table_width_left = self.width_left(s_knots)
        self.table_width_right = self.width_right(s_knots)
        for arr in (self.table_s, self.table_xy, self.table_heading, self.table_curvature,
                    self.table_width_left, self.table_width_right, self._coef, self._coef_t):
            arr.flags.writeable = False  # built-in tracks are shared (cached): keep them intact
        self._tree = cKDTree(self.table_xy)
        self.clearance = self._compute_clearance()
        self._max_step = 4.0 * ds + 2.0  # Newton step clamp, m
        self._max_move = 50.0 + self.clearance  # farther from the guess than this: search globally

    def _compute_clearance(self) -> float:
        """Distance from the centre line within which the nearest centre-line point is unique, m.

        The smaller of the minimum radius of curvature and half the narrowest gap between two
        parts of the loop that are far apart along it (a bottleneck). The projection accepts a
        warm-started local result only inside this distance; farther out it searches globally.
        """
        r_min = 1.0 / max(float(np.max(np.abs(self.table_curvature))), 1e-9)
        cap = min(r_min, 50.0)  # enough to accept any on-track point
        step = max(1, int(round(2.0 / self._ds)))  # a coarse 2 m subsample is plenty
        pts = self.table_xy[::step]
        s = self.table_s[::step]
        tree = cKDTree(pts)
        pairs = tree.query_pairs(2.0 * cap, output_type="ndarray")
        if len(pairs):
            d = np.hypot(*(pts[pairs[:, 0]] - pts[pairs[:, 1]]).T)
            sep = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]])
            sep = np.minimum(sep, self.length - sep)
            # Parts of the loop much farther apart along it than in space form a bottleneck.
            far = sep > 2.0 * d + 4.0
            if np.any(far):
                cap = min(cap, 0.5 * float(d[far].min()))
        return 0.95 * cap

    # Evaluation -----------------------------------------------------------------------------
    def _locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment index and local offset (m) of arc lengths ``s`` (any real values)."""
        s = np.mod(s, self.length)
        idx = np.minimum((s * self._inv_ds).astype(np.intp), self._m - 1)
        return idx, s - idx * self._ds

    def _derivs(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point, first and second derivative w.r.t. s, each ``s.shape + (2,)``."""
        idx, t = self._locate(s)
        c = self._coef[idx]
        t = t[..., None]
        c0, c1, c2, c3 = c[..., 0:8:4], c[..., 1:8:4], c[..., 2:8:4], c[..., 3:8:4]
        p = ((c3 * t + c2) * t + c1) * t + c0
        d1 = (3.0 * c3 * t + 2.0 * c2) * t + c1
        d2 = 6.0 * c3 * t + 2.0 * c2
        return p, d1, d2

    def position(self, s: float | np.ndarray, n: float | np.ndarray = 0.0) -> np.ndarray:
        """Point at arc length ``s`` (m, wrapped) offset ``n`` m to the left, shape ``(..., 2)``."""
        s_arr, n_arr = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(n, dtype=float))
        p, d1, _ = self._derivs(s_arr)
        if np.any(n_arr != 0.0):
            norm = np.hypot(d1[..., 0], d1[..., 1])
            p = p + (n_arr / norm)[..., None] * np.stack([-d1[..., 1], d1[..., 0]], axis=-1)
        return p

    def tangent(self, s: float | np.ndarray) -> np.ndarray:
        """Unit tangent (direction of travel) at ``s``, shape ``(..., 2)``."""
        _, d1, _ = self._derivs(np.asarray(s, dtype=float))
        return d1 / np.hypot(d1[..., 0], d1[..., 1])[..., None]

    def heading(self, s: float | np.ndarray) -> float | np.ndarray:
        """Direction of travel at ``s``, rad in (-pi, pi]."""
        _, d1, _ = self._derivs(np.asarray(s, dtype=float))
        out = np.arctan2(d1[..., 1], d1[..., 0])
        return float(out) if out.ndim == 0 else out

    def curvature(self, s: float | np.ndarray) -> float | np.ndarray:
        """Signed curvature at ``s``, 1/m, positive when turning left."""
        _, d1, d2 = self._derivs(np.asarray(s, dtype=float))
        cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        out = cross / np.hypot(d1[..., 0], d1[..., 1]) ** 3
        return float(out) if out.ndim == 0 else out

    def _width(self, s: float | np.ndarray, values: np.ndarray) -> float | np.ndarray:
        if self._const_widths:
            w = float(values[0])
            return w if np.ndim(s) == 0 else np.full(np.shape(s), w)
        out = np.interp(np.mod(s, self.length), self._w_s, values, period=self.length)
        return float(out) if np.ndim(out) == 0 else out

    def width_left(self, s: float | np.ndarray) -> float | np.ndarray:
        """Distance from the centre line to the left edge at ``s``, m."""
        return self._width(s, self._wl_pts)

    def width_right(self, s: float | np.ndarray) -> float | np.ndarray:
        """Distance from the centre line to the right edge at ``s``, m."""
        return self._width(s, self._wr_pts)

    # Projection -----------------------------------------------------------------------------
    def _newton(self, x: float, y: float, s: float, max_iter: int) -> tuple[float, float, float, bool]:
        """Local foot-point search from ``s`` with plain floats: (s, n, heading, converged)."""
        coef = self._coef_list
        inv_ds, ds, m, length = self._inv_ds, self._ds, self._m, self.length
        max_step = self._max_step
        for _ in range(max_iter):
            s %= length
            i = int(s * inv_ds)
            if i >= m:
                i = m - 1
            t = s - i * ds
            x0, x1, x2, x3, y0, y1, y2, y3 = coef[i]
            px = ((x3 * t + x2) * t + x1) * t + x0
            py = ((y3 * t + y2) * t + y1) * t + y0
            dx = (3.0 * x3 * t + 2.0 * x2) * t + x1
            dy = (3.0 * y3 * t + 2.0 * y2) * t + y1
            ex = px - x
            ey = py - y
            g = ex * dx + ey * dy  # derivative of half the squared distance
            tt = dx * dx + dy * dy
            h = tt + ex * (6.0 * x3 * t + 2.0 * x2) + ey * (6.0 * y3 * t + 2.0 * y2)
            # Full Newton while the distance function is convex here, Gauss-Newton otherwise
            # (points beyond the centre of curvature).
            step = -g / (h if h > 0.2 * tt else tt)
            if step > max_step:
                step = max_step
            elif step < -max_step:
                step = -max_step
            s += step
            if -_NEWTON_TOL < step < _NEWTON_TOL:
                # The last step was tiny: (px, py) and (dx, dy) are the foot point to ~1e-18 m.
                n = (dx * (y - py) - dy * (x - px)) / math.sqrt(tt)
                s %= length
                return (s if s < length else 0.0), n, math.atan2(dy, dx), True
        return s % length, 0.0, 0.0, False

    def project(self, x: float, y: float, s_guess: float | None = None) -> tuple[float, float, float]:
        """Nearest centre-line point to ``(x, y)``: ``(s, n, heading)``.

        ``s`` in ``[0, length)`` m, ``n`` signed lateral offset (m, positive left), ``heading``
        of the centre line at ``s`` (rad). With ``s_guess`` (e.g. the last step's ``s``) a few
        Newton steps from there suffice; the result is accepted if it lies within
        :attr:`clearance` of the centre line and within 50 m (plus the clearance) of the guess
        along it, otherwise (and without a guess) the nearest table point seeds the search.
        """
        x = float(x)
        y = float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"cannot project a non-finite point ({x}, {y}) onto the track")
        if s_guess is not None:
            s0 = float(s_guess)
            s, n, head, ok = self._newton(x, y, s0, 8)
            if ok and -self.clearance < n < self.clearance:
                moved = abs(s - s0 % self.length)
                if min(moved, self.length - moved) < self._max_move:
                    return s, n, head
        return self._project_global(x, y)

    def _project_global(self, x: float, y: float) -> tuple[float, float, float]:
        """Projection seeded by the nearest table point (correct wherever the car is)."""
        _, i = self._tree.query((x, y))
        s, n, head, ok = self._newton(x, y, float(self.table_s[i]), 40)
        if not ok:  # far beyond a tight bend Newton can crawl: minimise on a bracket instead
            from scipy.optimize import minimize_scalar

            s_i = float(self.table_s[i])
            res = minimize_scalar(lambda v: float(np.sum((self.position(v) - (x, y)) ** 2)),
                                  bounds=(s_i - 2.0 * self._ds, s_i + 2.0 * self._ds),
                                  method="bounded", options={"xatol": 1e-10})
            s = float(res.x) % self.length
            if s >= self.length:
                s = 0.0
            tx, ty = self.tangent(s)
            px, py = self.position(s)
            n = float(tx * (y - py) - ty * (x - px))
            head = math.atan2(ty, tx)
        return s, n, head

    def _newton_many(self, x: np.ndarray, y: np.ndarray, s: np.ndarray,
                     max_iter: int) -> tuple[np.ndarray, ...]:
        """Batched Newton iterations on this track: (s, n, heading, |last step|), all shape (K,)."""
        return newton_many(self._coef_t, x, y, s, self._inv_ds, self._ds, self._m, 0, self.length, max_iter)

    def project_many(
        self, xy: np.ndarray, s_guess: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`project` of ``(K, 2)`` points: arrays ``s``, ``n``, ``heading`` (K,).

        With guesses, three batched Newton steps; points that have not converged, lie beyond
        :attr:`clearance` or moved too far from their guess are redone from the nearest table point.
        """
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(xy)):
            raise ValueError("cannot project non-finite points onto the track")
        x = np.ascontiguousarray(xy[:, 0])
        y = np.ascontiguousarray(xy[:, 1])
        if s_guess is None:
            return self._project_many_global(x, y)
        s0 = np.mod(np.asarray(s_guess, dtype=float).reshape(-1), self.length)
        s, n, head, step = self._newton_many(x, y, s0, 4)
        bad = needs_global_search(step, n, np.abs(s - s0), self.length, self.clearance, self._max_move)
        if bad.any():
            k = np.flatnonzero(bad)
            s[k], n[k], head[k] = self._project_many_global(x[k], y[k])
        return s, n, head

    def _project_many_global(self, x: np.ndarray, y: np.ndarray, newton: Any = None) -> tuple[np.ndarray, ...]:
        """The foot points of ``(x, y)`` (m) from the nearest table points: (s, n, heading), each (K,).

        ``newton(x, y, s, max_iter)`` runs the batched Newton iterations (`_newton_many`'s contract; default
        it, a `mpc_gym.track.pool.TrackPool` passes its compiled loop)."""
        _, idx = self._tree.query(np.column_stack([x, y]))
        s, n, head, step = (self._newton_many if newton is None else newton)(x, y, self.table_s[idx], 8)
        for k in np.flatnonzero(step > NEWTON_STOP):  # rare: finish those one by one
            s[k], n[k], head[k] = self._project_global(float(x[k]), float(y[k]))
        return s, n, head

    # Sampling ------------------------------------------------------------------------------
    def _points(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line x and y (m) at the flat arc lengths ``s`` (any real values): `cubic_points`."""
        return cubic_points(self._coef_t, s, self._inv_ds, self._ds, self._m)

    def waypoints_ahead(self, s: float, count: int, spacing: float) -> np.ndarray:
        """``(count, 2)`` centre-line points at ``s + k * spacing``, k = 0..count-1 (m)."""
        x, y = self._points(float(s) + spacing * np.arange(count))
        out = np.empty((count, 2))
        out[:, 0] = x
        out[:, 1] = y
        return out

    def widths_ahead(self, s: float, count: int, spacing: float) -> np.ndarray:
        """``(count, 2)`` left and right widths (m, centre line to each edge) at the points of
        `waypoints_ahead` (``s + k * spacing``, k = 0..count-1)."""
        at = float(s) + spacing * np.arange(count)
        return np.stack([self.width_left(at), self.width_right(at)], axis=1)

    def waypoints_ahead_many(self, s: np.ndarray, count: int, spacing: float) -> np.ndarray:
        """``(K, count, 2)`` centre-line points ahead of each of ``K`` arc lengths ``s`` (m)."""
        s = np.asarray(s, dtype=float).reshape(-1, 1)
        x, y = self._points((s + spacing * np.arange(count)[None, :]).ravel())
        out = np.empty((s.shape[0], count, 2))
        out[..., 0] = x.reshape(-1, count)
        out[..., 1] = y.reshape(-1, count)
        return out

    def edges(self, spacing: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Left and right edge polylines ``(P, 2)``, closed (the first point repeated last)."""
        count = max(8, int(math.ceil(self.length / spacing)))
        s = np.linspace(0.0, self.length, count + 1)
        s[-1] = 0.0
        return self.position(s, self.width_left(s)), self.position(s, -np.asarray(self.width_right(s)))

    def min_radius(self) -> float:
        """Smallest radius of curvature of the centre line, m."""
        return 1.0 / max(float(np.max(np.abs(self.table_curvature))), 1e-12)

    def is_self_intersecting(self, spacing: float = 2.0) -> bool:
        """Whether the centre line crosses itself (checked on a polyline every ``spacing`` m)."""
        count = max(16, int(math.ceil(self.length / spacing)))
        p = self.position(np.linspace(0.0, self.length, count, endpoint=False))
        return polyline_self_intersects(p)

    def __getstate__(self) -> dict:
        # Pickle (e.g. to subprocess vector envs) without the rebuildable fast-path structures.
        state = self.__dict__.copy()
        del state["_coef_list"], state["_tree"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._coef_list = self._coef[:, :8].tolist()
        self._tree = cKDTree(self.table_xy)

    def __repr__(self) -> str:
        return f"Track(name={self.name!r}, length={self.length:.1f} m, points={self._m})"

    # Loading -----------------------------------------------------------------------------------
    @classmethod
    def from_csv(
        cls,
        path: str | os.PathLike[str],
        *,
        default_width: float = 10.0,
        smoothing: float | None = None,
        radius_floor: float | None = None,
        name: str | None = None,
        close: bool = False,
        min_radius: float | None = None,
    ) -> "Track":
        """Load a track from a CSV of waypoints.

        Formats: a header ``x,y`` (the lake-track waypoint files), or the TUM racetrack-database
        header ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` (right and left widths in metres), or no
        header with 2 (x, y) or 4 (x, y, right, left) columns; comma-separated (a semicolon or
        tab file is refused with a hint). Where the file has no widths, the road is
        ``default_width`` m wide in total, centred on the line.

        ``smoothing`` (filter length, m; see :class:`Track`) defaults by the spacing of the
        distinct waypoints (repeated rows do not count): sparse waypoints (median spacing over
        8 m, hand-placed like the lake track's) are interpolated as they are; dense ones (a
        survey, like the TUM files' 5 m GPS points) get ``smoothing=6`` m and ``radius_floor=10``
        m, which removes the GPS jitter from the curvature and the few kinks in those files that
        no car could follow (a centre line tighter than its half width would put the inner edge
        behind the centre of the turn). Give ``smoothing`` (and ``radius_floor``) explicitly to
        override. The track's name defaults to the file stem.

        Refused, with the file line named (lines counted as an editor shows them, header and
        comments included): a cell that is not a number, non-finite points, non-positive
        widths, waypoints that fold back (cusps, see :func:`~.validation.check_fold_backs`), an
        open path (the last point far from the first, see :func:`~.validation.check_closed`)
        unless ``close=True`` joins its ends with a straight, and a centre line that, after
        smoothing, turns tighter than ``min_radius`` m (default `DEFAULT_MIN_RADIUS`, the default
        car's L / tan(max_steer) = 5.73 m; 0 accepts any radius).
        """
        p = Path(path)
        table = read_waypoint_table(p)
        if not isinstance(close, (bool, np.bool_)):
            raise ValueError(f"close must be True or False, got {close!r}")
        limit = DEFAULT_MIN_RADIUS if min_radius is None else finite_number(min_radius, "min_radius", "m",
                                                                             non_negative=True)
        xy, wr, wl = table.xy, table.width_right, table.width_left
        if wl is None:
            dw = finite_number(default_width, "default_width", "m", positive=True)
            wl = wr = 0.5 * dw
        labels = [f"line {k}" for k in table.lines]
        if smoothing is None:
            smoothing, auto_floor = auto_smoothing(xy)
            if radius_floor is None:
                radius_floor = auto_floor
        try:
            if not close and np.all(np.isfinite(xy)):
                kept = np.flatnonzero(repeat_mask(xy))
                if len(kept) >= 4:  # fewer: the track's own check says so
                    check_closed(xy[kept], [labels[i] for i in kept])
            track = cls(xy, wl, wr, name=name if name is not None else p.stem, smoothing=smoothing,
                        radius_floor=radius_floor, point_labels=labels)
        except ValueError as exc:
            raise ValueError(f"track file {str(p)!r}: {exc}") from exc
        radius = track.min_radius()
        if radius < limit:
            i = int(np.argmax(np.abs(track.table_curvature)))
            at = track.table_xy[i]
            near = labels[int(np.argmin(np.hypot(*(xy - at).T)))]
            why = ("the default car's turning radius, wheelbase / tan(max_steer)" if min_radius is None
                   else "min_radius")
            raise ValueError(
                f"track file {str(p)!r}: the centre line turns with a radius of {radius:.2f} m at "
                f"s = {track.table_s[i]:.1f} m ({at[0]:.1f}, {at[1]:.1f}), near {near}, tighter than the car can "
                f"turn ({limit:.2f} m, {why}); add points to round the corner, smooth the file "
                "(smoothing=6, radius_floor=10), or pass min_radius=0 to accept it"
            )
        return track


# Batched evaluation on segment tables ---------------------------------------------------------
# Shared by `Track` (one table: scalar parameters, offset 0) and `mpc_gym.track.pool.TrackPool`
# (every track's table stacked: per-point parameters and offsets). ``coef_t`` is (14, segments):
# x0, x1, x2, x3, y0, y1, y2, y3 (value, d/ds, ... on each segment, local offset in m), then 2 x2,
# 2 y2, 3 x3, 3 y3, 6 x3, 6 y3; ``inv_ds``/``ds`` the knot spacing (1/m, m), ``m`` the segment count
# and ``offset`` the first column of the point's table: numbers or arrays broadcasting with ``s``.
def segments(s: np.ndarray, inv_ds: float | np.ndarray, ds: float | np.ndarray, m: int | np.ndarray,
             offset: int | np.ndarray = 0) -> tuple[np.ndarray, np.ndarray]:
    """Column into ``coef_t`` and local offset (m) of the arc lengths ``s`` (any real values)."""
    q = np.floor(s * inv_ds)
    t = s - q * ds
    i = q.astype(np.intp)
    i %= m
    if not (isinstance(offset, int) and offset == 0):
        i += offset
    return i, t


def gather(coef_t: np.ndarray | SegmentRows, i: np.ndarray, count: int) -> np.ndarray:
    """The first ``count`` coefficients of the segments ``i``: (count, *i.shape).

    ``coef_t`` is a column-major table (14, segments), or a segment-major one wrapped in `SegmentRows`
    (a track pool's: rows of segments; gathering whole rows is then the fast way).
    """
    if isinstance(coef_t, SegmentRows):
        return np.moveaxis(coef_t.table.take(i, axis=0), -1, 0)[:count]
    return coef_t[:count].take(i, axis=1)


class SegmentRows(NamedTuple):
    """A segment-major coefficient table (segments, >= 14) for `gather`."""

    table: np.ndarray


def cubic_points(coef_t: np.ndarray, s: np.ndarray, inv_ds: float | np.ndarray, ds: float | np.ndarray,
                 m: int | np.ndarray, offset: int | np.ndarray = 0) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line x and y (m) at the arc lengths ``s``.

    The hot path of the observations: one gather of the cubic coefficients and Horner's rule, no
    broadcasting of (K, 2) temporaries.
    """
    i, t = segments(s, inv_ds, ds, m, offset)
    return cubic_xy(gather(coef_t, i, 8), t)


def cubic_frames(coef_t: np.ndarray, s: np.ndarray, inv_ds: float | np.ndarray, ds: float | np.ndarray,
                 m: int | np.ndarray, offset: int | np.ndarray = 0) -> tuple[np.ndarray, ...]:
    """Centre-line point and derivative d/ds at ``s``: (x, y, dx, dy), m and dimensionless."""
    i, t = segments(s, inv_ds, ds, m, offset)
    return cubic_frame(gather(coef_t, i, 12), t)


def cubic_frame(c: Sequence[Any], t: Any) -> tuple[Any, Any, Any, Any]:
    """Point (m) and derivative d/ds of the segment cubics ``c`` (the first 12 columns) at local offset ``t`` (m).

    Plain arithmetic: arrays (the NumPy path) or CasADi symbols (`mpc_gym.track.kernel`'s C).
    """
    x0, x1, x2, x3, y0, y1, y2, y3, x4, y4, x5, y5 = c[:12]
    return (((x3 * t + x2) * t + x1) * t + x0, ((y3 * t + y2) * t + y1) * t + y0,
            (x5 * t + x4) * t + x1, (y5 * t + y4) * t + y1)


def cubic_xy(c: Sequence[Any], t: Any) -> tuple[Any, Any]:
    """Point (m) of the segment cubics ``c`` (x0, x1, x2, x3, y0, y1, y2, y3, ...) at local offset ``t`` (m).

    Plain arithmetic: arrays (the NumPy path) or CasADi symbols (`mpc_gym.track.kernel`'s C).
    """
    x0, x1, x2, x3, y0, y1, y2, y3 = c[:8]
    return ((x3 * t + x2) * t + x1) * t + x0, ((y3 * t + y2) * t + y1) * t + y0


def newton_update(c: Sequence[Any], t: Any, x: Any, y: Any, ops: Any = None) -> tuple:
    """One Newton step for the foot point of ``(x, y)`` on the segment cubics ``c`` (all 14 columns) at ``t``.

    Returns (step to subtract from s (m), ex, ey (curve point minus the point, m), dx, dy (tangent,
    d/ds), tt = dx^2 + dy^2). Full Newton where the squared distance is convex, a Gauss-Newton-like
    step where it is not (points beyond the centre of curvature). ``ops``: the math namespace
    (`NUMPY_MATH` by default; `mpc_gym.track.kernel` passes CasADi's).
    """
    ops = NUMPY_MATH if ops is None else ops
    x0, x1, x2, x3, y0, y1, y2, y3, x4, y4, x5, y5, x6, y6 = c
    ex = ((x3 * t + x2) * t + x1) * t + x0 - x
    ey = ((y3 * t + y2) * t + y1) * t + y0 - y
    dx = (x5 * t + x4) * t + x1
    dy = (y5 * t + y4) * t + y1
    tt = dx * dx + dy * dy
    h = tt + ex * (x6 * t + x4) + ey * (y6 * t + y4)
    step = (ex * dx + ey * dy) / ops.fmax(h, 0.5 * tt)
    return step, ex, ey, dx, dy, tt


def lateral_offset(ex: Any, ey: Any, dx: Any, dy: Any, tt: Any, ops: Any = None) -> Any:
    """Signed distance (m, positive left of the tangent) of the point from its foot point, from `newton_update`'s terms."""
    return (ex * dy - ey * dx) / (NUMPY_MATH if ops is None else ops).sqrt(tt)


def needs_global_search(step: Any, n: Any, moved: Any, length: Any, clearance: Any, max_move: Any,
                        ops: Any = None) -> Any:
    """Where a warm-started projection is not trusted (then it is redone from the nearest table point).

    Newton has not converged (last ``step`` above `NEWTON_STOP`, m), the foot point is not unique
    (``|n|`` beyond the track's ``clearance``, m), or it moved farther than ``max_move`` (m) from the
    guess along the loop (``moved`` = |s - guess| in [0, length), m).
    """
    ops = NUMPY_MATH if ops is None else ops
    return ops.any_of(step > NEWTON_STOP, ops.fabs(n) >= clearance, ops.fmin(moved, length - moved) > max_move)


NEWTON_STOP = 1e-5
"""The batched Newton iterations stop once every step is below this, m."""

NUMPY_MATH = SimpleNamespace(fmax=np.maximum, fmin=np.minimum, fabs=np.abs, sqrt=np.sqrt,
                             any_of=lambda *masks: functools.reduce(operator.or_, masks))
"""The math the batched spline functions use, for NumPy arrays (`mpc_gym.track.kernel` has CasADi's)."""


def interp_linear(x: Any, x0: Any, f0: Any, slope: Any) -> Any:
    """The line through ``(x0, f0)`` with ``slope`` at ``x``: ``np.interp``'s formula between two breakpoints."""
    return slope * (x - x0) + f0


def newton_many(coef_t: np.ndarray, x: np.ndarray, y: np.ndarray, s: np.ndarray, inv_ds: float | np.ndarray,
                ds: float | np.ndarray, m: int | np.ndarray, offset: int | np.ndarray,
                length: float | np.ndarray, max_iter: int) -> tuple[np.ndarray, ...]:
    """Batched Newton iterations for the foot points of ``(x, y)`` (m) from ``s``: (s, n, heading, |last step|).

    Stops once every step is below 1e-5 m: Newton converges quadratically, so ``s`` is then good to
    ~1e-10 m; ``n`` and ``heading`` come from the last evaluation (errors of second order in that
    step, ~1e-10 m and ~1e-7 rad), which saves one evaluation. ``s`` comes back in [0, length).
    """
    for _ in range(max_iter):
        i, t = segments(s, inv_ds, ds, m, offset)
        step, ex, ey, dx, dy, tt = newton_update(gather(coef_t, i, 14), t, x, y)
        s = s - step
        step = np.abs(step)
        if step.max() < NEWTON_STOP:
            break
    n = lateral_offset(ex, ey, dx, dy, tt)
    s = np.mod(s, length)
    s[s >= length] = 0.0  # -1e-17 mod length rounds to length
    return s, n, np.arctan2(dy, dx), step


Track.__module__ = "mpc_gym.track"  # its public home (pickles and docs name mpc_gym.track.Track)
