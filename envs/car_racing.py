"""FastCarRacing: gymnasium's CarRacing, pixel for pixel, without the work nobody looks at.

Stock `step()` spends ~97% of its time drawing: it transforms all ~800 road and grass polygons one vertex at a
time in Python (to throw ~95% of them away as off screen), loads a font, and draws a frame even when an action
repeat discards it. This subclass keeps stock's physics and reward arithmetic, and produces the same pixels
with less work:

- frames inside an action repeat are simulated but not drawn, unless the episode ends on them;
- polygons are transformed in numpy in stock's order of operations (bit-identical), culled with stock's own
  test plus a bounding-box test against the window, and drawn in stock's order in one call to envs/gfx.c,
  which redoes pygame's SDL_gfx arithmetic (or by pygame itself, where gfx.c cannot be built);
- the car's vertices are transformed in numpy too, in Box2D's float32 and pygame's order (envs/car.py);
- the car's wheel step is stock's line for line without numpy's scalar calls, in the same doubles
  (envs/car_physics.py);
- the background fill and the font are done once per frame or once per env, not per polygon;
- the vertical flip and the downscale to 96x96 are one pass of envs/gfx.c, with pygame's smoothscale
  arithmetic, which reads the canvas bottom up: only the rows under the dashboard are copied flipped.

Whether that holds for the installed gymnasium and pygame is checked by tests/test_car_racing.py against the
stock class and by tests/test_gfx.py against pygame; `VERIFIED_GYMNASIUM` and `VERIFIED_PYGAME` are the
versions those tests were last run on.
"""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pygame
from gymnasium.envs.box2d import car_racing as stock
from gymnasium.envs.box2d.car_racing import CarRacing

from envs import gfx
from envs.car import CarDrawer
from envs.car_physics import Car

VERIFIED_GYMNASIUM = "1.4.0"
# envs/gfx.c redoes the drawing arithmetic of the SDL_gfx built into this pygame
VERIFIED_PYGAME = "pygame-ce 2.5.8"
_installed = {
    VERIFIED_GYMNASIUM: gymnasium.__version__,
    VERIFIED_PYGAME: f"{'pygame-ce' if getattr(pygame, 'IS_CE', False) else 'pygame'} {pygame.version.ver}",
}
for _verified, _found in _installed.items():
    if _found != _verified:
        warnings.warn(
            f"FastCarRacing was verified pixel-identical with {_verified}, this is {_found}: "
            "run `pytest tests/test_car_racing.py tests/test_gfx.py` before trusting it",
            stacklevel=2,
        )

# Stock draws its dashboard (indicators and score) on the flipped frame, over the window's bottom 5/40.
_BAND_TOP = stock.WINDOW_H - 5 * stock.WINDOW_H // 40
# The dashboard starts by filling its band black, so what the canvas has in the rows flipped onto it is never seen.
_HIDDEN_ROWS = stock.WINDOW_H - _BAND_TOP
_SENTINEL = (255, 0, 255)  # no indicator, bar or score pixel is magenta
_RIGHT_ANGLE_TOLERANCE = 1e-5  # pygame's special case reaches ~1e-6 rad
# Pixels an anti-aliased outline may reach beyond a polygon's bounding box, with room to spare.
_EDGE_MARGIN = 3.0


def _grass_polygons() -> np.ndarray:
    """The 400 grass patches stock rebuilds every frame, in its order: (400, 4, 2)."""
    d = stock.GRASS_DIM
    return np.array(
        [
            [(d * x + d, d * y), (d * x, d * y), (d * x, d * y + d), (d * x + d, d * y + d)]
            for x in range(-20, 20, 2)
            for y in range(-20, 20, 2)
        ],
        dtype=np.float64,
    )


_GRASS = _grass_polygons()
_FIELD = [
    (stock.PLAYFIELD, stock.PLAYFIELD),
    (stock.PLAYFIELD, -stock.PLAYFIELD),
    (-stock.PLAYFIELD, -stock.PLAYFIELD),
    (-stock.PLAYFIELD, stock.PLAYFIELD),
]


