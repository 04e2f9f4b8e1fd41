"""Subnormal floats: every rank flushes them, so RMSProp's decayed square averages step as 0, not at a hundred
cycles an operation (a3c/bench/denormals.py measures that)."""

import numpy as np
import torch

from a3c import fused
from a3c.bench import denormals
from a3c.train import configure_rank

SUBNORMAL = np.float32(1e-39)  # below float32's smallest normal, 1.18e-38


def rmsprop_once(square_avg: float) -> float:
    param, grad = torch.zeros(8), torch.zeros(8)
    sq = torch.full((8,), square_avg)
    if fused.rmsprop(param, sq, grad, 1e-3, 0.99, 1e-5) is None:  # no compiler: torch's ops, same flags
        sq.mul_(0.99).addcmul_(grad, grad, value=0.01)
    assert torch.equal(param, torch.zeros(8))  # no gradient, no step, either way
    return float(sq[0])


def test_a_rank_flushes_subnormals_and_the_compiled_step_honours_it():
    assert rmsprop_once(float(SUBNORMAL)) == np.float32(SUBNORMAL) * np.float32(0.99)  # IEEE: still subnormal
    try:
        configure_rank()
        assert float(torch.tensor([SUBNORMAL]) * 1.0) == 0.0
        assert rmsprop_once(float(SUBNORMAL)) == 0.0
        assert rmsprop_once(1e-30) == np.float32(1e-30) * np.float32(0.99)  # normal numbers are untouched
    finally:
        torch.set_flush_denormal(False)  # the default, for the tests that follow


def test_the_synthetic_state_has_the_asked_share_of_subnormals():
    sq = denormals.square_averages(100_000, 0.4)
    tiny = np.finfo(np.float32).tiny
    assert abs(np.mean((sq > 0) & (sq < tiny)) - 0.4) < 0.01
    assert set(np.unique(sq[sq >= tiny])) == {1.0}


def test_the_benchmark_prints_the_three_timings_and_their_ratio(capsys):
    assert denormals.main(["--params", "20000", "--steps", "3"]) == 0
    out = capsys.readouterr().out
    assert "20,000 square averages (synthetic, 40% subnormal)" in out and "kept / flushed:" in out
    assert out.count("ms per step") == 3
