"""Preprocessing of noisy waypoints before the track spline is fitted (lengths in m).

* :func:`auto_smoothing`: the default ``(smoothing, radius_floor)`` for a file, by its spacing;
* :func:`smooth_loop`: resample a closed loop every ~1 m, low-pass filter it (periodic
  Whittaker-Henderson smoother, solved by FFT), optionally relax spots tighter than a radius;
* :func:`limit_curvature`: that relaxation on its own (total turn preserved, blended out).

Used by :class:`mpc_gym.track.Track` when it is given ``smoothing > 0`` or a ``radius_floor``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import splev, splprep

from .validation import repeat_mask

__all__ = ["auto_smoothing", "smooth_loop", "limit_curvature"]


def auto_smoothing(xy: np.ndarray) -> tuple[float, float | None]:
    """Default ``(smoothing, radius_floor)`` (m) for waypoints ``xy``, by their median spacing.

    Over 8 m apart: hand-placed waypoints, interpolated as they are (``(0, None)``). Denser:
    a survey with GPS jitter, ``(6.0, 10.0)`` (see :meth:`Track.from_csv`). The spacing is that
    of the distinct points (:func:`~.validation.repeat_mask`): repeated rows, which the track
    drops anyway, do not make a file look denser than it is.
    """
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or not np.all(np.isfinite(xy)):
        return 0.0, None
    xy = xy[repeat_mask(xy)]
    if len(xy) < 8:
        return 0.0, None
    spacing = float(np.median(np.hypot(*np.diff(xy, axis=0).T)))
    if spacing > 8.0:
        return 0.0, None
    return 6.0, 10.0


def smooth_loop(pts: np.ndarray, smoothing: float,
                 radius_floor: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Resample the loop every ~1 m, low-pass filter it, relax turns tighter than the floor.

    Returns the processed points (closing point not repeated, every ~2 m) and, for each
    input waypoint, its fraction of the way round the loop (to place its widths).
    """
    closed = np.vstack([pts, pts[:1]])
    u_in = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    try:
        tck, _ = splprep(closed.T, u=u_in, s=0.0, per=1, k=3, quiet=2)
    except Exception as exc:
        raise ValueError(f"could not fit a closed spline through the waypoints: {exc}") from exc
    total = float(u_in[-1])
    n = max(64, int(math.ceil(total / 1.0)))
    h = total / n
    x, y = splev(np.arange(n) * h, tck)
    z = np.asarray(x) + 1j * np.asarray(y)
    if smoothing > 0.0:
        # Periodic Whittaker-Henderson smoother: minimises |z - data|^2 + lam |D2 z|^2, which
        # for uniform samples of a loop is a circulant system, solved exactly by FFT.
        omega = 2.0 * np.pi * np.fft.fftfreq(n)
        lam = (smoothing / h) ** 4
        z = np.fft.ifft(np.fft.fft(z) / (1.0 + lam * (2.0 - 2.0 * np.cos(omega)) ** 2))
    if radius_floor is not None:
        z = limit_curvature(z, radius_floor)
    step = 2 if n >= 128 else 1
    z = z[::step]
    return np.column_stack([z.real, z.imag]), u_in[:-1] / total


def limit_curvature(z: np.ndarray, radius: float, blend: float = 50.0) -> np.ndarray:
    """Spread the turn of a closed polyline (complex points) so no vertex turns tighter than ``radius``.

    The turn at each vertex in excess of ``segment length / radius`` is passed half to each
    neighbour until none exceeds it (the total turn of each tight spot is preserved, so the
    loop beyond it keeps its heading). Rebuilt from the new headings, the loop beyond a relaxed
    spot is shifted a little; that shift is blended out smoothly over ``blend`` m either side
    of each spot, so the rest of the loop stays exactly where the data put it.
    """
    seg = np.roll(z, -1) - z  # segment i: p_i -> p_i+1
    length = np.abs(seg)
    turn0 = np.angle(seg / np.roll(seg, 1))  # turn at vertex i, from segment i-1 to segment i
    limit = 0.5 * (length + np.roll(length, 1)) / radius
    if np.all(np.abs(turn0) <= limit):
        return z
    if float(np.sum(length)) < 2.0 * np.pi * radius:
        raise ValueError(f"the loop is too short ({np.sum(length):.1f} m) for radius_floor={radius} m")
    turn = turn0.copy()
    for _ in range(100_000):
        over = np.abs(turn) - limit
        mask = over > 1e-4 * limit
        if not mask.any():
            break
        excess = np.where(mask, np.sign(turn) * over, 0.0)
        turn = turn - excess + 0.5 * (np.roll(excess, 1) + np.roll(excess, -1))
    else:
        raise ValueError(f"could not relax the centre line to radius_floor={radius} m; use a smaller floor")
    heading = np.angle(seg[0]) + np.concatenate([[0.0], np.cumsum(turn[1:])])
    steps = length * np.exp(1j * heading)
    out = z[0] + np.concatenate([[0.0], np.cumsum(steps)[:-1]])
    shift = out - z  # constant between relaxed spots
    # Vertices within `blend` of a relaxed one get a smooth blend of the shifts either side.
    n = len(z)
    width = int(math.ceil(blend / float(np.mean(length))))
    touched = np.abs(turn - turn0) > 1e-12
    near = np.convolve(np.concatenate([touched[-width:], touched, touched[:width]]).astype(float),
                       np.ones(2 * width + 1), mode="valid") > 0.0
    if near.all():  # tight everywhere: spread the closing mismatch linearly instead
        return out - np.sum(steps) * np.arange(n) / n
    start = int(np.flatnonzero(~near)[0])
    order = np.roll(np.arange(n), -start)  # begin on an untouched vertex
    near_r = near[order]
    shift_r = shift[order]
    correction = shift_r.copy()
    k = 0
    while k < n:
        if not near_r[k]:
            k += 1
            continue
        a = k
        while k < n and near_r[k]:
            k += 1
        left, right = shift_r[a - 1], shift_r[k % n]
        u = (np.arange(a, k) - (a - 1)) / (k - (a - 1))
        correction[a:k] = left + (right - left) * u * u * (3.0 - 2.0 * u)  # smoothstep
    result = np.empty_like(z)
    result[order] = out[order] - correction
    return result
