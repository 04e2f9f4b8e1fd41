"""Which layer's share of one RMSProp step moves the policy? And how much activation mass feeds each layer?

RMSProp divides each weight's gradient by its own running RMS, so a weight's step is about the lr whatever the
size of its gradient. A layer then moves its outputs by about lr times the L1 mass of its inputs, if the signs
of its gradient line up across its inputs, and for one observation they do: a weight's gradient is the unit's
error times its input, and ReLU inputs are never negative. This measures both halves of that.

Loads a checkpoint's weights, drives ROLLOUTS rollouts with its policy in one worker, and folds each clipped
gradient into an RMSProp square average as rank 0 would (started from the mean square of the first WARMUP
gradients, since a model file holds no optimizer state; those rollouts are left out). For each later rollout
it takes the step of each layer's parameters alone and measures the KL divergence it causes on the rollout's
own states, and the step of the whole network. Run from the repository root:

    python runs/scaling/layer_kl.py runs/baseline/reference-1h/model.pt --rollouts 300 --lr 6e-4 --json OUT
    python runs/scaling/layer_kl.py runs/baseline/reference-1h/model.pt --pixel-center 0.5 ...   # the same policy, centred

--pixel-center C measures the same network reparameterised for pixels shifted by -C (--pixel-center): the first
layer's bias takes up C times the sum of its weights, so every output is the checkpoint's up to rounding and
only the step differs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's a3c, not the one pip installed
from a3c import comm
from a3c.checkpoint import load_model
from a3c.train import configure_rank
from a3c.trust import StepPredictor, mean_kl
from a3c.worker import Rollout

WARMUP = 50


def layer_slices(model: torch.nn.Module) -> dict[str, slice]:
    """Each layer's (weight and bias) span of the flat parameter vector, named by its module path."""
    spans, offset = {}, 0
    for name, p in model.named_parameters():
        layer = name.rsplit(".", 1)[0]
        start = spans[layer].start if layer in spans else offset
        offset += p.numel()
        spans[layer] = slice(start, offset)
    return spans


def input_mass(model, obs: torch.Tensor) -> dict[str, float]:
    """Mean over observations of the L1 norm of each layer's input (for a conv layer: of one receptive field,
    the mass a single output unit sums over)."""
    masses, hooks = {}, []
    for name, module in model.named_modules():
        if isinstance(module, torch.nn.Conv2d):
            k = module.kernel_size[0] * module.kernel_size[1]

            def conv_hook(m, inputs, out, name=name, k=k):
                # mean |x| per input element, times the elements one output unit reads
                masses[name] = float(inputs[0].abs().mean() * m.in_channels * k)

            hooks.append(module.register_forward_hook(conv_hook))
        elif isinstance(module, torch.nn.Linear):

            def linear_hook(m, inputs, out, name=name):
                masses[name] = float(inputs[0].abs().sum(-1).mean())

            hooks.append(module.register_forward_hook(linear_hook))
    with torch.no_grad():
        model(obs)
    for h in hooks:
        h.remove()
    return masses


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--rollouts", type=int, default=300)
    p.add_argument("--lr", type=float, default=6e-4)
    p.add_argument("--pixel-center", type=float, default=0.0, help="the same function with pixels centred by this")
    p.add_argument("--seed", type=int, default=1, help="the worker's seed (its tracks and actions)")
    p.add_argument("--json", help="write the per-rollout KLs here")
    args = p.parse_args(argv)
    configure_rank()
    cfg, model, state = load_model(args.checkpoint)
    cfg.kl_limit = cfg.kl_target = 0.0
    cfg.seed = args.seed
    if args.pixel_center:
        conv = model.torso[0]
        with torch.no_grad():
            conv.bias += (args.pixel_center - cfg.pixel_center) * conv.weight.sum((1, 2, 3))
        cfg.pixel_center = args.pixel_center
    worker = Rollout(cfg, rank=1)
    worker.params_msg.payload[:] = torch.cat([t.detach().reshape(-1) for t in model.parameters()]).numpy()
    worker.params_msg.ints[comm.P_FRAMES] = int(state.get("frames", 0))
    params = torch.from_numpy(worker.params_msg.payload.copy())
    # the worker's model of rank 0's RMSProp step, and a second network to take the steps on
    predictor = StepPredictor(cfg, tuple(state["obs_shape"]), int(state["n_actions"]))
    probe, weights = predictor.model, predictor.weights
    spans = {k: v for k, v in layer_slices(model).items() if k != "critic"}  # the value head moves no policy
    kls = {name: [] for name in ["whole"] + list(spans) + [f"all but {k}" for k in spans]}
    grads, masses, entropies = [], [], []
    for i in range(args.rollouts):
        segments, _, _ = worker.collect()
        obs = torch.from_numpy(np.concatenate([s.obs[:-1] for s in segments]))
        stats = worker.gradient(segments)
        g = torch.from_numpy(worker.grad_msg.payload.copy())
        if i < WARMUP:
            grads.append(g)
            masses.append(input_mass(worker.model, obs))
            if i == WARMUP - 1:
                predictor.square_avg.copy_(torch.stack(grads).square().mean(0))
            continue
        step = predictor.predicted_step(g, args.lr)
        predictor.square_avg.copy_(predictor.trial_avg)
        with torch.no_grad():
            logits = worker.model(obs)[0]
        entropies.append(stats.entropy)
        for name, values in kls.items():
            weights[:] = params.numpy()
            if name == "whole":
                weights[:] += step.numpy()
            elif name.startswith("all but "):
                weights[:] += step.numpy()
                s = spans[name[len("all but ") :]]
                weights[s] -= step[s].numpy()
            else:
                s = spans[name]
                weights[s] += step[s].numpy()
            with torch.no_grad():
                values.append(mean_kl(logits, probe(obs)[0]))
    mass = {k: float(np.mean([m[k] for m in masses])) for k in masses[0]}
    print(f"{args.checkpoint}: {args.rollouts} rollouts (first {WARMUP} warm up the square average), lr {args.lr:g}")
    print(
        f"{'layer':<18} {'params':>9} {'input L1':>9} {'lr x L1':>8} {'KL median':>10} {'p90':>9} {'p99':>9} {'max':>9}"
    )
    for name, values in kls.items():
        a = np.array(values)
        n = spans[name].stop - spans[name].start if name in spans else params.numel()
        m = mass.get(name, float("nan"))
        q50, q90, q99 = np.quantile(a, [0.5, 0.9, 0.99])
        print(f"{name:<18} {n:9d} {m:9.1f} {args.lr * m:8.3f} {q50:10.2e} {q90:9.2e} {q99:9.2e} {a.max():9.2e}")
    print(f"rollout entropy median {np.median(entropies):.3f}; pixels centred by {cfg.pixel_center:g}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"checkpoint": args.checkpoint, "lr": args.lr, "input_l1": mass, "kl": kls}, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
