"""draw_polygons on 101 frames of the reference model's driving: gfx.c before the fill spans were found once
(commit 456e971) against the current one, alternating. Run from the repository root."""

import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pygame

from a3c import native
from envs import bench, gfx

before = Path(tempfile.mkdtemp()) / "gfx.c"
before.write_text(
    subprocess.run(["git", "show", "456e971:envs/gfx.c"], capture_output=True, text=True, check=True).stdout
)
old = native.load(before, gfx._FLAGS)
gfx._declare(old)
new = gfx.native()
saved = []
orig = gfx.draw_polygons


def spy(surface, x, y, rgb, background=None):
    saved.append((x.copy(), y.copy(), rgb.copy(), background))
    return orig(surface, x, y, rgb, background)


k, eps = bench.driven(Path("runs/baseline/reference-1h/model.pt"), 1200)
gfx.draw_polygons = spy
bench.replay(bench.make("fast", k), k, eps, True)
gfx.draw_polygons = orig
frames = saved[::3]
print(len(frames), "frames, mean polygons", np.mean([len(f[0]) for f in frames]))
s = pygame.Surface((1000, 800))


def run(lib):
    gfx.native = lambda: lib
    t = time.process_time()
    for x, y, rgb, bg in frames:
        gfx.draw_polygons(s, x, y, rgb, bg)
    return (time.process_time() - t) / len(frames) * 1e3


for r in range(5):
    a = run(old)
    b = run(new)
    print(f"old {a:.3f} ms new {b:.3f} ms ratio {a / b:.3f}")
