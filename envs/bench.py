"""Stock CarRacing against FastCarRacing, frames/s side by side in one run.

    python -m envs.bench [--frames 3000] [--repeat 1 4] [--profile]
    python -m envs.bench --driver runs/reference/model.pt   # also a trained policy's own driving

Frames are env frames (a step at action repeat 4 is 4 frames), counted per CPU-second of this process, which
is frames/s per core and does not drop when other processes share the core. Every env drives the same
scripted actions from the same seeds, and the stock and fast envs take turns in this one process, a few hundred
frames each, so that a machine whose speed drifts from minute to minute slows both alike. The stock env at
repeat k is gymnasium's RepeatAction around CarRacing, which is how an agent without FastCarRacing would run it.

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


class Scripted:
    """envs.bench's scripted drive in one env, run a chunk at a time: `run(n)` steps on for at least n frames
    (or to the end of the plan) and returns the CPU seconds it took."""

    def __init__(self, env, k: int, frames: int, fast: bool):
        self.env, self.k, self.fast, self.plan = env, k, fast, actions(frames)
        self.frames, self.episode = 0, 0
        env.reset(seed=0)

    def run(self, n: int) -> float:
        start, stop = time.process_time(), min(self.frames + n, len(self.plan))
        while self.frames < stop:
            _, _, terminated, truncated, info = self.env.step(self.plan[self.frames])
            self.frames += info["frames"] if self.fast else self.k  # RepeatAction only ends early at an episode end
            if terminated or truncated:
                self.episode += 1
                self.env.reset(seed=self.episode)
        return time.process_time() - start

    def finished(self) -> bool:
        return self.frames >= len(self.plan)


def frames_per_second(env, k: int, frames: int, fast: bool) -> float:
    """One env alone: frames per CPU-second of the scripted drive."""
    run = Scripted(env, k, frames, fast)
    seconds = run.run(frames)
    return run.frames / seconds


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
        act.new_episode()  # an LSTM driver starts each episode remembering nothing, as in evaluation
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


class Replay:
    """Recorded episodes replayed into one env, k frames a step, a chunk at a time as Scripted runs: `run(n)`
    returns its CPU seconds; `frames` and `reward` so far."""

    def __init__(self, env, k: int, episodes, fast: bool):
        self.env, self.k, self.fast, self.episodes = env, k, fast, list(episodes)
        self.frames, self.reward, self.at, self.t = 0, 0.0, 0, None

    def run(self, n: int) -> float:
        start, stop = time.process_time(), self.frames + n
        while self.frames < stop and self.at < len(self.episodes):
            seed, played = self.episodes[self.at]
            if self.t is None:
                self.env.reset(seed=seed)
                self.t = 0
            _, reward, terminated, truncated, info = self.env.step(played[self.t])
            self.frames += info["frames"] if self.fast else min(self.k, len(played) - self.t)
            self.reward += float(reward)
            self.t += self.k
            if terminated or truncated or self.t >= len(played):
                self.at, self.t = self.at + 1, None
        return time.process_time() - start

    def finished(self) -> bool:
        return self.at >= len(self.episodes)


def replay(env, k: int, episodes, fast: bool) -> tuple[float, float]:
    """(frames per CPU-second of this process, total reward) replaying the recorded episodes, k frames a step."""
    run = Replay(env, k, episodes, fast)
    seconds = run.run(sum(len(played) for _, played in episodes))
    return run.frames / seconds, run.reward


def side_by_side(runs, chunk: int = 250) -> list[float]:
    """Frames per CPU-second of each run (Scripted or Replay objects over the same workload), taking turns
    chunk frames at a time, the order reversed every turn, until all are finished."""
    spent, turn = [0.0] * len(runs), 0
    while not all(r.finished() for r in runs):
        order = range(len(runs)) if turn % 2 == 0 else reversed(range(len(runs)))
        for i in order:
            spent[i] += runs[i].run(chunk)
        turn += 1
    return [r.frames / s for r, s in zip(runs, spent)]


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
        stock, fast = side_by_side(
            [Scripted(make(kind, k), k, args.frames, kind == "fast") for kind in ("stock", "fast")]
        )
        print(f"{k:>6} {stock:10.0f} {fast:10.0f} {fast / stock:6.1f}x", flush=True)
    if args.driver is not None:
        k, episodes = driven(args.driver, args.frames)
        frames = sum(len(played) for _, played in episodes)
        print(f"\n{args.driver}'s driving, {len(episodes)} episodes, {frames} frames, at its repeat {k}:")
        runs = [Replay(make(kind, k), k, episodes, kind == "fast") for kind in ("stock", "fast")]
        stock, fast = side_by_side(runs)
        print(f"{k:>6} {stock:10.0f} {fast:10.0f} {fast / stock:6.1f}x", flush=True)
        stock_reward, fast_reward = (r.reward for r in runs)
        if fast_reward != stock_reward:
            print(f"envs.bench: error: the replays diverged (reward {stock_reward} against {fast_reward})")
            return 1
    if args.profile:
        for k in args.repeat:
            print(f"\nFastCarRacing at action repeat {k}, by own time:\n{profile(k, args.frames)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
