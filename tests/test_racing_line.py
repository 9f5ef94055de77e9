"""Tests of mpc_gym.raceline: the minimum-curvature racing line, on analytic cases first."""

from __future__ import annotations

import numpy as np
import pytest
from test_reference import circle, stadium

from mpc_gym import racing_line, reference_lap_time
from mpc_gym.raceline import DEFAULT_MARGIN, corridor, racing_line_offsets
from mpc_gym.track import Track
from mpc_gym.track_library import make_track
from mpc_gym.vehicle import VehicleParams

HALF = 0.5 * VehicleParams().width


def _offsets_on(track: Track, line: Track, spacing: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Stations (m) and lateral offsets (m) of ``line``'s points, sampled every ``spacing`` m, on ``track``."""
    s_line = np.arange(0.0, line.length, spacing)
    s, n, _ = track.project_many(line.position(s_line))
    return s, n


def test_on_a_circle_the_line_is_the_outer_edge_arc():
    """Curvature 1/(R + a) falls outwards: the minimum-curvature line is the outer edge less the corridor."""
    track = circle(50.0)  # counter-clockwise: the outside is on the right (negative offsets)
    line = racing_line(track)
    _, alpha = racing_line_offsets(track)
    outer = -(5.0 - HALF - DEFAULT_MARGIN)
    np.testing.assert_allclose(alpha, outer, atol=1e-3)
    s, n = _offsets_on(track, line)
    np.testing.assert_allclose(n, outer, atol=5e-3)
    assert line.min_radius() == pytest.approx(50.0 - outer, rel=2e-3)
    # On a circle the longer outer arc is slower for the same grip (the minimum-time line is inside).
    assert reference_lap_time(line) > reference_lap_time(track)


def rounded_rectangle(long: float, short: float, radius: float, step: float = 1.0) -> Track:
    """Straights of ``long`` and ``short`` m joined by four 90 degree left corners of ``radius`` m,
    counter-clockwise, 5 m either side of the centre line."""
    corners = [(long, 0.0), (long, short), (0.0, short), (0.0, 0.0)]  # centres of the corner arcs
    pts = []
    for k, (cx, cy) in enumerate(corners):
        a0 = -np.pi / 2 + k * np.pi / 2
        length = long if k % 2 == 0 else short
        start = np.array([cx, cy]) + radius * np.array([np.cos(a0), np.sin(a0)])
        direction = np.array([np.cos(a0 + np.pi / 2), np.sin(a0 + np.pi / 2)])
        pts += [start - direction * d for d in np.arange(length, 0.0, -step)]
        arc = np.arange(0.0, np.pi / 2, step / radius)
        pts += [np.array([cx, cy]) + radius * np.array([np.cos(a0 + a), np.sin(a0 + a)]) for a in arc]
    return Track(np.array(pts), 5.0, 5.0, name="rounded rectangle")


def test_a_long_straight_between_two_equal_corners_uses_the_full_width():
    """Outside on the straights, the apex inside in each corner: the offsets span the whole corridor."""
    track = rounded_rectangle(300.0, 200.0, 20.0)
    s, alpha = racing_line_offsets(track)
    lower, upper = corridor(track, s, HALF, DEFAULT_MARGIN)
    assert alpha.min() == pytest.approx(lower.min(), abs=1e-3)  # the outside (right) before and after a corner
    assert alpha.max() == pytest.approx(upper.max(), abs=0.1)  # the apex (left), but for the chord between stations
    # Along the 300 m straights the line swings across the corridor from one corner to the next.
    straight = (s > 40.0) & (s < 260.0)
    assert alpha[straight].min() < lower.min() + 0.01 and alpha[(s > 280.0) & (s < 330.0)].max() > upper.max() - 0.1
    assert reference_lap_time(track, line="racing") < 0.97 * reference_lap_time(track)


def test_on_a_stadium_the_hairpins_are_taken_on_the_outside():
    """A 180 degree corner: the outer semicircle is already the widest arc, so the line keeps outside."""
    track = stadium(300.0, 25.0)
    _, alpha = racing_line_offsets(track)
    lower, _ = corridor(track, np.zeros(1), HALF, DEFAULT_MARGIN)
    assert alpha.min() == pytest.approx(float(lower[0]), abs=1e-3)
    assert reference_lap_time(track, line="racing") < reference_lap_time(track) * 1.01


@pytest.mark.parametrize("name", ["technical", "lakeside", "kidney"])
def test_the_line_never_leaves_the_corridor(name):
    track = make_track(name)
    line = racing_line(track)
    s, n = _offsets_on(track, line)
    lower, upper = corridor(track, s, HALF, DEFAULT_MARGIN)
    assert np.all(n >= lower - 0.01) and np.all(n <= upper + 0.01)
    # Its widths are the distances to the real edges: together the track's width.
    s_line = np.arange(0.0, line.length, 5.0)
    total = np.asarray(line.width_left(s_line)) + np.asarray(line.width_right(s_line))
    s_c, _, _ = track.project_many(line.position(s_line))
    width = np.asarray(track.width_left(s_c)) + np.asarray(track.width_right(s_c))
    np.testing.assert_allclose(total, width, atol=0.05)
    assert line.name == f"{track.name} racing line"


def test_a_wider_car_or_margin_narrows_the_corridor():
    track = make_track("technical")
    wide = VehicleParams(width=2.4)
    s, n = _offsets_on(track, racing_line(track, wide, margin=0.6))
    lower, upper = corridor(track, s, 1.2, 0.6)
    assert np.all(n >= lower - 0.01) and np.all(n <= upper + 0.01)
    assert reference_lap_time(track, wide, line="racing") >= reference_lap_time(track, line="racing") - 1e-9


def test_the_line_is_cached_per_track_and_arguments():
    track = make_track("kidney")
    assert racing_line(track) is racing_line(track)
    assert racing_line(track, margin=0.5) is not racing_line(track)


def test_a_track_without_widths_gets_the_default_width():
    theta = np.linspace(0.0, 2.0 * np.pi, 120, endpoint=False)
    track = Track(np.column_stack([60.0 * np.cos(theta), 35.0 * np.sin(theta)]))  # an ellipse, 5 m either side
    s, n = _offsets_on(track, racing_line(track))
    assert n.min() >= -(5.0 - HALF - DEFAULT_MARGIN) - 0.01 and n.max() <= 5.0 - HALF - DEFAULT_MARGIN + 0.01


@pytest.mark.parametrize("kwargs, match", [
    ({"margin": -0.1}, "margin"),
    ({"margin": float("nan")}, "margin"),
    ({"spacing": 0.0}, "spacing"),
    ({"vehicle": "car"}, "VehicleParams"),
    ({"margin": 4.5}, "narrower than the car"),
])
def test_bad_arguments_are_value_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        racing_line(circle(50.0), **kwargs)


def test_bad_track_and_line_names():
    with pytest.raises(ValueError, match="mpc_gym.Track"):
        racing_line("lakeside")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="line must be one of"):
        reference_lap_time(circle(50.0), line="optimal")


@pytest.mark.slow
def test_a_shipped_circuit_is_quicker_on_its_racing_line():
    """Spielberg: the minimum-curvature line laps about 5% quicker than the centre line (TUM's own
    race line: 6.7%, ``benchmarks/racing_line_check.py``)."""
    track = make_track("Spielberg")
    ratio = reference_lap_time(track, line="racing") / reference_lap_time(track)
    assert 0.90 < ratio < 0.98
