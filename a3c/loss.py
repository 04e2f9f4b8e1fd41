"""The worker's loss: n-step returns, the A3C loss, and the helpers that set its terms' weights."""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from a3c.model import policy_distribution, shadow_model


def nstep_returns(rewards: np.ndarray, bootstrap: float, gamma: float) -> np.ndarray:
    """R_t = r_t + gamma * R_{t+1}, with R_T = bootstrap.

    The caller picks the bootstrap: 0 when the episode terminated, V(s_T) otherwise, which includes the
    time-limit truncation (the state still had a future; only our clock ran out).
    """
    returns = np.empty(len(rewards), dtype=np.float32)
    running = bootstrap
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns


def lambda_returns(rewards: np.ndarray, values: np.ndarray, bootstrap: float, gamma: float, lam: float) -> np.ndarray:
    """GAE(lambda)'s value targets (Schulman et al. 2016): A_t + V(s_t), where A_t = delta_t + gamma * lam *
    A_{t+1} and delta_t = r_t + gamma * V(s_{t+1}) - V(s_t), with V(s_T) = bootstrap. So R_t - V(s_t), the
    advantage the loss uses, is GAE's; lam = 1 gives nstep_returns' targets, lam = 0 the one-step TD ones."""
    returns = np.empty(len(rewards), dtype=np.float32)
    advantage, after = 0.0, bootstrap
    for t in range(len(rewards) - 1, -1, -1):
        advantage = rewards[t] + gamma * after - values[t] + gamma * lam * advantage
        returns[t] = advantage + values[t]
        after = values[t]
    return returns


def a3c_loss(
    logits,
    values,
    actions,
    returns,
    value_coef: float,
    entropy_coef: float,
    scale: float = 1.0,
    policy="categorical",
    huber: float = 0.0,
    advantage_clip: float = 0.0,
    weights=None,
):
    """Policy loss + value_coef * value loss - entropy_coef * entropy, each averaged over the rollout.

    The advantage R_t - V(s_t) is a constant in the policy term: the critic learns only from its own loss.
    `scale` divides the advantage and the value error (so the value loss by scale**2) before they enter the
    loss; the policy and value losses returned are the unscaled ones, in the units of the returns. `logits` is
    the policy head's output, read by model.policy_distribution. With `huber` > 0 the value term is, per step,
    e**2 for a scaled error |e| <= huber and 2 * huber * |e| - huber**2 beyond: the same curve and slope up to
    the threshold, a slope of 2 * huber after it. With `advantage_clip` > 0 the scaled advantage in the policy
    term is clipped to [-advantage_clip, advantage_clip]. `weights` (per step, no gradient through them)
    multiply each step's policy term: --gradient-at latest's truncated importance ratios.
    """
    dist = policy_distribution(logits, policy)
    errors = returns - values
    advantages = errors.detach()
    log_prob = dist.log_prob(actions)
    if weights is not None:
        advantages = advantages * weights
    policy_loss = -(log_prob * advantages).mean()
    if advantage_clip:
        policy_term = -(log_prob * (advantages / scale).clamp(-advantage_clip, advantage_clip)).mean()
    else:
        policy_term = policy_loss / scale
    value_loss = errors.pow(2).mean()
    if huber:
        value_term = 2.0 * F.huber_loss(errors / scale, torch.zeros_like(errors), delta=huber)
    else:
        value_term = value_loss / scale**2
    entropy = dist.entropy().mean()
    loss = policy_term + value_coef * value_term - entropy_coef * entropy
    return loss, policy_loss.detach(), value_loss.detach(), entropy.detach()


class AdvantageScale:
    """A running RMS of the advantages, which --advantage-norm running divides the loss terms by.

    A good driver's returns are about 20x a beginner's, and so are its advantages and value errors, while the
    entropy term stays where it was: with fixed weights the entropy bonus fades to nothing as the agent
    improves, and the value error comes to dominate the shared torso's gradient. Dividing by the advantages'
    own scale, once it has grown past its starting one, keeps the three terms' weights what they were at the
    start.
    """

    DECAY = 0.99  # about 100 rollouts, 8,000 frames at the default settings: slow next to one rollout
    # Only ever divided down: at the start the advantages' RMS is about 1 (in training-reward units), which is
    # where the coefficients were tuned. Dividing by a smaller early RMS made the entropy term relatively
    # weaker, and the entropy fell from 1.2 to 0.06 within 0.25 M frames (runs/scaling/w2-advnorm-floor0-seed1).
    FLOOR = 1.0

    def __init__(self):
        self.mean_square, self.weight = 0.0, 0.0

    def update(self, advantages: np.ndarray) -> float:
        """Fold in one rollout's advantages; return the scale to divide that rollout's loss terms by."""
        self.mean_square = self.DECAY * self.mean_square + (1 - self.DECAY) * float(np.mean(advantages**2))
        self.weight = self.DECAY * self.weight + (1 - self.DECAY)
        return max(self.rms, self.FLOOR)

    @property
    def rms(self) -> float:
        """The running RMS itself (bias-corrected, no floor); 0 before the first rollout."""
        return float(np.sqrt(self.mean_square / self.weight)) if self.weight else 0.0


