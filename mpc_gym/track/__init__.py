"""Closed tracks: an arc-length parametrised centre line with widths, and fast projection.

A :class:`Track` is built once from waypoints of a closed loop and then queried at every
environment step, so the work is split accordingly:

* **construction** fits a periodic parametric spline through (or, with ``smoothing``, near)
  the waypoints, measures its arc length, resamples it every ~0.5 m and fits a periodic cubic
  spline in arc length ``s`` through those samples. That second spline *is* the track: its
  per-segment polynomial coefficients are kept as a NumPy array (batched queries) and as a
  list of Python tuples (the scalar fast path of :meth:`Track.project`).
* **queries** (``position``, ``heading``, ``curvature``, ``project``...) evaluate those cubics
  directly; there is no per-call spline object overhead.

Conventions: SI units (m, rad, 1/m). ``s`` is arc length along the direction of travel, wrapped
modulo :attr:`Track.length`; ``n`` is the signed lateral offset, positive to the *left* of the
direction of travel; curvature is positive when the centre line turns left (counter-clockwise).

Input rules (a ``ValueError`` says what was wrong and how to fix it, nothing is half-built):

* waypoints ``(N, 2)``, finite; a repeated closing point (last == first) is dropped;
* consecutive duplicates are dropped (surveyed files often repeat a point; points closer
  than 0.1 % of the median spacing count as repeats, they would only put a kink in the
  curve); if fewer than 4 distinct points remain, or the points are collinear, or the fitted
  curve has a cusp, the input is rejected as degenerate;
* waypoints that fold back (the path turns by more than 135 degrees at one point, going back
  the way it came) are rejected, naming the point;
* widths are scalars or one value per waypoint, finite and strictly positive;
* numbers are real numbers: bools and strings are refused (:mod:`mpc_gym.checks`).

CSV files (:meth:`Track.from_csv`) are also refused when the path is open (last point far
from the first, unless ``close=True``) or the centre line, after smoothing, turns tighter than
the car can (``min_radius``, default L / tan(max_steer) = 5.73 m); their errors name file lines.

A centre line that crosses itself is *not* rejected (a figure of eight with a bridge is a
track); :meth:`Track.is_self_intersecting` tells, and the built-in and procedural tracks
never do.

Modules: :mod:`.spline` (the :class:`Track` class: fit, evaluation, projection, sampling),
:mod:`.validation` (input checks), :mod:`.smoothing` (filtering noisy surveys), :mod:`.formats`
(CSV files), :mod:`.polyline` (self-intersection test), :mod:`.shipped` (the real circuits
shipped in the package, by name). Where a track spec (a name, ``"random:<seed>"``, a path)
becomes a :class:`Track`: :mod:`mpc_gym.track_library`.
"""

from __future__ import annotations

from .formats import read_waypoint_csv
from .smoothing import auto_smoothing
from .spline import Track

__all__ = ["Track", "auto_smoothing", "read_waypoint_csv"]
