"""The two messages of the protocol, in the simulator's own units, checked where they enter.

:class:`Telemetry` is what the simulator sends each step (``42["telemetry",{...}]``) and
:class:`SteerCommand` what the controller answers (``42["steer",{...}]``). Both keep the
simulator's units and signs (mph, steering positive to the right, paths in the car frame);
:mod:`mpc_gym.udacity.conventions` converts. ``from_json`` raises :class:`MessageError` (a
``ValueError``) naming the key and what was wrong: a missing key, a value that is not a finite
number, point lists of different lengths. Numbers may come as JSON numbers or as numeric
strings (the simulator's older scenes send strings); booleans are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from .conventions import psi_unity_from_psi

__all__ = ["MessageError", "Telemetry", "SteerCommand"]

MAX_POINTS = 1000
"""Most points a message's point lists may hold (the simulator sends 6; a path a few dozen)."""


class MessageError(ValueError):
    """A telemetry or steer message that cannot be used; the message names the key."""


def _number(data: Mapping[str, Any], key: str, what: str) -> float:
    if key not in data:
        raise MessageError(f"{what} has no {key!r} (keys: {sorted(map(str, data))})")
    value = data[key]
    if isinstance(value, bool):
        raise MessageError(f"{what}[{key!r}] must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise MessageError(f"{what}[{key!r}] must be a number, got {str(value)[:40]!r}") from None
    if not math.isfinite(number):
        raise MessageError(f"{what}[{key!r}] must be finite, got {value!r}")
    return number


def _numbers(data: Mapping[str, Any], key: str, what: str, required: bool = True) -> tuple[float, ...]:
    if key not in data:
        if required:
            raise MessageError(f"{what} has no {key!r} (keys: {sorted(map(str, data))})")
        return ()
    values = data[key]
    if not isinstance(values, (list, tuple)):
        raise MessageError(f"{what}[{key!r}] must be a list of numbers, got {type(values).__name__}")
    if len(values) > MAX_POINTS:
        raise MessageError(f"{what}[{key!r}] holds {len(values)} values, more than {MAX_POINTS}")
    return tuple(_number({key: v}, key, what) for v in values)


def _mapping(data: Any, what: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise MessageError(f"{what} must be a JSON object, got {type(data).__name__}: {str(data)[:60]!r}")
    return data


@dataclass(frozen=True)
class Telemetry:
    """One telemetry message, in the simulator's units (see :mod:`mpc_gym.udacity`)."""

    ptsx: tuple[float, ...]
    """World x of the waypoints, m (the one behind the car first, then the next ones)."""
    ptsy: tuple[float, ...]
    """World y of the waypoints, m (Unity's z)."""
    x: float
    """World x of the car, m."""
    y: float
    """World y of the car, m."""
    psi: float
    """Heading, rad counter-clockwise from +x, in [0, 2 pi)."""
    psi_unity: float
    """Heading, rad clockwise from +y (north), in [0, 2 pi)."""
    speed: float
    """Speed, mph."""
    steering_angle: float
    """Steering angle acting now, rad, positive to the right."""
    throttle: float
    """Throttle acting now, in [-1, 1]."""

    def __post_init__(self) -> None:
        if len(self.ptsx) != len(self.ptsy):
            raise MessageError(f"telemetry has {len(self.ptsx)} ptsx but {len(self.ptsy)} ptsy")

    @classmethod
    def from_json(cls, data: Any) -> "Telemetry":
        """The telemetry of a ``42["telemetry",data]`` frame; :class:`MessageError` if unusable.

        ``psi_unity`` may be missing (it is then derived from ``psi``); everything else must be
        there, finite, with as many ``ptsx`` as ``ptsy``.
        """
        what = "telemetry"
        data = _mapping(data, what)
        psi = _number(data, "psi", what)
        psi_unity = _number(data, "psi_unity", what) if "psi_unity" in data else psi_unity_from_psi(psi)
        return cls(ptsx=_numbers(data, "ptsx", what), ptsy=_numbers(data, "ptsy", what),
                   x=_number(data, "x", what), y=_number(data, "y", what), psi=psi, psi_unity=psi_unity,
                   speed=_number(data, "speed", what), steering_angle=_number(data, "steering_angle", what),
                   throttle=_number(data, "throttle", what))

    def to_json(self) -> dict[str, Any]:
        """The message body, JSON-ready, keys as the simulator names them."""
        return {"ptsx": list(self.ptsx), "ptsy": list(self.ptsy), "x": self.x, "y": self.y, "psi": self.psi,
                "psi_unity": self.psi_unity, "speed": self.speed, "steering_angle": self.steering_angle,
                "throttle": self.throttle}


@dataclass(frozen=True)
class SteerCommand:
    """One steer message, in the simulator's conventions (see :mod:`mpc_gym.udacity`)."""

    steering_angle: float
    """Steering command, the angle over 25 degrees, in [-1, 1], positive to the right."""
    throttle: float
    """Throttle command in [-1, 1]; negative brakes."""
    mpc_x: tuple[float, ...] = field(default=())
    """The controller's predicted path (drawn green), car frame x (forward), m."""
    mpc_y: tuple[float, ...] = field(default=())
    """... and y (left), m."""
    next_x: tuple[float, ...] = field(default=())
    """The reference path (drawn yellow), car frame x (forward), m."""
    next_y: tuple[float, ...] = field(default=())
    """... and y (left), m."""

    def __post_init__(self) -> None:
        for a, b in (("mpc_x", "mpc_y"), ("next_x", "next_y")):
            if len(getattr(self, a)) != len(getattr(self, b)):
                raise MessageError(f"steer has {len(getattr(self, a))} {a} but {len(getattr(self, b))} {b}")

    @classmethod
    def from_json(cls, data: Any) -> "SteerCommand":
        """The command of a ``42["steer",data]`` frame; :class:`MessageError` if unusable.

        ``steering_angle`` and ``throttle`` must be finite numbers (values outside [-1, 1] are
        kept: the receiver clips them, as the simulator does); the paths are optional.
        """
        what = "steer"
        data = _mapping(data, what)
        return cls(steering_angle=_number(data, "steering_angle", what), throttle=_number(data, "throttle", what),
                   mpc_x=_numbers(data, "mpc_x", what, False), mpc_y=_numbers(data, "mpc_y", what, False),
                   next_x=_numbers(data, "next_x", what, False), next_y=_numbers(data, "next_y", what, False))

    def to_json(self) -> dict[str, Any]:
        """The message body, JSON-ready, keys as the simulator reads them."""
        return {"steering_angle": self.steering_angle, "throttle": self.throttle, "mpc_x": list(self.mpc_x),
                "mpc_y": list(self.mpc_y), "next_x": list(self.next_x), "next_y": list(self.next_y)}
