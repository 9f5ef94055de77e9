"""Every track of a pool in one set of tables: batched queries where each point names its track.

The batched simulation drives cars on several tracks at once. Looping over the tracks costs a
few dozen array operations per track and step; instead `TrackPool` concatenates the tracks'
spline segment tables (`Track`'s ``_coef_t`` columns, one block per track) and their width
breakpoints, and `CarTables` holds, per car, where its track's block starts and its track's
constants (knot spacing, segment count, length, clearance, ...). A query on ``K`` cars is then
the one-track computation (`mpc_gym.track.spline.cubic_points`, `newton_many`, ...) with per-car
parameters: its cost does not depend on how many tracks the cars drive.

Results agree with the cars' own `Track` queries to rounding (the same arithmetic, operation for
operation, except that periodic width interpolation runs on the concatenated breakpoints).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from .kernel import TrackKernel
from .spline import Track, cubic_frames, cubic_points, newton_many

__all__ = ["TrackPool", "CarTables", "CarsOnPool"]


class CarTables(NamedTuple):
    """Per-car constants of the cars' tracks in a `TrackPool` (arrays of the cars' count)."""

    track: np.ndarray
    """Index of each car's track in the pool."""
    offset: np.ndarray
    """First column of the car's track in the stacked segment table."""
    m: np.ndarray
    """Segments of the car's track."""
    ds: np.ndarray
    """Knot spacing, m."""
    inv_ds: np.ndarray
    """1 / knot spacing, 1/m."""
    length: np.ndarray
    """Track length, m."""
    clearance: np.ndarray
    """`Track.clearance`, m."""
    max_move: np.ndarray
    """Farthest a warm-started projection may move from its guess before a global search, m."""
    width_left: np.ndarray
    """Constant left width, m (NaN where the track's widths vary along it)."""
    width_right: np.ndarray
    """Constant right width, m (NaN where they vary)."""

    def subset(self, rows: np.ndarray) -> "CarTables":
        """The tables of the cars ``rows`` (indices or a bool mask)."""
        return CarTables(*(a[rows] for a in self))


