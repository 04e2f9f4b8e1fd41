import time

import numpy as np
import torch

torch.set_num_threads(1)
from a3c.config import Config
from a3c.model import build_model, policy_distribution

m = build_model(Config(), (4, 84, 84), 5)
obs = np.random.randint(0, 255, (4, 84, 84), dtype=np.uint8)


def a():
    with torch.no_grad():
        l, _ = m(torch.from_numpy(obs[None]))
        return policy_distribution(l).sample()[0].numpy()


def b():
    with torch.no_grad():
        l, _ = m(torch.from_numpy(obs[None]))
        return l


def c():
    with torch.no_grad():
        l, _ = m(torch.from_numpy(obs[None]))
        return torch.multinomial(torch.softmax(l, -1), 1)[0, 0].numpy()


gen = np.random.default_rng(0)


def d():
    with torch.no_grad():
        l, _ = m(torch.from_numpy(obs[None]))
    p = torch.softmax(l[0], -1).numpy().astype(np.float64)
    return np.searchsorted(np.cumsum(p), gen.random() * p.sum())


def e():
    with torch.inference_mode():
        l, _ = m(torch.from_numpy(obs[None]))
        return l


for rep in range(3):
    for f in (a, b, c, d, e):
        for _ in range(50):
            f()
        t = time.perf_counter()
        for _ in range(1000):
            f()
        print(f.__name__, (time.perf_counter() - t), "ms/step")
