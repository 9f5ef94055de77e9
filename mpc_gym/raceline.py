"""A racing line: the minimum-curvature path inside the track's edges, as a :class:`Track`.

:func:`racing_line` moves stations of the centre line sideways, ``r_i = p_i + alpha_i n_i``
(``p_i`` every ``spacing`` m along the centre line, ``n_i`` its unit normal to the left), to
minimise the integral of the squared curvature of the path, ``sum_i kappa_i^2 spacing``, with
every offset inside the corridor::

    -(width_right_i - half_width - margin) <= alpha_i <= width_left_i - half_width - margin

``half_width`` is half the car's body width (``VehicleParams.width / 2``), so the car's body
stays a ``margin`` from the edges when its reference point is on the line.

The curvature at station ``i`` is the discrete one of :func:`mpc_gym.geometry.polyline_curvature`
(the turn between the two segments over their mean length): exact on a regular polygon to
second order, and, unlike the curvature linearised about the centre line, it falls as a line
moves outwards on an arc (on a circle the result is the outer-edge arc). It is not quadratic in
the offsets, so the problem is solved by Gauss-Newton: each iteration linearises the curvature
about the current line (a banded Jacobian, computed analytically in NumPy,
`_curvature_and_jacobian`) and solves the bounded least-squares step as a sparse QP with CasADi's active-set
``qrqp`` (through ``casadi.conic``, warm-started with the previous step's active bounds), damped Levenberg-Marquardt style, until the largest move is below 1 mm.

The result is a :class:`Track` through the moved stations (interpolated, no smoothing), so
projection, rendering and the reference lap (:func:`mpc_gym.reference_lap_time` with
``line="racing"``) work on it; its widths are the distances from the line to the real edges
(measured along the centre line's normals: ``width_left - alpha``, ``width_right + alpha``), its
name the track's with ``" racing line"``. Results are cached per track object and arguments.

Units: metres, 1/m. Minimum curvature is not minimum time (it ignores that a shorter path may be
quicker): on a circle the minimum-time line is the inner edge, this one the outer.
"""

from __future__ import annotations

import math
import weakref
from typing import Any

import numpy as np

from .checks import finite_number
from .geometry import polyline_curvature
from .track import Track
from .vehicle import VehicleParams

__all__ = ["racing_line", "racing_line_offsets", "corridor", "DEFAULT_MARGIN", "DEFAULT_SPACING"]

DEFAULT_MARGIN = 0.25
"""Default clearance between the car's body and the track edge on the racing line, m."""
DEFAULT_SPACING = 3.0
"""Default station spacing along the centre line, m."""
_TOL = 1e-3
"""Stop once no station moves more than this in an iteration, m."""
_GAIN_TOL = 1e-6
"""... or once an iteration lowers the objective by less than this fraction."""
_MAX_ITER = 60
"""Gauss-Newton iterations at most."""
_DAMPING_FLOOR = 1e-6
"""Least Levenberg-Marquardt damping, relative to the mean of diag(J'J)."""

_CACHE: "weakref.WeakKeyDictionary[Track, dict[tuple, tuple[Track, np.ndarray, np.ndarray]]]" = weakref.WeakKeyDictionary()


