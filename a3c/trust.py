"""--kl-limit: a bound on how far one update may move the policy, enforced by the worker before it sends.

A reward collapse is a few updates that change a near-deterministic policy in every state at once
(runs/EXPERIMENTS.md). Every gradient is clipped to the same norm late in a run, so each update is a full-size
RMSProp step whatever it holds; a smaller lr only slowed the collapse down. TRPO and PPO bound the policy's
change instead. A3C takes one step per rollout, so PPO's ratio clip, which acts from the second epoch on,
would do nothing here; what the worker can do is predict the step rank 0 will take with its gradient, measure
the KL divergence that step causes on the rollout's own states, and scale the gradient down until it is
within the limit (a backtracking line search on the KL, as TRPO's).

The prediction needs rank 0's RMSProp square average, which the worker does not have. It keeps its own,
folded from its own (scaled) gradients the way rank 0 folds every gradient: the same statistics, seen W - 1
times less often. It starts at 1, as rank 0's does, so after a resume it underpredicts the step until it has
warmed up (a few hundred rollouts).
"""

from __future__ import annotations

import numpy as np
import torch

from a3c.model import policy_distribution, shadow_model, torso_size

# Backtracking: each retry scales the gradient by the square root of limit/KL (the KL of a small step grows
# with its square), never by more than a factor 10 at once nor less than a halving, for at most this many tries.
MAX_TRIES = 6


def mean_kl(old_logits: torch.Tensor, new_logits: torch.Tensor, policy: str = "categorical") -> float:
    """mean over states of KL(old || new): what the policy acting now would lose by acting as the new one."""
    old, new = policy_distribution(old_logits, policy), policy_distribution(new_logits, policy)
    # never below 0: in float32, two policies a tiny step apart can give -1e-9 (seen at the lr's floor)
    return max(float(torch.distributions.kl_divergence(old, new).mean()), 0.0)


def rmsprop_step(square_avg, grad, lr, alpha, eps, clip, avg_out, step_out) -> torch.Tensor:
    """optim.RMSpropTF's step with `grad` from `square_avg`, without touching either: the square average after
    it goes into avg_out, the step (what is added to the weights) into step_out, which is returned."""
    torch.mul(square_avg, alpha, out=avg_out).addcmul_(grad, grad, value=1 - alpha)
    torch.sqrt(avg_out, out=step_out).add_(eps)
    torch.div(grad, step_out, out=step_out)
    if clip > 0:
        step_out.clamp_(-clip, clip)
    return step_out.mul_(-lr)


class StepPredictor:
    """The worker's model of rank 0's RMSProp step (optim.RMSpropTF), and the line search on its KL."""

    def __init__(self, cfg, obs_shape: tuple[int, ...], n_actions: int):
        self.cfg = cfg
        self.model, self.weights = shadow_model(cfg, obs_shape, n_actions)
        n = len(self.weights)
        self.flat = torch.from_numpy(self.weights)
        self.square_avg = torch.ones(n)
        self.trial_avg, self.step = torch.empty(n), torch.empty(n)
        self.conv = torso_size(self.model)  # --conv-lr-scale's span

    def predicted_step(self, grad: torch.Tensor, lr: float) -> torch.Tensor:
        """The step rank 0 takes with `grad` from the worker's square average (into self.step; self.trial_avg
        holds the square average after it)."""
        cfg = self.cfg
        step = rmsprop_step(
            self.square_avg, grad, lr, cfg.rmsprop_alpha, cfg.optim_eps, cfg.update_clip, self.trial_avg, self.step
        )
        if cfg.conv_lr_scale != 1:
            step[: self.conv].mul_(cfg.conv_lr_scale)
        return step

    def kl_after(self, params: torch.Tensor, grad: torch.Tensor, lr: float, obs, logits: torch.Tensor) -> float:
        """The mean KL on `obs` between the policy at `params` (whose logits there are `logits`) and the
        policy after rank 0's step with `grad`."""
        torch.add(params, self.predicted_step(grad, lr), out=self.flat)
        with torch.no_grad():
            return mean_kl(logits, self.model(obs)[0], self.cfg.policy)

    def bound(self, params: torch.Tensor, grad: torch.Tensor, lr: float, obs, logits: torch.Tensor):
        """Scale `grad` in place so that the predicted step's KL is within cfg.kl_limit (if set), and fold the scaled
        gradient into the square average. Returns (the full gradient's predicted KL, the scale applied)."""
        if not bool(torch.isfinite(grad).all()):
            return float("nan"), 1.0  # rank 0 rejects a non-finite gradient: it must not reach the average either
        limit, logits = self.cfg.kl_limit, logits.detach()
        first = kl = self.kl_after(params, grad, lr, obs, logits)
        scale, tries = 1.0, 1
        while limit and kl > limit and tries < MAX_TRIES:  # limit 0: predict only (for --kl-target)
            factor = float(np.clip(np.sqrt(limit / kl), 0.1, 0.5))
            grad.mul_(factor)
            scale *= factor
            kl = self.kl_after(params, grad, lr, obs, logits)
            tries += 1
        self.square_avg.copy_(self.trial_avg)  # the average rank 0 will hold after this (scaled) gradient
        return first, scale


class KLScale:
    """--kl-target: rank 0's factor on the lr, adapted so that the workers' predicted KL of a full step stays
    near the target (in geometric mean).

    A per-update bound scales each gradient by its own KL, which weights the rollouts unequally: those whose
    gradient would move the policy most count least. This scales every gradient alike, by a factor that
    follows how sensitive the policy has become: about 1 while the policy is still spread out and the full
    step moves it little, falling as it turns near-deterministic. It never raises the lr above the schedule's.
    """

    RATE = 0.01  # per gradient, in log units per nat-ratio: a KL 10x the target shrinks the lr 3x in 100 updates
    FLOOR = 1e-3

    def __init__(self, target: float, start: float = 0.0):
        self.target, self.start, self.log_scale = target, start, 0.0

    @property
    def scale(self) -> float:
        return float(np.exp(self.log_scale))

    def update(self, kl: float, best_return: float = float("inf")) -> None:
        """Fold in one gradient's predicted KL (made at the lr it was sent with, so at the current scale);
        nothing while the best moving average `best_return` is below --kl-target-start."""
        if not self.target or not np.isfinite(kl) or kl <= 0 or (self.start and best_return < self.start):
            return
        # the KL of a small step grows with the square of its size: half the log ratio moves the step to the target
        step = self.log_scale + self.RATE * 0.5 * (np.log(self.target) - np.log(kl))
        self.log_scale = float(np.clip(step, np.log(self.FLOOR), 0.0))

    def state(self) -> dict:
        return {"kl_log_scale": self.log_scale}

    def restore(self, state: dict) -> None:
        self.log_scale = float(state.get("kl_log_scale", 0.0))
