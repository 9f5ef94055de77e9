"""Tests of mpc_gym.render: frames, colours of the drawn paths, cameras, HUD, window life cycle."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mpc_gym.render import (
    ASPHALT,
    OFF_TRACK_COLOUR,
    CENTRE_LINE_COLOUR,
    RenderView,
    TrackRenderer,
)
from mpc_gym.track import Track
from mpc_gym.vehicle import VehicleParams

RADIUS = 60.0  # m, centre-line radius of the test circle
HALF_WIDTH = 5.0  # m
GREEN = (0, 255, 0)


@pytest.fixture(scope="module")
def circle() -> Track:
    """A counter-clockwise circle of radius 60 m centred at the origin, 10 m wide, starting at (-60, 0)."""
    a = np.linspace(math.pi, 3.0 * math.pi, 72, endpoint=False)  # start line at (-60, 0), away from the car
    return Track(np.stack([RADIUS * np.cos(a), RADIUS * np.sin(a)], axis=1), HALF_WIDTH, HALF_WIDTH, name="circle")


@pytest.fixture()
def renderer(circle: Track):
    r = TrackRenderer(circle, VehicleParams(), "rgb_array")
    yield r
    r.close()


def on_circle(angle: float, **kw) -> RenderView:
    """A car on the centre line at polar angle ``angle``, heading counter-clockwise."""
    return RenderView(x=RADIUS * math.cos(angle), y=RADIUS * math.sin(angle), psi=angle + math.pi / 2, speed=20.0, **kw)


def count(img: np.ndarray, colour: tuple[int, int, int]) -> int:
    """Pixels of exactly ``colour``."""
    return int(np.all(img == np.asarray(colour, dtype=np.uint8), axis=-1).sum())


def test_frame_shape_dtype_and_size(circle: Track) -> None:
    for size in ((800, 600), (320, 240), (321, 241)):  # odd width: padded pixel rows
        r = TrackRenderer(circle, None, "rgb_array", size=size)
        img = r.render(on_circle(0.0))
        r.close()
        assert isinstance(img, np.ndarray)
        assert img.shape == (size[1], size[0], 3)
        assert img.dtype == np.uint8
        img[0, 0] = 0  # a fresh, writeable array


def test_frame_matches_the_drawn_canvas(renderer: TrackRenderer) -> None:
    import pygame

    img = renderer.render(on_circle(0.3, centre_line_ahead=[[RADIUS, 0.0], [RADIUS, 20.0]]))
    # The fast export path must give exactly pygame's own RGB bytes of the canvas.
    expected = np.frombuffer(pygame.image.tobytes(renderer._canvas, "RGB"), np.uint8).reshape(img.shape)
    np.testing.assert_array_equal(img, expected)


def test_frame_is_not_blank_and_shows_asphalt_round_the_car(renderer: TrackRenderer) -> None:
    img = renderer.render(on_circle(0.0))
    assert img.std() > 10.0
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20
    # Car at (60, 0) heading +y: the road runs vertically through the centre, 5 m = 30 px to each
    # side. Left and right of the car's body (0.9 m = 5 px) the pixels are asphalt.
    cy, cx = 300, 400
    assert tuple(img[cy, cx - 18]) == ASPHALT
    assert tuple(img[cy, cx + 18]) == ASPHALT
    window = img[cy - 60 : cy + 60, cx - 25 : cx + 25]
    assert count(window, ASPHALT) > 0.6 * window.shape[0] * window.shape[1]
    # Far from the road (30 m to the side) it is not asphalt.
    assert tuple(img[cy, cx + 180]) != ASPHALT


def test_green_overlay_drawn_where_it_should_and_not_when_absent(renderer: TrackRenderer) -> None:
    # A straight path 2 m right of the car (screen +x), from 10 m behind to 30 m ahead.
    path = np.stack([np.full(21, RADIUS + 2.0), np.linspace(-10.0, 30.0, 21)], axis=1)
    with_overlay = renderer.render(on_circle(0.0, overlays={"prediction": (path, GREEN)}))
    without = renderer.render(on_circle(0.0))
    assert count(without, GREEN) == 0
    empty = renderer.render(on_circle(0.0, overlays={"prediction": (np.zeros((0, 2)), GREEN)}))
    assert count(empty, GREEN) == 0  # no path, no legend entry either
    # 2 m right of the car = 12 px; 30 m ahead = 180 px up.
    column = with_overlay[300 - 170 : 300 + 50, 400 + 8 : 400 + 17]
    assert count(column, GREEN) > 150
    assert count(with_overlay[220:, :380], GREEN) == 0  # nothing on the other side (legend: in the HUD)
    hud = with_overlay[10:220, 10:250]
    assert count(hud, GREEN) > 20  # the legend names the overlay in its colour


def test_yellow_centre_line_drawn_where_it_should_and_not_when_absent(renderer: TrackRenderer) -> None:
    # The centre line ahead of a car at angle 0 on the circle: up and curving left.
    ahead = np.linspace(0.0, 0.6, 30)
    ahead_pts = np.stack([RADIUS * np.cos(ahead), RADIUS * np.sin(ahead)], axis=1)
    with_ref = renderer.render(on_circle(0.0, centre_line_ahead=ahead_pts))
    without = renderer.render(on_circle(0.0))
    assert count(without, CENTRE_LINE_COLOUR) == 0
    upper_half = with_ref[50:290, 250:420]
    assert count(upper_half, CENTRE_LINE_COLOUR) > 300
    assert count(with_ref[310:, 420:], CENTRE_LINE_COLOUR) == 0  # not behind the car


def test_trail_behind_the_car_and_steered_front_wheels_are_drawn(circle: Track) -> None:
    r = TrackRenderer(circle, None, "rgb_array", pixels_per_metre=20.0)
    trail = np.stack([np.full(30, RADIUS), np.linspace(-12.0, 0.0, 30)], axis=1)  # 12 m behind
    plain = r.render(on_circle(0.0))
    trailed = r.render(on_circle(0.0, trail=trail))
    steered = r.render(on_circle(0.0, steering=1.0))
    r.close()
    behind = np.any(trailed != plain, axis=-1)[300 + 60 : 300 + 240, 395:406]  # 3-12 m behind
    assert behind.any(axis=1).mean() > 0.9
    assert not np.any(trailed[:290] != plain[:290])  # nothing ahead of the car
    # Front axle 1.3 m = 27 px ahead (up); the wheels turn, the rear ones do not.
    changed = np.any(steered != plain, axis=-1)
    assert changed[300 - 40 : 300 - 14, 370:430].sum() > 20
    assert changed[300 + 14 : 300 + 40, 370:430].sum() == 0


def test_off_track_state_changes_the_image(renderer: TrackRenderer) -> None:
    on = renderer.render(on_circle(0.0, off_track=False))
    off = renderer.render(on_circle(0.0, off_track=True))
    assert count(on, OFF_TRACK_COLOUR) == 0
    assert count(off, OFF_TRACK_COLOUR) > 2000  # the banner and the frame border
    banner = np.any(off[:80] != on[:80], axis=-1)
    assert banner[:, 300:500].mean() > 0.3


def test_hud_changes_with_speed_lap_and_actuators(renderer: TrackRenderer) -> None:
    base = renderer.render(on_circle(0.0))
    for change in (dict(lap=1, laps=3), dict(lap_time=42.0), dict(cte=-1.5), dict(steering=0.8), dict(throttle=-1.0)):
        other = renderer.render(on_circle(0.0, **change))
        assert np.any(other[:200, :260] != base[:200, :260]), change
    faster = renderer.render(RenderView(x=RADIUS, y=0.0, psi=math.pi / 2, speed=33.0))
    assert np.any(faster[:200, :260] != base[:200, :260])


def test_hud_can_be_turned_off_for_pixel_observations(circle: Track) -> None:
    r = TrackRenderer(circle, None, "rgb_array", size=(96, 96), hud=False)
    img = r.render(on_circle(0.0, off_track=True, lap_time=12.0))
    r.close()
    assert img.shape == (96, 96, 3)
    assert count(img, OFF_TRACK_COLOUR) == 0
    # Only the world and the car: the asphalt band through the centre, grass at the corners.
    assert tuple(img[48, 48 - 18]) == ASPHALT
    assert img[:5, :5].reshape(-1, 3)[:, 1].min() > 100  # green grass, no dark panel


def test_track_camera_shows_the_whole_track(circle: Track) -> None:
    r = TrackRenderer(circle, None, "rgb_array", camera="track")
    img = r.render(on_circle(0.0))
    r.close()
    rows, cols = np.nonzero(np.all(img == np.asarray(ASPHALT, np.uint8), axis=-1))
    # The whole circle (130 m across, more than the follow camera's 100 m of height) is inside
    # the frame with a margin, and big: fitted, not shown at the follow camera's scale.
    assert rows.min() > 5 and rows.max() < 595 and cols.min() > 5 and cols.max() < 795
    assert rows.max() - rows.min() > 0.75 * 600
    assert cols.max() - cols.min() > 0.75 * 600
    # The HUD panel (top left) does not hide it: a square track fits beside the panel.
    assert cols.min() > 250


def test_follow_camera_is_car_centred_at_fixed_scale(circle: Track) -> None:
    r = TrackRenderer(circle, None, "rgb_array", camera="follow")
    a = r.render(on_circle(0.0))
    b = r.render(on_circle(math.pi / 2))  # car at the top of the circle, heading -x
    r.close()
    for img in (a, b):
        # The car's blue body is at the frame centre.
        centre = img[295:306, 395:406].astype(int)
        assert np.any((centre[..., 2] > 180) & (centre[..., 0] < 80))
    # Car at (0, 60) heading -x: the road runs horizontally through the centre.
    assert tuple(b[300 - 18, 400]) == ASPHALT and tuple(b[300 + 18, 400]) == ASPHALT


def test_car_far_off_track_nan_and_odd_inputs_do_not_crash(renderer: TrackRenderer) -> None:
    img = renderer.render(RenderView(x=5000.0, y=-3000.0, psi=1.0, speed=float("nan"), cte=float("inf"),
                                     trail=np.zeros((0, 2)), centre_line_ahead=[[np.nan, 0.0]]))
    assert img.shape == (600, 800, 3)
    img = renderer.render(RenderView(x=float("nan"), y=0.0, psi=float("nan"), speed=0.0, trail=[[0.0, 0.0]]))
    assert img.shape == (600, 800, 3)


def test_close_is_idempotent_and_rendering_after_close_works(circle: Track) -> None:
    r = TrackRenderer(circle, None, "rgb_array")
    r.close()
    r.close()
    assert r.render(on_circle(0.0)).shape == (600, 800, 3)
    r.close()
    r.close()


def test_human_mode_opens_a_window_and_close_cleans_up(circle: Track, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    r = TrackRenderer(circle, None, "human", size=(320, 240), fps=1000)
    assert r.render(on_circle(0.0)) is None
    assert pygame.display.get_init()
    assert pygame.display.get_surface().get_size() == (320, 240)
    assert r.render(on_circle(0.1)) is None
    r.close()
    assert not pygame.display.get_init()
    r.close()


def test_human_window_closed_by_the_user_stops_drawing(circle: Track, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    r = TrackRenderer(circle, None, "human", size=(320, 240), fps=1000)
    r.render(on_circle(0.0))
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    assert r.render(on_circle(0.1)) is None
    assert not pygame.display.get_init()
    assert r.render(on_circle(0.2)) is None  # no window pops up again
    assert not pygame.display.get_init()
    r.close()


def test_bad_arguments_raise_value_error(circle: Track) -> None:
    with pytest.raises(ValueError, match="render_mode"):
        TrackRenderer(circle, None, "rgb")
    with pytest.raises(ValueError, match="camera"):
        TrackRenderer(circle, None, "rgb_array", camera="chase")
    with pytest.raises(ValueError, match="size"):
        TrackRenderer(circle, None, "rgb_array", size=(10, 10))


def test_importing_the_render_module_does_not_import_pygame() -> None:
    code = (
        "import sys, mpc_gym; before = 'pygame' in sys.modules; import mpc_gym.render; "
        "print(before, 'pygame' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == out[1], "mpc_gym.render imported pygame at import time"


def test_record_video_end_to_end(circle: Track, tmp_path: Path) -> None:
    import gymnasium as gym
    from gymnasium.wrappers import RecordVideo  # needs moviepy, from the dev extra

    import mpc_gym  # noqa: F401  (registers the environment)

    env = gym.make("mpc_gym/TrackFollow-v0", track=circle, render_mode="rgb_array", laps=1)
    env = RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda episode: True, disable_logger=True)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (600, 800, 3) and frame.dtype == np.uint8
    for _ in range(20):
        env.step(np.array([0.1, 0.6], dtype=np.float32))
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_render_demo_writes_a_png(circle: Track, tmp_path: Path) -> None:
    demo = Path(__file__).resolve().parents[1] / "benchmarks" / "render_demo.py"
    import importlib.util

    spec = importlib.util.spec_from_file_location("render_demo", demo)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.write_screenshot(tmp_path / "shot.png", track=circle, steps=10, agent="pursuit")
    assert out.exists() and out.stat().st_size > 1000
    os.remove(out)
