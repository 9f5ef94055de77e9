"""Pygame rendering of mpc-gym: the track, the car, what the agent sees and what it plans.

The physics never draws: the environment fills a :class:`RenderView` (one frame's state, world
frame, SI units) and hands it to a :class:`TrackRenderer`, which returns an ``(H, W, 3)`` uint8
frame (``render_mode="rgb_array"``, works with ``gymnasium.wrappers.RecordVideo``) or draws to a
window (``"human"``).

Two cameras:

* ``"follow"``: north-up, centred on the car at a fixed scale (6 px/m by default, about 130 m
  across an 800 px frame). The static world (grass, asphalt, kerbs, start line) is rendered
  lazily into world-aligned tiles that are cached, so a frame is a handful of blits plus the
  moving things.
* ``"track"``: the whole track fitted to the frame, pre-rendered once.

Drawn on top, in this order: the car's trail, the centre line ahead (yellow), the agent's overlays
(e.g. the MPC's predicted path in green and the target path it tracks in orange), the car (rotated body, front wheels at the steering
angle), the HUD (speed, lap, lap times, cross-track error, actuator bars, "OFF TRACK") and a
minimap of the whole track.

Pygame is imported lazily (in the constructor), so ``import mpc_gym`` does not import it, and an
``rgb_array`` renderer never opens a display: it works headless without any SDL video driver.
For ``"human"`` mode on a machine without a display set ``SDL_VIDEODRIVER=dummy``.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import wrap_angle

__all__ = [
    "RenderView",
    "TrackRenderer",
    "RENDER_MODES",
    "CAMERAS",
    "CENTRE_LINE_COLOUR",
    "PREDICTION_COLOUR",
    "TARGET_COLOUR",
    "format_time",
]

RENDER_MODES = ("human", "rgb_array")
HUD_STYLES = (True, False, "full", "compact")
"""Values of ``TrackRenderer(hud=...)``."""
CAMERAS = ("follow", "track")

RGB = tuple[int, int, int]

# Palette. The grass stays dark so that a bright green overlay is unmistakable on top of it.
GRASS: RGB = (56, 104, 44)
GRASS_ALT: RGB = (61, 112, 48)
ASPHALT: RGB = (86, 88, 92)
EDGE_LINE: RGB = (236, 236, 236)
KERB_RED: RGB = (196, 38, 34)
KERB_WHITE: RGB = (238, 238, 238)
CENTRE_LINE_COLOUR: RGB = (255, 214, 0)
"""The centre line ahead of the car (``RenderView.centre_line_ahead``): yellow."""
PREDICTION_COLOUR: RGB = (0, 230, 64)
"""An agent's predicted path (e.g. the MPC's): green."""
TARGET_COLOUR: RGB = (255, 140, 30)
"""The path an agent tracks (e.g. the MPC's fitted cubic or waypoint path): orange."""
RACING_LINE_COLOUR: RGB = (235, 80, 235)
"""The racing line ahead (:func:`mpc_gym.racing_line`), drawn when an agent races on it: magenta."""
TRAIL_COLOUR: RGB = (120, 190, 255)
CAR_BODY: RGB = (34, 110, 230)
CAR_OUTLINE: RGB = (12, 30, 70)
CAR_GLASS: RGB = (20, 34, 56)
TYRE: RGB = (18, 18, 18)
HUD_TEXT: RGB = (240, 240, 240)
HUD_DIM: RGB = (165, 170, 178)
OFF_TRACK_COLOUR: RGB = (225, 30, 30)
STEER_BAR: RGB = (110, 175, 255)
THROTTLE_BAR: RGB = (95, 200, 110)
BRAKE_BAR: RGB = (235, 80, 70)

FOLLOW_SCALE = 6.0
"""Default scale of the follow camera, px/m (800 px show about 133 m)."""
_HUD_WIDTH = 236
"""Width of the HUD panel, px."""
_TILE = 256
"""Side of a cached world tile of the follow camera, px."""
_MAX_TILES = 96
"""Tiles kept in the cache (about 24 MB); the view needs at most 20 at 800x600."""
_KERB_WIDTH = 1.0
"""Kerb strip outside the track edge, m."""
_KERB_STRIPE = 2.0
"""Length of one red or white kerb stripe, m."""
_KERB_MAX_RADIUS = 60.0
"""Kerbs are drawn where the centre line's radius of curvature is below this, m."""
_GRASS_CELL = 10.0
"""Side of the grass checker squares of the follow camera, m (a cue of motion on the grass)."""


@dataclass
class RenderView:
    """One frame's state, in the world frame and SI units.

    Only the pose and the speed are required; everything else has a neutral default so that
    a caller (or a test) can draw a car without a full episode behind it.
    """

    x: float
    """Car position, m (the body is drawn centred here)."""
    y: float
    """Car position, m."""
    psi: float
    """Heading, rad, counter-clockwise from the world x axis."""
    speed: float
    """Speed, m/s."""
    steering: float = 0.0
    """Steering acting now (after the delay), normalised [-1, 1]; 1 = ``vehicle.max_steer`` left."""
    throttle: float = 0.0
    """Throttle acting now, normalised [-1, 1]; negative brakes."""
    lap: int = 0
    """Completed laps."""
    laps: int = 1
    """Laps of the episode."""
    lap_time: float = 0.0
    """Time elapsed in the current lap, s."""
    last_lap_time: float | None = None
    """Time of the last completed lap, s (None before the first)."""
    best_lap_time: float | None = None
    """Best completed lap, s (None before the first)."""
    cte: float = 0.0
    """Signed cross-track error, m, positive left of the centre line."""
    time: float = 0.0
    """Time since reset, s."""
    off_track: bool = False
    """Whether the car's centre is off the track (shown as "OFF TRACK")."""
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """(K, 2) recent positions, oldest first, m."""
    centre_line_ahead: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """(M, 2) centre-line points ahead of the car, m (drawn yellow, ``CENTRE_LINE_COLOUR``)."""
    overlays: dict[str, tuple[np.ndarray, RGB]] = field(default_factory=dict)
    """Name -> ((P, 2) world path in m, RGB colour); e.g. ``"prediction"`` in green."""


def _as_path(points: Any) -> np.ndarray:
    """A (K, 2) float array of finite points (rows with NaN/inf dropped); (0, 2) if empty."""
    arr = np.asarray(points, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 2))
    arr = arr.reshape(-1, 2)
    return arr[np.isfinite(arr).all(axis=1)]


