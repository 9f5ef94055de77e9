"""Bad track input fails where it enters: open paths, tight radii, fold-backs, delimiters, rows.

Shapes with analytic answers: circles (radius known), a triangle (120 degree corners an
interpolating spline cannot round wider than a few metres at 10 m spacing).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mpc_gym import Track, make_track
from mpc_gym.track import auto_smoothing
from mpc_gym.vehicle import VehicleParams

CAR = VehicleParams()
CAR_RADIUS = CAR.wheelbase / np.tan(CAR.max_steer)
"""The default car's tightest turn (kinematic), m: 5.73 m."""


def circle_xy(radius: float, count: int, turn: float = 2 * np.pi) -> np.ndarray:
    theta = np.linspace(0.0, turn, count, endpoint=False)
    return np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])


def write_csv(path: Path, xy: np.ndarray, header: str = "x,y", sep: str = ",") -> Path:
    path.write_text(header + "\n" + "\n".join(f"{x:.6f}{sep}{y:.6f}" for x, y in xy) + "\n")
    return path


def triangle_xy(side: float = 120.0, spacing: float = 10.0) -> np.ndarray:
    corners = np.array([[0.0, 0.0], [side, 0.0], [side / 2, side * np.sqrt(3) / 2]])
    per = int(round(side / spacing))
    return np.vstack([a + (b - a) * np.arange(per)[:, None] / per
                      for a, b in zip(corners, np.roll(corners, -1, axis=0))])


# Open paths ------------------------------------------------------------------------------------
def test_open_path_is_an_error_unless_closing_is_asked_for(tmp_path):
    arc = circle_xy(80.0, 76, turn=1.5 * np.pi)  # three quarters of a circle, ~5 m apart: ends 113 m apart
    path = write_csv(tmp_path / "arc.csv", arc)
    with pytest.raises(ValueError, match=r"open.*line 77.*line 2.*close=True"):
        Track.from_csv(path)
    with pytest.raises(ValueError, match="close=True"):
        make_track(str(path))
    closed = Track.from_csv(path, close=True)
    # Closed by a straight chord: 3/4 of the circumference plus about the chord (113.1 m).
    assert closed.length == pytest.approx(1.5 * np.pi * 80.0 + 80.0 * np.sqrt(2), rel=0.02)
    assert make_track(path, close=True).length == pytest.approx(closed.length)


def test_closed_loops_still_load_without_asking(tmp_path):
    ring = circle_xy(80.0, 100)
    assert Track.from_csv(write_csv(tmp_path / "ring.csv", ring)).length == pytest.approx(2 * np.pi * 80, rel=1e-3)
    repeated = np.vstack([ring, ring[:1]])  # the closing point repeated: still a loop
    assert Track.from_csv(write_csv(tmp_path / "rep.csv", repeated)).length == pytest.approx(2 * np.pi * 80, rel=1e-3)


def test_close_applies_to_csv_files_only():
    with pytest.raises(ValueError, match="close"):
        make_track("oval", close=True)


# Tight radius ----------------------------------------------------------------------------------
def test_default_min_radius_is_the_cars_turning_circle():
    from mpc_gym.track.spline import DEFAULT_MIN_RADIUS

    assert DEFAULT_MIN_RADIUS == pytest.approx(CAR_RADIUS)
    assert DEFAULT_MIN_RADIUS == pytest.approx(5.726, abs=1e-3)


def test_radius_tighter_than_the_car_can_turn_is_an_error_naming_where(tmp_path):
    tri = triangle_xy()  # 10 m apart: sparse, so interpolated as it is (no smoothing)
    path = write_csv(tmp_path / "tri.csv", tri)
    assert Track(tri).min_radius() < CAR_RADIUS  # the geometry really is too tight
    with pytest.raises(ValueError, match=r"radius of .* m at s = .*near line (2|14|26)\b.*5\.73 m") as err:
        Track.from_csv(path)
    assert "min_radius" in str(err.value) and "smoothing" in str(err.value)
    # After smoothing (and a radius floor) the corners are wide enough: the check is on the result.
    smoothed = Track.from_csv(path, smoothing=6.0, radius_floor=10.0)
    assert smoothed.min_radius() >= CAR_RADIUS
    assert Track.from_csv(path, min_radius=0.0).min_radius() < CAR_RADIUS  # opt out


def test_min_radius_argument_must_be_a_non_negative_number(tmp_path):
    path = write_csv(tmp_path / "ring.csv", circle_xy(80.0, 100))
    assert Track.from_csv(path, min_radius=70.0).min_radius() == pytest.approx(80.0, rel=1e-3)
    with pytest.raises(ValueError, match=r"radius of (79\.9|80\.0)\d m"):
        Track.from_csv(path, min_radius=90.0)
    for bad in (-1.0, float("nan"), True, "5"):
        with pytest.raises(ValueError, match="min_radius"):
            Track.from_csv(path, min_radius=bad)


# Cusps and fold-backs --------------------------------------------------------------------------
def fold_back_xy() -> tuple[np.ndarray, int]:
    """A 60 m circle (40 points) with one point that goes back along the way it came; its index."""
    ring = circle_xy(60.0, 40)
    back = ring[4] + 0.3 * (ring[5] - ring[4]) + np.array([0.5, 0.5])
    return np.insert(ring, 6, back, axis=0), 5


