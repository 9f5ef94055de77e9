"""Closed-polyline predicates (points in m)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["polyline_self_intersects"]


def polyline_self_intersects(p: np.ndarray) -> bool:
    """Whether the closed polyline ``p`` (P, 2) has two non-adjacent segments that cross."""
    a = p
    b = np.roll(p, -1, axis=0)
    count = len(p)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    tree = cKDTree(0.5 * (a + b))
    reach = float(np.max(np.hypot(*(b - a).T)))
    for i, j in tree.query_pairs(reach * 1.01, output_type="ndarray"):
        if abs(i - j) <= 1 or abs(i - j) == count - 1:
            continue
        if np.any(hi[i] < lo[j]) or np.any(hi[j] < lo[i]):
            continue
        d1 = _orient(a[j], b[j], a[i])
        d2 = _orient(a[j], b[j], b[i])
        d3 = _orient(a[i], b[i], a[j])
        d4 = _orient(a[i], b[i], b[j])
        if d1 * d2 < 0.0 and d3 * d4 < 0.0:
            return True
    return False


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
