"""Rank 0's optimizer step compiled (a3c/fused.c), with torch's operations as the fallback.

The step is about two thirds of rank 0's time per gradient with torch's operations (runs/baseline/
bench_master_2core.txt); one pass over memory instead of five is what moves the worker count at which rank 0
saturates. `A3C_NATIVE_STEP=0` turns it off, and so does a machine without a C compiler (with a warning).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch

from a3c import native as native_build

SOURCE = Path(__file__).with_name("fused.c")
# No FMA contraction and no fast-math: each operation rounds where torch's does. -fno-math-errno only lets
# sqrtf vectorise (no errno for negative inputs, which a square average never is).
FLAGS = ["-O3", "-fno-fast-math", "-ffp-contract=off", "-fno-math-errno"]


def _declare(lib) -> None:
    p, f = ctypes.c_void_p, ctypes.c_float
    lib.rmsprop.argtypes = [p, p, p, ctypes.c_ssize_t, f, f, f, f, f]
    lib.rmsprop.restype = ctypes.c_ssize_t
    lib.rmsprop_into.argtypes = [p, p, p, p, ctypes.c_ssize_t, f, f, f, f]
    lib.rmsprop_into.restype = None


_LIBRARY = native_build.Library(
    SOURCE, FLAGS, "STEP", "rank 0 steps with torch's operations, slower", _declare, old_switch="A3C_NATIVE"
)


def native():
    """The compiled library, or None when it is disabled or cannot be built."""
    return _LIBRARY.get()


def _flat32(t: torch.Tensor) -> bool:
    return t.dtype == torch.float32 and t.is_contiguous() and t.device.type == "cpu"


def rmsprop(
    param: torch.Tensor,
    square_avg: torch.Tensor,
    grad: torch.Tensor,
    lr: float,
    alpha: float,
    eps: float,
    clip: float = 0.0,
    out: torch.Tensor | None = None,
) -> int | None:
    """One RMSprop step (no momentum, not centred) in place, each element's step bounded by clip * lr when
    clip > 0; the number of elements bounded, or None, with nothing done, where it cannot run. With `out`
    (unbounded steps only) the new weights are also written there, in the same pass."""
    lib = native()
    tensors = (param, square_avg, grad) if out is None else (param, square_avg, grad, out)
    if lib is None or not all(_flat32(t) for t in tensors) or (out is not None and clip > 0):
        return None
    if len({t.numel() for t in tensors}) != 1:
        raise ValueError(f"rmsprop: sizes differ: {[t.numel() for t in tensors]}")
    if out is not None:
        ptrs = param.data_ptr(), square_avg.data_ptr(), grad.data_ptr(), out.data_ptr()
        lib.rmsprop_into(*ptrs, param.numel(), alpha, 1 - alpha, eps, -lr)
        return 0
    ptrs = param.data_ptr(), square_avg.data_ptr(), grad.data_ptr()
    return lib.rmsprop(*ptrs, param.numel(), alpha, 1 - alpha, eps, -lr, clip)