class TrackPool:
    """The tracks ``tracks`` with their tables stacked (see the module docstring)."""

    def __init__(self, tracks: Sequence[Track], compiled: bool = True) -> None:
        if not tracks:
            raise ValueError("a track pool needs at least one track")
        self.tracks: list[Track] = list(tracks)
        kernel = TrackKernel() if compiled else None
        self._kernel = kernel if kernel is not None and kernel.available else None
        """The compiled waypoints and Newton loops (`mpc_gym.track.kernel`), None: the NumPy functions."""
        self._stack()

    def replace(self, k: int, track: Track) -> None:
        """Put ``track`` in slot ``k`` (cars' `CarTables` must be rebuilt with `cars`)."""
        self.tracks[k] = track
        self._stack()

    def _stack(self) -> None:
        tr = self.tracks
        m = np.array([t._m for t in tr], dtype=np.int64)
        self.coef_t = np.ascontiguousarray(np.concatenate([t._coef_t for t in tr], axis=1))
        self.coef = np.ascontiguousarray(self.coef_t.T)
        """The stacked table segment-major (segments, 14), for the compiled loops."""
        self._per_track = CarTables(
            track=np.arange(len(tr)), offset=np.concatenate([[0], np.cumsum(m)[:-1]]).astype(np.int64), m=m,
            ds=np.array([t._ds for t in tr]), inv_ds=np.array([t._inv_ds for t in tr]),
            length=np.array([t.length for t in tr]), clearance=np.array([t.clearance for t in tr]),
            max_move=np.array([t._max_move for t in tr]),
            width_left=np.array([t._wl_pts[0] if t._const_widths else np.nan for t in tr]),
            width_right=np.array([t._wr_pts[0] if t._const_widths else np.nan for t in tr]))
        self.constant_widths = all(t._const_widths for t in tr)
        # Width breakpoints as np.interp(period=length) pads them, every track's block shifted by
        # the lengths before it (plus 1 m) so that one sorted array serves all (searchsorted).
        xs, wl, wr, shift = [], [], [], []
        start = 0.0
        for t in tr:
            x = np.concatenate([t._w_s[-1:] - t.length, t._w_s, t._w_s[:1] + t.length])
            xs.append(x)
            wl.append(np.concatenate([t._wl_pts[-1:], t._wl_pts, t._wl_pts[:1]]))
            wr.append(np.concatenate([t._wr_pts[-1:], t._wr_pts, t._wr_pts[:1]]))
            shift.append(start - x[0])
            start += (x[-1] - x[0]) + 1.0
        self._w_x = np.concatenate(xs)
        self._w_key = np.concatenate([x + d for x, d in zip(xs, shift)])
        self._w_shift = np.array(shift)
        self._w_left, self._w_right = np.concatenate(wl), np.concatenate(wr)
        dx = np.diff(self._w_x)
        with np.errstate(divide="ignore", invalid="ignore"):
            self._slope_left = np.append(np.diff(self._w_left) / dx, 0.0)
            self._slope_right = np.append(np.diff(self._w_right) / dx, 0.0)

    def cars(self, track_index: np.ndarray) -> CarTables:
        """`CarTables` of cars driving the tracks ``track_index`` (indices into the pool)."""
        return self._per_track.subset(np.asarray(track_index, dtype=np.int64))

    # Queries ----------------------------------------------------------------------------------
    def points(self, cars: CarTables, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line x and y (m) at arc lengths ``s`` (cars' count, or (cars, k): k per car)."""
        if s.ndim == 2:
            return cubic_points(self.coef_t, s, cars.inv_ds[:, None], cars.ds[:, None], cars.m[:, None],
                                cars.offset[:, None])
        return cubic_points(self.coef_t, s, cars.inv_ds, cars.ds, cars.m, cars.offset)

    def waypoints_ahead(self, cars: CarTables, s: np.ndarray, count: int, spacing: float) -> np.ndarray:
        """``(K, count, 2)`` centre-line points at ``s + j * spacing`` (m), j = 0..count-1, per car."""
        if self._kernel is not None:
            return self._kernel.waypoints(self.coef, s, cars.inv_ds, cars.ds, cars.m, cars.offset, count, spacing)
        x, y = self.points(cars, s[:, None] + spacing * np.arange(count)[None, :])
        out = np.empty((s.shape[0], count, 2))
        out[..., 0] = x
        out[..., 1] = y
        return out

    def position(self, cars: CarTables, s: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point at arc length ``s`` offset ``n`` m to the left, and the heading there: (x, y, heading)."""
        px, py, dx, dy = cubic_frames(self.coef_t, s, cars.inv_ds, cars.ds, cars.m, cars.offset)
        k = n / np.hypot(dx, dy)
        return px - k * dy, py + k * dx, np.arctan2(dy, dx)

    def project(self, cars: CarTables, x: np.ndarray, y: np.ndarray,
                s_guess: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`Track.project_many` of each car's point ``(x, y)`` on its own track from ``s_guess``: (s, n, heading)."""
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ValueError("cannot project non-finite points onto the track")
        s0 = np.mod(s_guess, cars.length)
        if self._kernel is None:
            newton, table = newton_many, self.coef_t
        else:
            newton, table = self._kernel.newton, self.coef
        s, n, head, step = newton(table, x, y, s0, cars.inv_ds, cars.ds, cars.m, cars.offset, cars.length, 4)
        moved = np.abs(s - s0)
        bad = (step > 1e-5) | (np.abs(n) >= cars.clearance) | (np.minimum(moved, cars.length - moved) > cars.max_move)
        if bad.any():
            k = np.flatnonzero(bad)
            for t in np.unique(cars.track[k]):
                sel = k[cars.track[k] == t]
                s[sel], n[sel], head[sel] = self.tracks[t]._project_many_global(x[sel], y[sel])
        return s, n, head

    def widths(self, cars: CarTables, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Left and right widths (m) at arc lengths ``s`` (m) of the cars' tracks."""
        if self.constant_widths:
            return cars.width_left, cars.width_right
        x = np.mod(s, cars.length)
        j = np.searchsorted(self._w_key, x + self._w_shift[cars.track], side="right") - 1
        d = x - self._w_x[j]
        left = self._slope_left[j] * d + self._w_left[j]
        right = self._slope_right[j] * d + self._w_right[j]
        const = ~np.isnan(cars.width_left)
        if const.any():
            left = np.where(const, cars.width_left, left)
            right = np.where(const, cars.width_right, right)
        return left, right

    def half_width(self, cars: CarTables, s: np.ndarray) -> np.ndarray:
        """The narrower half width (m) at ``s`` of the cars' tracks (random starts keep within it)."""
        left, right = self.widths(cars, s)
        return np.minimum(left, right)

    def view(self, cars: CarTables) -> "CarsOnPool":
        """The cars' tracks behind `Track`'s width methods (for `mpc_gym.env.is_off_track` and friends)."""
        return CarsOnPool(self, cars)


class CarsOnPool:
    """Cars' tracks of a `TrackPool` with `Track`'s ``width_left(s)``/``width_right(s)`` (arrays of the cars' count).

    Both widths come from one lookup; asking for the other side at the same ``s`` reuses it.
    """

    def __init__(self, pool: TrackPool, cars: CarTables) -> None:
        self.pool, self.cars = pool, cars
        self._s: np.ndarray | None = None
        self._widths: tuple[np.ndarray, np.ndarray] = (cars.width_left, cars.width_right)

    def _at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if s is not self._s:
            self._s, self._widths = s, self.pool.widths(self.cars, s)
        return self._widths

    def width_left(self, s: np.ndarray) -> np.ndarray:
        """Distance from the centre line to the left edge at ``s`` (m), per car."""
        return self._at(s)[0]

    def width_right(self, s: np.ndarray) -> np.ndarray:
        """Distance from the centre line to the right edge at ``s`` (m), per car."""
        return self._at(s)[1]
