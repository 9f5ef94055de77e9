"""Every track of a pool in one set of tables: batched queries where each point names its track.

The batched simulation drives cars on several tracks at once. Looping over the tracks costs a
few dozen array operations per track and step; instead `TrackPool` concatenates the tracks'
spline segment tables (`Track`'s ``_coef`` rows, one block per track) and their width
breakpoints, and `CarTables` holds, per car, where its track's block starts and its track's
constants (knot spacing, segment count, length, clearance, ...). A query on ``K`` cars is then
the one-track computation (`mpc_gym.track.spline.cubic_points`, `newton_many`, ...) with per-car
parameters: its cost does not depend on how many tracks the cars drive (beyond the cache misses of
a larger table). With a C compiler the queries run as the compiled loops of
`mpc_gym.track.kernel` (generated from the same spline functions), else in NumPy.

Results agree with the cars' own `Track` queries to rounding (the same arithmetic, operation for
operation, except that periodic width interpolation runs on the concatenated breakpoints).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .kernel import CAR_COLUMNS, COLUMNS, ROW, TrackKernel
from .spline import SegmentRows, Track, cubic_frames, cubic_points, interp_linear, needs_global_search, newton_many

__all__ = ["TrackPool", "CarTables", "CarsOnPool", "CAR_COLUMNS", "PROJECT_ITERATIONS"]

PROJECT_ITERATIONS = 4
"""Newton iterations of a warm-started projection before a point falls back to the global search."""


class CarTables:
    """Per-car constants of the cars' tracks in a `TrackPool`: one row per car of `table`.

    Columns (`CAR_COLUMNS`): the track's index in the pool, its first row in the stacked segment
    table and its segment count (integers, held exactly as doubles), knot spacing ``ds`` (m) and
    ``inv_ds`` (1/m), ``length`` (m), ``clearance`` (m, `Track.clearance`), ``max_move`` (m: the
    farthest a warm-started projection may move from its guess before a global search), and the
    constant ``width_left``/``width_right`` (m; NaN where the track's widths vary along it), where its width
    breakpoints and its bins of them are in `TrackPool.width_table` (``w_offset``, ``w_count``, ``w_bins``,
    ``w_bin_count``, ``w_inv_bin`` bins per m). One array: a subset of cars is one gather, and the compiled
    loops take one pointer.
    """

    __slots__ = ("table",)

    def __init__(self, table: np.ndarray) -> None:
        self.table = table

    def subset(self, rows: np.ndarray) -> "CarTables":
        """The tables of the cars ``rows`` (indices or a bool mask)."""
        return CarTables(self.table[rows])

    def __len__(self) -> int:
        return self.table.shape[0]

    @property
    def track(self) -> np.ndarray:
        """Index of each car's track in the pool."""
        return self.table[:, 0].astype(np.intp)

    @property
    def offset(self) -> np.ndarray:
        """First row of each car's track in the stacked segment table."""
        return self.table[:, 1].astype(np.intp)

    @property
    def m(self) -> np.ndarray:
        """Segments of each car's track."""
        return self.table[:, 2].astype(np.intp)

    ds = property(lambda self: self.table[:, 3], doc="Knot spacing, m.")
    inv_ds = property(lambda self: self.table[:, 4], doc="1 / knot spacing, 1/m.")
    length = property(lambda self: self.table[:, 5], doc="Track length, m.")
    clearance = property(lambda self: self.table[:, 6], doc="`Track.clearance`, m.")
    max_move = property(lambda self: self.table[:, 7], doc="Farthest a warm-started projection may move, m.")
    width_left = property(lambda self: self.table[:, 8], doc="Constant left width, m (NaN where it varies).")
    width_right = property(lambda self: self.table[:, 9], doc="Constant right width, m (NaN where it varies).")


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
        """Put ``track`` in slot ``k`` (cars' `CarTables` must be rebuilt with `cars`).

        The new track's segments go to the free end of the table (the old block is left unused), so
        a replacement costs the new track's rows, not the pool's; the table is compacted when full.
        """
        self.tracks[k] = track
        if self._used + track._m > self.coef.shape[0]:
            self._stack()
        else:
            self._offsets[k] = self._append(track)
            self._constants()

    def _stack(self) -> None:
        total = sum(t._m for t in self.tracks)
        self.coef = _aligned((total + total // 2, ROW))
        """The stacked segment table, segment-major (rows: segments, 16 columns: the 14 coefficients of
        `Track`'s ``_coef``, padded), 64-byte aligned: the compiled loops read a segment from two cache
        lines (its point from one). Half as many rows again are free for `replace`."""
        self.coef_t = SegmentRows(self.coef)
        """The same table for the NumPy functions (`mpc_gym.track.spline.gather` takes whole rows)."""
        self._used = 0
        self._offsets = [self._append(t) for t in self.tracks]
        self._constants()

    def _append(self, track: Track) -> int:
        """Copy ``track``'s segments to the free end of the table; return their first row."""
        start = self._used
        self.coef[start:start + track._m, :COLUMNS] = track._coef
        self._used = start + track._m
        return start

    def _constants(self) -> None:
        """The per-track rows of `CarTables` and the width breakpoints, from the tracks and their offsets."""
        tr = self.tracks
        m = np.array([t._m for t in tr])
        offset = np.array(self._offsets)
        columns = {
            "track": np.arange(len(tr)), "offset": offset, "m": m, "ds": [t._ds for t in tr],
            "inv_ds": [t._inv_ds for t in tr], "length": [t.length for t in tr],
            "clearance": [t.clearance for t in tr], "max_move": [t._max_move for t in tr],
            "width_left": [t._wl_pts[0] if t._const_widths else np.nan for t in tr],
            "width_right": [t._wr_pts[0] if t._const_widths else np.nan for t in tr],
            "w_offset": np.concatenate([[0], np.cumsum([len(t._w_s) + 2 for t in tr])[:-1]]),
            "w_count": [len(t._w_s) + 2 for t in tr]}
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
        # Each track's bins of [0, length) (about one breakpoint each): the row of the last breakpoint at or
        # before the bin's start, so that the compiled lookup steps from there instead of bisecting.
        bins, bin_at, bin_count, inv_bin = [], [], [], []
        at = len(self._w_x)
        for t, x, first in zip(tr, xs, columns["w_offset"]):
            count = max(len(t._w_s), 1)
            starts = np.arange(count) * (t.length / count)
            bins.append(first + np.searchsorted(x, starts, side="right") - 1)
            bin_at.append(at)
            bin_count.append(count)
            inv_bin.append(count / t.length)
            at += count
        columns.update(w_bins=bin_at, w_bin_count=bin_count, w_inv_bin=inv_bin)
        self._per_track = CarTables(np.column_stack([np.asarray(columns[c], dtype=float) for c in CAR_COLUMNS]))
        rows = np.column_stack([self._w_x, self._w_left, self._w_right, self._slope_left, self._slope_right])
        bin_rows = np.zeros((at - len(self._w_x), 5))
        bin_rows[:, 0] = np.concatenate(bins)
        self.width_table = np.ascontiguousarray(np.concatenate([rows, bin_rows]))
        """Every track's width breakpoints (rows of x (m, local), left, right (m), their slopes), padded as
        ``np.interp(period=length)`` pads them; car rows name their block (``w_offset``, ``w_count``). Then
        each track's bin rows (``w_bins``, ``w_bin_count`` rows of ``1 / w_inv_bin`` m): in the first column
        the row of the last breakpoint at or before the bin's start (the compiled lookup's starting point)."""

    def cars(self, track_index: np.ndarray) -> CarTables:
        """`CarTables` of cars driving the tracks ``track_index`` (indices into the pool)."""
        return self._per_track.subset(np.asarray(track_index, dtype=np.intp))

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
            return self._kernel.waypoints(self.coef, cars.table, s, count, spacing)
        x, y = self.points(cars, s[:, None] + spacing * np.arange(count)[None, :])
        out = np.empty((s.shape[0], count, 2))
        out[..., 0] = x
        out[..., 1] = y
        return out

    def position(self, cars: CarTables, s: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point at arc length ``s`` offset ``n`` m to the left, and the heading there: (x, y, heading)."""
        if self._kernel is not None:
            px, py, dx, dy = self._kernel.frames(self.coef, cars.table, s)
        else:
            px, py, dx, dy = cubic_frames(self.coef_t, s, cars.inv_ds, cars.ds, cars.m, cars.offset)
        k = n / np.hypot(dx, dy)
        return px - k * dy, py + k * dx, np.arctan2(dy, dx)

    def project(self, cars: CarTables, xy: np.ndarray,
                s_guess: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`Track.project_many` of each car's point ``xy`` ((2, K): x and y, m) on its own track from
        ``s_guess`` (m): (s, n, heading)."""
        if self._kernel is None:
            if not np.isfinite(xy).all():
                raise ValueError("cannot project non-finite points onto the track")
            length = cars.length
            s0 = np.mod(s_guess, length)
            s, n, head, step = newton_many(self.coef_t, xy[0], xy[1], s0, cars.inv_ds, cars.ds, cars.m, cars.offset,
                                           length, PROJECT_ITERATIONS)
            bad = needs_global_search(step, n, np.abs(s - s0), length, cars.clearance, cars.max_move)
        else:
            s, n, head, bad = self._kernel.project(self.coef, cars.table, xy, s_guess, PROJECT_ITERATIONS)
        if bad.any():
            self.project_globally(cars, xy, bad, s, n, head)
        return s, n, head

    def project_globally(self, cars: CarTables, xy: np.ndarray, bad: np.ndarray, s: np.ndarray, n: np.ndarray,
                         head: np.ndarray) -> None:
        """Redo the projection of the points ``bad`` (bool, the cars' count) by each track's global search,
        writing their s, n, heading (m, m, rad) into ``s``, ``n``, ``head`` (the warm start's results)."""
        k = np.flatnonzero(bad)
        on = cars.track[k]
        for t in np.unique(on):  # the tracks of these few points (their nearest table points: each track's tree)
            sel = k[on == t]
            newton = None
            if self._kernel is not None:  # the compiled Newton loop instead of NumPy's (most of the search's time)
                table = cars.table[sel]
                newton = lambda x, y, s0, iters, table=table: self._kernel.newton(self.coef, table, np.stack([x, y]),
                                                                                  s0, iters)
            s[sel], n[sel], head[sel] = self.tracks[t]._project_many_global(xy[0, sel], xy[1, sel], newton)

    def widths(self, cars: CarTables, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Left and right widths (m) at arc lengths ``s`` (m) of the cars' tracks."""
        if self.constant_widths:
            return cars.width_left, cars.width_right
        if self._kernel is not None:
            return self._kernel.widths(self.width_table, cars.table, s)
        x = np.mod(s, cars.length)
        j = np.searchsorted(self._w_key, x + self._w_shift[cars.track], side="right") - 1
        left = interp_linear(x, self._w_x[j], self._w_left[j], self._slope_left[j])
        right = interp_linear(x, self._w_x[j], self._w_right[j], self._slope_right[j])
        const = ~np.isnan(cars.width_left)
        if const.any():
            left = np.where(const, cars.width_left, left)
            right = np.where(const, cars.width_right, right)
        return left, right

    def widths_ahead(self, cars: CarTables, s: np.ndarray, count: int, spacing: float) -> np.ndarray:
        """``(K, count, 2)`` left and right widths (m) at the points of `waypoints_ahead`, per car."""
        out = np.empty((s.shape[0], count, 2))
        for j in range(count):  # one lookup per station keeps the cars' tables as they are (no copies)
            out[:, j, 0], out[:, j, 1] = self.widths(cars, s + spacing * j)
        return out

    def half_width(self, cars: CarTables, s: np.ndarray) -> np.ndarray:
        """The narrower half width (m) at ``s`` of the cars' tracks (random starts keep within it)."""
        left, right = self.widths(cars, s)
        return np.minimum(left, right)

    def view(self, cars: CarTables, s: np.ndarray | None = None,
             widths: tuple[np.ndarray, np.ndarray] | None = None) -> "CarsOnPool":
        """The cars' tracks behind `Track`'s width methods (for `mpc_gym.env.is_off_track` and friends);
        ``widths`` (left, right, m), when given, are the widths at ``s`` already computed (by the step kernel)."""
        return CarsOnPool(self, cars, s, widths)


class CarsOnPool:
    """Cars' tracks of a `TrackPool` with `Track`'s ``width_left(s)``/``width_right(s)`` (arrays of the cars' count).

    Both widths come from one lookup; asking for the other side at the same ``s`` reuses it.
    """

    def __init__(self, pool: TrackPool, cars: CarTables, s: np.ndarray | None = None,
                 widths: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.pool, self.cars = pool, cars
        self._s: np.ndarray | None = s if widths is not None else None
        self._widths: tuple[np.ndarray, np.ndarray] = widths if widths is not None else (cars.width_left,
                                                                                          cars.width_right)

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


def _aligned(shape: tuple[int, int], align: int = 64) -> np.ndarray:
    """A zeroed float64 array of ``shape`` whose data starts on an ``align``-byte boundary."""
    size = shape[0] * shape[1]
    buf = np.zeros(size + align // 8)
    start = (-buf.ctypes.data % align) // 8
    return buf[start:start + size].reshape(shape)
