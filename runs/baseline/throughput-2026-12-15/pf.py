import ctypes
import os
import resource
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
if sys.argv[1] == "mt":
    libc = ctypes.CDLL("libc.so.6")
    libc.mallopt(-3, 32 << 20)
    libc.mallopt(-1, 512 << 20)
import torch

torch.set_num_threads(1)
from a3c.config import Config
from a3c.worker import Rollout

w = Rollout(Config(action_repeat=4), rank=1)
for _ in range(5):
    b = w.collect()
    w.gradient(*b[:4])
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
t0 = time.process_time()
n = 40
for _ in range(n):
    b = w.collect()
    w.gradient(*b[:4])
f1 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
t1 = time.process_time()
print(sys.argv[1], "minor faults per rollout+gradient", (f1 - f0) / n, "cpu ms", (t1 - t0) / n * 1e3)
