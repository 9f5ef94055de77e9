"""Tests of mpc_gym.reference: the quasi-steady-state speed profile and reference lap time."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mpc_gym.reference import reference_lap_time, speed_profile
from mpc_gym.track import Track
from mpc_gym.track_library import BUILTIN_TRACKS, builtin_track
from mpc_gym.vehicle import VehicleParams


def circle(radius: float) -> Track:
    theta = np.linspace(0.0, 2.0 * np.pi, 256, endpoint=False)
    return Track(np.column_stack([radius * np.cos(theta), radius * np.sin(theta)]), 5.0, 5.0)


def stadium(straight: float, radius: float, step: float = 1.0) -> Track:
    """Two straights of ``straight`` m joined by semicircles of ``radius`` m (counter-clockwise)."""
    pts = []
    n_s = int(straight / step)
    n_a = int(math.pi * radius / step)
    for k in range(n_s):  # bottom straight, heading +x
        pts.append((k * step, -radius))
    for k in range(n_a):
        a = -math.pi / 2 + math.pi * k / n_a
        pts.append((straight + radius * math.cos(a), radius * math.sin(a)))
    for k in range(n_s):  # top straight, heading -x
        pts.append((straight - k * step, radius))
    for k in range(n_a):
        a = math.pi / 2 + math.pi * k / n_a
        pts.append((radius * math.cos(a), radius * math.sin(a)))
    return Track(np.array(pts), 5.0, 5.0, name="stadium")


@pytest.mark.parametrize("radius", [30.0, 50.0, 120.0, 400.0])
def test_circle_lap_time(radius):
    car = VehicleParams()
    expected = 2.0 * math.pi * radius / min(car.top_speed, math.sqrt(car.mu * car.gravity * radius))
    assert reference_lap_time(circle(radius), car) == pytest.approx(expected, rel=1e-3)


def test_builtin_circle_lap_time():
    car = VehicleParams()
    assert reference_lap_time(builtin_track("circle")) == pytest.approx(
        2.0 * math.pi * 50.0 / math.sqrt(car.mu * car.gravity * 50.0), rel=1e-3)


def test_long_straight_matches_analytic_kinematics():
    """On a 2 km straight the profile follows drive-limited and brake-limited motion with drag."""
    car = VehicleParams()
    straight, radius = 2000.0, 40.0
    track = stadium(straight, radius)
    s, v = speed_profile(track, car, ds=0.5)
    k = car.drag_coefficient
    a0 = car.max_drive_accel - car.rolling_resistance  # net drive at standstill
    b0 = car.max_brake_accel + car.rolling_resistance  # net braking at standstill
    # The straight starts where the lap starts (s = 0). Take the profile's speed 30 m in (clear
    # of the corner exit) as the initial condition of the analytic solutions.
    s_a = 30.0
    v_a = float(np.interp(s_a, s, v))
    x = s[(s > s_a) & (s < straight - 30.0)]
    # Drive: d(v^2)/dx = 2 (a0 - k v^2). Braking (backwards from the corner entry) would be
    # 2 (b0 + k v^2), but the net deceleration stays within the friction circle, mu g: above
    # v_c (b0 + k v_c^2 = mu g) braking is grip-limited at a constant mu g.
    v_drive = np.sqrt(a0 / k + (v_a**2 - a0 / k) * np.exp(-2.0 * k * (x - s_a)))
    s_b = straight - 30.0
    v_b = float(np.interp(s_b, s, v))
    grip = car.mu * car.gravity
    assert v_b**2 > (grip - b0) / k  # in the grip-limited regime from s_b backwards
    v_brake = np.sqrt(v_b**2 + 2.0 * grip * (s_b - x))
    expected = np.minimum(np.minimum(v_drive, v_brake), car.top_speed)
    np.testing.assert_allclose(np.interp(x, s, v), expected, rtol=2e-3)
    # A 2 km straight gets the car within a whisker of its top speed (100 mph).
    assert car.top_speed * 0.98 < v.max() <= car.top_speed + 1e-9
    # Mid-corner the car is at the grip limit (near the joins the interpolated curvature
    # overshoots the step from 0 to 1/R a little, so they are not compared).
    apex = straight + 0.5 * math.pi * radius
    assert float(np.interp(apex, s, v)) == pytest.approx(math.sqrt(car.mu * car.gravity * radius), rel=2e-3)


def test_profile_respects_limits():
    car = VehicleParams()
    track = builtin_track("technical")
    s, v = speed_profile(track, car)
    assert s.shape == v.shape and s[0] == 0.0 and s[-1] < track.length
    kappa = np.abs(track.curvature(s))
    assert np.all(v <= np.sqrt(car.mu * car.gravity / np.maximum(kappa, 1e-12)) + 1e-9)
    assert np.all(v <= car.top_speed + 1e-9)
    # Acceleration along the lap never exceeds what the car can do (finite differences of v^2).
    h = track.length / len(v)
    accel = (np.roll(v, -1) ** 2 - v**2) / (2.0 * h)
    assert accel.max() <= car.max_drive_accel + 1e-6
    assert accel.min() >= -(car.max_brake_accel + car.rolling_resistance + car.drag_coefficient * car.top_speed**2) - 1e-6


def test_more_grip_and_power_is_faster():
    track = builtin_track("technical")
    times = [reference_lap_time(track, VehicleParams(mu=mu)) for mu in (0.7, 1.0, 1.3)]
    assert times[0] > times[1] > times[2]
    base = VehicleParams()
    punchy = dataclasses.replace(base, max_drive_accel=8.0, max_brake_accel=10.0)
    assert reference_lap_time(track, punchy) < reference_lap_time(track, base)


def test_step_size_converges():
    track = builtin_track("lakeside")
    coarse = reference_lap_time(track, ds=2.0)
    fine = reference_lap_time(track, ds=0.5)
    assert coarse == pytest.approx(fine, rel=5e-3)


@pytest.mark.parametrize("name", BUILTIN_TRACKS)
def test_builtin_reference_lap_times_are_plausible(name):
    track = builtin_track(name)
    lap = reference_lap_time(track)
    mean_speed = track.length / lap
    assert 10.0 < mean_speed < VehicleParams().top_speed


def test_bad_step():
    with pytest.raises(ValueError, match="ds"):
        speed_profile(circle(50.0), VehicleParams(), ds=0.0)
