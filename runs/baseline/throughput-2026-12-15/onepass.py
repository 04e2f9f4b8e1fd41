import time

from envs.bench import actions
from envs.car_racing import FastCarRacing


def run(fused, frames=2000):
    env = FastCarRacing(action_repeat=4)
    env.reset(seed=0)
    env._fused = fused and env._fused
    plan = actions(frames)
    done = 0
    ep = 0
    t = time.process_time()
    while done < frames:
        _, _, te, tr, info = env.step(plan[done])
        done += info["frames"]
        if te or tr:
            ep += 1
            env.reset(seed=ep)
    return done / (time.process_time() - t)


for r in range(4):
    a = run(False)
    b = run(True)
    print(f"flip+smoothscale {a:.0f}  one pass {b:.0f}  ratio {b / a:.3f}", flush=True)