def format_time(t: float | None) -> str:
    """Lap-time text ``m:ss.ss`` (``-:--.--`` for None)."""
    if t is None or not math.isfinite(t):
        return "-:--.--"
    minutes, seconds = divmod(round(max(float(t), 0.0), 2), 60.0)  # round first: no "0:60.00"
    return f"{int(minutes)}:{seconds:05.2f}"


class _TrackGeometry:
    """The track sampled once: centre line, edges, kerb strips and segment bounding boxes (m)."""

    def __init__(self, track: Any, spacing: float = 1.0) -> None:
        length = float(track.length)
        if not (math.isfinite(length) and length > 0.0):
            raise ValueError(f"track.length must be a positive number of metres, got {length!r}")
        n = max(64, int(math.ceil(length / spacing)))
        s = np.linspace(0.0, length, n, endpoint=False)
        wl = np.broadcast_to(np.asarray(track.width_left(s), dtype=float), s.shape)
        wr = np.broadcast_to(np.asarray(track.width_right(s), dtype=float), s.shape)
        self.length = length
        self.s = s
        self.centre = np.asarray(track.position(s), dtype=float).reshape(n, 2)
        self.left = np.asarray(track.position(s, wl), dtype=float).reshape(n, 2)
        self.right = np.asarray(track.position(s, -wr), dtype=float).reshape(n, 2)
        self.left_outer = np.asarray(track.position(s, wl + _KERB_WIDTH), dtype=float).reshape(n, 2)
        self.right_outer = np.asarray(track.position(s, -wr - _KERB_WIDTH), dtype=float).reshape(n, 2)
        heading = np.unwrap(np.asarray(track.heading(s), dtype=float).reshape(n))
        # Curvature from the heading's finite difference (the wrap-around step closes the loop).
        dpsi = np.roll(heading, -1) - heading
        dpsi = wrap_angle(dpsi)
        kappa = np.abs(dpsi) / (length / n)
        # Kerbs on both sides through a corner, widened by a few metres so they start before it.
        corner = kappa > 1.0 / _KERB_MAX_RADIUS
        grow = max(1, int(round(4.0 / (length / n))))
        padded = np.concatenate([corner[-grow:], corner, corner[:grow]]).astype(float)
        self.kerb = np.convolve(padded, np.ones(2 * grow + 1), "valid") > 0
        self.kerb_red = (np.floor(s / _KERB_STRIPE).astype(int) % 2) == 0
        self.start = self.centre[0]
        self.start_heading = float(track.heading(np.array([0.0])).reshape(-1)[0])
        self.start_widths = (float(wl[0]), float(wr[0]))
        self.mean_width = float(np.mean(wl + wr))
        outer = np.concatenate([self.left_outer, self.right_outer])
        self.lo = outer.min(axis=0)
        self.hi = outer.max(axis=0)

    def segments(self, stride: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices (i, j) of consecutive samples, every ``stride``-th, closed into a loop."""
        i = np.arange(0, len(self.s), max(1, stride))
        return i, np.roll(i, -1)


class TrackRenderer:
    """Draws a :class:`RenderView` of a car on a track with pygame.

    Args:
        track: an ``mpc_gym.Track`` (``length``, ``position(s, n)``, ``heading(s)``,
            ``width_left(s)``, ``width_right(s)``, ``name``), m.
        vehicle: ``mpc_gym.vehicle.VehicleParams`` (``length``, ``width``, ``wheelbase``,
            ``max_steer``); None for the defaults.
        render_mode: ``"rgb_array"`` (``render`` returns an (H, W, 3) uint8 frame) or
            ``"human"`` (a window refreshed at ``fps``; ``render`` returns None).
        size: frame (width, height), px.
        fps: frame rate of the human window, frames/s.
        camera: ``"follow"`` (car-centred, fixed scale) or ``"track"`` (whole track fitted).
        pixels_per_metre: scale of the follow camera, px/m (default 6).
        hud: ``True`` (or ``"full"``): the HUD panel (speed, laps, lap times, cte, actuator bars,
            the legend of the drawn paths), the off-track banner and the minimap; ``"compact"``:
            one translucent strip at the bottom (track, lap, lap time, speed, cte, then the
            legend), a smaller banner and minimap, for small frames such as GIFs; ``False``:
            none of it (pixel observations).

    In human mode the window's events are pumped at every frame so it stays responsive; if the
    user closes it, rendering stops (the episode goes on) until :meth:`close` and a new frame.
    """

    def __init__(
        self,
        track: Any,
        vehicle: Any = None,
        render_mode: str = "rgb_array",
        *,
        size: tuple[int, int] = (800, 600),
        fps: int = 20,
        camera: str = "follow",
        pixels_per_metre: float = FOLLOW_SCALE,
        hud: bool | str = True,
    ) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        width, height = (int(v) for v in size)
        if width < 64 or height < 64:
            raise ValueError(f"size must be at least (64, 64) px, got {size!r}")
        if hud not in HUD_STYLES:
            raise ValueError(f"hud must be one of {HUD_STYLES}, got {hud!r}")
        if not (fps > 0):
            raise ValueError(f"fps must be positive, got {fps!r}")
        if not (pixels_per_metre > 0 and math.isfinite(pixels_per_metre)):
            raise ValueError(f"pixels_per_metre must be a positive number, got {pixels_per_metre!r}")
        if vehicle is None:
            from mpc_gym.vehicle import VehicleParams

            vehicle = VehicleParams()

        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # no banner in users' logs
        import pygame  # lazily: importing mpc_gym must not import pygame

        self._pg = pygame
        pygame.font.init()  # fonts only; no display and no audio for rgb_array
        self.track = track
        self.vehicle = vehicle
        self.render_mode = render_mode
        self.camera = camera
        self.size = (width, height)
        self.fps = int(fps)
        self.hud = hud is not False
        self.compact = hud == "compact"
        self.geometry = _TrackGeometry(track)
        self.track_name = str(getattr(track, "name", "") or "")

        self._canvas = pygame.Surface(self.size)
        self._export: Any = None  # 24-bit RGB surface for fast frame export (False: unavailable)
        self._window: Any = None
        self._clock: Any = None
        self._closed = False
        self._user_closed = False
        self._tiles: OrderedDict[tuple[int, int], Any] = OrderedDict()
        self._text_cache: dict[tuple[str, int, RGB], Any] = {}
        self._fonts = {k: pygame.font.Font(None, k) for k in (18, 22, 34, 44)}

        if camera == "follow":
            self.scale = float(pixels_per_metre)
            self._background = None
        else:
            self.scale, self._origin = self._fit_track_camera()
            self._background = pygame.Surface(self.size)
            self._draw_static(self._background, *self._origin, self.scale, pattern=False)
        # The track camera shows the whole track already: no minimap there.
        self._minimap = self._build_minimap() if camera == "follow" and self.hud else None
        self._panels: dict[Any, Any] = {}

    # Static world ------------------------------------------------------------------------------
    @staticmethod
    def _fit(
        lo: np.ndarray, hi: np.ndarray, region: tuple[int, int, int, int], margin: int
    ) -> tuple[float, tuple[float, float]]:
        """Scale (px/m) and origin (ox, oy) fitting the box lo..hi (m) in ``region`` (x, y, w, h px)."""
        rx, ry, rw, rh = region
        span = np.maximum(hi - lo, 1e-6)
        scale = float(max(1e-6, min((rw - 2 * margin) / span[0], (rh - 2 * margin) / span[1])))
        centre = 0.5 * (lo + hi)
        return scale, (rx + rw / 2 - centre[0] * scale, ry + rh / 2 + centre[1] * scale)

    def _fit_track_camera(self) -> tuple[float, tuple[float, float]]:
        """Fit the whole track, beside or below the HUD if that costs little scale."""
        w, h = self.size
        lo, hi = self.geometry.lo, self.geometry.hi
        hud_w, hud_h = _HUD_WIDTH + 20, self._panel_height(1) + 20
        full = self._fit(lo, hi, (0, 0, w, h), 20)
        if not self.hud or self.compact:
            return full
        regions = ((hud_w, 0, w - hud_w, h), (0, hud_h, w, h - hud_h))
        beside = [self._fit(lo, hi, r, 20) for r in regions if min(r[2:]) > 100]
        best = max(beside, key=lambda f: f[0], default=None)
        return best if best is not None and best[0] >= 0.85 * full[0] else full

    def _draw_static(self, surface: Any, ox: float, oy: float, scale: float, *, pattern: bool) -> None:
        """Draw grass, kerbs, asphalt, edge lines and the start line onto ``surface``.

        World (x, y) m maps to pixel (x * scale + ox, oy - y * scale): y points up on screen.
        """
        pg = self._pg
        g = self.geometry
        w, h = surface.get_size()
        surface.fill(GRASS)
        if pattern:
            # Checker squares fixed in the world, so the grass moves under a follow camera.
            cell = _GRASS_CELL * scale
            x0 = math.floor(-ox / cell)
            y0 = math.floor((oy - h) / cell)
            for i in range(x0, x0 + int(w / cell) + 2):
                for j in range(y0, y0 + int(h / cell) + 2):
                    if (i + j) % 2:
                        px = i * cell + ox
                        py = oy - (j + 1) * cell
                        side = math.ceil(cell)
                        pg.draw.rect(surface, GRASS_ALT, pg.Rect(round(px), round(py), side, side))

        # Coarser sampling when zoomed out: a segment of at least ~2 px.
        stride = max(1, int(2.0 / (scale * g.length / len(g.s))))
        i, j = g.segments(stride)

        def to_px(p: np.ndarray) -> np.ndarray:
            return np.stack([p[..., 0] * scale + ox, oy - p[..., 1] * scale], axis=-1)

        road_px = g.mean_width * scale
        if road_px < 8.0:
            # Zoomed far out (a long circuit fitted to the frame): edges and kerbs would merge
            # into a white smear, so the road is a plain grey band with a white start tick.
            pg.draw.lines(surface, ASPHALT, True, to_px(g.centre[i]), max(3, round(road_px)))
            t = np.array([math.cos(g.start_heading), math.sin(g.start_heading)])
            half = 0.5 * max(road_px, 3.0) + 3.0
            p = to_px(g.start)
            nrm = np.array([t[1], t[0]])  # screen normal (y flipped)
            pg.draw.line(surface, (255, 255, 255), p - half * nrm, p + half * nrm, 2)
            return

        lo, lo_, ro = to_px(g.left), to_px(g.left_outer), to_px(g.right_outer)
        ri = to_px(g.right)
        quad_l = np.stack([lo[i], lo[j], lo_[j], lo_[i]], axis=1)  # left kerb strips
        quad_r = np.stack([ri[i], ri[j], ro[j], ro[i]], axis=1)  # right kerb strips
        quad_a = np.stack([lo[i], lo[j], ri[j], ri[i]], axis=1)  # asphalt
        allq = np.concatenate([quad_l, quad_r], axis=1)
        qmin, qmax = allq.min(axis=1), allq.max(axis=1)
        visible = (qmax[:, 0] >= -2) & (qmin[:, 0] <= w + 2) & (qmax[:, 1] >= -2) & (qmin[:, 1] <= h + 2)
        idx = np.nonzero(visible)[0]
        kerb = g.kerb[i]
        red = g.kerb_red[i]
        for k in idx:  # kerbs first: the asphalt of a crossing section then covers them
            if kerb[k]:
                colour = KERB_RED if red[k] else KERB_WHITE
                pg.draw.polygon(surface, colour, quad_l[k])
                pg.draw.polygon(surface, colour, quad_r[k])
        for k in idx:
            pg.draw.polygon(surface, ASPHALT, quad_a[k])
        line_w = max(1, round(0.25 * scale))
        for k in idx:
            pg.draw.line(surface, EDGE_LINE, quad_a[k, 0], quad_a[k, 1], line_w)
            pg.draw.line(surface, EDGE_LINE, quad_a[k, 3], quad_a[k, 2], line_w)
        self._draw_start_line(surface, ox, oy, scale)

    def _draw_start_line(self, surface: Any, ox: float, oy: float, scale: float) -> None:
        """A chequered start/finish line across the track at s = 0."""
        pg = self._pg
        g = self.geometry
        wl, wr = g.start_widths
        t = np.array([math.cos(g.start_heading), math.sin(g.start_heading)])
        nrm = np.array([-t[1], t[0]])
        q = max(1.0, 2.5 / scale)  # square side, m; never below ~2.5 px
        cols = max(2, int(round((wl + wr) / q)))
        q_n = (wl + wr) / cols
        for row in range(2):
            for col in range(cols):
                a0, a1 = (row - 1) * q, row * q
                b0, b1 = -wr + col * q_n, -wr + (col + 1) * q_n
                corners = [g.start + t * a + nrm * b for a, b in ((a0, b0), (a1, b0), (a1, b1), (a0, b1))]
                pts = [(c[0] * scale + ox, oy - c[1] * scale) for c in corners]
                colour = (245, 245, 245) if (row + col) % 2 == 0 else (20, 20, 20)
                pg.draw.polygon(surface, colour, pts)

    def _tile(self, key: tuple[int, int]) -> Any:
        """The cached world tile (i, j) of the follow camera, rendered on first use."""
        tile = self._tiles.get(key)
        if tile is not None:
            self._tiles.move_to_end(key)
            return tile
        tile = self._pg.Surface((_TILE, _TILE))
        i, j = key
        # Tile (i, j) covers world x in [i, i+1) * T / scale and y in [j, j+1) * T / scale.
        self._draw_static(tile, -i * _TILE, (j + 1) * _TILE, self.scale, pattern=True)
        self._tiles[key] = tile
        if len(self._tiles) > _MAX_TILES:
            self._tiles.popitem(last=False)
        return tile

    def _build_minimap(self) -> tuple[Any, float, tuple[float, float], tuple[int, int]]:
        """The minimap surface (pre-rendered), its scale (px/m), origin and screen position."""
        pg = self._pg
        g = self.geometry
        w, h = self.size
        share = 5 if self.compact else 4
        box = (max(80, min(200, w // share)), max(60, min(150, h // share)))
        span = np.maximum(g.hi - g.lo, 1e-6)
        # Shrink the box to the track's aspect ratio so the panel hugs the track.
        scale = min((box[0] - 16) / span[0], (box[1] - 16) / span[1])
        box = (int(span[0] * scale) + 16, int(span[1] * scale) + 16)
        surface = pg.Surface(box, pg.SRCALPHA)
        pg.draw.rect(surface, (10, 14, 20, 150), surface.get_rect(), border_radius=8)
        centre = 0.5 * (g.lo + g.hi)
        origin = (box[0] / 2 - centre[0] * scale, box[1] / 2 + centre[1] * scale)
        pts = np.stack([g.centre[:, 0] * scale + origin[0], origin[1] - g.centre[:, 1] * scale], axis=1)
        road = max(2, round(2 * float(np.mean(g.start_widths)) * scale))
        pg.draw.lines(surface, (200, 202, 206, 255), True, pts, min(road, 4))
        t = np.array([math.cos(g.start_heading), math.sin(g.start_heading)])
        p = pts[0]
        nrm = np.array([t[1], t[0]])  # normal in screen coordinates (y flipped)
        pg.draw.line(surface, (255, 255, 255, 255), p - 5 * nrm, p + 5 * nrm, 2)
        pos = (w - box[0] - 10, 10)
        return surface, scale, origin, pos

    @staticmethod
    def _panel_height(legend_rows: int) -> int:
        """Height of the HUD panel with ``legend_rows`` rows of path legend, px."""
        return 160 + (18 * legend_rows + 4 if legend_rows else 0)

    def _panel(self, legend_rows: int) -> Any:
        """The translucent dark rounded HUD panel (pre-rendered per height)."""
        surface = self._panels.get(legend_rows)
        if surface is None:
            pg = self._pg
            surface = pg.Surface((_HUD_WIDTH, self._panel_height(legend_rows)), pg.SRCALPHA)
            pg.draw.rect(surface, (10, 14, 20, 165), surface.get_rect(), border_radius=8)
            self._panels[legend_rows] = surface
        return surface

    # Per-frame drawing -------------------------------------------------------------------------
    def _text(self, text: str, size: int, colour: RGB = HUD_TEXT) -> Any:
        """A rendered text surface, cached (most HUD strings repeat from frame to frame)."""
        key = (text, size, colour)
        surf = self._text_cache.get(key)
        if surf is None:
            if len(self._text_cache) > 1024:
                self._text_cache.clear()
            surf = self._fonts[size].render(text, True, colour)
            self._text_cache[key] = surf
        return surf

    def _camera(self, view: RenderView) -> tuple[float, float, float]:
        """Scale (px/m) and integer origin (ox, oy) of this frame."""
        if self.camera == "track":
            return self.scale, self._origin[0], self._origin[1]
        w, h = self.size
        # Integer origin: tiles land on whole pixels and the moving things agree with them.
        return self.scale, float(round(w / 2 - view.x * self.scale)), float(round(h / 2 + view.y * self.scale))

    def _draw_world(self, ox: float, oy: float) -> None:
        """Blit the static world: the tiles in view (follow) or the fitted background (track)."""
        canvas = self._canvas
        if self._background is not None:
            canvas.blit(self._background, (0, 0))
            return
        w, h = self.size
        i0, i1 = math.floor(-ox / _TILE), math.floor((w - ox) / _TILE)
        j0, j1 = math.floor((oy - h) / _TILE), math.floor(oy / _TILE)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                canvas.blit(self._tile((i, j)), (int(i * _TILE + ox), int(oy - (j + 1) * _TILE)))

    def _polyline(
        self, points: Any, colour: RGB, width: int, scale: float, ox: float, oy: float, dots: int = 0
    ) -> None:
        """Draw a world path (m) as a polyline ``width`` px wide (0: none) with dots of radius ``dots`` px."""
        path = _as_path(points)
        if len(path) == 0:
            return
        px = np.stack([path[:, 0] * scale + ox, oy - path[:, 1] * scale], axis=1)
        # Keep coordinates well inside SDL's int range for far-away points.
        px = np.clip(px, -1e5, 1e5)
        if len(px) >= 2 and width > 0:
            self._pg.draw.lines(self._canvas, colour, False, px, width)
        if dots:
            for p in px:
                self._pg.draw.circle(self._canvas, colour, p, dots)

    def _draw_trail(self, trail: Any, scale: float, ox: float, oy: float) -> None:
        """The trail, fading from dim (oldest) to bright (newest)."""
        path = _as_path(trail)
        if len(path) < 2:
            return
        chunks = 4
        edges = np.linspace(0, len(path) - 1, chunks + 1).astype(int)
        for c in range(chunks):
            a, b = edges[c], edges[c + 1]
            if b <= a:
                continue
            f = 0.35 + 0.65 * (c + 1) / chunks
            colour = tuple(int(ASPHALT[k] + f * (TRAIL_COLOUR[k] - ASPHALT[k])) for k in range(3))
            self._polyline(path[a : b + 1], colour, 2, scale, ox, oy)

    def _draw_car(self, view: RenderView, scale: float, ox: float, oy: float) -> None:
        """The car as a rotated body with four wheels, the front ones at the steering angle."""
        pg = self._pg
        v = self.vehicle
        # Never smaller than ~16 px long, so the car stays visible on a zoomed-out track view.
        s = max(scale, 16.0 / float(v.length))
        c, sn = math.cos(view.psi), math.sin(view.psi)
        cx, cy = view.x * scale + ox, oy - view.y * scale

        def place(local: np.ndarray, angle: float = 0.0, at: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
            """Car-frame points (m, x forward, y left) -> screen px; optional local rotation."""
            if angle:
                ca, sa = math.cos(angle), math.sin(angle)
                local = local @ np.array([[ca, sa], [-sa, ca]])
            local = local + np.asarray(at)
            wx = local[:, 0] * c - local[:, 1] * sn
            wy = local[:, 0] * sn + local[:, 1] * c
            return np.stack([cx + wx * s, cy - wy * s], axis=1)

        half_l, half_w = 0.5 * float(v.length), 0.5 * float(v.width)
        half_wb = 0.5 * float(getattr(v, "wheelbase", 0.58 * float(v.length)))
        tyre = np.array([[-0.36, -0.15], [0.36, -0.15], [0.36, 0.15], [-0.36, 0.15]])
        delta = float(np.clip(view.steering, -1.0, 1.0)) * float(v.max_steer)
        # Wheels stick out of the (slightly narrowed) body so the steering angle shows.
        track_half = half_w - 0.1
        for ax, angle in ((half_wb, delta), (-half_wb, 0.0)):
            for side in (-1.0, 1.0):
                pg.draw.polygon(self._canvas, TYRE, place(tyre, angle, (ax, side * track_half)))
        bw = half_w - 0.15
        body = np.array(
            [[-half_l, -bw], [half_l - 0.55, -bw], [half_l, -bw + 0.3],
             [half_l, bw - 0.3], [half_l - 0.55, bw], [-half_l, bw]]
        )
        body_px = place(body)
        pg.draw.polygon(self._canvas, CAR_BODY, body_px)
        pg.draw.polygon(self._canvas, CAR_OUTLINE, body_px, 1)
        # Windscreen and rear window: which end is the front shows at a glance.
        front = np.array([[0.2, -bw + 0.12], [0.85, -bw + 0.3], [0.85, bw - 0.3], [0.2, bw - 0.12]])
        rear = np.array([[-1.45, -bw + 0.2], [-1.05, -bw + 0.14], [-1.05, bw - 0.14], [-1.45, bw - 0.2]])
        pg.draw.polygon(self._canvas, CAR_GLASS, place(front))
        pg.draw.polygon(self._canvas, CAR_GLASS, place(rear))

    def _bar(
        self, x: int, y: int, label: str, value: float, colour_pos: RGB, colour_neg: RGB, leftward: bool = False
    ) -> None:
        """A centred bar for a normalised actuator value in [-1, 1]; ``leftward``: positive grows left."""
        pg = self._pg
        canvas = self._canvas
        canvas.blit(self._text(label, 18, HUD_DIM), (x, y))
        bx, bw, bh = x + 64, 148, 10
        by = y + 2
        pg.draw.rect(canvas, (50, 54, 62), pg.Rect(bx, by, bw, bh), border_radius=3)
        value = float(np.clip(value if math.isfinite(value) else 0.0, -1.0, 1.0))
        half = bw // 2
        length = int(round(abs(value) * half))
        grows_right = (value > 0) != leftward
        if length:
            left = bx + half if grows_right else bx + half - length
            pg.draw.rect(canvas, colour_pos if value > 0 else colour_neg, pg.Rect(left, by, length, bh))
        pg.draw.line(canvas, HUD_TEXT, (bx + half, by - 2), (bx + half, by + bh + 1), 1)

    @staticmethod
    def _legend_items(view: RenderView) -> list[tuple[str, RGB]]:
        """(label, colour) of each path drawn: the centre line ahead, then the overlays by name
        (underscores shown as spaces); an empty path (no solve yet) gets no entry."""
        items = [("centre line ahead", CENTRE_LINE_COLOUR)] if len(_as_path(view.centre_line_ahead)) else []
        items += [
            (name.replace("_", " "), tuple(int(c) for c in colour))
            for name, (path, colour) in view.overlays.items()
            if len(_as_path(path))
        ]
        return items

    def _draw_off_track(self, size: int) -> None:
        """The red frame border and the "OFF TRACK" banner (font ``size``)."""
        pg = self._pg
        canvas = self._canvas
        w = self.size[0]
        pg.draw.rect(canvas, OFF_TRACK_COLOUR, canvas.get_rect(), 4 if size > 30 else 3)
        label = self._text("OFF TRACK", size, (255, 255, 255))
        box = label.get_rect(center=(w // 2, 12 + size // 2)).inflate(size * 0.6, size * 0.27)
        pg.draw.rect(canvas, OFF_TRACK_COLOUR, box, border_radius=8)
        canvas.blit(label, label.get_rect(center=box.center))

    def _draw_compact_hud(self, view: RenderView) -> None:
        """One translucent strip at the bottom left: track, lap, lap time, speed and cte on the
        first row, the legend of the drawn paths on the second."""
        pg = self._pg
        canvas = self._canvas
        w, h = self.size
        speed = float(view.speed) if math.isfinite(view.speed) else 0.0
        cte = float(view.cte) if math.isfinite(view.cte) else 0.0
        status = (f"{self.track_name or 'track'}  lap {min(view.lap + 1, view.laps)}/{view.laps} "
                  f"{format_time(view.lap_time)}  {speed:4.1f} m/s  cte {cte:+.2f} m")
        first = self._text(status, 18, HUD_TEXT)
        legend = [(self._text(name, 18, HUD_TEXT), colour) for name, colour in self._legend_items(view)]
        legend_w = sum(16 + label.get_width() + 10 for label, _ in legend)
        rows = 2 if legend else 1
        strip_w = min(w - 8, max(first.get_width(), legend_w) + 12)
        strip_h = 16 * rows + 6
        strip = self._panels.get(("compact", strip_w, strip_h))
        if strip is None:
            strip = pg.Surface((strip_w, strip_h), pg.SRCALPHA)
            pg.draw.rect(strip, (10, 14, 20, 150), strip.get_rect(), border_radius=6)
            self._panels[("compact", strip_w, strip_h)] = strip
        x0, y0 = 4, h - strip_h - 4
        canvas.blit(strip, (x0, y0))
        canvas.blit(first, (x0 + 6, y0 + 4))
        x, y = x0 + 6, y0 + 20
        for label, colour in legend:
            pg.draw.line(canvas, colour, (x, y + 6), (x + 12, y + 6), 3)
            canvas.blit(label, (x + 16, y))
            x += 16 + label.get_width() + 10
        if view.off_track:
            self._draw_off_track(22)

    def _draw_hud(self, view: RenderView) -> None:
        """Speed, lap, lap times, cross-track error, actuator bars and the off-track banner."""
        if self.compact:
            self._draw_compact_hud(view)
            return
        pg = self._pg
        canvas = self._canvas
        w, h = self.size
        x0, y0 = 10, 10
        # Legend of the drawn paths inside the panel, laid out first: it sets the panel height.
        items = self._legend_items(view)
        legend: list[tuple[int, int, Any, RGB]] = []
        lx, row = 0, 0
        for name, colour in items:
            label = self._text(name, 18, HUD_TEXT)
            item_w = 26 + label.get_width()
            if lx and lx + item_w > _HUD_WIDTH - 24:
                lx, row = 0, row + 1
            legend.append((lx, row, label, colour))
            lx += item_w + 14
        rows = row + 1 if legend else 0
        canvas.blit(self._panel(rows), (x0, y0))
        x, y = x0 + 12, y0 + 8
        canvas.blit(self._text(self.track_name or "track", 18, HUD_DIM), (x, y))
        y += 18
        speed = float(view.speed) if math.isfinite(view.speed) else 0.0
        big = self._text(f"{speed:5.1f} m/s", 34)
        canvas.blit(big, (x, y))
        canvas.blit(self._text(f"{speed * 3.6:4.0f} km/h", 22, HUD_DIM), (x + big.get_width() + 10, y + 8))
        y += 32
        canvas.blit(self._text(f"Lap {min(view.lap + 1, view.laps)}/{view.laps}", 22), (x, y))
        canvas.blit(self._text(format_time(view.lap_time), 22), (x + 110, y))
        y += 20
        canvas.blit(self._text(f"Last {format_time(view.last_lap_time)}", 18, HUD_DIM), (x, y))
        canvas.blit(self._text(f"Best {format_time(view.best_lap_time)}", 18, HUD_DIM), (x + 110, y))
        y += 18
        cte = float(view.cte) if math.isfinite(view.cte) else 0.0
        canvas.blit(self._text(f"CTE {cte:+5.2f} m", 18, HUD_DIM), (x, y))
        canvas.blit(self._text(f"t {view.time:6.1f} s", 18, HUD_DIM), (x + 110, y))
        y += 22
        self._bar(x, y, "Steer", view.steering, STEER_BAR, STEER_BAR, leftward=True)  # positive = left
        y += 18
        self._bar(x, y, "Throttle", view.throttle, THROTTLE_BAR, BRAKE_BAR)

        y += 22
        for lx, row, label, colour in legend:
            ly = y + 18 * row
            pg.draw.line(canvas, colour, (x + lx, ly + 6), (x + lx + 20, ly + 6), 3)
            canvas.blit(label, (x + lx + 26, ly))

        if view.off_track:
            self._draw_off_track(44)

    def _draw_minimap(self, view: RenderView, scale: float, ox: float, oy: float) -> None:
        """The pre-rendered minimap, the follow camera's field of view and the car's dot."""
        pg = self._pg
        canvas = self._canvas
        surface, s, (mox, moy), (mx, my) = self._minimap
        canvas.blit(surface, (mx, my))
        w, h = self.size
        # The world rectangle in view, in minimap pixels.
        vx0, vy1 = -ox / scale, oy / scale
        left, top = round(mx + vx0 * s + mox), round(my + moy - vy1 * s)
        rect = pg.Rect(left, top, max(2, round(w / scale * s)), max(2, round(h / scale * s)))
        clipped = rect.clip(pg.Rect(mx, my, *surface.get_size()))
        if clipped.width and clipped.height:
            pg.draw.rect(canvas, (150, 150, 160), clipped, 1)
        if math.isfinite(view.x) and math.isfinite(view.y):
            p = (mx + view.x * s + mox, my + moy - view.y * s)
            pg.draw.circle(canvas, (255, 255, 255), p, 5)
            pg.draw.circle(canvas, OFF_TRACK_COLOUR if view.off_track else CAR_BODY, p, 4)

    # Public API --------------------------------------------------------------------------------
    def render(self, view: RenderView) -> np.ndarray | None:
        """Draw one frame.

        Returns:
            ``"rgb_array"``: the frame, (H, W, 3) uint8, a fresh writeable array.
            ``"human"``: None (the frame goes to the window, paced at ``fps``).
        """
        pg = self._pg
        if self._closed:
            # Rendering after close() starts afresh (a new window in human mode).
            self._closed = False
            self._user_closed = False
            self._canvas = pg.Surface(self.size)
        if not (math.isfinite(view.x) and math.isfinite(view.y)):
            view = RenderView(**{**view.__dict__, "x": 0.0, "y": 0.0})
        scale, ox, oy = self._camera(view)
        self._draw_world(ox, oy)
        self._draw_trail(view.trail, scale, ox, oy)
        if view.centre_line_ahead is not None:
            self._polyline(view.centre_line_ahead, CENTRE_LINE_COLOUR, 3, scale, ox, oy, dots=2)
        overlays = [(path, tuple(int(c) for c in colour)) for path, colour in view.overlays.values()]
        for path, colour in overlays:
            self._polyline(path, colour, 3, scale, ox, oy)
        # Dots after all lines: where two paths coincide (a prediction right on its target)
        # the dots of each still show on top of the other's line.
        for path, colour in overlays:
            self._polyline(path, colour, 0, scale, ox, oy, dots=3)
        if math.isfinite(view.psi):
            self._draw_car(view, scale, ox, oy)
        if self.hud:
            self._draw_hud(view)
        if self._minimap is not None:
            self._draw_minimap(view, scale, ox, oy)

        if self.render_mode == "rgb_array":
            return self._frame()
        self._show()
        return None

    def _frame(self) -> np.ndarray:
        """The canvas as a fresh (H, W, 3) uint8 array.

        One blit into a 24-bit surface whose bytes are laid out R, G, B, then a memory copy:
        about 4x cheaper than ``pygame.image.tobytes`` of the 32-bit canvas.
        """
        pg = self._pg
        w, h = self.size
        if self._export is None:
            export = pg.Surface(self.size, 0, 24, (0xFF, 0xFF00, 0xFF0000, 0))
            export.fill((1, 2, 3))
            # Byte order is platform dependent: use the fast path only where it is verified.
            self._export = export if self._grab(export)[0, 0].tolist() == [1, 2, 3] else False
        if self._export is False:
            data = bytearray(pg.image.tobytes(self._canvas, "RGB"))
            return np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)
        self._export.blit(self._canvas, (0, 0))
        return self._grab(self._export)

    @staticmethod
    def _grab(surface: Any) -> np.ndarray:
        """Copy of a 24-bit surface's pixel bytes as (H, W, 3) uint8 (rows may be padded)."""
        w, h = surface.get_size()
        buf = surface.get_buffer()  # locks the surface until released below
        try:
            rows = np.frombuffer(buf, dtype=np.uint8).reshape(h, surface.get_pitch())
            return rows[:, : 3 * w].reshape(h, w, 3).copy()
        finally:
            del buf

    def _show(self) -> None:
        """Put the canvas on the human window, keep it responsive and pace it at ``fps``."""
        pg = self._pg
        if self._user_closed:
            return
        if self._window is None:
            pg.display.init()
            self._window = pg.display.set_mode(self.size)
            pg.display.set_caption(f"mpc-gym: {self.track_name}" if self.track_name else "mpc-gym")
            self._clock = pg.time.Clock()
        for event in pg.event.get():
            if event.type == pg.QUIT:
                # The user closed the window: drop it and draw no more (the episode runs on).
                self._drop_window()
                self._user_closed = True
                return
        self._window.blit(self._canvas, (0, 0))
        pg.display.flip()
        self._clock.tick(self.fps)

    def _drop_window(self) -> None:
        """Close the human window if this renderer opened one."""
        if self._window is not None:
            self._pg.display.quit()
            self._window = None
            self._clock = None

    def close(self) -> None:
        """Close the window (human mode) and free the cached surfaces. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._drop_window()
        self._tiles.clear()
        self._text_cache.clear()
        self._export = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order is arbitrary
        try:
            self.close()
        except Exception:
            pass
