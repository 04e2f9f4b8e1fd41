import sys
import time

import numpy as np

import envs
from a3c.expert import Expert
from envs.car_racing import FastCarRacing

first, n, mode = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
import os

from a3c.expert import Settings

# usage: expert_harness.py FIRST_SEED N continuous|discrete [Setting=value ...]; REP=k sets the discrete repeat
ex = Expert(Settings(**{k: type(getattr(Settings(), k))(v) for k, v in (a.split("=") for a in sys.argv[4:])}))
res = []
t = time.time()
for seed in range(first, first + n):
    env = FastCarRacing()
    blank = np.zeros((96, 96, 3), np.uint8)
    env._render = lambda m, blank=blank: blank
    env.reset(seed=seed)
    ex.reset(env)
    total, f = 0.0, 0
    acts = envs.ACTION_SETS["default"]
    while True:
        if mode == "discrete":
            a = np.asarray(acts[ex.discrete(acts)], dtype=np.float64)
            for _ in range(int(os.environ.get("REP", "4"))):
                _, r, te, tr, _ = env.step(a)
                total += r
                f += 1
                if te or tr or f >= 1000:
                    break
        else:
            _, r, te, tr, _ = env.step(ex.command())
            total += r
            f += 1
        if te or tr or f >= 1000:
            break
    res.append((seed, total, f, env.unwrapped.tile_visited_count, len(env.unwrapped.track)))
r = np.array([x[1] for x in res])
print(f"{mode} seeds {first}+{n}: mean {r.mean():.1f} std {r.std():.1f} min {r.min():.1f} ({time.time() - t:.0f}s)")
for x in res:
    if x[1] < 880:
        print("  ", np.round(x, 1).tolist())
