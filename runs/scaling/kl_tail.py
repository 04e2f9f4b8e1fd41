"""How heavy-tailed is one update's policy change under each optimizer setting, on a trained run's own state?

Loads a checkpoint (weights and rank 0's RMSProp square averages), drives ROLLOUTS rollouts with its policy in
one worker, and for each rollout's clipped gradient computes the KL divergence, on that rollout's states,
between the policy now and after the step each setting would take from this state. The weights stay the
checkpoint's throughout; each setting's optimizer state folds in the gradients one after another, as rank 0's
would. The lr scales the whole distribution, so what matters is its shape: the ratio of the tail to the
median. Run from the repository root:

    python runs/scaling/kl_tail.py RUN/checkpoints/last.pt --rollouts 200 --lr 2e-4
    python runs/scaling/kl_tail.py RUN/checkpoints/last.pt --split     # whose part of the gradient moves the policy

--split takes the default setting's step with three gradients of each rollout: the whole clipped gradient,
and its policy-and-entropy and value parts (the unclipped gradient of each term, times the whole one's clip
factor), so that which term moves the policy shows. It also measures the whole step's KL on other states
than the rollout's own: those of the first rollouts (the warm-up ones, left out of the figures), the policy's
typical states, where a step that flips the policy shows whatever states its gradient came from.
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
from a3c.model import shadow_model
from a3c.train import configure_rank
from a3c.trust import mean_kl
from a3c.worker import Rollout


def rmsprop(eps):
    def make(v0):
        state = {"v": v0.clone()}

        def step(g, lr, alpha=0.99):
            state["v"].mul_(alpha).addcmul_(g, g, value=1 - alpha)
            return -lr * g / (state["v"].sqrt() + eps)

        return step

    return make


def adam(eps=1e-5, beta1=0.9, beta2=0.999):
    def make(v0):
        # rank 0's square average stands in for Adam's second moment; the first starts at 0 and warms up over
        # the first rollouts (the first 30 are left out of the figures)
        state = {"m": torch.zeros_like(v0), "v": v0.clone()}

        def step(g, lr):
            state["m"].mul_(beta1).add_(g, alpha=1 - beta1)
            state["v"].mul_(beta2).addcmul_(g, g, value=1 - beta2)
            return -lr * state["m"] / (state["v"].sqrt() + eps)

        return step

    return make


SETTINGS = {
    "rmsprop eps 1e-5 (default)": rmsprop(1e-5),
    "rmsprop eps 1e-3": rmsprop(1e-3),
    "rmsprop eps 1e-2": rmsprop(1e-2),
    "rmsprop eps 1e-1": rmsprop(1e-1),
    "adam eps 1e-5": adam(),
}
WARMUP = 30


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ranks = [np.argsort(np.argsort(x)) for x in (a, b)]
    return float(np.corrcoef(*ranks)[0, 1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--rollouts", type=int, default=200)
    p.add_argument("--lr", type=float, default=2e-4, help="the lr of every setting (the shapes do not depend on it)")
    p.add_argument("--json", help="write the per-rollout KLs here")
    p.add_argument("--split", action="store_true", help="the policy and value parts of each gradient, apart")
    args = p.parse_args(argv)
    configure_rank()
    cfg, model, state = load_model(args.checkpoint)
    cfg.kl_limit = cfg.kl_target = 0.0
    worker = Rollout(cfg, rank=1)
    worker.params_msg.payload[:] = torch.cat([t.reshape(-1) for t in model.state_dict().values()]).numpy()
    worker.params_msg.ints[comm.P_FRAMES] = int(state["frames"])
    params = torch.from_numpy(worker.params_msg.payload.copy())
    v0 = state["optimizer"]["state"][0]["square_avg"].float()
    probe, weights = shadow_model(cfg, tuple(state["obs_shape"]), int(state["n_actions"]))
    steps = {name: make(v0) for name, make in SETTINGS.items()}
    kls = {name: [] for name in SETTINGS}
    if args.split:
        kls = {"whole gradient": [], "policy + entropy part": [], "value part": [], "whole, on other states": []}
        reference = []  # the warm-up rollouts' states
        v = v0.clone()
        clip, value_coef = cfg.max_grad_norm, cfg.value_coef
        worker.cfg.max_grad_norm = 1e12  # the raw gradients; the clip is applied below
    rollouts = []  # --split: each rollout's statistics
    for _ in range(args.rollouts):
        segments, _, _ = worker.collect()
        obs = torch.from_numpy(np.concatenate([s.obs[:-1] for s in segments]))
        with torch.no_grad():
            logits = worker.model(obs)[0]
        if args.split:
            worker.cfg.value_coef = value_coef
            stats = worker.gradient(segments)
            whole = torch.from_numpy(worker.grad_msg.payload.copy())
            rewards = np.concatenate([s.rewards for s in segments])
            rollouts.append({
                "advantage_rms": stats.advantage_rms, "entropy": stats.entropy, "grad_norm": stats.grad_norm,
                "terminated": any(s.terminated for s in segments), "min_reward": float(rewards.min()),
                "steps": len(rewards),
            })  # fmt: skip
            worker.cfg.value_coef = 0.0
            worker.gradient(segments)
            policy = torch.from_numpy(worker.grad_msg.payload.copy())
            factor = min(1.0, clip / float(whole.norm()))
            parts = {"whole gradient": whole, "policy + entropy part": policy, "value part": whole - policy}
            # rank 0's RMSProp folds in the whole (clipped) gradient; each part is stepped with that denominator
            v.mul_(cfg.rmsprop_alpha).addcmul_(whole * factor, whole * factor, value=1 - cfg.rmsprop_alpha)
            denominator = v.sqrt() + cfg.optim_eps
            for name, g in parts.items():
                weights[:] = (params - args.lr * g * factor / denominator).numpy()
                with torch.no_grad():
                    kls[name].append(mean_kl(logits, probe(obs)[0]))
            if len(rollouts) <= WARMUP:
                reference.append(obs)
                kls["whole, on other states"].append(float("nan"))
                continue
            weights[:] = (params - args.lr * whole * factor / denominator).numpy()
            others = torch.cat(reference)
            with torch.no_grad():
                kls["whole, on other states"].append(mean_kl(worker.model(others)[0], probe(others)[0]))
            continue
        worker.gradient(segments)
        grad = torch.from_numpy(worker.grad_msg.payload.copy())
        for name, step_of in steps.items():
            weights[:] = (params + step_of(grad, args.lr)).numpy()
            with torch.no_grad():
                kls[name].append(mean_kl(logits, probe(obs)[0]))
    print(f"{args.checkpoint}: {args.rollouts} rollouts (first {WARMUP} left out), lr {args.lr:g}")
    print(f"{'setting':<28} {'median':>9} {'p90':>9} {'p99':>9} {'max':>9} {'p99/med':>8} {'max/med':>8}")
    for name, values in kls.items():
        v = np.array(values[WARMUP:])
        med = np.median(v)
        q90, q99 = np.quantile(v, [0.9, 0.99])
        print(f"{name:<28} {med:9.2e} {q90:9.2e} {q99:9.2e} {v.max():9.2e} {q99 / med:8.1f} {v.max() / med:8.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"checkpoint": args.checkpoint, "lr": args.lr, "kl": kls, "rollouts": rollouts}, f)
    if rollouts:
        top = np.argsort(kls["whole gradient"][WARMUP:])[::-1][:10] + WARMUP
        print("the 10 rollouts whose whole step moved the policy most:")
        print(
            f"{'KL whole':>9} {'policy':>9} {'value':>9} {'others':>9} {'adv rms':>8} {'entropy':>8} {'norm':>7} {'min r':>6} end"
        )
        for i in top:
            r = rollouts[i]
            print(
                f"{kls['whole gradient'][i]:9.2e} {kls['policy + entropy part'][i]:9.2e} {kls['value part'][i]:9.2e} "
                f"{kls['whole, on other states'][i]:9.2e} "
                f"{r['advantage_rms']:8.2f} {r['entropy']:8.3f} {r['grad_norm']:7.1f} {r['min_reward']:6.2f} "
                f"{'terminated' if r['terminated'] else ''}"
            )
        adv = np.array([r["advantage_rms"] for r in rollouts[WARMUP:]])
        whole = np.array(kls["whole gradient"][WARMUP:])
        print(f"median advantage RMS: all {np.median(adv):.2f}, the top 10 {np.median(adv[top - WARMUP]):.2f}; "
              f"Spearman rank correlation of KL with it {spearman(whole, adv):.2f}")  # fmt: skip
        others = np.array(kls["whole, on other states"][WARMUP:])
        entropy = np.array([r["entropy"] for r in rollouts[WARMUP:]])
        print(f"Spearman rank correlation of the KL on its own states with that on the others {spearman(whole, others):.2f}, "
              f"with the rollout's entropy {spearman(whole, entropy):.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