def test_fold_back_is_rejected_naming_the_waypoint():
    xy, corner = fold_back_xy()
    with pytest.raises(ValueError, match=rf"folds? back at waypoint {corner}\b"):
        Track(xy)
    with pytest.raises(ValueError, match="folds? back"):
        Track(xy, smoothing=6.0, radius_floor=10.0)  # smoothing would hide it, not fix the data


def test_fold_back_in_a_csv_names_the_file_line(tmp_path):
    xy, corner = fold_back_xy()
    path = write_csv(tmp_path / "fold.csv", xy)  # header on line 1: waypoint i is on line i + 2
    with pytest.raises(ValueError, match=rf"fold\.csv.*folds? back at line {corner + 2}\b"):
        Track.from_csv(path)


def test_spike_out_and_back_is_rejected():
    ring = circle_xy(60.0, 40)
    spike = np.insert(ring, 6, [ring[5] + [30.0, 0.0], ring[5] + [0.5, 0.3]], axis=0)
    with pytest.raises(ValueError, match="folds? back"):
        Track(spike)


def test_sharp_but_forward_corners_are_not_fold_backs():
    square = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]])  # 90 degree turns
    assert Track(square).length > 300.0
    assert Track(triangle_xy()).length > 300.0  # 120 degree corners: tight, but not folding back


# Duplicates and the smoothing decision ----------------------------------------------------------
def test_duplicate_rows_do_not_change_the_smoothing_decision(tmp_path):
    ring = circle_xy(100.0, 40)  # 15.7 m apart: hand-placed, interpolated as they are
    doubled = np.repeat(ring, 2, axis=0)  # every row twice
    assert auto_smoothing(ring) == (0.0, None)
    assert auto_smoothing(doubled) == (0.0, None)
    plain = Track.from_csv(write_csv(tmp_path / "plain.csv", ring))
    dup = Track.from_csv(write_csv(tmp_path / "dup.csv", doubled))
    assert dup.smoothing == plain.smoothing == 0.0 and dup.radius_floor is None
    assert dup.length == pytest.approx(plain.length, abs=1e-9)


# Delimiters ------------------------------------------------------------------------------------
@pytest.mark.parametrize("sep, header, word", [
    (";", "x;y", "semicolon"), ("\t", "x\ty", "tab"), (";", "", "semicolon"), ("\t", "", "tab"),
])
def test_semicolon_and_tab_files_get_a_delimiter_hint(tmp_path, sep, header, word):
    path = tmp_path / "t.csv"
    rows = "\n".join(f"{x:.3f}{sep}{y:.3f}" for x, y in circle_xy(50.0, 40))
    path.write_text((header + "\n" if header else "") + rows + "\n")
    with pytest.raises(ValueError, match=rf"{word}.*comma"):
        Track.from_csv(path)


def test_decimal_comma_file_gets_the_hint(tmp_path):
    path = tmp_path / "eu.csv"
    path.write_text("x;y\n" + "\n".join(f"{x:.1f};{y:.1f}".replace(".", ",") for x, y in circle_xy(50.0, 40)))
    with pytest.raises(ValueError, match="semicolon"):
        Track.from_csv(path)


# One way of counting rows: file lines, as an editor shows them ----------------------------------
BODY = "x,y\n# a comment\n\n0,0\n100,0\n{bad}\n100,100\n0,100\n"  # the bad row is on line 6


@pytest.mark.parametrize("bad, match", [
    ("50,abc", "not a number"),
    ("50", "expected 2 columns"),
    ("nan,5", "not finite"),
])
def test_errors_name_the_file_line(tmp_path, bad, match):
    path = tmp_path / "rows.csv"
    path.write_text(BODY.format(bad=bad))
    with pytest.raises(ValueError, match=match) as err:
        Track.from_csv(path, min_radius=0.0)
    message = str(err.value)
    assert "rows.csv" in message and re.search(r"\bline 6\b", message), message
    assert "data row" not in message and "waypoint" not in message, message


def test_width_errors_name_the_file_line(tmp_path):
    path = tmp_path / "w.csv"
    path.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,1,1\n100,0,1,1\n100,100,1,0\n0,100,1,1\n")
    with pytest.raises(ValueError, match=r"w\.csv.*strictly positive.*line 4\b"):
        Track.from_csv(path)


# Numbers are numbers ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"smoothing": True}, "smoothing"),
    ({"radius_floor": True}, "radius_floor"),
    ({"width_left": True}, "width_left"),
    ({"width_right": "5"}, "width_right"),
    ({"smoothing": "6"}, "smoothing"),
])
def test_track_arguments_refuse_bools_and_strings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Track(circle_xy(60.0, 40), **kwargs)


def test_waypoints_refuse_strings_and_bools():
    with pytest.raises(ValueError, match="waypoints"):
        Track([["0", "0"], ["1", "0"], ["1", "1"], ["0", "1"]])
    with pytest.raises(ValueError, match="waypoints"):
        Track(circle_xy(60.0, 40) > 0)


def test_default_width_refuses_bools(tmp_path):
    path = write_csv(tmp_path / "ring.csv", circle_xy(80.0, 100))
    with pytest.raises(ValueError, match="default_width"):
        Track.from_csv(path, default_width=True)
