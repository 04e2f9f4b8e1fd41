"""envs/gfx.c against pygame.gfxdraw: the same pixels for every polygon CarRacing could hand it, and more.

Each case draws a batch of quadrilaterals with `gfx.draw_polygons` on one surface and with gfxdraw's
aapolygon + filled_polygon, polygon by polygon, on another that starts the same, then compares every pixel.
The cases aim at the branches of SDL_gfx's arithmetic: clipping on each side (its float slope can swap the
endpoints), horizontal, vertical and 45-degree edges, slivers, polygons larger than the window, negative
fractional coordinates (truncated toward zero), anti-aliased edges blended over random backgrounds, and the
background fill that skips what the polygons cover. The flipped downscale is checked against pygame's own
flip, blit and smoothscale, with AVX2, with SSE2 alone and without SIMD.
"""

from __future__ import annotations

import shutil

import numpy as np
import pygame
import pytest
from pygame import gfxdraw

from envs import gfx

W, H = 1000, 800


def polygons(kind: str, rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    if kind == "large":  # spilling over every edge of the window
        cx, cy = rng.uniform(-600, W + 600, (k, 1)), rng.uniform(-600, H + 600, (k, 1))
        return cx + rng.uniform(-500, 500, (k, 4)), cy + rng.uniform(-500, 500, (k, 4))
    if kind == "small":  # a few pixels: slivers, single pixels, zero-area
        cx, cy = rng.uniform(0, W, (k, 1)), rng.uniform(0, H, (k, 1))
        return cx + rng.uniform(-4, 4, (k, 4)), cy + rng.uniform(-4, 4, (k, 4))
    if kind == "axis":  # integer corners with a vertical, a horizontal and a 45-degree edge
        x = rng.integers(-50, W + 50, (k, 4)).astype(float)
        y = rng.integers(-50, H + 50, (k, 4)).astype(float)
        x[:, 1], y[:, 2] = x[:, 0], y[:, 1]
        x[:, 3] = x[:, 2] + (y[:, 3] - y[:, 2])
        return x, y
    if kind == "edges":  # vertices straddling the left and right edges at fractions of a pixel
        return rng.uniform(-3, 3, (k, 4)) + rng.choice([0, W - 1], (k, 1)), rng.uniform(-300, H + 300, (k, 4))
    if kind == "road":  # the size and spread of CarRacing's culled tiles at full zoom
        cx, cy = rng.uniform(-300, W + 300, (k, 1)), rng.uniform(-300, H + 300, (k, 1))
        a = rng.uniform(0, 2 * np.pi, (k, 1)) + np.array([0, np.pi / 2, np.pi, 3 * np.pi / 2])
        r = rng.uniform(20, 300, (k, 1))
        return cx + r * np.cos(a), cy + r * np.sin(a)
    raise ValueError(kind)


def reference(surface, x, y, rgb):
    for px, py, color in zip(x.tolist(), y.tolist(), rgb.tolist()):
        points = list(zip(px, py))
        gfxdraw.aapolygon(surface, points, color)
        gfxdraw.filled_polygon(surface, points, color)


def pair(rng, noisy: bool):
    a, b = pygame.Surface((W, H)), pygame.Surface((W, H))
    background = rng.integers(0, 1 << 24, (W, H), dtype=np.uint32) if noisy else np.full((W, H), 0x66CC66, np.uint32)
    pygame.surfarray.pixels2d(a)[:] = background
    pygame.surfarray.pixels2d(b)[:] = background
    return a, b


@pytest.fixture(scope="module")
def native():
    if gfx.native() is None:
        if shutil.which("cc") or shutil.which("gcc") or shutil.which("clang"):
            pytest.fail("a C compiler is installed but envs/gfx.c did not build")
        pytest.skip("no C compiler: FastCarRacing draws with pygame")
    return gfx.native()


@pytest.mark.parametrize("kind", ["large", "small", "axis", "edges", "road"])
def test_polygons_match_gfxdraw(native, kind):
    rng = np.random.default_rng(sum(map(ord, kind)))
    for case in range(12):
        a, b = pair(rng, noisy=case % 2 == 1)
        k = int(rng.integers(1, 40))
        x, y = polygons(kind, rng, k)
        rgb = rng.integers(0, 256, (k, 3))
        background = None
        if case % 3 == 2:
            # a fill first: the compiled path leaves pixels that a later fill covers unwritten until then, so a
            # starts as noise to show every one of them is overwritten
            background = rng.uniform(0, 256, 3)
            pygame.surfarray.pixels2d(a)[:] = rng.integers(0, 1 << 24, (W, H), dtype=np.uint32)
            b.fill(background)
        gfx.draw_polygons(a, x, y, rgb, background)
        reference(b, x, y, rgb)
        diff = np.argwhere(pygame.surfarray.pixels2d(a) != pygame.surfarray.pixels2d(b))
        assert len(diff) == 0, f"{kind} case {case}: {len(diff)} pixels differ, first at {diff[:3].tolist()}"


@pytest.mark.parametrize("kind", ["large", "edges", "road"])
def test_rows_above_top_are_left_as_they_were_and_the_rest_is_gfxdraws(native, kind):
    """A polygon reaching across row `top` is clipped to the whole surface, as SDL_gfx clips it: below `top`
    every pixel is gfxdraw's, and above it every pixel keeps its old value."""
    rng, top = np.random.default_rng(3), 100
    for case in range(6):
        a, b = pair(rng, noisy=True)
        before = pygame.surfarray.pixels2d(a).copy()
        k = int(rng.integers(1, 40))
        x, y = polygons(kind, rng, k)
        rgb = rng.integers(0, 256, (k, 3))
        background = rng.uniform(0, 256, 3) if case % 2 else None
        gfx.draw_polygons(a, x, y, rgb, background, top=top)
        if background is not None:
            b.fill(background)
        reference(b, x, y, rgb)
        got, want = pygame.surfarray.pixels2d(a), pygame.surfarray.pixels2d(b)
        assert np.array_equal(got[:, top:], want[:, top:]), f"{kind} case {case}: differs below top"
        assert np.array_equal(got[:, :top], before[:, :top]), f"{kind} case {case}: a row above top was written"


def test_far_coordinates_take_pygames_path(native, monkeypatch):
    """Beyond SAFE_COORDINATE SDL_gfx's int arithmetic can overflow, so those frames go to pygame."""
    calls, fill = [], gfxdraw.filled_polygon
    monkeypatch.setattr(gfx.gfxdraw, "filled_polygon", lambda *a: calls.append(a) or fill(*a))
    a = pygame.Surface((W, H))
    gfx.draw_polygons(
        a, np.array([[0.0, 20000.0, 10.0, 0.0]]), np.array([[0.0, 5.0, 700.0, 9.0]]), np.array([[9, 9, 9]])
    )
    assert len(calls) == 1


def test_without_the_library_pygame_draws_the_same(monkeypatch):
    rng = np.random.default_rng(7)
    x, y = polygons("road", rng, 30)
    rgb = rng.integers(0, 256, (30, 3))
    a, b = pair(rng, noisy=True)
    monkeypatch.setattr(gfx, "native", lambda: None)
    gfx.draw_polygons(a, x, y, rgb)
    reference(b, x, y, rgb)
    assert np.array_equal(pygame.surfarray.pixels2d(a), pygame.surfarray.pixels2d(b))


def test_background_alone_is_a_fill(native):
    a, b = pygame.Surface((W, H)), pygame.Surface((W, H))
    a.fill((1, 2, 3))
    gfx.draw_polygons(a, np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 3)), (10.7, 20.2, 209.9))
    b.fill((10.7, 20.2, 209.9))
    assert np.array_equal(pygame.surfarray.pixels2d(a), pygame.surfarray.pixels2d(b))