def corridor(track: Track, s: np.ndarray, half_width: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lower, upper)`` (m, positive left) of the reference point's lateral offset at ``s`` (m):
    the edges less ``half_width`` (half the car's body width, m) and ``margin`` (m).

    ValueError naming the first station where the road is too narrow for them.
    """
    upper = np.asarray(track.width_left(s), dtype=float) - half_width - margin
    lower = -(np.asarray(track.width_right(s), dtype=float) - half_width - margin)
    upper, lower = np.broadcast_to(upper, np.shape(s)), np.broadcast_to(lower, np.shape(s))
    narrow = lower > upper
    if np.any(narrow):
        i = int(np.flatnonzero(narrow)[0])
        width = float(track.width_left(s[i]) + track.width_right(s[i]))
        raise ValueError(f"track {track.name!r} is {width:.2f} m wide at s = {float(s[i]):.1f} m, narrower than the car "
                         f"({2 * half_width:.2f} m) and twice the margin ({margin:g} m); use a smaller margin")
    return lower, upper


def _curvature_and_jacobian(alpha: np.ndarray, points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete curvature at every station of the closed line (m,) 1/m, and its derivatives
    (m, 3) with respect to the offsets of the previous, the same and the next station (1/m^2).

    The curvature is :func:`mpc_gym.geometry.polyline_curvature`'s (the turn between the two
    segments at a station over their mean length); its derivatives are analytic: a segment's
    heading moves by ``perp(e) / |e|^2`` per unit move of its end, its length by ``e / |e|``.
    """
    r = points + alpha[:, None] * normals
    closed = np.vstack([r[-1:], r, r[:1]])  # previous station of the first, next of the last
    kappa = polyline_curvature(closed)
    e = np.diff(closed, axis=0)  # (m + 1, 2): e[i] ends at station i, e[i + 1] starts there
    length = np.hypot(e[:, 0], e[:, 1])
    perp = np.column_stack([-e[:, 1], e[:, 0]]) / (length**2)[:, None]  # d heading / d end point
    unit = e / length[:, None]  # d length / d end point
    e1, e2 = slice(0, -1), slice(1, None)
    mean = 0.5 * (length[e1] + length[e2])
    # d turn / d point and d mean length / d point, for the previous, this and the next point.
    d_turn = (perp[e1], -perp[e1] - perp[e2], perp[e2])
    d_mean = (-0.5 * unit[e1], 0.5 * (unit[e1] - unit[e2]), 0.5 * unit[e2])
    n3 = (np.roll(normals, 1, axis=0), normals, np.roll(normals, -1, axis=0))
    jac = np.column_stack([np.einsum("ij,ij->i", dt - kappa[:, None] * dm, nk) / mean
                           for dt, dm, nk in zip(d_turn, d_mean, n3)])
    return kappa, jac


def _normal_equations(jac: np.ndarray, residual: np.ndarray, weight: np.ndarray, lam: float) -> tuple[Any, np.ndarray]:
    """``(H, g)`` of the Gauss-Newton step: ``H = W^2 J'J + lam I`` (CSC on a fixed pentadiagonal,
    periodic pattern, zeros kept) and ``g = W^2 J' residual``, for the banded ``jac`` (m, 3)."""
    import scipy.sparse as sp

    m = jac.shape[0]
    cols = (np.arange(m)[:, None] + np.array([-1, 0, 1])[None, :]) % m  # (m, 3)
    w2 = (weight * weight)[:, None]
    rows_h = np.repeat(cols, 3, axis=1).ravel()
    cols_h = np.tile(cols, (1, 3)).ravel()
    vals = (w2[:, :, None] * jac[:, :, None] * jac[:, None, :]).ravel()
    diag = np.arange(m)
    hess = sp.coo_matrix((np.concatenate([vals, np.full(m, lam)]),
                          (np.concatenate([rows_h, diag]), np.concatenate([cols_h, diag]))), shape=(m, m)).tocsc()
    hess.sum_duplicates()
    hess.sort_indices()
    grad = np.zeros(m)
    np.add.at(grad, cols.ravel(), (w2 * jac * residual[:, None]).ravel())
    return hess, grad


def _qp_solver(pattern: Any) -> Any:
    """A sparse active-set QP solver (CasADi's ``qrqp``) for box-constrained QPs with Hessian
    sparsity ``pattern``."""
    import casadi as ca

    opts = {"print_iter": False, "print_header": False, "print_info": False, "max_iter": 5000,
            "error_on_fail": False}
    return ca.conic("racing_line_qp", "qrqp", {"h": pattern, "a": ca.Sparsity(0, pattern.size1())}, opts)


def racing_line_offsets(track: Track, vehicle: VehicleParams | None = None, margin: float = DEFAULT_MARGIN,
                        spacing: float = DEFAULT_SPACING) -> tuple[np.ndarray, np.ndarray]:
    """Stations ``s`` (m, along the centre line) and offsets ``alpha`` (m, positive left) of the
    minimum-curvature line of :func:`racing_line` (same arguments, same cache)."""
    _, s, alpha = _solve(track, vehicle, margin, spacing)
    return s.copy(), alpha.copy()


def racing_line(track: Track, vehicle: VehicleParams | None = None, margin: float = DEFAULT_MARGIN,
                spacing: float = DEFAULT_SPACING) -> Track:
    """The minimum-curvature line of ``track`` for ``vehicle`` (default car) as a :class:`Track`.

    ``margin`` (m, >= 0) is the clearance between the car's body and the edges; ``spacing`` (m,
    > 0) the station spacing along the centre line. Tracks built without widths have the default
    width (:class:`Track`: 5 m either side; CSV files without widths 10 m in all). ValueError for a
    track narrower than the car plus twice the margin (naming where), or arguments that are not
    positive finite numbers. See the module docstring for the formulation.
    """
    return _solve(track, vehicle, margin, spacing)[0]


def _solve(track: Track, vehicle: VehicleParams | None, margin: float, spacing: float) -> tuple[Track, np.ndarray, np.ndarray]:
    if not isinstance(track, Track):
        raise ValueError(f"track must be a mpc_gym.Track (see mpc_gym.make_track), got {type(track).__name__}")
    p = vehicle if vehicle is not None else VehicleParams()
    if not isinstance(p, VehicleParams):
        raise ValueError(f"vehicle must be a mpc_gym.VehicleParams (or None), got {type(vehicle).__name__}")
    margin = finite_number(margin, "margin (clearance from the edges)", "m", non_negative=True)
    spacing = finite_number(spacing, "spacing (between stations)", "m", positive=True)
    key = (0.5 * p.width, margin, spacing)
    per_track = _CACHE.setdefault(track, {})
    if key not in per_track:
        per_track[key] = _optimise(track, 0.5 * p.width, margin, spacing)
    return per_track[key]


def _optimise(track: Track, half_width: float, margin: float, spacing: float) -> tuple[Track, np.ndarray, np.ndarray]:
    """The stations, their corridor, and the Gauss-Newton solve (see the module docstring)."""
    m = max(16, int(math.ceil(track.length / spacing)))
    s = np.arange(m) * (track.length / m)
    points = np.asarray(track.position(s))
    tangent = np.asarray(track.tangent(s))
    normals = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    lower, upper = _station_bounds(track, s, half_width, margin)
    weight = np.full(m, math.sqrt(track.length / m))  # residual kappa sqrt(ds): the integral of kappa^2
    alpha = _gauss_newton(np.clip(np.zeros(m), lower, upper), points, normals, lower, upper, weight)
    line = _line(track, s, points, normals, alpha)
    for _ in range(3):  # between stations the line may still bulge over a bound: tighten there, solve on
        tight = _tighten(track, line, s, half_width, margin, lower, upper)
        if tight is None:
            break
        lower, upper = tight
        alpha = _gauss_newton(np.clip(alpha, lower, upper), points, normals, lower, upper, weight)
        line = _line(track, s, points, normals, alpha)
    for arr in (s, alpha):
        arr.flags.writeable = False
    return line, s, alpha


def _station_bounds(track: Track, s: np.ndarray, half_width: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The corridor at the stations ``s`` (m), its inner side of each bend moved in by the sagitta
    ``h^2 kappa_b / 8`` of the bound over a station spacing ``h`` (``kappa_b`` its curvature, 1/m):
    a line touching the inner bound at two stations cuts inside it between them by up to that."""
    lower, upper = corridor(track, s, half_width, margin)
    h = track.length / s.size
    kappa = np.asarray(track.curvature(s), dtype=float)
    bound = np.where(kappa > 0.0, upper, lower)  # the inner side: left in a left-hand bend
    kappa_b = np.abs(kappa) / np.maximum(1.0 - bound * kappa, 0.05)
    sag = np.minimum(h * h * kappa_b / 8.0, 0.25 * (upper - lower))
    return np.where(kappa < 0.0, lower + sag, lower), np.where(kappa > 0.0, upper - sag, upper)


def _tighten(track: Track, line: Track, s: np.ndarray, half_width: float, margin: float, lower: np.ndarray,
             upper: np.ndarray, tol: float = 2e-3) -> tuple[np.ndarray, np.ndarray] | None:
    """Station bounds moved in where ``line``, sampled between the stations, is more than ``tol``
    (m) over the corridor (by that excess plus ``tol`` at the stations either side), or None."""
    m = s.size
    h = track.length / m
    s_c, n_c, _ = track.project_many(line.position(np.linspace(0.0, line.length, 4 * m, endpoint=False)))
    lo, up = corridor(track, s_c, half_width, margin)
    over_up, over_lo = n_c - up, lo - n_c
    bad = np.flatnonzero(np.maximum(over_up, over_lo) > tol)
    if bad.size == 0:
        return None
    lower, upper = lower.copy(), upper.copy()
    for k in bad:
        i = int(s_c[k] // h) % m
        for j in (i, (i + 1) % m):
            if over_up[k] > tol:
                upper[j] = max(upper[j] - over_up[k] - tol, lower[j])
            else:
                lower[j] = min(lower[j] + over_lo[k] + tol, upper[j])
    return lower, upper


def _line(track: Track, s: np.ndarray, points: np.ndarray, normals: np.ndarray, alpha: np.ndarray) -> Track:
    """The :class:`Track` through the stations moved by ``alpha``, widths to the real edges."""
    xy = points + alpha[:, None] * normals
    wl = np.asarray(track.width_left(s), dtype=float) - alpha
    wr = np.asarray(track.width_right(s), dtype=float) + alpha
    return Track(xy, wl, wr, name=f"{track.name} racing line")


def _gauss_newton(alpha: np.ndarray, points: np.ndarray, normals: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Offsets (m,) minimising ``sum (weight kappa)^2`` within ``[lower, upper]`` from ``alpha``:
    Levenberg-Marquardt-damped Gauss-Newton steps, each a sparse QP (qrqp)."""
    import casadi as ca

    m = alpha.size
    solver: Any = None
    pattern: Any = None
    lam = np.zeros(m)
    damping = 1e-4  # Levenberg-Marquardt, relative to the mean of diag(W^2 J'J)
    kappa, jac = _curvature_and_jacobian(alpha, points, normals)
    cost = float(np.sum((weight * kappa) ** 2))
    for _ in range(_MAX_ITER):
        scale = float(np.mean(np.sum(jac * jac, axis=1) * weight * weight))
        hess, grad = _normal_equations(jac, kappa, weight, damping * scale + 1e-12)
        if solver is None:
            pattern = ca.Sparsity(m, m, hess.indptr.tolist(), hess.indices.tolist())
            solver = _qp_solver(pattern)
        sol = solver(h=ca.DM(pattern, hess.data), g=grad, lbx=lower - alpha, ubx=upper - alpha, lam_x0=lam)
        step = np.asarray(sol["x"]).ravel()
        lam = np.asarray(sol["lam_x"]).ravel()  # the active bounds: the next step's warm start
        if not np.all(np.isfinite(step)):
            break
        trial = np.clip(alpha + step, lower, upper)
        k_trial, j_trial = _curvature_and_jacobian(trial, points, normals)
        c_trial = float(np.sum((weight * k_trial) ** 2))
        if c_trial <= cost:
            moved = float(np.max(np.abs(trial - alpha)))
            gain = (cost - c_trial) / max(cost, 1e-300)
            alpha, kappa, jac, cost = trial, k_trial, j_trial, c_trial
            damping = max(damping * 0.3, _DAMPING_FLOOR)
            if moved < _TOL or gain < _GAIN_TOL:
                break
        else:
            damping *= 10.0
            if damping > 1e4:
                break
    return alpha
