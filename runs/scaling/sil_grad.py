"""How large the self-imitation term's gradient is beside A3C's, layer by layer, in one worker driving a fixed
network (no update is applied, so the memory fills with that network's own episodes).

.venv/bin/python runs/scaling/sil_grad.py CHECKPOINT [ROLLOUTS] [SIL_COEF]

Each gradient the worker computes (the sum of both terms, then clipped to --max-grad-norm) is split into its
two parts: the self-imitation term's own gradient is taken with torch.autograd.grad, and A3C's is the rest of
the unclipped sum. Prints the medians over the rollouts once the memory has something to draw.
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's a3c, not the one pip installed
from a3c.checkpoint import load_model
from a3c.worker import Rollout


def main() -> None:
    path = sys.argv[1]
    rollouts = int(sys.argv[2]) if len(sys.argv) > 2 else 150
    coef = float(sys.argv[3]) if len(sys.argv) > 3 else 1.0
    torch.set_num_threads(1)
    saved, model, _ = load_model(path)
    cfg = dataclasses.replace(saved, sil_coef=coef, env_id="FastCarRacing-v0", run_dir="/nonexistent", lr=1e-3)
    worker = Rollout(cfg, rank=1)
    worker.model.load_state_dict(model.state_dict())
    names = [n for n, _ in worker.model.named_parameters()]
    params = list(worker.model.parameters())
    taken = {}
    step = worker.sil.step

    def step_and_keep_its_gradient(model, segments, after):
        term, share = step(model, segments, after)
        taken.pop("grad", None)
        if term is not None:
            grads = torch.autograd.grad(term, params, retain_graph=True, allow_unused=True)
            taken["grad"] = [torch.zeros_like(p) if g is None else g for g, p in zip(grads, params)]
        return term, share

    worker.sil.step = step_and_keep_its_gradient
    rows = []
    for _ in range(rollouts):
        segments, _, _ = worker.collect()
        stats = worker.gradient(segments)
        if "grad" not in taken:
            continue
        total = torch.from_numpy(worker.grad_msg.payload.copy())
        total *= max(1.0, stats.grad_norm / cfg.max_grad_norm)  # undo the clip
        sil = torch.cat([g.flatten() for g in taken["grad"]]) * coef
        a3c = total - sil
        layers, offset = [], 0
        for p in params:
            n = p.numel()
            layers.append((float(a3c[offset : offset + n].norm()), float(sil[offset : offset + n].norm())))
            offset += n
        rows.append(
            (float(a3c.norm()), float(sil.norm()), float(a3c @ sil / (a3c.norm() * sil.norm() + 1e-12)), layers)
        )
    a3c_norm = np.array([r[0] for r in rows])
    sil_norm = np.array([r[1] for r in rows])
    cosine = np.array([r[2] for r in rows])
    print(f"{path}, --sil-coef {coef}: {len(rows)} gradients of {rollouts} rollouts")
    print(
        f"whole gradient: median |A3C| {np.median(a3c_norm):.1f}, |self-imitation| {np.median(sil_norm):.1f}, "
        f"ratio {np.median(sil_norm / a3c_norm):.3f} (quartiles {np.percentile(sil_norm / a3c_norm, 25):.3f}, "
        f"{np.percentile(sil_norm / a3c_norm, 75):.3f}), cosine {np.median(cosine):.3f}"
    )
    print(f"{'parameter':18s} {'|A3C|':>9s} {'|self-im.|':>10s} {'ratio':>7s}")
    per_layer = np.array([r[3] for r in rows])  # (gradients, layers, 2)
    for i, name in enumerate(names):
        a, s = per_layer[:, i, 0], per_layer[:, i, 1]
        print(f"{name:18s} {np.median(a):9.3f} {np.median(s):10.3f} {np.median(s / (a + 1e-12)):7.3f}")


if __name__ == "__main__":
    main()
