"""The two rewritten parts against what they replaced, alternating call by call in one process on one drive.

    python runs/baseline/throughput-2026-12-23b/parts_ab.py OLD_WORKTREE [--frames 3000]

The car's wheel step: stock's `Car.step` and envs/car_physics.py's, taking turns frame by frame on one
FastCarRacing driving envs.bench's scripted actions (they give the same bits, so the drive is one drive). The
car's vertices: OLD_WORKTREE's envs/car.py `CarDrawer.polygons` and this checkout's, on the same car at each
drawn frame; they must return the same polygons, or this stops.
"""

import argparse
import importlib.util
import time
from pathlib import Path

from gymnasium.envs.box2d import car_dynamics

from envs import bench
from envs.car_physics import Car
from envs.car_racing import FastCarRacing, _rotation

p = argparse.ArgumentParser()
p.add_argument("old", type=Path)
p.add_argument("--frames", type=int, default=3000)
args = p.parse_args()
spec = importlib.util.spec_from_file_location("old_car", args.old / "envs" / "car.py")
old_car = importlib.util.module_from_spec(spec)
spec.loader.exec_module(old_car)
from envs import car as new_car

env = FastCarRacing(action_repeat=1)
env.reset(seed=0)
plan = bench.actions(args.frames)
steps = {"stock": [0.0, 0], "new": [0.0, 0]}
draws = {"old": [0.0, 0], "new": [0.0, 0]}
drawers = {}
for t in range(args.frames):
    car = env.car
    name = "stock" if t % 2 else "new"
    impl = car_dynamics.Car.step if name == "stock" else Car.step
    env.car.step = lambda dt, impl=impl, car=car, name=name: timed(impl, car, dt, name)

    def timed(impl, car, dt, name):
        start = time.perf_counter()
        impl(car, dt)
        steps[name][0] += time.perf_counter() - start
        steps[name][1] += 1

    _, _, terminated, truncated, _ = env.step(plan[t])
    del env.car.step
    rotation = _rotation(-car.hull.angle)
    if t % 4 == 3 and rotation is not None:
        if drawers.get("car") is not car:
            drawers = {"car": car, "old": old_car.CarDrawer(car), "new": new_car.CarDrawer(car)}
        got = {}
        for name in ("old", "new") if t % 8 == 3 else ("new", "old"):
            start = time.perf_counter()
            got[name] = drawers[name].polygons(2.7, (300.0, 100.0), rotation)
            draws[name][0] += time.perf_counter() - start
            draws[name][1] += 1
        assert got["old"] == got["new"], f"the polygons differ at frame {t}"
    if terminated or truncated:
        env.reset(seed=t)
for label, d in (("the car's wheel step", steps), ("the car's vertices (polygons)", draws)):
    a, b = list(d)
    ta, tb = (d[k][0] / d[k][1] * 1e6 for k in (a, b))
    print(f"{label}: {a} {ta:.1f} us, new {tb:.1f} us a call, new / {a} {tb / ta:.3f} ({d[b][1]} calls each)")
