"""What counts as a number where the package takes one: the checks every constructor shares.

A value meant as a number is a real number: Python ``int``/``float`` or a NumPy integer/float
scalar. ``bool`` is not (``True`` is an ``int`` subclass in Python, but ``delay=True`` is a
mistake, not a 1 s delay), nor is a string (``"0.1"``), ``None`` or a complex number. The
functions raise a ``ValueError`` that names the argument, says what it must be and shows what
it got, so the error surfaces where the value enters (a constructor, a loader, ``reset``).

* :func:`is_real`: the predicate;
* :func:`finite_number`: a finite real, optionally positive or non-negative, as a ``float``;
* :func:`whole_number`: an integer at least some minimum, as an ``int``;
* :func:`real_array`: an array of reals (no bools, strings or objects), as a float array.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

__all__ = ["is_real", "finite_number", "whole_number", "real_array"]


def is_real(value: object) -> bool:
    """True for a real number (int, float, NumPy integer/float scalar), False for bools and the rest."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _got(value: object) -> str:
    return f"got {value!r} ({type(value).__name__})"


def finite_number(value: object, name: str, unit: str = "", *, positive: bool = False,
                  non_negative: bool = False) -> float:
    """``value`` as a float; ValueError unless a finite real (and > 0 / >= 0 when asked).

    ``name`` and ``unit`` (e.g. ``"s"``, ``"m"``) go into the message.

    >>> finite_number(0.5, "max_time", "s", positive=True)
    0.5
    """
    kind = "a positive" if positive else "a non-negative" if non_negative else "a finite"
    what = f"{name} must be {kind} number" + (f" ({unit})" if unit else "")
    if not is_real(value):
        raise ValueError(f"{what}, {_got(value)}")
    x = float(value)  # type: ignore[arg-type]
    if not np.isfinite(x):
        raise ValueError(f"{what}, finite (no NaN/inf), got {value!r}")
    if (positive and not x > 0.0) or (non_negative and not x >= 0.0):
        raise ValueError(f"{what}, got {value!r}")
    return x


def whole_number(value: object, name: str, minimum: int) -> int:
    """``value`` as an int; ValueError unless an integer (not a bool, not a float) >= ``minimum``."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, {_got(value)}")
    return int(value)


def real_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a new float array; ValueError for bools, strings, None or mixed objects.

    Shape and finiteness are the caller's to check (they differ: waypoints, widths, per-car values).
    """
    try:
        arr = np.array(value)
    except (TypeError, ValueError) as exc:  # ragged nesting
        raise ValueError(f"{name} must be numbers, {_got(value)}: {exc}") from None
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be real numbers (not bools, strings or None), got {value!r} "
                         f"(dtype {arr.dtype})")
    return arr.astype(float)
