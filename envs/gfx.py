"""Road and grass polygons drawn in one compiled call per frame, with pygame.gfxdraw's exact pixels.

Per polygon, pygame.gfxdraw costs a Python call into SDL_gfx for the outline and another for the fill, and
SDL_gfx locks the surface, converts the colour and clips every anti-aliased pixel one function call at a time.
`gfx.c` does the same arithmetic for all of a frame's polygons in one call. It is compiled on first use
(a3c/native.py); where there is no C compiler, or `A3C_NATIVE_GFX=0` is set, `draw_polygons` uses
pygame.gfxdraw itself, which is slower and gives the same pixels.
"""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path

import numpy as np
import pygame
from pygame import gfxdraw

from a3c import native as native_build

SOURCE = Path(__file__).with_name("gfx.c")
_FLAGS = ["-O3", "-fwrapv", "-fno-fast-math"]  # int overflow wraps; floats stay IEEE
# Within this range no intermediate of SDL_gfx's integer arithmetic overflows, so nothing depends on how the
# compiler that built pygame treated overflow. CarRacing's culled polygons stay within ~1,000 px of the window.
SAFE_COORDINATE = 8192


def _declare(lib) -> None:
    p, i = ctypes.c_void_p, ctypes.c_int
    lib.draw_polygons.argtypes = [p, i, i, i, i, p, p, p, p, i, i, p, i, ctypes.c_uint32]
    lib.cull.argtypes = [p, p, i, i, ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double, p]
    lib.copy_flipped.argtypes = [p, p, i, i]
    lib.copy_flipped.restype = None
    lib.row_is.argtypes = [p, i, i, i, ctypes.c_uint32]
    lib.smooth_flipped.argtypes = [p, p, i, i, i, i, p, i, i, p]
    lib.row_is.restype = lib.smooth_flipped.restype = i
    lib.draw_polygons.restype = lib.cull.restype = i


_LIBRARY = native_build.Library(
    SOURCE,
    _FLAGS,
    "GFX",
    "FastCarRacing draws with pygame.gfxdraw, slower",
    _declare,
    old_switch="FASTCARRACING_NATIVE",
)


def native():
    """The compiled library, or None when it is disabled or cannot be built (then pygame draws)."""
    return _LIBRARY.get()


def supports(surface: pygame.Surface) -> bool:
    """gfx.c handles what CarRacing draws on: 32-bit pixels, no per-pixel alpha, no locking, full clip."""
    return (
        surface.get_bitsize() == 32
        and surface.get_masks()[3] == 0
        and not surface.mustlock()
        and surface.get_clip() == surface.get_rect()
        and sys.byteorder == "little"
    )


_FORMATS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _format(surface: pygame.Surface) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The surface's (masks, shifts, losses) of R, G and B as uint32 arrays, built once per pixel format."""
    key = (surface.get_masks(), surface.get_shifts(), surface.get_losses())
    if key not in _FORMATS:
        _FORMATS[key] = tuple(np.array(v[:3], dtype=np.uint32) for v in key)
    return _FORMATS[key]


def map_colors(surface: pygame.Surface, rgb: np.ndarray) -> np.ndarray:
    """(k, 3) colours as the surface's pixel values, as SDL_MapRGBA gives them (pygame truncates floats)."""
    masks, shifts, losses = _format(surface)
    channels = ((np.asarray(rgb).astype(np.int64).astype(np.uint32) >> losses) << shifts) & masks
    return channels[:, 0] | channels[:, 1] | channels[:, 2]