class EntropyWeight:
    """The entropy bonus's weight, adapted so that the rollouts' mean entropy stays near a target.

    With a fixed weight the 2-worker runs' policies become nearly deterministic once the car drives (entropy
    0.1 and below), and that is the state every replayed collapse started from (runs/EXPERIMENTS.md). The
    weight's logarithm moves by RATE per nat of the gap at each rollout, as SAC adapts its temperature.

    It is a floor, not a set point: the weight never goes below its start (--entropy-coef). Left free both
    ways, a policy above the target drove the weight to 1e-4 within 24 k frames and learned at half speed
    (runs/EXPERIMENTS.md, "`--entropy-target 0.3` from the start").
    """

    RATE = 0.05  # a gap of 0.2 nats moves the weight by a factor e (2.7) in 100 rollouts, about 8,000 frames
    CEILING = 1.0

    def __init__(self, start: float, target: float):
        self.target = target
        self.bounds = np.log([start, max(start, self.CEILING)])
        self.log_weight = float(self.bounds[0])

    @property
    def weight(self) -> float:
        return float(np.exp(self.log_weight))

    def update(self, entropy: float) -> None:
        """Fold in one rollout's mean entropy (after its loss used the current weight)."""
        step = self.log_weight + self.RATE * (self.target - entropy)
        self.log_weight = float(np.clip(step, *self.bounds))


def anchor_weight(coef: float, advantage_rms: float, scale: float) -> float:
    """The KL term's weight: coef times the advantages' running RMS, over what the policy term was divided by
    (--advantage-norm's scale, else 1), so that coef is the KL's weight next to a policy term of unit advantages."""
    return coef * advantage_rms / scale


def anchor_penalty(kl: torch.Tensor, slack: float) -> torch.Tensor:
    """The part of the rollout's mean KL beyond `slack`: 0, with no gradient, while the policy stays within it."""
    return torch.relu(kl - slack)


def anchor_kl(logits: torch.Tensor, anchor_logits: torch.Tensor, policy: str = "categorical") -> torch.Tensor:
    """mean over the rollout of KL(anchor || policy): what the anchored policy would lose by acting as now.

    The direction matters for a near-deterministic anchor: KL(anchor || policy) is about -log policy(a*) for
    the anchor's action a*, so its gradient stays large exactly when the policy has moved off that action,
    where the policy gradient of a deterministic policy, proportional to 1 - policy(a), has vanished.
    """
    anchor = policy_distribution(anchor_logits.detach(), policy)
    return torch.distributions.kl_divergence(anchor, policy_distribution(logits, policy)).mean()


class PolicyAnchor:
    """A slow copy of the network: an exponential average of the parameters the worker has received.

    A reward collapse is a few updates that change a near-deterministic policy in every state at once
    (runs/EXPERIMENTS.md), and the policy gradient cannot bring a deterministic policy back. --anchor-coef
    adds the KL divergence from this copy to the loss: a pull back towards where the policy was over the last
    `horizon` updates, which fast change meets and slow learning barely feels.

    The pull is a drag on every change, so it must keep its size relative to the policy term, whose gradient
    grows with the advantages (their RMS goes from about 0.3 at the start to 3-7 once the car drives). With a
    fixed weight of 1 or 3 the policy stayed uniform (entropy 1.37 of 1.39) for 0.4 M frames, where every run
    without it had learned (runs/EXPERIMENTS.md); the worker multiplies the weight by the advantages' running
    RMS (anchor_weight).
    """

    def __init__(self, cfg, obs_shape: tuple[int, ...], n_actions: int, horizon: float):
        self.model, self.weights = shadow_model(cfg, obs_shape, n_actions)
        self.horizon = horizon
        self.version: int | None = None

    def follow(self, params: np.ndarray, version: int) -> None:
        """Fold in the parameters just received, tagged with their version: the average's weight on them is
        1 - exp(-(updates since the last ones) / horizon), so the horizon counts rank 0's updates, whatever the
        worker count. The first parameters received (at a start or a resume) become the anchor as they are."""
        if self.version is None:
            self.weights[:] = params
        else:
            tau = 1.0 - np.exp(-max(version - self.version, 0) / self.horizon)
            # one pass in place: no temporaries of the network's size on every rollout
            torch.from_numpy(self.weights).lerp_(torch.from_numpy(params), float(tau))
        self.version = version

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.model(obs)[0]
