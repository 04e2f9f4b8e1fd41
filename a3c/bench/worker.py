"""One worker's throughput without MPI: env frames/s of rollout + gradient, and where the time goes.

    python -m a3c.bench.worker --seconds 20 --action-repeat 1 2 4 8
    python -m a3c.bench.worker --action-repeat 4 --anchor-coef 0 1   # the cost of --anchor-coef

All settings run one after another in this process, so their ratios are comparable.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def measure(action_repeat: int, seconds: float, anchor_coef: float = 0.0) -> dict:
    import torch

    from a3c.config import Config
    from a3c.native import keep_freed_memory
    from a3c.worker import Rollout

    torch.set_num_threads(1)
    keep_freed_memory()  # as a3c.train's workers do
    worker = Rollout(Config(action_repeat=action_repeat, anchor_coef=anchor_coef), rank=1)
    env_step, frames, collect_time, grad_time = worker.env.step, 0, 0.0, 0.0
    env_time, rollouts = 0.0, 0

    def timed_step(action):
        nonlocal env_time
        t = time.perf_counter()
        out = env_step(action)
        env_time += time.perf_counter() - t
        return out

    worker.env.step = timed_step
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        worker.received(version=rollouts)  # as after each receive: the anchor's average folds in the weights
        obs, actions, rewards, terminated, n, _ = worker.collect()
        t1 = time.perf_counter()
        worker.gradient(obs, actions, rewards, terminated)
        t2 = time.perf_counter()
        frames, collect_time, grad_time = frames + n, collect_time + t1 - t0, grad_time + t2 - t1
        rollouts += 1
    total = collect_time + grad_time
    return {
        "action_repeat": action_repeat,
        "anchor_coef": anchor_coef,
        "frames_per_s": frames / total,
        "gradients_per_s": rollouts / total,
        "env_share": env_time / total,
        "forward_share": (collect_time - env_time) / total,
        "gradient_share": grad_time / total,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.bench.worker", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="seconds per setting")
    p.add_argument("--action-repeat", type=int, nargs="+", default=[1, 2, 4, 8])
    p.add_argument("--anchor-coef", type=float, nargs="+", default=[0.0], help="each value is one setting")
    args = p.parse_args(argv)
    print(f"{'repeat':>6} {'anchor':>6} {'frames/s':>9} {'env':>6} {'act':>6} {'grad':>6}")
    for k in args.action_repeat:
        for coef in args.anchor_coef:
            r = measure(k, args.seconds, coef)
            print(
                f"{k:>6} {coef:>6g} {r['frames_per_s']:9.1f} {100 * r['env_share']:5.1f}% "
                f"{100 * r['forward_share']:5.1f}% {100 * r['gradient_share']:5.1f}%",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
