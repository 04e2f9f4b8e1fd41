"""Stock CarRacing against FastCarRacing, frames/s side by side in one run.

    python -m envs.bench [--frames 3000] [--repeat 1 4] [--profile]

Frames are env frames (a step at action repeat 4 is 4 frames), counted per CPU-second of this process, which
is frames/s per core and does not drop when other processes share the core. Every env drives the same
scripted actions from the same seeds, and all are timed in this one process, one after another. The stock env at repeat k is gymnasium's RepeatAction around CarRacing, which is
how an agent without FastCarRacing would run it.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

import numpy as np
from gymnasium.envs.box2d.car_racing import CarRacing
from gymnasium.wrappers import RepeatAction

from envs import gfx
from envs.car_racing import FastCarRacing


def actions(n: int, seed: int = 0) -> np.ndarray:
    """Mostly gas with slow random steering, so the car drives along and off the track like a learner."""
    rng = np.random.default_rng(seed)
    steer = np.clip(np.cumsum(rng.normal(0, 0.15, n)), -1, 1)
    return np.stack([steer, np.full(n, 0.6), np.zeros(n)], axis=1).astype(np.float32)


def frames_per_second(env, k: int, frames: int, fast: bool) -> float:
    plan = actions(frames)
    env.reset(seed=0)
    done, episode = 0, 0
    start = time.process_time()
    while done < frames:
        _, _, terminated, truncated, info = env.step(plan[done])
        done += info["frames"] if fast else k  # RepeatAction only ends early at an episode end
        if terminated or truncated:
            episode += 1
            env.reset(seed=episode)
    return done / (time.process_time() - start)


def make(kind: str, k: int):
    if kind == "fast":
        return FastCarRacing(action_repeat=k)
    return RepeatAction(CarRacing(), k) if k > 1 else CarRacing()


def profile(k: int, frames: int) -> str:
    env = make("fast", k)
    prof = cProfile.Profile()
    prof.enable()
    frames_per_second(env, k, frames, fast=True)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
    return out.getvalue()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="envs.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=3000, help="env frames per measurement")
    p.add_argument("--repeat", type=int, nargs="+", default=[1, 4], help="action repeats to measure")
    p.add_argument("--profile", action="store_true", help="also print where FastCarRacing's time goes")
    args = p.parse_args(argv)
    drawing = "compiled envs/gfx.c" if gfx.native() is not None else "pygame.gfxdraw (gfx.c disabled or not built)"
    print(f"FastCarRacing draws its polygons with {drawing}")
    print(f"{'repeat':>6} {'stock fps':>10} {'fast fps':>10} {'ratio':>7}")
    for k in args.repeat:
        stock = frames_per_second(make("stock", k), k, args.frames, fast=False)
        fast = frames_per_second(make("fast", k), k, args.frames, fast=True)
        print(f"{k:>6} {stock:10.0f} {fast:10.0f} {fast / stock:6.1f}x", flush=True)
    if args.profile:
        for k in args.repeat:
            print(f"\nFastCarRacing at action repeat {k}, by own time:\n{profile(k, args.frames)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
