"""Ranks 1..N-1: roll out n steps with the latest parameters and compute the A3C gradient, which
a3c/worker_loop.py's run_worker sends to rank 0 (it drives --algo ddqn's a3c/dqn_worker.py the same way).
"""

from __future__ import annotations

import contextlib
from typing import NamedTuple

import numpy as np
import torch

import envs
from a3c import comm
from a3c.config import Config, worker_seed
from a3c.loss import (
    AdvantageScale,
    EntropyWeight,
    PolicyAnchor,
    a3c_loss,
    anchor_kl,
    anchor_penalty,
    anchor_weight,
    lambda_returns,
    nstep_returns,
)
from a3c.model import (
    action_log_prob,
    build_model,
    flatten_parameters,
    freeze_layers,
    hidden_layers,
    num_parameters,
    sample_action,
    units_fired,
)
from a3c.sil import SelfImitation
from a3c.trust import StepPredictor


class DormantUnits:
    """The fraction of hidden units (conv channels and dense units) that were positive on none of the
    observations of the last WINDOW rollouts.

    A reward collapse kills units: a ReLU unit pushed below 0 for every input gets no gradient and stays dead,
    the policy loses the features it read the track with, and it becomes nearly the same in every state
    (runs/EXPERIMENTS.md). This number shows that happening during training.
    """

    WINDOW = 50  # rollouts: about 1,000 observations, one episode's worth at the default settings

    def __init__(self, model: torch.nn.Module):
        self.layers = hidden_layers(model)
        self.rollouts = 0
        self.last_positive: list[np.ndarray | None] = [None] * len(self.layers)
        self.recording = False
        for i, layer in enumerate(self.layers):
            layer.register_forward_hook(lambda _m, _in, out, i=i: self._seen(i, out))

    def _seen(self, i: int, out: torch.Tensor) -> None:
        if not self.recording:
            return
        positive = units_fired(out)
        if self.last_positive[i] is None:
            self.last_positive[i] = np.full(positive.numel(), -1, dtype=np.int64)  # -1: never
        self.last_positive[i][positive.numpy()] = self.rollouts

    def fraction(self) -> float:
        """Call once per rollout, after its forward pass ran with `recording` on."""
        current, self.rollouts = self.rollouts, self.rollouts + 1
        if any(seen is None for seen in self.last_positive):
            return 0.0
        return float(np.mean(current - np.concatenate(self.last_positive) >= self.WINDOW))


