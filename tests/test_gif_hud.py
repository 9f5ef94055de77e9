"""The GIF's compact HUD covers little of the frame, and its legend names each drawn path in its colour."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_gym.render import CENTRE_LINE_COLOUR, PREDICTION_COLOUR, TARGET_COLOUR, RenderView, TrackRenderer
from mpc_gym.track_library import make_track


def _view(**kw) -> RenderView:
    ahead = np.stack([np.linspace(0.0, 40.0, 9), np.zeros(9)], axis=1)
    overlays = {"mpc_prediction": (ahead + [0.0, 1.0], PREDICTION_COLOUR),
                "mpc_target": (ahead - [0.0, 1.0], TARGET_COLOUR)}
    return RenderView(x=0.0, y=0.0, psi=0.0, speed=20.0, centre_line_ahead=ahead, overlays=overlays, **kw)


def _count(img: np.ndarray, colour: tuple[int, int, int]) -> int:
    return int(np.all(img == np.asarray(colour, dtype=np.uint8), axis=-1).sum())


@pytest.fixture(scope="module")
def track():
    return make_track("oval")


def test_compact_hud_covers_little_of_a_small_frame(track):
    frames = {}
    for hud in (False, "compact", True):
        r = TrackRenderer(track, None, "rgb_array", size=(480, 360), hud=hud)
        frames[hud] = r.render(_view())
        r.close()
    covered = {hud: np.any(frames[hud] != frames[False], axis=-1).mean() for hud in ("compact", True)}
    assert covered["compact"] < 0.15 < covered[True]
    # The car (frame centre) is never under the compact HUD.
    assert np.array_equal(frames["compact"][150:210, 200:280], frames[False][150:210, 200:280])


def test_compact_legend_names_each_path_in_its_colour(track):
    r = TrackRenderer(track, None, "rgb_array", size=(480, 360), hud="compact")
    with_paths = r.render(_view())
    bare = r.render(RenderView(x=0.0, y=0.0, psi=0.0, speed=20.0))
    r.close()
    strip = with_paths[-44:, :]
    for colour in (CENTRE_LINE_COLOUR, PREDICTION_COLOUR, TARGET_COLOUR):
        assert _count(strip, colour) > 10, colour  # a legend swatch per path, each its own colour
    assert _count(bare[-44:, :], PREDICTION_COLOUR) == 0
    labels = TrackRenderer._legend_items(_view())
    assert [name for name, _ in labels] == ["centre line ahead", "mpc prediction", "mpc target"]
    assert len({colour for _, colour in labels}) == 3


def test_bad_hud_value_is_refused(track):
    with pytest.raises(ValueError, match="hud must be one of"):
        TrackRenderer(track, None, "rgb_array", hud="tiny")
    import gymnasium as gym

    import mpc_gym  # noqa: F401

    with pytest.raises(ValueError, match="render_hud"):
        gym.make("mpc_gym/TrackFollow-v0", track="oval", render_hud="tiny")
