"""A/B of the LSTM gradient pass, in one process: ActorCritic.unroll (torch's sequence kernel on the cell's
parameters) against stepping the cell row by row from Python (what unroll did before), forward and backward
over one rollout's 21 rows, taking turns so that both see the same machine.
    python runs/baseline/lstm-unroll-2026-12-24/ab.py [--rounds 5] [--reps 40]"""

import argparse
import time

import torch

from a3c.model import ActorCritic, scaled_pixels


def stepped(model, obs, state):
    """unroll as it was before: the layers before the cell on every row at once, then the cell a row at a time"""
    x = scaled_pixels(obs, model.pixel_center)
    inputs = model.dense(model.torso(x))
    h, c = state
    hidden = []
    for t in range(len(obs)):
        h, c = model.memory(inputs[t : t + 1], (h, c))
        hidden.append(h)
    logits, values = model._heads(x, inputs + torch.cat(hidden))
    return logits.square().sum() + values.sum()


def unrolled(model, obs, state):
    logits, values = model.unroll(obs, [len(obs)], state)
    return logits.square().sum() + values.sum()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--reps", type=int, default=40)
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = ActorCritic((4, 96, 96), 5, recurrent="lstm")
    obs = torch.randint(0, 256, (21, 4, 96, 96), dtype=torch.uint8)
    state = model.initial_state(1)
    with torch.no_grad():  # both passes compute the same thing
        assert torch.allclose(stepped(model, obs, state), unrolled(model, obs, state), rtol=1e-5)
    times = {"stepped": [], "unrolled": []}
    for _ in range(args.rounds):
        for name, f in (("stepped", stepped), ("unrolled", unrolled)):
            f(model, obs, state).backward()  # warm
            t = time.perf_counter()
            for _ in range(args.reps):
                model.zero_grad()
                f(model, obs, state).backward()
            times[name].append((time.perf_counter() - t) / args.reps * 1e3)
    for name, ms in times.items():
        print(f"{name:>9}: " + " ".join(f"{m:6.2f}" for m in ms) + f"  ms per gradient pass (min {min(ms):.2f})")
    print(
        "unrolled / stepped, round by round: "
        + " ".join(f"{u / s:.2f}" for u, s in zip(times["unrolled"], times["stepped"]))
    )


if __name__ == "__main__":
    main()
