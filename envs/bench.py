"""Stock CarRacing against FastCarRacing, frames/s side by side in one run.

    python -m envs.bench [--frames 3000] [--repeat 1 4] [--profile]
    python -m envs.bench --driver runs/reference/model.pt   # also a trained policy's own driving

Frames are env frames (a step at action repeat 4 is 4 frames), counted per CPU-second of this process, which
is frames/s per core and does not drop when other processes share the core. Every env drives the same
scripted actions from the same seeds, and all are timed in this one process, one after another. The stock env at repeat k is gymnasium's RepeatAction around CarRacing, which is
how an agent without FastCarRacing would run it.

The scripted actions leave the road within seconds, and grass is cheap to draw. With `--driver`, a trained
policy first drives FastCarRacing (untimed) and its actions, frame by frame, are then replayed into both envs
at the policy's own action repeat. The pixels are the same, so the replay drives the same laps in each: the
workload training spends its time in, with the road on screen.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time
from pathlib import Path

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


def driven(checkpoint, frames: int, seed: int = 0) -> tuple[int, list[tuple[int, np.ndarray]]]:
    """(the policy's action repeat, [(seed, per-frame continuous actions)] for episodes of its greedy driving,
    the last one cut short where they reach `frames` frames)."""
    import torch

    from a3c.checkpoint import load_model
    from a3c.evaluate import actor, make_eval_env

    torch.set_num_threads(1)
    cfg, model, _ = load_model(checkpoint)
    model.eval()
    env = make_eval_env(cfg, fast=True)
    act, mapping = actor(model, "greedy"), env.get_wrapper_attr("action")
    episodes, total = [], 0
    while total < frames:
        obs, _ = env.reset(seed=seed + len(episodes))
        played = []
        while True:
            a = act(obs)
            obs, _, terminated, truncated, info = env.step(a)
            played += [np.asarray(mapping(a), dtype=np.float32)] * info["frames"]
            if terminated or truncated or total + len(played) >= frames:
                break
        episodes.append((seed + len(episodes), np.array(played)))
        total += len(played)
    env.close()
    return cfg.action_repeat, episodes


def replay(env, k: int, episodes, fast: bool) -> tuple[float, float]:
    """(frames per CPU-second of this process, total reward) replaying the recorded episodes, k frames a step."""
    done, total = 0, 0.0
    start = time.process_time()
    for seed, played in episodes:
        env.reset(seed=seed)
        for t in range(0, len(played), k):
            _, reward, terminated, truncated, info = env.step(played[t])
            done += info["frames"] if fast else min(k, len(played) - t)
            total += float(reward)
            if terminated or truncated:
                break
    return done / (time.process_time() - start), total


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
    p.add_argument("--driver", type=Path, default=None, help="a checkpoint whose driving is replayed (see above)")
    args = p.parse_args(argv)
    if args.driver is not None and not args.driver.is_file():
        p.error(f"--driver {args.driver}: no such checkpoint")
    drawing = "compiled envs/gfx.c" if gfx.native() is not None else "pygame.gfxdraw (gfx.c disabled or not built)"
    print(f"FastCarRacing draws its polygons with {drawing}")
    print(f"{'repeat':>6} {'stock fps':>10} {'fast fps':>10} {'ratio':>7}")
    for k in args.repeat:
        stock = frames_per_second(make("stock", k), k, args.frames, fast=False)
        fast = frames_per_second(make("fast", k), k, args.frames, fast=True)
        print(f"{k:>6} {stock:10.0f} {fast:10.0f} {fast / stock:6.1f}x", flush=True)
    if args.driver is not None:
        k, episodes = driven(args.driver, args.frames)
        frames = sum(len(played) for _, played in episodes)
        print(f"\n{args.driver}'s driving, {len(episodes)} episodes, {frames} frames, at its repeat {k}:")
        (stock, stock_reward), (fast, fast_reward) = (
            replay(make(kind, k), k, episodes, kind == "fast") for kind in ("stock", "fast")
        )
        print(f"{k:>6} {stock:10.0f} {fast:10.0f} {fast / stock:6.1f}x", flush=True)
        if fast_reward != stock_reward:
            print(f"envs.bench: error: the replays diverged (reward {stock_reward} against {fast_reward})")
            return 1
    if args.profile:
        for k in args.repeat:
            print(f"\nFastCarRacing at action repeat {k}, by own time:\n{profile(k, args.frames)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
