"""The parts of a3c.pretrain that run without mpirun: its options, the β schedule, the episode message, the critic's
targets, the aggregated dataset and the supervised step.

DAgger (Ross et al. 2011), as the DDQN + DAgger report ran it: round i drives with the mixture
π_i = β_i·π* + (1 − β_i)·π̂_i (at every step the expert's action with probability β_i, else the learner's),
the expert labels every state visited, and the learner is trained on all the rounds' states together. Round 0
has β = 1: behaviour cloning from the expert's own driving. Expert-only data alone failed in the report: the
learner never saw how to recover from its own mistakes, which the later rounds' states show it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch.nn import functional as F

from a3c.comm import Message
from a3c.loss import nstep_returns

# Config's options that a3c.pretrain takes: the env, the network, the seed and what the critic's targets
# depend on. The checkpoint it writes holds a Config with these and the defaults for the rest.
CONFIG_OPTIONS = (
    "run_dir", "seed", "env_id", "action_repeat", "frame_stack", "action_set", "model", "hidden_size",
    "activation", "norm", "torso", "gamma", "reward_scale", "value_coef", "colors",
    "road_contrast",
)  # fmt: skip
EPISODE_FRAMES = 1000  # CarRacing's time limit, in frames


@dataclass
class Pretrain:
    """a3c.pretrain's own options (the env and network ones are Config's, CONFIG_OPTIONS)."""

    rounds: int = 6
    """DAgger rounds; round 0 drives with the expert alone (behaviour cloning), round i with the mixture of
    expert and learner at beta = --beta-decay ** i"""
    episodes_per_round: int = 8
    """episodes driven in each round, split over the workers"""
    beta_decay: float = 0.5
    """round i takes the expert's action at each step with probability this ** i, else the learner's greedy one"""
    learner: Literal["greedy", "sample"] = "greedy"
    """how the learner acts in the mixture: take its argmax (as a3c.evaluate scores it), or sample from its
    softmax, which learns the frequencies of the expert's dithered steering (see --labels); networks pretrained
    with greedy rounds scored far lower sampled than greedy, with either kind of label (runs/EXPERIMENTS.md)"""
    epochs: int = 4
    """passes over the aggregated dataset after each round"""
    batch_size: int = 128
    """observations per supervised step"""
    bc_lr: float = 3e-4
    """Adam's learning rate for the supervised steps"""
    max_states: int = 60_000
    """the dataset's capacity in agent steps (an observation of 4 x 96 x 96 bytes: 60,000 are 2.2 GB); once
    full, each new state replaces the oldest"""
    labels: Literal["soft", "dithered"] = "soft"
    """what the learner is taught for each state: soft, the frequencies of the discretised expert's actions
    that its dithered steering gives for the state's command (a3c.expert.soft_label), which the picture alone
    decides; dithered, the action it took there, which also depends on its unseen running sum, so that the
    same picture carries different labels. Soft is the default because it scored higher greedy
    (runs/EXPERIMENTS.md, "--labels soft"). The mixture's expert steps take the dithered action either way"""
    critic: Literal["returns", "none"] = "returns"
    """returns: the value head also learns each state's discounted return (--gamma, --reward-scale) under
    the mixture that drove, bootstrapped at the 1,000-frame limit with its own estimate; none: only the policy
    is trained, and the value head stays as initialised"""

    def validate(self):
        from a3c.checks import check_choices
        from a3c.config import ConfigError, flag

        for name in ("rounds", "episodes_per_round", "epochs", "batch_size", "max_states"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{flag(name)} must be at least 1, got {getattr(self, name)}")
        if not 0 <= self.beta_decay <= 1:
            raise ConfigError(f"--beta-decay must be in [0, 1], got {self.beta_decay}")
        if not 0 < self.bc_lr < float("inf"):
            raise ConfigError(f"--bc-lr must be a positive finite number, got {self.bc_lr}")
        check_choices(self)
        return self


def beta(options: Pretrain, round_index: int) -> float:
    return float(options.beta_decay**round_index)


def max_steps(action_repeat: int) -> int:
    """Agent steps in the longest episode: the last one may hold fewer frames than the repeat."""
    return -(-EPISODE_FRAMES // action_repeat)


def targets(rewards: np.ndarray, truncated: bool, last_value: float, gamma: float) -> np.ndarray:
    """Each step's discounted return of the (scaled) rewards that followed it in the episode: bootstrapped
    with the critic's value of the final state at the time limit (the state still had a future), 0 after a
    lap completed."""
    return nstep_returns(rewards, last_value if truncated else 0.0, gamma)


class EpisodeMessage(Message):
    """One episode, worker -> rank 0, in one flat float32 buffer:
    [steps, truncated, expert steps, frames (int32) | return | labels | targets | observations (bytes)], a label
    being the expert's distribution over the n_actions actions (one-hot for a dithered label).
    The uint8 observations travel as the float32 buffer's bytes, padded to whole float32 words."""

    STEPS, TRUNCATED, EXPERT, FRAMES, RETURN = 0, 1, 2, 3, 4
    HEADER = 5

    def __init__(self, obs_shape: tuple[int, ...], action_repeat: int, n_actions: int):
        self.obs_shape, self.cap = tuple(obs_shape), max_steps(action_repeat)
        self.obs_bytes = int(np.prod(obs_shape))
        words = -(-self.cap * self.obs_bytes // 4)
        labels = self.cap * n_actions
        super().__init__(self.HEADER, labels + self.cap + words)
        self.labels = self.payload[:labels].reshape(self.cap, n_actions)
        self.targets = self.payload[labels : labels + self.cap]
        raw = self.payload[labels + self.cap :].view(np.uint8)
        self.obs = raw[: self.cap * self.obs_bytes].reshape(self.cap, *self.obs_shape)

    def write(self, obs, labels, targets_, truncated: bool, expert_steps: int, frames: int, ret: float) -> None:
        n = len(labels)
        if n > self.cap:
            raise ValueError(f"an episode of {n} steps does not fit a message of {self.cap}")
        self.ints[[self.STEPS, self.TRUNCATED, self.EXPERT, self.FRAMES]] = n, int(truncated), expert_steps, frames
        self.buf[self.RETURN] = ret
        self.labels[:n], self.targets[:n], self.obs[:n] = labels, targets_, obs

    def steps(self) -> int:
        return int(self.ints[self.STEPS])


class Dataset:
    """The aggregated states, label distributions and critic targets of every round, up to `capacity` (then the
    oldest go)."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], n_actions: int):
        self.obs = np.empty((capacity, *obs_shape), dtype=np.uint8)
        self.labels = np.empty((capacity, n_actions), dtype=np.float32)
        self.targets = np.empty(capacity, dtype=np.float32)
        self.capacity, self.size, self.next = capacity, 0, 0
        self.added = 0  # every state ever added, replaced ones included

    def add(self, obs: np.ndarray, labels: np.ndarray, targets_: np.ndarray) -> None:
        for start in range(0, len(labels), self.capacity):
            part = slice(start, min(start + self.capacity, len(labels)))
            n = part.stop - part.start
            index = (self.next + np.arange(n)) % self.capacity
            self.obs[index], self.labels[index], self.targets[index] = obs[part], labels[part], targets_[part]
            self.next = (self.next + n) % self.capacity
            self.size = min(self.capacity, self.size + n)
            self.added += n


def supervised_epoch(model, optimizer, data: Dataset, batch_size: int, value_coef: float, critic: bool, rng):
    """One pass over the dataset in random minibatches: cross-entropy against the expert's label distributions,
    plus value_coef times the squared error of the value head against the targets when `critic`. Returns (mean
    policy loss, mean value loss, how often the policy's argmax is the label's), weighted by minibatch size."""
    order = rng.permutation(data.size)
    totals = np.zeros(3)
    for start in range(0, data.size, batch_size):
        index = np.sort(order[start : start + batch_size])
        logits, values = model(torch.from_numpy(data.obs[index]))
        labels = torch.from_numpy(data.labels[index])
        policy_loss = F.cross_entropy(logits, labels)
        value_loss = (values - torch.from_numpy(data.targets[index])).pow(2).mean()
        loss = policy_loss + value_coef * value_loss if critic else policy_loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        correct = (logits.argmax(dim=-1) == labels.argmax(dim=-1)).float().sum()
        totals += len(index) * np.array([policy_loss.item(), value_loss.item(), 0.0])
        totals[2] += float(correct)
    return tuple(float(x) for x in totals / max(data.size, 1))
