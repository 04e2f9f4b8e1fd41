"""Rank 0's RMSProp step on square averages that have decayed into float32's subnormal range, with and without
flushing them to zero (what a3c.train's ranks do), side by side in this process.

    python -m a3c.bench.denormals                                   # 40% subnormal, as late in a 4 M-frame run
    python -m a3c.bench.denormals --checkpoint RUN/checkpoints/last.pt   # a real run's optimizer state

A weight whose gradient is almost always 0 (a unit that has nearly stopped firing) has its square average
multiplied by alpha at every update until it is subnormal; every operation on a subnormal costs the CPU a
slow path of about a hundred cycles.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def square_averages(n: int, fraction: float, seed: int = 0) -> np.ndarray:
    """A fresh state (all 1, as RMSpropTF starts), `fraction` of it replaced by subnormal values."""
    rng = np.random.default_rng(seed)
    sq = np.ones(n, dtype=np.float32)
    tiny = np.finfo(np.float32).tiny
    picked = rng.random(n) < fraction
    sq[picked] = tiny * rng.uniform(1e-6, 0.5, size=int(picked.sum())).astype(np.float32)
    return sq


def step_ms(sq: np.ndarray, flush: bool, steps: int) -> float:
    """CPU ms per step of the optimizer a3c.train's rank 0 uses, on this state, with these gradients: 0 where
    the state is subnormal (a unit that does not fire), small elsewhere."""
    import torch

    from a3c.config import Config
    from a3c.optim import make_optimizer

    params = torch.zeros(sq.size)
    grad = torch.from_numpy(np.where(sq < np.finfo(np.float32).tiny, 0.0, 1e-3).astype(np.float32))
    optimizer = make_optimizer(Config(lr=1e-4), [params])
    params.grad = grad
    optimizer.square_avg(params).copy_(torch.from_numpy(sq))
    torch.set_flush_denormal(flush)  # (it returns whether the CPU can, not the mode it replaces)
    try:
        optimizer.step()
        start = time.process_time()
        for _ in range(steps):
            optimizer.step()
        return 1000 * (time.process_time() - start) / steps
    finally:
        torch.set_flush_denormal(False)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.bench.denormals", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", help="take the square averages from this checkpoint's optimizer state")
    p.add_argument("--fraction", type=float, default=0.4, help="subnormal share of a synthetic state")
    p.add_argument("--params", type=int, default=833_077, help="size of a synthetic state (the default network's)")
    p.add_argument("--steps", type=int, default=50)
    args = p.parse_args(argv)
    if not 0 <= args.fraction <= 1:
        p.error(f"--fraction must be in [0, 1], got {args.fraction}")
    import torch

    torch.set_num_threads(1)
    if args.checkpoint:
        from a3c.checkpoint import CheckpointError, load

        try:
            state = load(args.checkpoint)
        except CheckpointError as e:
            p.error(str(e))
        sq = state["optimizer"]["state"][0]["square_avg"].numpy().astype(np.float32)
        source = args.checkpoint
    else:
        sq, source = square_averages(args.params, args.fraction), f"synthetic, {args.fraction:.0%} subnormal"
    tiny = np.finfo(np.float32).tiny
    share = float(np.mean((sq != 0) & (np.abs(sq) < tiny)))
    fresh = np.ones_like(sq)
    rows = [
        ("fresh state (all 1)", step_ms(fresh, False, args.steps)),
        ("this state, subnormals kept", step_ms(sq, False, args.steps)),
        ("this state, flushed to 0", step_ms(sq, True, args.steps)),
    ]
    print(f"{sq.size:,} square averages ({source}): {share:.1%} subnormal")
    for name, ms in rows:
        print(f"  {name:<30} {ms:7.3f} ms per step")
    print(f"  kept / flushed: {rows[1][1] / rows[2][1]:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
