"""A Double DQN worker (--algo ddqn): act epsilon-greedily, remember, and send a minibatch's gradient.

It has the A3C worker's interface (a3c/worker_loop.py's run_worker drives both): collect() steps the env and fills
the replay memory, gradient() writes the gradient of the Double DQN loss on a sampled minibatch into the send
buffer. Rank 0 cannot tell the two apart, except that a worker whose memory is still filling sends its frames
and episodes with no gradient (comm.STATUS_NO_GRADIENT).
"""

from __future__ import annotations

import contextlib
from typing import NamedTuple

import numpy as np
import torch

import envs
from a3c import comm
from a3c.config import Config, worker_seed
from a3c.dqn import ReplayMemory, double_dqn_targets, epsilon, expert_beta, target_due, td_loss
from a3c.model import build_model, flatten_parameters, freeze_layers, num_parameters, shadow_model


class Steps(NamedTuple):
    """What one collect() did, as run_worker counts it (a Segment's fields that it reads)."""

    actions: np.ndarray
    terminated: bool


class QStats(NamedTuple):
    """One gradient's statistics, in the gradient header's order (comm.G_STATS, monitor.DDQN_TAGS)."""

    td_loss: float
    mean_q: float
    td_error: float  # mean |y - Q(s, a)|
    grad_norm: float  # before the clip
    epsilon: float
    replay_fill: float
    replay_ratio: float  # transitions sampled per env frame collected, over the worker's run so far
    target_age: float  # parameter versions since the target network was copied
    expert_share: float  # of the steps since the last gradient, the fraction the expert chose (--expert-beta)