def _rotation(angle: float) -> tuple[float, float] | None:
    """(cos, sin) exactly as pygame's Vector2.rotate_rad computes them, or None near a right angle.

    pygame reduces the angle with fmod and calls libm's cos and sin, as Python's math does, so numpy's
    c*x - s*y then matches it bit for bit (checked in tests). Within ~1e-6 rad of a multiple of pi/2 pygame
    substitutes exact 0 and 1; there the caller takes stock's own per-vertex path instead.
    """
    a = math.fmod(angle, 2 * math.pi)
    if a < 0:
        a += 2 * math.pi
    if abs(math.remainder(a, math.pi / 2)) < _RIGHT_ANGLE_TOLERANCE:
        return None
    return math.cos(a), math.sin(a)


def _project(polys: np.ndarray, zoom: float, translation, rotation) -> tuple[np.ndarray, np.ndarray]:
    """Screen coordinates of every vertex, computed in stock's order of operations (so bit-identical)."""
    c, s = rotation
    x = (c * polys[..., 0] - s * polys[..., 1]) * zoom + translation[0]
    y = (s * polys[..., 0] + c * polys[..., 1]) * zoom + translation[1]
    return x, y


def _visible(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the polygons that stock draws and that can change a pixel of the window.

    Stock draws a polygon when any vertex lies in the window padded by MAX_SHAPE_DIM (~380 px); many of those
    are wholly off screen and change nothing. With exact coordinates, this applies stock's test and then drops
    polygons whose bounding box, widened by the anti-aliased edge, misses the window.
    """
    shown = gfx.cull(x, y, stock.MAX_SHAPE_DIM, stock.WINDOW_W, stock.WINDOW_H, _EDGE_MARGIN)
    return _visible_numpy(x, y) if shown is None else shown


def _visible_numpy(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """_visible where the compiled library is missing, and the reference it is tested against."""
    pad, w, h, m = stock.MAX_SHAPE_DIM, stock.WINDOW_W, stock.WINDOW_H, _EDGE_MARGIN
    stock_draws = ((x >= -pad) & (x <= w + pad) & (y >= -pad) & (y <= h + pad)).any(axis=-1)
    on_screen = (x.max(-1) >= -m) & (x.min(-1) <= w + m) & (y.max(-1) >= -m) & (y.min(-1) <= h + m)
    return np.flatnonzero(stock_draws & on_screen)


def _field_covers_window(zoom: float, translation, angle: float) -> bool:
    """Whether the playfield square, on screen, contains the whole window with _EDGE_MARGIN to spare.

    Maps the window's corners back to world coordinates (the inverse of stock's rotate, zoom, translate).
    """
    c, s = math.cos(-angle), math.sin(-angle)
    limit = stock.PLAYFIELD - _EDGE_MARGIN * math.sqrt(2) / zoom
    for sx in (-_EDGE_MARGIN, stock.WINDOW_W + _EDGE_MARGIN):
        for sy in (-_EDGE_MARGIN, stock.WINDOW_H + _EDGE_MARGIN):
            dx, dy = (sx - translation[0]) / zoom, (sy - translation[1]) / zoom
            if abs(c * dx - s * dy) >= limit or abs(s * dx + c * dy) >= limit:
                return False
    return True


class FastCarRacing(CarRacing):
    """CarRacing with the action repeat inside the env.

    `step(a)` equals `action_repeat` stock `step(a)` calls: the observation after the last of them, the sum of
    their rewards, and an end at the first frame where stock would end. `info["frames"]` says how many frames
    the step simulated. `max_episode_frames` truncates like stock's 1000-step TimeLimit, but in frames, so it
    stays exact for any repeat; the registered ids set it, the class leaves it off like stock's class.
    """

    def __init__(self, action_repeat: int = 1, max_episode_frames: int | None = None, **kwargs):
        if int(action_repeat) != action_repeat or action_repeat < 1:
            raise ValueError(f"action_repeat must be a whole number >= 1, got {action_repeat!r}")
        super().__init__(**kwargs)
        self.action_repeat = int(action_repeat)
        self.max_episode_frames = max_episode_frames
        self.episode_frames = 0
        self._skip_drawing = False
        self._polys = _GRASS  # grass, then the road's tiles and kerbs: stock's drawing order
        self._font = None
        self._canvas = self._flipped = self._small = None
        self._sentinel = 0
        self._fused = gfx.native() is not None  # the flip and smoothscale in one pass of envs/gfx.c
        self._texts: dict[str, pygame.Surface] = {}
        self._car_drawer = None

    def reset(self, *, seed=None, options=None):
        self.episode_frames = 0
        self._skip_drawing = False
        return super().reset(seed=seed, options=options)

    def _create_track(self):
        ok = super()._create_track()
        if ok:
            road = np.array([poly for poly, _ in self.road_poly], dtype=np.float64).reshape(-1, 4, 2)
            self._polys = np.concatenate([_GRASS, road])
        return ok

    def step(self, action):
        if type(self.car) is stock.Car:  # a new car at every reset: stock's physics without numpy's scalar calls
            Car.adopt(self.car)
        if action is None:  # stock reset() draws its first frame through step(None): one frame, not counted
            return super().step(None)
        total, frames = 0.0, 0
        for i in range(self.action_repeat):
            # Human mode shows every frame; otherwise only the returned frame is drawn.
            self._skip_drawing = i < self.action_repeat - 1 and self.render_mode != "human"
            obs, reward, terminated, truncated, info = super().step(action)
            self.episode_frames += 1
            frames += 1
            total += float(reward)
            if self.max_episode_frames is not None and self.episode_frames >= self.max_episode_frames:
                truncated = True
            if terminated or truncated:
                break
        self._skip_drawing = False
        info["frames"] = frames
        return obs, (total if self.action_repeat > 1 else reward), terminated, truncated, info

    def _ends_this_frame(self) -> bool:
        """Stock's end-of-episode tests, evaluated where stock draws: after physics, before the reward."""
        if self.max_episode_frames is not None and self.episode_frames + 1 >= self.max_episode_frames:
            return True
        if self.tile_visited_count == len(self.track) or self.new_lap:
            return True
        x, y = self.car.hull.position
        return abs(x) > stock.PLAYFIELD or abs(y) > stock.PLAYFIELD

    def _render(self, mode: str):
        if mode != "state_pixels" or "t" not in self.__dict__:
            return super()._render(mode)
        if self._skip_drawing and not self._ends_this_frame():
            return self.state  # never returned: a later frame of this step replaces it
        return self._render_state()

    def _render_state(self):
        """Stock's state_pixels drawing, step for step, with the font loaded once and score texts cached.

        Stock loads the font file and renders the score for every frame; the score only changes every few.
        """
        angle = -self.car.hull.angle
        zoom = 0.1 * stock.SCALE * max(1 - self.t, 0) + stock.ZOOM * stock.SCALE * min(self.t, 1)
        scroll_x = -(self.car.hull.position[0]) * zoom
        scroll_y = -(self.car.hull.position[1]) * zoom
        trans = pygame.math.Vector2((scroll_x, scroll_y)).rotate_rad(angle)
        trans = (stock.WINDOW_W / 2 + trans[0], stock.WINDOW_H / 4 + trans[1])
        if self._canvas is None:
            self._canvas = pygame.Surface((stock.WINDOW_W, stock.WINDOW_H))
            self._flipped = pygame.Surface((stock.WINDOW_W, stock.WINDOW_H))
            self._small = pygame.Surface((stock.STATE_W, stock.STATE_H))
            self._sentinel = self._flipped.map_rgb(_SENTINEL)
            self._mark_above_band()
        self.surf = self._canvas
        rotation = _rotation(angle)  # one for the road and the car
        self._draw_road(zoom, trans, angle, rotation, top=_HIDDEN_ROWS)
        if rotation is None:
            self.car.draw(self.surf, zoom, trans, angle, False)
        else:
            if self._car_drawer is None or self._car_drawer.car is not self.car:  # a new car at every reset
                self._car_drawer = CarDrawer(self.car)
            self._car_drawer.draw(self.surf, zoom, trans, rotation)
        if self._fused and gfx.pairable(self._flipped, self._canvas):
            # Only the dashboard is drawn on the flipped frame; the rows above its band are read from the canvas.
            self.surf = self._flipped
            self._draw_dashboard()
            if gfx.row_is(self._flipped, _BAND_TOP - 1, self._sentinel):
                state = np.empty((stock.STATE_H, stock.STATE_W, 3), dtype=np.uint8)
                if gfx.smooth_flipped(self._canvas, self._flipped, _BAND_TOP, state):
                    return state
                self._fused = False
            # The dashboard reached above its rows (or the scaler could not run): the whole frame, as stock.
        self.surf = self._flip_copy()
        self._draw_dashboard()
        pygame.transform.smoothscale(self.surf, (stock.STATE_W, stock.STATE_H), self._small)
        state = np.transpose(np.array(pygame.surfarray.pixels3d(self._small)), axes=(1, 0, 2))
        self._mark_above_band()
        return state

    def _draw_dashboard(self) -> None:
        """Stock's indicators and score, on the flipped frame."""
        self._render_indicators(stock.WINDOW_W, stock.WINDOW_H)
        text = self._score_text(f"{self.reward:04.0f}")
        text_rect = text.get_rect()
        text_rect.center = (60, stock.WINDOW_H - stock.WINDOW_H * 2.5 / 40.0)
        self.surf.blit(text, text_rect)

    def _mark_above_band(self) -> None:
        """Paint the row above the dashboard's with a colour the dashboard never draws: a dashboard drawn past
        its rows (stock draws a speed bar as tall as the speed) leaves it changed."""
        self._flipped.fill(_SENTINEL, (0, _BAND_TOP - 1, stock.WINDOW_W, 1))

    def _flip_copy(self) -> pygame.Surface:
        if gfx.copy_flipped(self._flipped, self._canvas):
            return self._flipped
        if self._canvas.get_bitsize() != 32:
            return pygame.transform.flip(self._canvas, False, True)
        # pygame.transform.flip, without allocating a new 3 MB surface every frame
        flipped = pygame.surfarray.pixels2d(self._flipped)
        flipped[:] = pygame.surfarray.pixels2d(self._canvas)[:, ::-1]
        del flipped  # releases the surface lock
        return self._flipped

    def _score_text(self, score: str):
        if score not in self._texts:
            if self._font is None:
                pygame.font.init()
                self._font = pygame.font.Font(pygame.font.get_default_font(), 42)
            if len(self._texts) > 2048:  # more than every score an episode can show (-200 to 1000)
                self._texts.clear()
            self._texts[score] = self._font.render(score, True, (255, 255, 255), (0, 0, 0))
        return self._texts[score]

    def _render_road(self, zoom, translation, angle):
        self._draw_road(zoom, translation, angle, _rotation(angle))

    def _draw_road(self, zoom, translation, angle, rotation, top: int = 0) -> None:
        """Stock's _render_road for a rotation (cos, sin) from `_rotation`, or stock's own where that is None."""
        if rotation is None:
            self.surf.fill((0, 0, 0))  # a reused surface must start as black as stock's fresh one
            super()._render_road(zoom, translation, angle)
            return
        if _field_covers_window(zoom, translation, angle):
            # The background polygon covers every pixel and its outline lies off screen: a fill is the same.
            self._draw_visible(zoom, translation, rotation, background=self.bg_color, top=top)
        else:
            self.surf.fill((0, 0, 0))
            self._draw_colored_polygon(self.surf, _FIELD, self.bg_color, zoom, translation, angle, clip=False)
            self._draw_visible(zoom, translation, rotation, top=top)

    def _draw_visible(self, zoom, translation, rotation, background=None, top: int = 0) -> None:
        """Stock's _draw_colored_polygon for every grass patch and road polygon in order, in one batch, after
        filling the surface with `background` if one is given."""
        x, y = _project(self._polys, zoom, translation, rotation)
        shown = _visible(x, y)
        road = shown[shown >= len(_GRASS)] - len(_GRASS)
        # A tile's color array changes when the car first touches it, so it is read at draw time. pygame
        # truncates a float colour, as astype does.
        rgb = np.empty((len(shown), 3), dtype=np.int64)
        rgb[: len(shown) - len(road)] = np.asarray(self.grass_color, dtype=np.float64).astype(np.int64)
        if len(road):
            rgb[len(shown) - len(road) :] = np.array([self.road_poly[i][1] for i in road.tolist()], dtype=np.float64)
        gfx.draw_polygons(self.surf, x[shown], y[shown], rgb, background, top)
