"""Reference lap time: a quasi-steady-state speed profile along the centre line.

The yardstick every lap time in the project is compared with. For a car with parameters
:class:`~mpc_gym.vehicle.VehicleParams` on a :class:`~mpc_gym.track.Track`:

1. **Grip limit.** ``v(s) <= sqrt(mu g / |kappa(s)|)`` and ``v(s) <= top_speed``.
2. **Forward pass (traction).** Going round the loop, speed may grow at most with the net
   acceleration ``min(max_drive_accel - k v^2 - rolling_resistance, sqrt((mu g)^2 - (v^2 kappa)^2))``:
   the engine's traction less drag, bounded by what the friction ellipse leaves after cornering.
3. **Backward pass (braking).** Going backwards, speed may grow at most with the deceleration
   ``min(max_brake_accel + k v^2 + rolling_resistance, sqrt((mu g)^2 - (v^2 kappa)^2))``.
4. Passes repeat round the closed loop until the profile is periodic (it changes by < 1e-9 m/s).

Lap time is ``integral ds / v`` with constant acceleration within each step (``2 ds / (v_i + v_j)``).

By default it follows the centre line, so it is not a strict bound (a racing line cuts corners
and is faster) but a figure of what the car can do there; ``reference_lap_time(..., line="racing")``
times the same profile along the car's racing line (:mod:`mpc_gym.raceline`). Simplifications: the ellipse bounds the net
acceleration (as the dynamic plant's friction ellipse does), so at the cornering limit the drive
that balances drag is taken as free (a car on a circle at ``sqrt(mu g R)`` keeps its speed) and
hard braking at high speed, where drag adds to the brakes, is capped at ``mu g``; load transfer
and aerodynamic downforce are ignored.
"""

from __future__ import annotations

import math

import numpy as np

from .track import Track
from .vehicle import VehicleParams

__all__ = ["speed_profile", "reference_lap_time", "LINES"]


def _accel_step(w: float, kappa: float, h: float, a_max: float, drag: float, resist: float,
                grip: float) -> float:
    """Largest ``v^2`` after ``h`` m starting from ``v^2 = w``, for drive or brake limit ``a_max``.

    ``resist`` is +rolling resistance (traction: it opposes) or -rolling resistance (braking:
    it helps); ``drag`` likewise signed. Heun's method in ``w = v^2`` (``dw/ds = 2 a``).
    """
    def rate(ww: float) -> float:
        lat = ww * kappa
        ellipse = math.sqrt(max(grip * grip - lat * lat, 0.0))
        return 2.0 * max(min(a_max - drag * ww - resist, ellipse), 0.0)

    r1 = rate(w)
    r2 = rate(w + h * r1)
    return w + 0.5 * h * (r1 + r2)


def speed_profile(track: Track, vehicle: VehicleParams | None = None,
                  ds: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Quasi-steady-state speed profile ``(s, v)`` along the centre line (m, m/s).

    ``s`` has ``ceil(length / ds)`` points spaced evenly round the loop (``s[0] = 0``, the last
    point is one step before ``length``); ``v`` is the speed there. See the module docstring.
    """
    p = vehicle if vehicle is not None else VehicleParams()
    if not (isinstance(ds, (int, float)) and math.isfinite(ds) and ds > 0.0):
        raise ValueError(f"ds must be a positive step in metres, got {ds!r}")
    n = max(16, int(math.ceil(track.length / ds)))
    h = track.length / n
    s = np.arange(n) * h
    kappa = np.abs(np.asarray(track.curvature(s), dtype=float))
    grip = p.mu * p.gravity
    v_lim = np.minimum(np.sqrt(grip / np.maximum(kappa, 1e-12)), p.top_speed)
    w_lim = (v_lim**2).tolist()
    kap = kappa.tolist()
    drag = p.drag_coefficient
    w = list(w_lim)
    start = int(np.argmin(v_lim))  # the slowest corner: speed there is the grip limit
    for _ in range(50):
        before = list(w)
        # Forward: traction limits the gain from i to i+1.
        for j in range(n):
            i = (start + j) % n
            k = (i + 1) % n
            gain = _accel_step(w[i], kap[i], h, p.max_drive_accel, drag, p.rolling_resistance, grip)
            if gain < w[k]:
                w[k] = gain
        # Backward: braking limits what speed at i can be shed before i+1.
        for j in range(n):
            k = (start - j) % n
            i = (k - 1) % n
            gain = _accel_step(w[k], kap[k], h, p.max_brake_accel, -drag, -p.rolling_resistance, grip)
            if gain < w[i]:
                w[i] = gain
        if max(abs(math.sqrt(a) - math.sqrt(b)) for a, b in zip(w, before)) < 1e-9:
            break
    return s, np.sqrt(np.asarray(w))


LINES = ("centre", "racing")
"""The lines :func:`reference_lap_time` can time: the track's centre line, or its racing line
(:func:`mpc_gym.raceline.racing_line` for the same car, default margin)."""


def reference_lap_time(track: Track, vehicle: VehicleParams | None = None, ds: float = 1.0,
                       line: str = "centre") -> float:
    """Lap time (s) of :func:`speed_profile` on ``track`` for ``vehicle`` (default car).

    ``line="centre"`` times the centre line (the project's yardstick); ``"racing"`` the
    minimum-curvature racing line of the same car inside the edges
    (:func:`mpc_gym.raceline.racing_line`, computed once per track and cached).
    """
    if line not in LINES:
        raise ValueError(f"line must be one of {LINES}, got {line!r}")
    if line == "racing":
        from .raceline import racing_line

        track = racing_line(track, vehicle)
    _, v = speed_profile(track, vehicle, ds)
    h = track.length / len(v)
    v_next = np.roll(v, -1)
    return float(np.sum(2.0 * h / (v + v_next)))