class QWorker:
    """One worker's env, online and target networks, replay memory and message buffers."""

    def __init__(self, cfg: Config, rank: int, start_frame: int = 0):
        self.cfg = cfg
        self.key = (cfg.seed, rank, start_frame)
        self.seed = worker_seed(*self.key)
        torch.manual_seed(self.seed)
        self.rng = np.random.default_rng(self.seed)
        self.restarts = 0
        self.envs: list = []
        self.start_envs()
        self.n_actions = envs.action_count(self.env.action_space)
        shape = self.obs.shape
        self.model = build_model(cfg, shape, self.n_actions)
        freeze_layers(self.model, cfg.freeze)
        n = num_parameters(self.model)
        self.grad_msg, self.params_msg = comm.GradientMessage(n), comm.ParamsMessage(n)
        flatten_parameters(self.model, self.params_msg.payload, self.grad_msg.payload)
        self.target, self.target_weights = shadow_model(cfg, shape, self.n_actions)
        self.target_version: int | None = None
        self.version = 0
        # the replay memory is not checkpointed: a resumed worker fills it again from --learning-starts
        self.memory = ReplayMemory(cfg.replay_capacity, shape[1:], shape[0], seed=self.seed)
        self.memory.observe(self.obs, first=True)
        self.frames = 0  # the run's frame count, as the last parameters received were tagged with
        self.collected = self.sampled = 0  # this worker's env frames, and transitions its gradients used
        self.has_gradient = False
        self.expert = self.action_set = None
        if cfg.expert_beta:
            from a3c.expert import DISCRETE, Expert

            self.expert, self.action_set = Expert(DISCRETE), envs.ACTION_SETS[cfg.action_set]
        self.expert_steps = self.steps = 0  # since the last gradient

    @property
    def env(self):
        return self.envs[0]

    def start_envs(self) -> None:
        self.envs = [envs.make_env_from_config(self.cfg)()]
        self.obs, _ = self.env.reset(seed=worker_seed(*self.key, restart=self.restarts))
        self.env.action_space.seed(self.seed)
        self.episode_steps = 0

    def restart_env(self) -> None:
        """A fresh env after one raised: the memory's last observation stays as its episode's last (bootstrapped
        from, as a truncation), and the new episode starts a stack of its own."""
        with contextlib.suppress(Exception):
            self.env.close()
        self.restarts += 1
        self.start_envs()
        self.memory.observe(self.obs, first=True)

    def received(self, version: int) -> None:
        """New parameters have landed in params_msg; the target network follows every --target-interval."""
        self.frames = int(self.params_msg.ints[comm.P_FRAMES])
        self.version = version
        if target_due(self.target_version, version, self.cfg.target_interval):
            self.target_weights[:] = self.params_msg.payload
            self.target_version = version

    def collect(self) -> tuple[list[Steps], int, list[tuple[float, int]]]:
        """([Steps], frames, finished episodes): up to --train-every epsilon-greedy steps into the memory,
        stopping at an episode's end."""
        cfg = self.cfg
        eps, beta = epsilon(cfg, self.frames), expert_beta(cfg, self.frames) if self.expert else 0.0
        actions, frames, episodes, terminated = [], 0, [], False
        for _ in range(cfg.train_every):
            # the expert follows every step while it may be asked, so its steering dither stays its own
            expert_action = self.expert_action() if beta > 0 else None
            if expert_action is not None and self.rng.random() < beta:
                action = expert_action
                self.expert_steps += 1
            elif self.rng.random() < eps:
                action = int(self.rng.integers(self.n_actions))
            else:
                with torch.no_grad():
                    action = int(self.model.act(torch.from_numpy(self.obs[None]))[0])
            self.obs, reward, term, truncated, info = self.env.step(action)
            self.memory.acted_on(action, float(reward) * cfg.reward_scale, bool(term))
            self.memory.observe(self.obs, first=False)
            actions.append(action)
            self.steps += 1
            self.episode_steps += 1
            if term or truncated:
                ep = info["episode"]
                frames += int(ep["l"]) - cfg.action_repeat * (self.episode_steps - 1)
                episodes.append((float(ep["r"]), int(ep["l"])))
                terminated = bool(term)
                self.obs, _ = self.env.reset()
                self.episode_steps = 0
                self.memory.observe(self.obs, first=True)
                break
            frames += cfg.action_repeat
        self.collected += frames
        return [Steps(np.array(actions), terminated)], frames, episodes

    def expert_action(self) -> int:
        """a3c.expert's discrete action for the env's state now (it reads the game, not the pixels)."""
        if self.expert.env is None or self.expert.track is not self.env.unwrapped.track:  # a new episode's track
            self.expert.reset(self.env)
        return self.expert.discrete(self.action_set)

    def gradient(self, _steps) -> QStats:
        """Fill grad_msg.payload with the clipped gradient of the Huber TD loss on a minibatch; until the memory
        holds --learning-starts steps, no gradient (has_gradient False)."""
        cfg, memory = self.cfg, self.memory
        eps = epsilon(cfg, self.frames)
        fill = len(memory) / memory.capacity
        age = float(self.version - (self.target_version or 0))
        share = self.expert_steps / max(self.steps, 1)
        self.has_gradient = len(memory) >= cfg.learning_starts
        if not self.has_gradient:
            return QStats(0.0, 0.0, 0.0, 0.0, eps, fill, self.sampled / max(self.collected, 1), age, share)
        self.expert_steps = self.steps = 0
        index = memory.sample(cfg.batch_size, cfg.td_steps)
        returns, discount, terminal, nxt = memory.nstep(index, cfg.td_steps, cfg.gamma)
        next_obs = torch.from_numpy(memory.stacks(nxt))
        with torch.no_grad():
            targets = double_dqn_targets(returns, discount, terminal, self.model(next_obs), self.target(next_obs))
        q = self.model(torch.from_numpy(memory.stacks(index)))
        loss, errors = td_loss(q, memory.actions[index % memory.capacity], targets)
        self.grad_msg.payload[:] = 0.0
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
        self.sampled += cfg.batch_size
        return QStats(
            float(loss.detach()),
            float(q.detach().mean()),
            float(errors.abs().mean()),
            float(grad_norm),
            eps,
            fill,
            self.sampled / max(self.collected, 1),
            age,
            share,
        )
