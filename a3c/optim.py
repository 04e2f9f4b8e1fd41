"""Rank 0's optimizers over the one flat parameter tensor, and the learning-rate schedule.

Rank 0's network is one flat float32 tensor (the parameter message buffer itself), so an optimizer step is a
few passes over one array. `RMSpropTF` is the default: RMSProp as TensorFlow's, which A3C was tuned with. Its
square average starts at 1, where torch's starts at 0 and makes the first steps about 10 times the lr.
"""

from __future__ import annotations

import torch

from a3c import fused
from a3c.config import LAP_RETURN, Config


def learning_rate(cfg: Config, frames: int, best_return: float = -float("inf")) -> float:
    """The lr at a frame count: constant, or linear from cfg.lr to 0 at total_frames; with --lr-return-start,
    scaled down by how far the best moving average `best_return` has climbed past it."""
    lr = cfg.lr if cfg.lr_schedule == "constant" else cfg.lr * max(0.0, 1.0 - frames / cfg.total_frames)
    if cfg.lr_return_start and best_return > cfg.lr_return_start:
        scale = (LAP_RETURN - best_return) / (LAP_RETURN - cfg.lr_return_start)
        lr *= min(1.0, max(cfg.lr_return_floor, scale))
    return lr


def flat_state(saved: dict) -> dict:
    """An optimizer state_dict over one flat parameter tensor.

    Checkpoints written before the optimizer went flat hold one state per parameter tensor, in the model's
    parameter order, which is also the flat buffer's order: concatenating them gives the same state.
    """
    group = saved["param_groups"][0]
    if len(saved["param_groups"]) != 1 or len(group["params"]) <= 1:
        return saved
    per_tensor = [saved["state"][i] for i in group["params"] if i in saved["state"]]
    state = {}
    if per_tensor:
        state[0] = {
            key: value.clone() if value.dim() == 0 else torch.cat([s[key].reshape(-1) for s in per_tensor])
            for key, value in per_tensor[0].items()
        }
    return {"state": state, "param_groups": [{**group, "params": [0]}]}


class KeepsOptions:
    """load_state_dict takes the saved state (the running averages, the step count) but keeps this optimizer's
    own options: torch's would restore the saved eps and alpha, and an option given with --resume would be
    silently ignored. It also converts a per-tensor state from an older checkpoint."""

    def load_state_dict(self, state_dict: dict) -> None:
        own = [{k: v for k, v in group.items() if k != "params"} for group in self.param_groups]
        super().load_state_dict(flat_state(state_dict))
        for group, options in zip(self.param_groups, own):
            group.update(options)


class RMSpropTF(KeepsOptions, torch.optim.Optimizer):
    """RMSProp without momentum or centring, its square average starting at 1 as TensorFlow's does.

    The step is one compiled pass over memory (a3c/fused.c), or where that cannot run (or with compiled=False)
    torch's operations, bit for bit torch's RMSprop.step, with the square root written into a buffer
    allocated once. The compiled pass differs only in a correctly rounded square root (tests/test_model.py).
    clip > 0 bounds each element's step to clip * lr (--update-clip); `clipped` counts the elements it bounded.
    """

    def __init__(self, params, lr: float, alpha: float = 0.99, eps: float = 1e-5, clip: float = 0.0, compiled=True):
        super().__init__(params, {"lr": lr, "alpha": alpha, "eps": eps, "clip": clip})
        self.compiled = compiled
        self.clipped = 0
        self.scratch: dict[torch.Tensor, torch.Tensor] = {}

    def square_avg(self, p: torch.Tensor) -> torch.Tensor:
        state = self.state[p]
        if not state:
            state["step"] = torch.tensor(0.0)
            state["square_avg"] = torch.ones_like(p)
        return state["square_avg"]

    @torch.no_grad()
    def step(self, closure=None, out: torch.Tensor | None = None) -> bool:
        """One step; with `out` (one parameter tensor only) the new weights are also written there in the same
        compiled pass, where that can run. True if they were: otherwise `out` is untouched."""
        wrote = False
        for group in self.param_groups:
            lr, alpha, eps, clip = group["lr"], group["alpha"], group["eps"], group.get("clip", 0.0)
            for p in group["params"]:
                if p.grad is None:
                    continue
                grad, square_avg = p.grad, self.square_avg(p)
                into = out if clip <= 0 else None  # a bounded step has no compiled pass with out
                clipped = fused.rmsprop(p, square_avg, grad, lr, alpha, eps, clip, out=into) if self.compiled else None
                wrote = into is not None and clipped is not None
                if clipped is None:
                    scratch = self.scratch.get(p)
                    if scratch is None:
                        scratch = self.scratch[p] = torch.empty_like(p)
                    square_avg.mul_(alpha).addcmul_(grad, grad, value=1 - alpha)
                    torch.sqrt(square_avg, out=scratch).add_(eps)
                    if clip > 0:
                        torch.div(grad, scratch, out=scratch)
                        clipped = int((scratch.abs() > clip).sum())
                        p.add_(scratch.clamp_(-clip, clip), alpha=-lr)
                    else:
                        p.addcdiv_(grad, scratch, value=-lr)
                        clipped = 0
                self.clipped += clipped
                self.state[p]["step"] += 1
        return wrote


class Adam(KeepsOptions, torch.optim.Adam):
    """torch's Adam, with the options kept on resume."""

    clipped = 0  # --update-clip bounds RMSProp's steps only


def make_optimizer(cfg: Config, params) -> torch.optim.Optimizer:
    if cfg.lr == 0:  # a silent lr of 0 would train nothing and look healthy
        raise ValueError("lr 0 means 'choose it from the worker count': resolve it with a3c.auto.auto_settings first")
    if cfg.optimizer == "adam":
        return Adam(params, lr=cfg.lr, eps=cfg.optim_eps)
    return RMSpropTF(params, lr=cfg.lr, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps, clip=cfg.update_clip)


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr
