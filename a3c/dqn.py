"""Double DQN's parts (--algo ddqn): the replay memory, the targets, the loss and the schedules.

The worker that uses them is a3c/dqn_worker.py; rank 0 applies its gradients exactly as it applies A3C's.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from torch.nn import functional as F


class ReplayMemory:
    """A ring of single uint8 frames, each with the action taken from it and what followed; an observation's
    stack of `stack` frames is rebuilt by index, so each agent step costs one frame, not four.

    Every observation the env returns is one slot: its newest frame, whether it starts an episode, and, once
    the worker has acted from it, the action, the (scaled) reward and whether that step terminated the episode.
    An episode's last observation (after a termination or a truncation) is a slot with no action: it is only
    ever a next state. A stack never reaches back past its episode's first slot: like gymnasium's
    FrameStackObservation at a reset, the first frame stands in for the frames before it.
    """

    # one entry a slot each; "acted": the slot has an action (it is not an episode's last)
    SLOT: ClassVar[dict] = {
        "frames": np.uint8, "actions": np.int64, "rewards": np.float32, "terminated": bool, "acted": bool, "first": bool
    }  # fmt: skip
    ARRAYS = tuple(SLOT)

    @classmethod
    def layout(cls, frame_shape: tuple[int, ...], action_shape=()) -> dict:
        """{array: (shape of one slot's entry, dtype)}. action_shape (): one discrete action index a slot; (3,): a
        continuous action, float32 (--policy beta)."""
        out = {name: ((), dtype) for name, dtype in cls.SLOT.items()}
        out["frames"] = (tuple(frame_shape), out["frames"][1])
        if action_shape:
            out["actions"] = (tuple(action_shape), np.float32)
        return out

    def __init__(self, capacity: int, frame_shape: tuple[int, ...], stack: int, seed: int = 0, action_shape=()):
        self.capacity, self.stack = capacity, stack
        for name, (shape, dtype) in self.layout(frame_shape, action_shape).items():
            setattr(self, name, np.zeros((capacity, *shape), dtype=dtype))
        self.added = 0  # slots ever written; slot L lives at L % capacity until L + capacity overwrites it
        self.rng = np.random.default_rng(seed)

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, name).nbytes for name in self.ARRAYS)

    @classmethod
    def slot_bytes(cls, frame_shape: tuple[int, ...], action_shape=()) -> int:
        """What one slot costs, so that a memory's size is known before it is built."""
        layout = cls.layout(frame_shape, action_shape).values()
        return sum(np.dtype(dtype).itemsize * int(np.prod(shape)) for shape, dtype in layout)

    def __len__(self) -> int:
        return min(self.added, self.capacity)

    def observe(self, obs: np.ndarray, first: bool) -> None:
        """Store the observation the env just returned (a stack: only its newest frame is kept)."""
        slot = self.added % self.capacity
        self.frames[slot] = obs[-1]
        self.first[slot], self.acted[slot], self.terminated[slot] = first, False, False
        self.added += 1

    def acted_on(self, action, reward: float, terminated: bool) -> None:
        """The action taken from the newest observation, its reward, and whether the episode terminated."""
        slot = (self.added - 1) % self.capacity
        self.actions[slot], self.rewards[slot], self.terminated[slot] = action, reward, terminated
        self.acted[slot] = True

    def stacks(self, index: np.ndarray) -> np.ndarray:
        """The observations (batch, stack, *frame) at slots `index` (logical, not modulo)."""
        idx = index[:, None] + np.arange(1 - self.stack, 1)
        for k in range(self.stack - 2, -1, -1):
            # a frame at or before its episode's start takes the start's frame
            idx[:, k] = np.where(self.first[idx[:, k + 1] % self.capacity], idx[:, k + 1], idx[:, k])
        return self.frames[idx % self.capacity]

    def sample(self, batch: int, td_steps: int) -> np.ndarray:
        """Slots with an action, drawn uniformly, whose stack and next td_steps slots are all still held."""
        low = max(0, self.added - self.capacity) + self.stack - 1
        high = self.added - 1 - td_steps  # the last slot a td_steps target can reach is the newest
        if high < low:
            raise ValueError(f"the memory holds {len(self)} slots, too few to sample from")
        index = self.rng.integers(low, high + 1, size=batch)
        for _ in range(1000):  # the slots without an action are one an episode: this ends in a redraw or two
            bad = ~self.acted[index % self.capacity]
            if not bad.any():
                return index
            index[bad] = self.rng.integers(low, high + 1, size=int(bad.sum()))
        raise ValueError("no slot with an action to sample")

    def nstep(self, index: np.ndarray, td_steps: int, gamma: float):
        """(discounted reward sums, the discount left for the bootstrap, whether the episode terminated within
        them, the slots to bootstrap from) for the transitions at `index`: up to td_steps rewards, fewer where
        the episode ends first. A terminated episode gets no bootstrap; a truncated one is bootstrapped from its
        real last observation."""
        returns = np.zeros(len(index), dtype=np.float32)
        discount = np.ones(len(index), dtype=np.float32)
        terminal = np.zeros(len(index), dtype=bool)
        nxt = index.copy()
        going = np.ones(len(index), dtype=bool)
        for k in range(td_steps):
            slot = (index + k) % self.capacity
            returns += np.where(going, discount * self.rewards[slot], 0.0).astype(np.float32)
            discount = np.where(going, discount * gamma, discount).astype(np.float32)
            terminal |= going & self.terminated[slot]
            nxt = np.where(going, index + k + 1, nxt)
            going &= self.acted[(index + k + 1) % self.capacity]  # the next slot is an episode's last
        return returns, discount, terminal, nxt


def double_dqn_targets(returns, discount, terminal, q_next_online, q_next_target) -> torch.Tensor:
    """y = G + discount * Q_target(s', argmax_a Q_online(s', a)), without the bootstrap where terminal: the
    online network picks the action, the target network values it (van Hasselt et al. 2016)."""
    pick = q_next_online.argmax(-1, keepdim=True)
    bootstrap = q_next_target.gather(-1, pick).squeeze(-1)
    keep = 1.0 - torch.as_tensor(terminal, dtype=torch.float32)
    return torch.as_tensor(returns) + torch.as_tensor(discount) * keep * bootstrap


def td_loss(q, actions, targets) -> tuple[torch.Tensor, torch.Tensor]:
    """(the Huber loss of Q(s, a) against the targets, threshold 1 as DQN's error clip, the TD errors)."""
    q_taken = q.gather(-1, torch.as_tensor(actions)[:, None]).squeeze(-1)
    errors = targets - q_taken
    return F.smooth_l1_loss(q_taken, targets, beta=1.0), errors.detach()


def epsilon(cfg, frames: int) -> float:
    """The exploration rate at this many run frames: linear from --epsilon-start to --epsilon-end."""
    done = min(1.0, frames / cfg.epsilon_frames)
    return cfg.epsilon_start + (cfg.epsilon_end - cfg.epsilon_start) * done


def expert_beta(cfg, frames: int) -> float:
    """The probability of the expert's action at this many run frames: --expert-beta falling linearly to 0."""
    return cfg.expert_beta * max(0.0, 1.0 - frames / cfg.expert_frames)


def target_due(held: int | None, version: int, interval: int) -> bool:
    """Whether parameters of `version` replace a target network copied at version `held` (None: none yet):
    when a multiple of `interval` lies in (held, version]. Each worker then refreshes on the first parameters
    it receives at or past each multiple, whatever versions its lag made it skip."""
    return held is None or version // interval > held // interval
