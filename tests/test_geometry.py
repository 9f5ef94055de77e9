"""Polyline geometry: errors of a pose against waypoints read as arcs, on analytic circles and lines."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_gym.geometry import polyline_errors


def _circle(radius: float, turn: int, spacing: float = 5.0, count: int = 20) -> np.ndarray:
    """``count`` points ``spacing`` m apart along a circle through the origin heading +x, turning left
    (turn 1) or right (turn -1): centre (0, turn * radius)."""
    a = np.arange(count) * spacing / radius
    return np.stack([radius * np.sin(a), turn * radius * (1.0 - np.cos(a))], axis=1)


@pytest.mark.parametrize("turn", [1, -1])
@pytest.mark.parametrize("radius", [30.0, 200.0])
def test_errors_on_a_sampled_circle_are_the_radial_offset_and_the_tangent_angle(turn, radius):
    """A car at angle a around the centre, d m left of the circle (radius - turn * d from the centre),
    heading the tangent plus e: cte d, epsi e, to well under a centimetre and a milliradian."""
    points = _circle(radius, turn)
    angle = np.array([0.0, 1.2, 20.0, 36.0, 85.0]) / radius   # stations along the 95 m of points
    d = np.array([0.0, 0.4, -1.0, 2.5, -0.3])
    e = np.array([0.0, -0.05, 0.02, 0.1, -0.2])
    r = radius - turn * d
    x, y = r * np.sin(angle), turn * (radius - r * np.cos(angle))
    psi = turn * angle + e
    cte, epsi = polyline_errors(np.repeat(points[None], len(d), axis=0), x, y, psi)
    np.testing.assert_allclose(cte, d, atol=1e-3)
    np.testing.assert_allclose(epsi, e, atol=1e-3)


def test_errors_on_a_straight_line_are_exact_and_the_heading_wraps():
    points = np.stack([np.arange(20) * 5.0, np.zeros(20)], axis=1)[None].repeat(3, axis=0)
    cte, epsi = polyline_errors(points, np.array([12.0, 40.0, 91.0]), np.array([-0.7, 0.0, 3.0]),
                                np.array([0.1, 2 * np.pi - 0.05, -np.pi + 0.01]))
    np.testing.assert_allclose(cte, [-0.7, 0.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(epsi, [0.1, -0.05, -np.pi + 0.01], atol=1e-12)


def test_at_the_first_point_the_errors_are_the_policy_features_own():
    """At the car's projection (the observation's first waypoint) the arc reading is the features' tangent."""
    from mpc_gym.env import TrackFollowEnv
    from mpc_gym.wrappers import CTE_SCALE, policy_features

    obs = TrackFollowEnv("technical").reset(seed=3, options={"randomize": True})[0]
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    f = policy_features(batch, np.zeros((1, 2, 2)))
    pose = batch["pose"]
    cte, epsi = polyline_errors(batch["waypoints"], pose[:, 0], pose[:, 1], pose[:, 2])
    np.testing.assert_allclose(cte / CTE_SCALE, f[:, 1], atol=1e-5)
    np.testing.assert_allclose(epsi, f[:, 2], atol=1e-5)