def test_colors_map_like_sdl():
    surface = pygame.Surface((4, 4))
    rgb = np.array([[1, 2, 3], [255, 0, 128], [0, 0, 0]])
    assert gfx.map_colors(surface, rgb).tolist() == [surface.map_rgb(tuple(c)) for c in rgb.tolist()]


def flipped_smoothscale(canvas, band, top, size):
    """What FastCarRacing's one pass replaces: flip the canvas, lay the band's rows from top down over it,
    smoothscale, and read the pixels rows first."""
    w, h = canvas.get_size()
    frame = pygame.transform.flip(canvas, False, True)
    frame.blit(band.subsurface((0, top, w, h - top)), (0, top))
    return np.transpose(np.array(pygame.surfarray.pixels3d(pygame.transform.smoothscale(frame, size))), (1, 0, 2))


@pytest.mark.parametrize("simd", ["best", "sse2", "none"])
def test_flipped_smoothscale_is_pygames(native, simd, monkeypatch):
    """best: four rows at a time with AVX2 where the CPU has it (pairs of rows for what is left over); sse2:
    pairs of rows, as on CPUs without AVX2; none: one lane at a time, for machines without SSE2."""
    if simd != "best":
        from a3c import native as native_build

        flag = "-DGFX_NO_AVX2" if simd == "sse2" else "-DGFX_NO_SIMD"
        other = native_build.load(gfx.SOURCE, [*gfx._FLAGS, flag])
        gfx._declare(other)
        monkeypatch.setattr(gfx, "native", lambda: other)
    rng = np.random.default_rng(5)
    # CarRacing's 1000x800 to 96x96, other ratios, an odd height (the SIMD pass takes rows in pairs), and
    # sizes one pixel short of a copy
    for w, h, dw, dh in [(1000, 800, 96, 96), (1000, 800, 64, 48), (333, 211, 17, 50), (97, 51, 96, 50)]:
        for pattern in ("noise", "black and white", "flat"):
            canvas, band = pygame.Surface((w, h)), pygame.Surface((w, h))
            for surface in (canvas, band):
                if pattern == "noise":
                    pixels = rng.integers(0, 256, (w, h, 3), dtype=np.uint8)
                elif pattern == "black and white":
                    pixels = rng.choice(np.array([0, 255], np.uint8), (w, h, 3))
                else:
                    pixels = np.full((w, h, 3), 255, np.uint8)
                pygame.surfarray.pixels3d(surface)[:] = pixels
            top = int(rng.integers(0, h))
            out = np.empty((dh, dw, 3), np.uint8)
            assert gfx.smooth_flipped(canvas, band, top, out)
            np.testing.assert_array_equal(out, flipped_smoothscale(canvas, band, top, (dw, dh)), f"{w}x{h} {pattern}")


def test_flipped_smoothscale_declines_what_is_not_a_shrink(native):
    canvas = band = pygame.Surface((50, 40))
    out = np.full((40, 60, 3), 7, np.uint8)
    assert not gfx.smooth_flipped(canvas, band, 0, out)
    assert (out == 7).all()
    with pytest.raises(ValueError, match="C-contiguous"):
        gfx.smooth_flipped(canvas, band, 0, np.empty((3, 20, 10), np.uint8).transpose(1, 2, 0))
