import time

import numpy as np
import torch

torch.set_num_threads(1)
from a3c.config import Config
from a3c.model import build_model

m = build_model(Config(), (4, 84, 84), 5)


def t(f, n=600):
    for _ in range(50):
        f()
    s = time.process_time()
    for _ in range(n):
        f()
    return 1000 * (time.process_time() - s) / n


with torch.no_grad():
    for r in range(2):
        for b in (1, 2, 4, 8):
            x = torch.from_numpy(np.random.randint(0, 255, (b, 4, 84, 84), dtype=np.uint8))
            print(b, f"{t(lambda x=x: m.act(x)):.3f} ms per call, {t(lambda x=x: m.act(x)) / b:.3f} per obs")
