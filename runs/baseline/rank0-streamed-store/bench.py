"""Rank 0's fused RMSprop step writing the reply's weights with ordinary stores (a3c/fused.c's loop) against
SSE streaming stores for that one output, which skip reading its cache lines before writing them (tried in
commit 5f21e26 and dropped: no gain in real training, measure.txt beside this). Both variants are compiled here with fused.py's flags and timed alternately in this process; then their
outputs are compared bit for bit.

    .venv/bin/python runs/baseline/rank0-streamed-store/bench.py > runs/baseline/rank0-streamed-store/bench.txt
"""

import ctypes
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from a3c.fused import FLAGS

N = 833_077  # the default network's parameters
here = Path(__file__).parent
with tempfile.TemporaryDirectory() as tmp:
    so = Path(tmp) / "step_variants.so"
    subprocess.run(["cc", "-shared", "-fPIC", *FLAGS, "-o", str(so), str(here / "step_variants.c")], check=True)
    lib = ctypes.CDLL(str(so))
    rng = np.random.default_rng(0)

    def ptr(a):
        return a.ctypes.data_as(ctypes.c_void_p)

    def call(name, param, sq, grad, out, lr):
        f = getattr(lib, name)
        f.restype = None
        f(ptr(param), ptr(sq), ptr(grad), ptr(out), ctypes.c_ssize_t(N), ctypes.c_float(0.99), ctypes.c_float(0.01),
          ctypes.c_float(1e-5), ctypes.c_float(-lr))  # fmt: skip

    times: dict[str, list[float]] = {"plain": [], "streamed": []}
    for _ in range(5):
        for name, ms in times.items():
            param = rng.standard_normal(N).astype(np.float32)
            sq = np.abs(rng.standard_normal(N)).astype(np.float32)
            grad = rng.standard_normal(N).astype(np.float32) * 1e-3
            out = np.zeros(N + 4, np.float32)[4:]  # the reply's payload sits after its 4-float header
            for _ in range(20):
                call(name, param, sq, grad, out, 1e-9)
            start = time.process_time()
            for _ in range(300):
                call(name, param, sq, grad, out, 1e-9)
            ms.append(1000 * (time.process_time() - start) / 300)
    for name, ms in times.items():
        print(f"{name:9s} ms per step: " + " ".join(f"{t:.3f}" for t in ms) + f"  (median {np.median(ms):.3f})")
    print(f"streamed / plain, medians: {np.median(times['streamed']) / np.median(times['plain']):.2f}")
    base = [rng.standard_normal(N).astype(np.float32) for _ in range(3)]
    results = []
    for name in times:
        param, sq, grad, out = base[0].copy(), np.abs(base[1]), base[2] * 1e-3, np.zeros(N, np.float32)
        call(name, param, sq, grad, out, 1e-3)
        results.append((param, sq, out))
    print("weights, square averages and reply bit-identical:", all(map(np.array_equal, *results)))
