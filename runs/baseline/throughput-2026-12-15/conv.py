import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
import time

import numpy as np
import torch

torch.set_num_threads(1)
from a3c.config import Config
from a3c.model import build_model

obs = torch.from_numpy(np.random.randint(0, 255, (21, 4, 96, 96), dtype=np.uint8))


def bench(m, x, n=20):
    for _ in range(3):
        l, v = m(x)
        (l.sum() + v.sum()).backward()
    t = time.process_time()
    for _ in range(n):
        l, v = m(x)
        (l.sum() + v.sum()).backward()
    return (time.process_time() - t) / n * 1e3


m = build_model(Config(), (4, 96, 96), 4)
for r in range(2):
    torch.backends.mkldnn.enabled = True
    print(f"default {bench(m, obs):.1f}")
    mc = build_model(Config(), (4, 96, 96), 4).to(memory_format=torch.channels_last)
    print(f"channels_last {bench(mc, obs.contiguous(memory_format=torch.channels_last)):.1f}")
    torch.backends.mkldnn.enabled = False
    print(f"no mkldnn {bench(m, obs):.1f}")
    torch.backends.mkldnn.enabled = True
# per layer
c1 = m.torso[0]
c2 = m.torso[2]
x = obs.float() / 255


def lb(f, n=20):
    for _ in range(3):
        f()
    t = time.process_time()
    for _ in range(n):
        f()
    return (time.process_time() - t) / n * 1e3


h1 = torch.relu(c1(x)).detach().requires_grad_()
print(f"conv1 fwd+bwd {lb(lambda: c1(x).sum().backward()):.1f}")
print(f"conv2 fwd+bwd {lb(lambda: c2(h1).sum().backward()):.1f}")
print("--- input channels_last only, weights contiguous")
for r in range(2):
    print(f"default {bench(m, obs):.1f}", f"input cl {bench(m, obs.contiguous(memory_format=torch.channels_last)):.1f}")
o1 = obs[:1]


def fw(mm, x, n=300):
    with torch.no_grad():
        for _ in range(20):
            mm(x)
        t = time.process_time()
        for _ in range(n):
            mm(x)
    return (time.process_time() - t) / n * 1e3


for r in range(2):
    print(f"acting fwd default {fw(m, o1):.3f}  cl-input {fw(m, o1.contiguous(memory_format=torch.channels_last)):.3f}")
# numeric diff
l1, v1 = m(obs)
l2, v2 = m(obs.contiguous(memory_format=torch.channels_last))
print("max diff", (l1 - l2).abs().max().item(), (v1 - v2).abs().max().item())
