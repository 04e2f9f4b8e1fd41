import time

import numpy as np
import pygame

from envs.car import CarDrawer
from envs.car_racing import FastCarRacing, _rotation

env = FastCarRacing(action_repeat=1)
rng = np.random.default_rng(0)
bad = 0
n = 0
for ep in range(3):
    env.reset(seed=ep)
    d = CarDrawer(env.car)
    for i in range(300):
        env.step(np.array([rng.uniform(-1, 1), rng.uniform(0, 1), rng.uniform(0, 0.3)]))
        if i % 10:
            continue
        ang = -env.car.hull.angle
        rot = _rotation(ang)
        if rot is None:
            continue
        zoom = 2.7 * 6 * rng.uniform(0.5, 1.5)
        tr = (500 + rng.uniform(-300, 300), 200 + rng.uniform(-100, 100))
        a = pygame.Surface((1000, 800))
        b = pygame.Surface((1000, 800))
        env.car.draw(a, zoom, tr, ang, False)
        d.draw(b, zoom, tr, rot)
        n += 1
        bad += not np.array_equal(pygame.surfarray.pixels2d(a), pygame.surfarray.pixels2d(b))
print("frames", n, "differ", bad)
surf = pygame.Surface((1000, 800))
ang = -env.car.hull.angle
rot = _rotation(ang)
for name, f, args in (("stock Car.draw", env.car.draw, (ang, False)), ("envs/car.py CarDrawer.draw", d.draw, (rot,))):
    for _ in range(3):
        s = time.process_time()
        for _ in range(2000):
            f(surf, 16.2, (500, 200), *args)
        print(f"{name}: {1000 * (time.process_time() - s) / 2000:.3f} ms per car, CPU time")
