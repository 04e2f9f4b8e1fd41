"""Two builds of envs/gfx.c on the same frames, alternating frame by frame in one process: the road and grass
(draw_polygons) and the flipped downscale (smooth_flipped), each build drawing into its own canvas.

    python runs/baseline/throughput-2026-12-23/draw_ab.py OLD_GFX_C [--frames 2000]

The frames are the reference model's own driving (envs.bench --driver), replayed in this checkout's
FastCarRacing, which records each frame's polygons. OLD_GFX_C is the file before the change, whose
draw_polygons has no `top` argument. Both builds must give the same canvas below the hidden rows and the same
96x96 frame, or this stops.
"""

import argparse
import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from envs import bench, car_racing, gfx
from envs.car_racing import FastCarRacing

p = argparse.ArgumentParser()
p.add_argument("old", type=Path)
p.add_argument("--frames", type=int, default=2000)
p.add_argument("--rounds", type=int, default=3)
args = p.parse_args()

k, episodes = bench.driven(Path("runs/baseline/reference-1h/model.pt"), args.frames)
frames, draw = [], gfx.draw_polygons


def record(surface, x, y, rgb, background=None, top=0):
    vx = np.ascontiguousarray(np.trunc(x).astype(np.int64).astype(np.int16))
    vy = np.ascontiguousarray(np.trunc(y).astype(np.int64).astype(np.int16))
    bg = None if background is None else int(gfx.map_colors(surface, np.asarray([background], float))[0])
    frames.append((vx, vy, gfx.map_colors(surface, np.asarray(rgb).reshape(-1, 3)), bg))
    return draw(surface, x, y, rgb, background, top)


car_racing.gfx.draw_polygons = record
bench.replay(FastCarRacing(action_repeat=k), k, episodes, True)

libs, scratch = [], tempfile.mkdtemp()
for name, source in (("old", args.old), ("new", gfx.SOURCE)):
    so = f"{scratch}/{name}.so"
    subprocess.check_call(["cc", *gfx._FLAGS, "-shared", "-fPIC", "-o", so, str(source)])
    libs.append(ctypes.CDLL(so))

W, H, TOP, P = 1000, 800, car_racing._HIDDEN_ROWS, ctypes.c_void_p
mask, shift = np.array([0xFF0000, 0xFF00, 0xFF], np.uint32), np.array([16, 8, 0], np.uint32)
rgb = np.array([2, 1, 0], np.int32)
canvas = [np.zeros((H, W), np.uint32) for _ in libs]
band = [np.zeros((H, W), np.uint32) for _ in libs]
out = [np.zeros((96, 96, 3), np.uint8) for _ in libs]


def run(i, frame):
    vx, vy, colors, bg = frame
    head = [P(canvas[i].ctypes.data), W, W, H] + ([TOP] if i else [])
    tail = [P(mask.ctypes.data), P(shift.ctypes.data), P(vx.ctypes.data), P(vy.ctypes.data), *vx.shape]
    t0 = time.perf_counter_ns()
    libs[i].draw_polygons(*head, *tail, P(colors.ctypes.data), int(bg is not None), ctypes.c_uint32(bg or 0))
    t1 = time.perf_counter_ns()
    libs[i].smooth_flipped(
        P(canvas[i].ctypes.data), P(band[i].ctypes.data), W * 4, W, H, H - TOP, P(out[i].ctypes.data), 96, 96,
        P(rgb.ctypes.data),
    )  # fmt: skip
    return t1 - t0, time.perf_counter_ns() - t1


spent = np.zeros((2, 2))
for r in range(args.rounds):
    for frame in frames:
        for i in (0, 1) if r % 2 == 0 else (1, 0):
            spent[i] += run(i, frame)
        if r == 0:
            assert np.array_equal(canvas[0][TOP:], canvas[1][TOP:]), "the canvases differ"
            assert np.array_equal(out[0], out[1]), "the frames differ"
calls = args.rounds * len(frames)
print(f"{len(frames)} frames of the reference model's driving, {args.rounds} rounds, builds alternating by frame")
for i, name in enumerate(("old", "new")):
    print(
        f"{name}: draw_polygons {spent[i, 0] / calls / 1e3:6.1f} us, smooth_flipped {spent[i, 1] / calls / 1e3:6.1f} us"
    )
d, s = spent[1] / spent[0]
print(f"new / old: draw_polygons {d:.3f}, smooth_flipped {s:.3f}, both {spent[1].sum() / spent[0].sum():.3f}")
