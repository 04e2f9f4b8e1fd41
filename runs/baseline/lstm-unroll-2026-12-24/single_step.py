"""One step on one row: nn.LSTMCell against nn.LSTM (a sequence of length 1), no gradient, one thread.
python runs/baseline/lstm-unroll-2026-12-24/single_step.py"""

import time

import torch
from torch import nn

torch.set_num_threads(1)
cell = nn.LSTMCell(256, 256)
lstm = nn.LSTM(256, 256)
x = torch.randn(1, 256)
h = torch.zeros(1, 256)
c = torch.zeros(1, 256)
with torch.no_grad():
    for name, f in (("cell", lambda: cell(x, (h, c))), ("lstm", lambda: lstm(x[None], (h[None], c[None])))):
        for _ in range(100):
            f()
        t = time.perf_counter()
        for _ in range(3000):
            f()
        print(name, (time.perf_counter() - t) / 3000 * 1e6, "us")