class Segment(NamedTuple):
    """One env's part of a rollout: its observations (one more than its actions: the bootstrap state last),
    actions, scaled rewards, whether its episode terminated (no bootstrap) at the end, and whether it ended
    there at all (terminated or truncated, or cut)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    ended: bool
    log_probs: np.ndarray | None = None  # --gradient-at latest: each action's log-probability when it was taken
    # --recurrent: the LSTM's (h, c) each action was taken in, a row per action (the gradient reads from the first)
    states: tuple[torch.Tensor, torch.Tensor] | None = None
    # --after-spin drive-on: the return ended at a spin (terminated and ended are set) and the env drove on, so
    # the next segment's first observation is this one's last, in the same frame stack
    cut: bool = False


class Stats(NamedTuple):
    """One rollout's statistics, in the gradient header's order (comm.G_STATS, monitor.UPDATE_TAGS)."""

    policy_loss: float
    value_loss: float
    entropy: float
    grad_norm: float  # before the clip
    advantage_rms: float
    loss_scale: float
    dormant: float
    entropy_coef: float
    anchor_kl: float
    anchor_weight: float
    kl_predicted: float
    kl_scale: float
    sil_loss: float
    sil_share: float  # of the self-imitation batch, the steps whose return beat the critic's value
    importance: float  # --gradient-at latest: the mean truncated importance ratio (1 without)


class Rollout:
    """One worker's envs, model and message buffers."""

    has_gradient = True  # every rollout sends one (a3c/dqn_worker.py's QWorker waits for its memory to fill)

    def __init__(self, cfg: Config, rank: int, start_frame: int = 0):
        if cfg.sil_coef < 0:  # -1 would subtract the imitation loss
            raise ValueError(
                "--sil-coef -1 means 'choose it from the worker count': resolve it with a3c.auto.auto_settings"
            )
        self.cfg = cfg
        self.key = (cfg.seed, rank, start_frame)
        self.seed = worker_seed(*self.key)
        torch.manual_seed(self.seed)
        self.restarts = 0
        self.envs, self.obs = [], []
        self.start_envs()
        self.env.action_space.seed(self.seed)
        n_actions = envs.action_count(self.env.action_space)
        self.model = build_model(cfg, self.obs[0].shape, n_actions)
        self.state = self.model.initial_state(len(self.envs))  # each env's LSTM state, carried across rollouts
        freeze_layers(self.model, cfg.freeze)
        n = num_parameters(self.model)
        self.grad_msg = comm.GradientMessage(n)
        self.params_msg = comm.ParamsMessage(n)
        # The model reads its weights straight from the receive buffer and writes its gradient straight into
        # the send buffer.
        flatten_parameters(self.model, self.params_msg.payload, self.grad_msg.payload)
        # the advantages' running RMS: --advantage-norm's divisor, and a factor of the anchor's weight
        self.advantage_scale = AdvantageScale()
        self.dormant = DormantUnits(self.model)
        self.entropy_weight = EntropyWeight(cfg.entropy_coef, cfg.entropy_target) if cfg.entropy_target else None
        self.anchor = PolicyAnchor(cfg, self.obs[0].shape, n_actions, cfg.anchor_horizon) if cfg.anchor_coef else None
        self.trust = StepPredictor(cfg, self.obs[0].shape, n_actions) if cfg.kl_limit or cfg.kl_target else None
        shape = self.obs[0].shape
        self.sil = (
            SelfImitation(cfg, shape[1:], shape[0], cfg.envs_per_worker, self.seed, self.env.action_space.shape)
            if cfg.sil_coef
            else None
        )
        self.lr = 0.0  # rank 0's lr, as the last parameters received were tagged with
        self.frames = 0  # the run's frame count, likewise
        critic = list(self.model.critic.parameters())
        if self.model.critic_features is not None:
            critic += list(self.model.critic_features.parameters())
        self.not_critic = [p for p in self.model.parameters() if all(p is not q for q in critic)]

    @property
    def env(self):
        """The first env: the only one at --envs-per-worker 1, and whose action space samples for all."""
        return self.envs[0]

    def start_envs(self) -> None:
        """--envs-per-worker fresh envs, each reset from its own seed (the first from the worker's)."""
        self.envs = [envs.make_env_from_config(self.cfg)() for _ in range(self.cfg.envs_per_worker)]
        self.obs = [
            env.reset(seed=worker_seed(*self.key, restart=self.restarts, env=j))[0] for j, env in enumerate(self.envs)
        ]
        self.episode_steps = [0] * len(self.envs)

    def received(self, version: int) -> None:
        """New parameters have landed in params_msg."""
        self.lr = float(self.params_msg.header[comm.P_LR])
        self.frames = int(self.params_msg.ints[comm.P_FRAMES])
        if self.anchor:
            self.anchor.follow(self.params_msg.payload, version)

    def restart_env(self) -> None:
        """Fresh envs after one raised: the partial episodes are dropped, the seed sequence moves on."""
        for env in self.envs:
            with contextlib.suppress(Exception):  # a broken env may fail to close too; it is discarded either way
                env.close()
        self.restarts += 1
        self.start_envs()
        self.state = self.model.initial_state(len(self.envs))

    def collect(self) -> tuple[list[Segment], int, list[tuple[float, int]]]:
        """(a Segment per env, frames, finished episodes): up to n_steps agent steps of every env, each env
        stopping early at the end of its episode. The envs act together, with one forward pass for all."""
        cfg, count = self.cfg, len(self.envs)
        shape = self.obs[0].shape
        obs = np.empty((count, cfg.n_steps + 1, *shape), dtype=np.uint8)
        space = self.env.action_space
        actions = np.empty((count, cfg.n_steps, *space.shape), dtype=np.int64 if space.shape == () else np.float32)
        rewards = np.empty((count, cfg.n_steps), dtype=np.float32)
        behaviour = np.empty((count, cfg.n_steps), dtype=np.float32) if cfg.gradient_at == "latest" else None
        steps, terminated = [0] * count, [False] * count
        frames, episodes, cuts = 0, [], set()
        running = list(range(count))
        state = self.state
        kept = None if state is None else torch.empty(2, count, cfg.n_steps, state[0].shape[1])
        for t in range(cfg.n_steps):
            for j in running:
                obs[j, t] = self.obs[j]
            with torch.no_grad():
                if state is None:
                    logits, _ = self.model(torch.from_numpy(obs[running, t]))
                else:
                    acting = state[0][running], state[1][running]
                    kept[0, running, t], kept[1, running, t] = acting
                    logits, _, (h, c) = self.model.step(torch.from_numpy(obs[running, t]), acting)
                    state[0][running], state[1][running] = h, c
                action = sample_action(logits, cfg.policy)
                # a float32 Beta sample can round to exactly 0 or 1, where the density (and its log) is 0
                action = action.clamp(1e-6, 1 - 1e-6) if cfg.policy == "beta" else action
                if behaviour is not None:
                    behaviour[running, t] = action_log_prob(logits, action, cfg.policy).numpy()
                action = action.numpy()
            ended = []
            for k, j in enumerate(running):
                actions[j, t] = action[k]
                self.obs[j], rewards[j, t], term, truncated, info = self.envs[j].step(actions[j, t])
                steps[j] += 1
                self.episode_steps[j] += 1
                if term or truncated:
                    ep = info["episode"]
                    length = int(ep["l"])
                    # Only the last agent step of an episode can hold fewer than action_repeat frames.
                    frames += length - cfg.action_repeat * (self.episode_steps[j] - 1)
                    if not info.get("reversed_start"):  # a part of a lap: not a return to log
                        episodes.append((float(ep["r"]), length))
                    terminated[j] = bool(term)
                    ended.append(j)
                else:
                    frames += cfg.action_repeat
                    if info.get("cut"):  # --after-spin drive-on: the return ends here, the episode drives on
                        terminated[j] = True
                        ended.append(j)
                        cuts.add(j)
            running = [j for j in running if j not in ended]
            if not running:
                break
        segments = []
        for j in range(count):
            # The observation after the last action: the bootstrap state, and for a truncated episode the real
            # final state, not the reset one.
            obs[j, steps[j]] = self.obs[j]
            # A cut is no reset: the env and the LSTM's state go on.
            if j not in running and j not in cuts:
                self.obs[j], _ = self.envs[j].reset()
                self.episode_steps[j] = 0
                if state is not None:  # a new episode remembers nothing of the last
                    state[0][j], state[1][j] = 0.0, 0.0
            n = steps[j]
            scaled = rewards[j, :n] * cfg.reward_scale
            acted = None if behaviour is None else behaviour[j, :n]
            acted_in = None if kept is None else (kept[0, j, :n], kept[1, j, :n])
            segments.append(
                Segment(
                    obs[j, : n + 1], actions[j, :n], scaled, terminated[j], j not in running, acted, acted_in, j in cuts
                )
            )
        return segments, frames, episodes

    def importance_weights(self, logits: torch.Tensor, actions: np.ndarray, acted: np.ndarray) -> torch.Tensor:
        """min(1, pi_now(a|s) / pi_acted(a|s)) per step, with no gradient through it: the policy term's weights
        when the gradient is computed at newer weights than the rollout was acted with (--gradient-at latest).
        The ratio is truncated at 1, as IMPALA's rho-bar, so that an action the newer policy favours cannot
        make its step larger than on-policy; the mean ratio goes to tensorboard as policy/importance_ratio."""
        with torch.no_grad():
            now = action_log_prob(logits, torch.from_numpy(actions), self.cfg.policy)
            return torch.exp(now - torch.from_numpy(acted)).clamp(max=1.0)

    def gradient(self, segments: list[Segment]) -> Stats:
        """Fill grad_msg.payload with the clipped gradient of the A3C loss over every segment's steps; return
        the loss terms."""
        cfg = self.cfg
        obs = np.concatenate([s.obs for s in segments])
        # the bootstrap rows (each segment's last), and the rows that are a step
        last = np.cumsum([len(s.obs) for s in segments]) - 1
        is_step = np.ones(len(obs), dtype=bool)
        is_step[last] = False
        self.dormant.recording = True
        try:
            if self.state is None:
                logits, values = self.model(torch.from_numpy(obs))
            else:
                began = [torch.cat([s.states[k][:1] for s in segments]) for k in (0, 1)]
                logits, values = self.model.unroll(torch.from_numpy(obs), [len(s.obs) for s in segments], began)
        finally:
            self.dormant.recording = False
        dormant = self.dormant.fraction()
        every = values.detach().numpy()
        after = every[last]
        if cfg.gae_lambda < 1:
            starts = last - np.array([len(s.rewards) for s in segments])
            returns = np.concatenate([
                lambda_returns(s.rewards, every[a:b], 0.0 if s.terminated else float(every[b]), cfg.gamma, cfg.gae_lambda)
                for s, a, b in zip(segments, starts, last)
            ])  # fmt: skip
        else:
            returns = np.concatenate([
                nstep_returns(s.rewards, 0.0 if s.terminated else float(v), cfg.gamma) for s, v in zip(segments, after)
            ])  # fmt: skip
        keep = torch.from_numpy(is_step)
        step_logits, step_values = logits[keep], values[keep]
        advantages = returns - step_values.detach().numpy()
        actions = np.concatenate([s.actions for s in segments])
        floored = self.advantage_scale.update(advantages)
        scale = floored if cfg.advantage_norm == "running" else 1.0
        entropy_coef = self.entropy_weight.weight if self.entropy_weight else cfg.entropy_coef
        weights = None
        if cfg.gradient_at == "latest":
            weights = self.importance_weights(step_logits, actions, np.concatenate([s.log_probs for s in segments]))
        loss, policy_loss, value_loss, entropy = a3c_loss(
            step_logits,
            step_values,
            torch.from_numpy(actions),
            torch.from_numpy(returns),
            cfg.value_coef,
            entropy_coef,
            scale,
            cfg.policy,
            cfg.value_huber,
            cfg.advantage_clip,
            weights,
        )
        if self.entropy_weight:
            self.entropy_weight.update(float(entropy))
        kl, kl_weight = 0.0, 0.0
        if self.anchor:
            kl_term = anchor_kl(step_logits, self.anchor.logits(torch.from_numpy(obs[is_step])), cfg.policy)
            kl_weight = anchor_weight(cfg.anchor_coef, self.advantage_scale.rms, scale)
            loss = loss + kl_weight * anchor_penalty(kl_term, cfg.anchor_slack)
            kl = float(kl_term.detach())
        sil, sil_share = 0.0, 0.0
        if self.sil:
            sil_term, sil_share = self.sil.step(self.model, segments, after)
            if sil_term is not None:
                loss = loss + cfg.sil_coef * sil_term
                sil = float(sil_term.detach())
        self.grad_msg.payload[:] = 0.0
        loss.backward()
        if self.frames < cfg.critic_warmup:
            for p in self.not_critic:  # the policy stays put: only the critic learns
                p.grad.zero_()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
        kl_predicted, kl_scale = 0.0, 1.0
        if self.trust:
            params, grad = torch.from_numpy(self.params_msg.payload), torch.from_numpy(self.grad_msg.payload)
            states = torch.from_numpy(obs[is_step])
            kl_predicted, kl_scale = self.trust.bound(params, grad, self.lr, states, step_logits)
        rms = float(np.sqrt(np.mean(advantages**2)))
        return Stats(
            float(policy_loss),
            float(value_loss),
            float(entropy),
            float(grad_norm),
            rms,
            scale,
            dormant,
            entropy_coef,
            kl,
            kl_weight,
            kl_predicted,
            kl_scale,
            sil,
            sil_share,
            float(weights.mean()) if weights is not None else 1.0,
        )


# Consecutive env failures a worker rides out by rebuilding its env before it gives up.
