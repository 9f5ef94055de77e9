"""Units and sign conventions of the Udacity simulator, and their conversion to this package's.

Each function converts one quantity and says which way (see the package docstring,
:mod:`mpc_gym.udacity`, for where each convention comes from):

==================  ==============================  ======================================
quantity            the simulator                   this package
==================  ==============================  ======================================
speed               mph                             m/s
steering command    ``delta / 25 deg``, + = right   ``delta / max_steer``, + = left
steering telemetry  rad, + = right                  normalised, + = left
heading ``psi``     rad CCW from +x, in [0, 2 pi)   rad CCW from +x, in [-pi, pi)
``psi_unity``       rad clockwise from +y (north)   (not used)
paths drawn         car frame: x forward, y left    world frame
==================  ==============================  ======================================

The 25 degree limit of the simulator equals the default car's ``max_steer`` (0.436332 rad), so
with the default vehicle a normalised command simply changes sign.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import to_car_frame, to_world_frame, wrap_angle

__all__ = [
    "MPH",
    "SIM_MAX_STEER",
    "mph_to_ms",
    "ms_to_mph",
    "steer_to_sim",
    "steer_from_sim",
    "steer_angle_to_sim",
    "steer_angle_from_sim",
    "psi_to_sim",
    "psi_unity_from_psi",
    "psi_from_psi_unity",
    "car_frame_lists",
    "to_car_frame",
    "to_world_frame",
]

MPH = 0.44704
"""One mile per hour in m/s (exact: 1609.344 m / 3600 s)."""
SIM_MAX_STEER = math.radians(25.0)
"""The simulator's steering lock, rad: its command is the steering angle over this."""


def mph_to_ms(speed_mph: float) -> float:
    """Speed in mph -> m/s."""
    return float(speed_mph) * MPH


def ms_to_mph(speed_ms: float) -> float:
    """Speed in m/s -> mph."""
    return float(speed_ms) / MPH


def steer_to_sim(steer: float, max_steer: float = SIM_MAX_STEER) -> float:
    """This env's normalised steering (+ = left, 1 = ``max_steer`` rad) -> the simulator's command
    (+ = right, 1 = 25 degrees), clipped to [-1, 1]."""
    return min(max(-float(steer) * max_steer / SIM_MAX_STEER, -1.0), 1.0)


def steer_from_sim(command: float, max_steer: float = SIM_MAX_STEER) -> float:
    """The simulator's steering command (+ = right, 1 = 25 degrees) -> this env's normalised
    steering (+ = left, 1 = ``max_steer`` rad), clipped to [-1, 1]."""
    return min(max(-float(command) * SIM_MAX_STEER / max_steer, -1.0), 1.0)


def steer_angle_to_sim(steer: float, max_steer: float = SIM_MAX_STEER) -> float:
    """This env's normalised steering -> the telemetry's ``steering_angle``: rad, + = right."""
    return -float(steer) * max_steer


def steer_angle_from_sim(angle: float, max_steer: float = SIM_MAX_STEER) -> float:
    """The telemetry's ``steering_angle`` (rad, + = right) -> this env's normalised steering,
    clipped to [-1, 1]."""
    return min(max(-float(angle) / max_steer, -1.0), 1.0)


def psi_to_sim(psi: float) -> float:
    """Heading (rad, counter-clockwise from +x) as the simulator sends ``psi``: in [0, 2 pi)."""
    return float(psi) % (2.0 * math.pi)


def psi_unity_from_psi(psi: float) -> float:
    """``psi_unity`` (rad, clockwise from +y, Unity's yaw about its up axis) of a heading
    ``psi`` (rad, counter-clockwise from +x): ``pi/2 - psi``, in [0, 2 pi)."""
    return (0.5 * math.pi - float(psi)) % (2.0 * math.pi)


def psi_from_psi_unity(psi_unity: float) -> float:
    """Heading (rad, counter-clockwise from +x, in [-pi, pi)) of a ``psi_unity`` (rad, clockwise
    from +y): the simulator's own ``convertAngle``."""
    return float(wrap_angle(0.5 * math.pi - float(psi_unity)))


def car_frame_lists(points: np.ndarray, x: float, y: float, psi: float) -> tuple[list[float], list[float]]:
    """World points (P, 2) m -> the simulator's car-frame lists ``(xs, ys)`` (x forward, y left),
    finite points only (a path the simulator draws as ``mpc_x``/``mpc_y`` or ``next_x``/``next_y``)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    local = to_car_frame(pts, x, y, psi)
    local = local[np.all(np.isfinite(local), axis=1)]
    return [float(v) for v in local[:, 0]], [float(v) for v in local[:, 1]]

