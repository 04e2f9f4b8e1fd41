"""Two checkouts' FastCarRacing in one process, alternating episode by episode on the same workload, so that
the machine's slow and fast minutes fall on both alike.

    python runs/baseline/throughput-2026-12-23/env_ab.py OLD_WORKTREE [--frames 3000] [--rounds 3]

The workload is the reference model's own driving (envs.bench --driver), replayed at its action repeat, and
envs.bench's scripted actions at repeat 4. Each episode is timed in CPU seconds of this process, the old env's
run and the new env's run one after the other, their order swapped every round. Both must give the same
rewards, or this stops.
"""

import argparse
import subprocess
import sys
import time
import warnings
from pathlib import Path

p = argparse.ArgumentParser()
p.add_argument("old", type=Path)
p.add_argument("--frames", type=int, default=3000)
p.add_argument("--rounds", type=int, default=3)
args = p.parse_args()
new_root = Path(__file__).resolve().parents[3]


def load(root: Path):
    """FastCarRacing and envs.bench of the checkout at root, as modules of their own."""
    for name in [m for m in sys.modules if m == "envs" or m.startswith("envs.")]:
        del sys.modules[name]
    sys.path.insert(0, str(root))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the second registration of FastCarRacing-v0
            from envs import bench
            from envs.car_racing import FastCarRacing
    finally:
        sys.path.remove(str(root))
    return FastCarRacing, bench


(OldEnv, _), (NewEnv, bench) = load(args.old.resolve()), load(new_root)
k, episodes = bench.driven(new_root / "runs/baseline/reference-1h/model.pt", args.frames)
plan = bench.actions(args.frames)


def scripted(env, seed: int) -> tuple[int, float]:
    """One episode of envs.bench's scripted actions at repeat 4, cut at --frames frames: (frames, reward)."""
    env.reset(seed=seed)
    done, total = 0, 0.0
    while done < args.frames:
        _, reward, terminated, truncated, info = env.step(plan[done])
        done, total = done + info["frames"], total + float(reward)
        if terminated or truncated:
            break
    return done, total


def driving(env, episode) -> tuple[int, float]:
    seed, played = episode
    env.reset(seed=seed)
    done, total = 0, 0.0
    for t in range(0, len(played), k):
        _, reward, terminated, truncated, info = env.step(played[t])
        done, total = done + info["frames"], total + float(reward)
        if terminated or truncated:
            break
    return done, total


envs = {
    "old": {4: OldEnv(action_repeat=4), k: OldEnv(action_repeat=k)},
    "new": {4: NewEnv(action_repeat=4), k: NewEnv(action_repeat=k)},
}
work = [("driving", k, lambda env, e=e: driving(env, e)) for e in episodes]
work += [("scripted", 4, lambda env, s=s: scripted(env, s)) for s in range(2)]
spent = {(w, name): [0.0, 0] for w in ("driving", "scripted") for name in envs}
for r in range(args.rounds + 1):  # round 0 warms both up and is not counted
    for kind, repeat, run in work:
        rewards = []
        for name in ("old", "new") if r % 2 else ("new", "old"):
            start = time.process_time()
            frames, reward = run(envs[name][repeat])
            if r:
                spent[kind, name][0] += time.process_time() - start
                spent[kind, name][1] += frames
            rewards.append(reward)
        if rewards[0] != rewards[1]:
            sys.exit(f"env_ab: the two envs' rewards differ ({rewards})")


def commit(root: Path) -> str:
    out = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], check=False, capture_output=True, text=True
    )
    return out.stdout.strip() or root.name


print(
    f"{args.rounds} rounds, old {commit(args.old)} and new {commit(new_root)} alternating by episode; frames per "
    "CPU-second"
)
for kind in ("driving", "scripted"):
    old, new = (spent[kind, name][1] / spent[kind, name][0] for name in ("old", "new"))
    print(
        f"{kind:>9} at repeat {k if kind == 'driving' else 4}: old {old:6.0f}  new {new:6.0f}  new / old {new / old:.3f}"
    )