def draw_polygons(
    surface: pygame.Surface, x: np.ndarray, y: np.ndarray, rgb: np.ndarray, background=None, top: int = 0
) -> None:
    """Outline then fill each polygon, in order, as `gfxdraw.aapolygon` then `gfxdraw.filled_polygon` would.

    x, y: (k, n) float screen coordinates; rgb: (k, 3) integer colours. With `background`, an RGB colour, the
    surface is first filled with it as `surface.fill` would (the compiled path skips what the fills cover).
    Rows above `top` may be left as they were, for a caller that covers them later: the compiled path skips
    them, clipping the outlines to the whole surface still, as SDL_gfx does.
    """
    lib = native() if supports(surface) else None
    if lib is not None and len(x) and max(np.abs(x).max(), np.abs(y).max()) > SAFE_COORDINATE:
        lib = None
    if lib is None:
        if background is not None:
            surface.fill(background)
        for px, py, color in zip(x.tolist(), y.tolist(), rgb.tolist()):
            points = list(zip(px, py))
            gfxdraw.aapolygon(surface, points, color)
            gfxdraw.filled_polygon(surface, points, color)
        return
    # pygame's int() truncates toward zero and SDL_gfx keeps an int16, which wraps
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or x.shape != y.shape:
        raise ValueError(f"x and y must both be (polygons, vertices), got {x.shape} and {y.shape}")
    vx = np.ascontiguousarray(np.trunc(x).astype(np.int64).astype(np.int16))
    vy = np.ascontiguousarray(np.trunc(y).astype(np.int64).astype(np.int16))
    colors = map_colors(surface, np.asarray(rgb).reshape(-1, 3))
    fill = 0 if background is None else int(map_colors(surface, np.asarray([background], dtype=np.float64))[0])
    masks, shifts, _ = _format(surface)
    width, height = surface.get_size()
    status = lib.draw_polygons(
        surface._pixels_address,
        surface.get_pitch() // 4,
        width,
        height,
        min(max(int(top), 0), height),
        masks.ctypes.data,
        shifts.ctypes.data,
        vx.ctypes.data,
        vy.ctypes.data,
        vx.shape[0],
        max(vx.shape[1], 3),
        colors.ctypes.data,
        int(background is not None),
        fill,
    )
    if status == -2:
        raise MemoryError("draw_polygons: out of memory")
    if status != 0:
        raise ValueError(f"draw_polygons cannot draw polygons of {vx.shape[1]} vertices")


def cull(x: np.ndarray, y: np.ndarray, pad: float, width: float, height: float, margin: float) -> np.ndarray | None:
    """Indices of the (k, n) polygons with a vertex inside the window padded by `pad` and a bounding box that
    reaches the window widened by `margin`; None without the compiled library (the caller does it in numpy)."""
    lib = native()
    if lib is None:
        return None
    x, y = np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64)
    shown = np.empty(x.shape[0], dtype=np.int32)
    count = lib.cull(
        x.ctypes.data, y.ctypes.data, x.shape[0], x.shape[1], pad, width, height, margin, shown.ctypes.data
    )
    return shown[:count]


def _pair(dst: pygame.Surface, src: pygame.Surface):
    """The library, where it can read and write these two surfaces as one layout of rows; else None."""
    lib = native()
    if lib is None or src.mustlock() or dst.mustlock() or dst.get_size() != src.get_size():
        return None
    if dst.get_pitch() != src.get_pitch() or dst.get_bitsize() != src.get_bitsize():
        return None
    return lib


def pairable(dst: pygame.Surface, src: pygame.Surface) -> bool:
    """Whether copy_flipped and smooth_flipped can read and write these two surfaces."""
    return _pair(dst, src) is not None


def copy_flipped(dst: pygame.Surface, src: pygame.Surface) -> bool:
    """dst becomes `pygame.transform.flip(src, False, True)`; False (nothing done) where this cannot run."""
    lib = _pair(dst, src)
    if lib is None:
        return False
    lib.copy_flipped(dst._pixels_address, src._pixels_address, src.get_pitch(), src.get_height())
    return True


def row_is(surface: pygame.Surface, row: int, pixel: int) -> bool:
    """Whether every pixel of `row` holds the mapped value `pixel` (a 32-bit surface, with the library)."""
    return bool(native().row_is(surface._pixels_address, surface.get_pitch(), row, surface.get_width(), pixel))


def smooth_flipped(canvas: pygame.Surface, band: pygame.Surface, band_top: int, out: np.ndarray) -> bool:
    """out, (h, w, 3) uint8, becomes `pygame.transform.smoothscale(frame, (w, h))` as pixels3d reads it,
    transposed to rows first, where frame's rows from band_top down are band's and its rows above are those of
    `pygame.transform.flip(canvas, False, True)`. False (out untouched) where this cannot run."""
    lib = _pair(band, canvas)
    if lib is None or not supports(canvas) or canvas.get_losses()[:3] != (0, 0, 0):
        return False
    if out.dtype != np.uint8 or out.ndim != 3 or out.shape[2] != 3 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous (h, w, 3) uint8 array, got {out.dtype} {out.shape}")
    rgb = np.array(canvas.get_shifts()[:3], dtype=np.int32) // 8  # byte offsets of R, G, B
    width, height = canvas.get_size()
    status = lib.smooth_flipped(
        canvas._pixels_address,
        band._pixels_address,
        canvas.get_pitch(),
        width,
        height,
        band_top,
        out.ctypes.data,
        out.shape[1],
        out.shape[0],
        rgb.ctypes.data,
    )
    if status == -2:
        raise MemoryError("smooth_flipped: out of memory")
    return status == 0
