"""The one training configuration: CLI flags, config.json and tensorboard hparams all come from `Config`.

This module imports only the standard library, so `python -m a3c.config ARGS` can check a command line in a
few milliseconds before mpirun starts any rank.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import hashlib
import inspect
import itertools
import json
import re
import sys
import tempfile
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

# The finished episodes a gradient message has room for: one per env of a worker.
MAX_ENVS_PER_WORKER = 16
# About what a lap with every tile visited scores (1000 - 0.1 per frame): where --lr-return-start's scale ends.
LAP_RETURN = 1000.0


class ConfigError(ValueError):
    """A user mistake in the configuration; shown as one line, never as a traceback."""


@dataclass
class Config:
    # Budget and output
    total_frames: int = 6_000_000
    """env frames (not agent steps) to train for, summed over all workers (also --total-steps, its old name)"""
    run_dir: str = ""
    """where config.json, tensorboard events and checkpoints go; empty means runs/<env-id>__<time>"""
    resume: str = ""
    """a run folder to continue from its checkpoints/last.pt and config.json; options given with it override
    the saved ones (not those that shape the network)"""
    init_from: str = ""
    """a checkpoint whose network weights start this new run: a new run folder, a new optimizer, frames from 0
    (not a resume); its network options must be this run's"""
    freeze: Literal["none", "conv"] = "none"
    """conv: the convolutional torso keeps --init-from's weights, bit for bit, for the whole run; the workers
    compute no gradient for it and rank 0's optimizer does not hold it; none: every weight trains"""
    seed: int = 1
    """base seed; rank r's env and torch seeds are drawn from (seed, r, resume frame) into [2**31, 2**32),
    apart from every test seed (a3c.evaluate takes seeds below 2**31)"""
    checkpoint_interval: float = 300.0
    """seconds between writes of checkpoints/last.pt (it is also written at the end)"""
    log_interval: float = 10.0
    """seconds between tensorboard scalar points and console progress lines"""
    return_window: int = 100
    """episodes in the moving-average return that picks best.pt"""

    # Environment
    env_id: Literal["FastCarRacing-v0", "CarRacing-v3"] = "FastCarRacing-v0"
    """FastCarRacing-v0 is pixel-identical to CarRacing-v3 and skips drawing the frames an action repeat hides"""
    action_repeat: int = 4
    """env frames each agent action is held for; rewards are summed over them"""
    frame_stack: int = 4
    """grayscale frames stacked into one observation"""
    colors: Literal["stock", "random"] = "stock"
    """random: every training episode draws its grass, road and background colours at random (CarRacing's
    domain_randomize), to learn features that do not depend on the look; evaluation is always on the stock
    colours"""
    action_set: Literal["default", "stock5"] = "default"
    """discrete actions: default = accelerate, brake, left, right; stock5 = gymnasium's discrete CarRacing set"""

    # Algorithm
    algo: Literal["a3c", "ddqn"] = "a3c"
    """a3c: the actor-critic, each worker sending the gradient of its n-step rollout; ddqn: Double DQN on the
    same parameter server (downpour SGD, as the seed papers ran it): each worker acts epsilon-greedily, keeps
    its own replay memory and sends the gradient of a sampled minibatch's loss (a3c/dqn.py)"""
    n_steps: int = 20
    """agent steps per rollout before a gradient is sent (fewer when an episode ends)"""
    envs_per_worker: int = 1
    """envs each worker steps side by side, acting for all of them with one batched forward pass (cheaper per
    observation than one at a time); a rollout is up to n_steps agent steps of each, and one gradient over all
    of them (the loss is a mean, so this many times the samples per update); at most 16"""
    gamma: float = 0.99
    """discount factor per agent step"""
    entropy_coef: float = 0.01
    """weight of the entropy bonus in the loss (the starting weight with --entropy-target)"""
    entropy_target: float = 0.0
    """nats; > 0: a floor on the policy's entropy. Each worker raises its entropy weight above --entropy-coef
    while its rollouts' mean entropy is below this, and lowers it back (never below --entropy-coef) once it
    is above, so the policy never settles on a near-deterministic one (the adapted weight is not
    checkpointed: a resume starts it again from --entropy-coef); 0: the weight stays --entropy-coef"""
    anchor_coef: float = 0.0
    """> 0: add KL(anchor || policy) to the loss, where the anchor is an exponential average of the parameters
    over the last --anchor-horizon updates, so that a few updates cannot move the policy far from where it has
    been; its weight is this times the advantages' running RMS (over --advantage-norm's divisor), so it keeps
    its size next to the policy term as the returns grow (the anchor is not checkpointed: a resume starts it
    at the resumed weights); 0: off"""
    anchor_horizon: float = 100.0
    """rank 0's updates that the anchor's average spans (its time constant)"""
    anchor_slack: float = 0.0
    """nats: the anchor pulls only on a rollout whose mean KL from it exceeds this, and then on the excess, so
    the policy moves freely within this distance of where it has been (a trust region's radius); 0: it always
    pulls"""
    kl_limit: float = 0.0
    """nats; > 0: a trust region on each update. The worker predicts the step rank 0's RMSProp will take with
    its gradient, measures the mean KL divergence that step moves the policy by on the rollout's own states,
    and scales the gradient down until that is within this (a3c/trust.py); 0: every gradient is sent as
    clipped"""
    kl_target: float = 0.0
    """nats; > 0: rank 0 scales the lr down (never up past --lr-schedule's) so that the KL divergence the
    workers predict for a full step, on their rollouts' states, stays near this in geometric mean: the step
    then shrinks as the policy turns near-deterministic, where the same lr moves it most (a3c/trust.py); 0: off"""
    kl_target_start: float = 0.0
    """--kl-target acts only once the best moving average of returns has reached this (until then its lr
    factor stays 1, as without it): the run learns at the schedule's lr while the policy is still spread out,
    and its step is bounded once it drives, where the collapses come; 0: from the first gradient"""
    critic_warmup: int = 0
    """frames at the start of a run during which the workers send only the critic's part of their gradient
    (the value head, and the critic's own torso with --torso separate), so the policy stays as it was while the
    critic learns its returns: for --init-from a network whose critic was never trained on its policy's
    returns; 0: off"""
    value_coef: float = 0.5
    """weight of the value loss in the loss"""
    sil_coef: float = -1.0
    """> 0: self-imitation (a3c/sil.py). Each worker keeps a memory of its own past steps and adds, with this
    weight, a loss that imitates the stored actions whose discounted return beat the critic's value, and pulls
    the value up to those returns: a policy that has stopped driving is pulled back to the driving it still
    remembers, where its own policy gradient has vanished (a stop before the budget keeps each worker's memory
    in checkpoints/sil-rank<R>.npz for --resume; after a kill -9 a resume starts them empty); 0: off; -1 chooses
    it from the worker count W: 1 from 4 workers on, off below (see auto_settings), and off with --policy beta
    (the memory holds discrete actions) or --algo ddqn"""
    sil_batch: int = 32
    """--sil-coef: stored steps in each gradient's self-imitation loss"""
    sil_capacity: int = 50_000
    """--sil-coef: agent steps each worker's memory holds, shared among its envs (one uint8 frame each,
    about 9 KB: 0.46 GB per worker at 50,000)"""
    sil_value_coef: float = 0.01
    """--sil-coef: weight of the value term in the self-imitation loss"""
    sil_priority: float = 0.6
    """--sil-coef: stored steps are drawn in proportion to (their last return minus value, floored at 0) to
    this power; 0: uniformly"""
    critic_torso_scale: float = 1.0
    """in [0, 1]: the value loss's gradient is multiplied by this where it enters the features the policy
    head also reads (the shared torso and dense layer); the value head's own weights still learn at full
    weight. Below 1 a spike in the value error moves the policy's features less (the policy's own gradient
    is untouched); 1: the A3C paper's shared loss"""
    advantage_clip: float = 0.0
    """> 0: the advantages in the policy term are clipped to within this of 0, in training-reward units (after
    --advantage-norm's division), so that one surprising return (the -100 for leaving the playfield) pushes the
    policy no harder than a threshold-sized advantage would; 0: unclipped"""
    value_huber: float = 0.0
    """> 0: the value loss is a Huber loss with this threshold, in training-reward units (after
    --advantage-norm's division): the squared error for errors within it, growing linearly beyond, so that one
    surprising return (the -100 for leaving the playfield) sends the shared torso a value gradient no larger
    than a threshold-sized error's; 0: the squared error everywhere"""
    max_grad_norm: float = 40.0
    """the worker clips the global gradient norm to this before sending"""
    reward_scale: float = 0.1
    """training rewards are multiplied by this (episode returns and evaluation always use the raw reward)"""
    advantage_norm: Literal["none", "running"] = "none"
    """running: each worker divides the advantages and the value error by a running RMS of its advantages
    once that exceeds 1, so the policy, value and entropy terms keep the weights they start with as the
    returns grow; none: raw"""

    # Double DQN (--algo ddqn)
    replay_capacity: int = 50_000
    """ddqn: agent steps each worker's replay memory holds, one 96x96 uint8 frame each (the stacks are rebuilt
    by index): 9,231 bytes a step with its action, reward and flags, 0.46 GB a worker at 50,000"""
    learning_starts: int = 5_000
    """ddqn: agent steps a worker's memory holds before it sends its first gradient (until then its messages
    carry its frames and episodes, and rank 0 steps nothing)"""
    batch_size: int = 32
    """ddqn: transitions sampled from the worker's memory for each gradient"""
    train_every: int = 4
    """ddqn: agent steps a worker adds to its memory between two gradients (fewer when an episode ends)"""
    target_interval: int = 2_000
    """ddqn: parameter versions (rank 0's updates) between refreshes of the workers' target network: a worker
    copies the parameters it receives into its target whenever their version has crossed a multiple of this"""
    td_steps: int = 1
    """ddqn: the rewards summed before bootstrapping from the target network (n-step targets; 1 is Double
    DQN's own one-step target)"""
    epsilon_start: float = 1.0
    """ddqn: the probability of a uniform random action at frame 0"""
    epsilon_end: float = 0.05
    """ddqn: the probability of a uniform random action from --epsilon-frames on"""
    epsilon_frames: int = 1_000_000
    """ddqn: run frames (all workers') over which epsilon falls linearly from --epsilon-start to --epsilon-end"""
    expert_beta: float = 0.0
    """ddqn: at frame 0, the probability that a step's action is a3c.expert's, mapped onto the discrete actions,
    instead of the learner's epsilon-greedy one (the DDQN + DAgger report's online imitation: the memory holds
    the expert's driving and its rewards, which the learner's targets then read); 0: off"""
    expert_frames: int = 1_000_000
    """ddqn: run frames over which --expert-beta falls linearly to 0"""

    # Optimizer (rank 0)
    optimizer: Literal["rmsprop", "adam"] = "rmsprop"
    """optimizer held by rank 0"""
    lr: float = 0.0
    """initial learning rate; 0 chooses it from the worker count W: 1e-3 / sqrt(W - 1), at most 1e-3, and with
    --algo ddqn 1e-4 / sqrt(W - 1) (see auto_settings)"""
    lr_schedule: Literal["linear", "constant"] = "linear"
    """linear anneals the learning rate to 0 at total_frames"""
    lr_return_start: float = 0.0
    """> 0: the lr is also scaled down as the best moving average of returns R climbs past this: by
    (1000 - R) / (1000 - this), 1000 being about what a lap with every tile visited scores, and never below
    --lr-return-floor; so a policy that drives takes smaller steps whatever the frame count, as a near-
    deterministic policy is the one a full step can flip (the best, not the current, average: the scale never
    rises again after a fall); 0: the lr follows --lr-schedule alone"""
    lr_return_floor: float = 0.1
    """the smallest scale --lr-return-start applies"""
    rmsprop_alpha: float = 0.99
    """RMSProp smoothing constant"""
    optim_eps: float = 1e-5
    """epsilon added to the optimizer's denominator"""
    update_clip: float = 0.0
    """rmsprop: bound on each weight's step, in units of the lr (|g| / (sqrt(v) + eps) at most this); a weight
    whose gradient is suddenly far above its running average otherwise moves by up to 1/sqrt(1 - alpha) = 10
    lr at once; 0 = no bound"""
    conv_lr_scale: float = 1.0
    """the conv torso's step (with --torso separate, the policy's), as a fraction of the one the optimizer
    takes with the lr. RMSProp moves each weight by about the lr whatever its gradient's size, and a
    first-layer weight is read at every position of every frame, so one weight in 200 makes most of a step's
    change of the policy (runs/EXPERIMENTS.md, runs/scaling/layer_kl.py); 1: one lr for all"""

    # Model
    model: Literal["a3c", "nature"] = "a3c"
    """a3c: conv 16x8x8/4, conv 32x4x4/2 (Mnih et al. 2016); nature: the 3-conv DQN torso"""
    hidden_size: int = 256
    """units in the dense layer after the convolutions"""
    activation: Literal["relu", "leaky_relu"] = "relu"
    """nonlinearity after every conv and dense layer; leaky_relu (slope 0.01 below 0) keeps a gradient where
    ReLU has none, so a unit pushed below 0 for every input can come back"""
    policy: Literal["categorical", "beta"] = "categorical"
    """categorical: a softmax over --action-set's discrete actions; beta: a Beta distribution over each of
    CarRacing's own continuous steer, gas and brake (as PPO with a Beta policy; --action-set does not apply)"""
    torso: Literal["shared", "separate"] = "shared"
    """shared: the policy and value heads read one torso (the A3C paper's); separate: each has its own conv
    torso and dense layer, so the value error's gradient cannot change the features the policy reads (twice
    the network)"""
    norm: Literal["none", "layer"] = "none"
    """layer: LayerNorm on the dense layer's pre-activations, so each observation's 256 inputs to the
    nonlinearity have mean 0 and about half of them fire whatever one update did to the weights; none: plain
    dense layer"""
    pixel_center: float = 0.0
    """subtracted from every pixel once scaled to [0, 1], before the first conv layer; 0.5 centres them. On the
    same function, reparameterised, centring made one RMSProp step move the policy 5 times as far, not less
    (runs/EXPERIMENTS.md, runs/scaling/layer_kl.py --pixel-center); 0: pixels in [0, 1], as A3C's"""

    # Parallelism (rank 0)
    mode: Literal["async", "sync", "merge"] = "async"
    """async: A3C, rank 0 applies each gradient as it arrives; sync: A2C, rank 0 waits for one gradient from
    every worker, applies their average once and sends everyone the same parameters (no policy lag, and
    deterministic for a fixed seed); merge: async, but the gradients already waiting when rank 0 takes one
    are averaged with it into one step (fewer, better-conditioned updates, less lag counted in updates)"""
    max_lag: int = 0
    """async: drop gradients computed on parameters more than this many updates old (their frames and
    episodes still count); 0 keeps every gradient"""
    lag_scaling: Literal["none", "inverse"] = "none"
    """async: inverse divides a gradient's learning rate by its lag, as staleness-aware async SGD does (lag 0
    and 1 keep the full step)"""
    delay_compensation: float = 0.0
    """async: lambda of DC-ASGD (Zheng et al. 2017, the constant variant): a gradient computed on the weights
    w_sent is applied as g + lambda * g * g * (w_now - w_sent), a first-order correction towards the gradient
    at the weights it is applied to; 0 = off"""

    # Health
    collapse_drop: float = 300.0
    """reward-collapse guard: when the moving-average return of a full window falls this far below its best,
    rank 0 reloads best.pt's weights and optimizer state; 0 turns the guard off"""
    max_rollbacks: int = 3
    """rollbacks to the same best.pt before the guard gives up on it until a new best"""

    # Processes
    poll_interval: float = 0.001
    """seconds a rank sleeps between polls while it waits for a message, so waiting costs no core"""

    def validate(self) -> Config:
        """Raise ConfigError naming the first option whose value makes no sense."""
        positive_int = (
            "total_frames",
            "n_steps",
            "envs_per_worker",
            "action_repeat",
            "frame_stack",
            "return_window",
            "hidden_size",
            "replay_capacity",
            "batch_size",
            "train_every",
            "target_interval",
            "td_steps",
            "epsilon_frames",
            "expert_frames",
        )
        for name in positive_int:
            if getattr(self, name) < 1:
                raise ConfigError(f"{flag(name)} must be at least 1, got {getattr(self, name)}")
        if not 0 <= self.lr < float("inf"):
            raise ConfigError(
                f"--lr must be a positive finite number (or 0 to choose it from the worker count), got {self.lr}"
            )
        positive = (
            "max_grad_norm", "reward_scale", "checkpoint_interval", "log_interval", "optim_eps", "anchor_horizon",
            "conv_lr_scale",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not value > 0 or value == float("inf"):
                raise ConfigError(f"{flag(name)} must be a positive finite number, got {value}")
        for name in (
            "entropy_coef", "value_coef", "poll_interval", "collapse_drop", "update_clip", "entropy_target",
            "delay_compensation", "anchor_coef", "anchor_slack", "value_huber", "advantage_clip", "kl_limit",
            "kl_target",
        ):  # fmt: skip
            if not 0 <= getattr(self, name) < float("inf"):
                raise ConfigError(f"{flag(name)} must be a finite number >= 0, got {getattr(self, name)}")
        if self.freeze != "none" and not self.init_from:
            raise ConfigError(f"--freeze {self.freeze} keeps --init-from's weights; give --init-from CHECKPOINT")
        if not 0 <= self.pixel_center <= 1:
            raise ConfigError(f"--pixel-center must be in [0, 1], got {self.pixel_center}")
        if not 0 <= self.critic_torso_scale <= 1:
            raise ConfigError(f"--critic-torso-scale must be in [0, 1], got {self.critic_torso_scale}")
        if self.critic_torso_scale != 1 and self.torso == "separate":
            raise ConfigError(
                "--critic-torso-scale scales the value gradient into the shared torso: it needs --torso shared"
            )
        if self.freeze != "none" and self.conv_lr_scale != 1:
            raise ConfigError("--conv-lr-scale scales a step --freeze conv never takes: give one of them")
        if self.freeze != "none" and self.torso == "separate":
            raise ConfigError("--freeze conv needs --torso shared (the separate critic torso is not frozen)")
        if self.envs_per_worker > MAX_ENVS_PER_WORKER:
            raise ConfigError(f"--envs-per-worker must be at most {MAX_ENVS_PER_WORKER}, got {self.envs_per_worker}")
        if not 0 <= self.kl_target_start < LAP_RETURN:
            raise ConfigError(f"--kl-target-start must be in [0, {LAP_RETURN:g}), got {self.kl_target_start}")
        if self.kl_target_start and not self.kl_target:
            raise ConfigError("--kl-target-start sets when --kl-target acts, which is off: give --kl-target too")
        if not 0 <= self.lr_return_start < LAP_RETURN:
            raise ConfigError(f"--lr-return-start must be in [0, {LAP_RETURN:g}), got {self.lr_return_start}")
        if not 0 < self.lr_return_floor <= 1:
            raise ConfigError(f"--lr-return-floor must be in (0, 1], got {self.lr_return_floor}")
        if not 0 < self.gamma <= 1:
            raise ConfigError(f"--gamma must be in (0, 1], got {self.gamma}")
        if not 0 <= self.rmsprop_alpha < 1:
            raise ConfigError(f"--rmsprop-alpha must be in [0, 1), got {self.rmsprop_alpha}")
        if self.entropy_target and self.entropy_coef == 0:
            raise ConfigError("--entropy-target adapts --entropy-coef from where it starts; it cannot start at 0")
        if not self.anchor_coef:
            for name in ("anchor_slack", "anchor_horizon"):
                if getattr(self, name) != DEFAULTS[name]:
                    raise ConfigError(f"{flag(name)} shapes the anchor's pull, which is off: give --anchor-coef too")
        if self.update_clip and self.optimizer != "rmsprop":
            raise ConfigError(f"--update-clip bounds RMSProp's step; it does nothing with --optimizer {self.optimizer}")
        for name in ("kl_limit", "kl_target"):
            if getattr(self, name) and self.optimizer != "rmsprop":
                raise ConfigError(f"{flag(name)} predicts RMSProp's step; it cannot with --optimizer {self.optimizer}")
        if self.seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {self.seed}")
        if self.max_lag < 0:
            raise ConfigError(f"--max-lag must be >= 0 (0 keeps every gradient), got {self.max_lag}")
        for name, off in (("max_lag", 0), ("lag_scaling", "none"), ("delay_compensation", 0.0)):
            if self.mode != "async" and getattr(self, name) != off:
                raise ConfigError(f"{flag(name)} applies to --mode async only, not --mode {self.mode}")
        self.check_algo_options()
        self.check_sil_options()
        if self.critic_warmup < 0:
            raise ConfigError(f"--critic-warmup must be >= 0 frames, got {self.critic_warmup}")
        if self.max_rollbacks < 0:
            raise ConfigError(f"--max-rollbacks must be >= 0, got {self.max_rollbacks}")
        if self.resume and self.run_dir and Path(self.run_dir).resolve() != Path(self.resume).resolve():
            raise ConfigError(f"--run-dir {self.run_dir} and --resume {self.resume} name different folders")
        check_choices(self)
        return self

    def check_sil_options(self) -> None:
        if self.sil_coef < 0 and self.sil_coef != AUTO:
            raise ConfigError(
                f"--sil-coef must be >= 0 (0 is off), or -1 to choose it from the worker count, got {self.sil_coef}"
            )
        if self.sil_coef > 0 and self.policy != "categorical":
            raise ConfigError(
                f"--sil-coef: self-imitation's memory holds discrete actions, not --policy {self.policy}'s"
            )
        if not self.sil_coef:
            for name in ("sil_batch", "sil_capacity", "sil_value_coef", "sil_priority"):
                if getattr(self, name) != DEFAULTS[name]:
                    raise ConfigError(f"{flag(name)} shapes self-imitation, which is off: give --sil-coef too")
            return
        if self.sil_batch < 1:
            raise ConfigError(f"--sil-batch must be >= 1, got {self.sil_batch}")
        # a whole episode (at most 1,000 agent steps) and its stacks must fit in each env's share
        if self.sil_capacity // self.envs_per_worker < 1000 + self.frame_stack:
            raise ConfigError(
                f"--sil-capacity must give each of the {self.envs_per_worker} envs at least "
                f"{1000 + self.frame_stack} steps, got {self.sil_capacity}"
            )
        for name in ("sil_value_coef", "sil_priority"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{flag(name)} must be >= 0, got {getattr(self, name)}")

    def check_algo_options(self) -> None:
        """Refuse an option of the other algorithm (one set away from its default), and DDQN's own bounds."""
        others = DDQN_ONLY if self.algo == "a3c" else A3C_ONLY
        for name in others:
            # a DDQN run's config from before self-imitation's weight was chosen from W says 0, the default then
            if getattr(self, name) != DEFAULTS[name] and not (name == "sil_coef" and self.sil_coef == 0):
                raise ConfigError(
                    f"{flag(name)} is an option of --algo {'ddqn' if self.algo == 'a3c' else 'a3c'}, not of --algo {self.algo}"
                )
        if self.algo != "ddqn":
            return
        if not self.expert_beta and self.expert_frames != DEFAULTS["expert_frames"]:
            raise ConfigError("--expert-frames sets how long --expert-beta lasts, which is off: give --expert-beta too")
        for name in ("epsilon_start", "epsilon_end", "expert_beta"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"{flag(name)} is a probability, in [0, 1]; got {getattr(self, name)}")
        if self.learning_starts < self.batch_size:
            raise ConfigError(
                f"--learning-starts must be at least --batch-size ({self.batch_size}) steps, got {self.learning_starts}"
            )
        if self.replay_capacity < self.learning_starts + self.frame_stack + self.td_steps:
            raise ConfigError(
                f"--replay-capacity must hold --learning-starts ({self.learning_starts}) steps and a stack and "
                f"target more, got {self.replay_capacity}"
            )

    def resolved_run_dir(self) -> Path:
        if self.resume:
            return Path(self.resume)
        if self.run_dir:
            return Path(self.run_dir)
        return Path("runs") / f"{self.env_id}__{time.strftime('%Y%m%d-%H%M%S')}"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Config:
        """Build a Config from a saved dict; keys this version does not know are an error."""
        data = {RENAMED.get(k, k): v for k, v in data.items()}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"saved config has options this version does not know: {', '.join(unknown)}")
        # Options a saved config may predate, at the value every run before them had, whatever the default now.
        return cls(**{**PREDATED, **data})


# Options that only one algorithm reads: given to the other, they are refused (Config.check_algo_options).
A3C_ONLY = (
    "n_steps", "envs_per_worker", "entropy_coef", "entropy_target", "anchor_coef", "anchor_horizon",
    "anchor_slack", "kl_limit", "kl_target", "kl_target_start", "critic_warmup", "value_coef", "advantage_clip",
    "value_huber", "advantage_norm", "policy", "torso", "critic_torso_scale", "sil_coef", "sil_batch",
    "sil_capacity", "sil_value_coef", "sil_priority",
)  # fmt: skip
DDQN_ONLY = (
    "replay_capacity", "learning_starts", "batch_size", "train_every", "target_interval", "td_steps",
    "epsilon_start", "epsilon_end", "epsilon_frames", "expert_beta", "expert_frames",
)  # fmt: skip

# Options that had another name before, as config.json and the CLI may still give them: {old: now}.
RENAMED = {"total_steps": "total_frames"}
DEFAULTS = {f.name: f.default for f in dataclasses.fields(Config)}
PREDATED = {
    "delay_compensation": 0.0,
    "activation": "relu",
    "norm": "none",
    "torso": "shared",
    "policy": "categorical",
    "update_clip": 0.0,
    "entropy_target": 0.0,
    "anchor_coef": 0.0,
    "anchor_horizon": 100.0,
    "anchor_slack": 0.0,
    "value_huber": 0.0,
    "advantage_clip": 0.0,
    "lr_return_start": 0.0,
    "lr_return_floor": 0.1,
    "envs_per_worker": 1,
    "init_from": "",
    "freeze": "none",
    "kl_limit": 0.0,
    "kl_target": 0.0,
    "kl_target_start": 0.0,
    "critic_warmup": 0,
    "critic_torso_scale": 1.0,
    "pixel_center": 0.0,
    "conv_lr_scale": 1.0,
    "algo": "a3c",
    "colors": "stock",
    "sil_coef": 0.0,
    "sil_batch": 32,
    "sil_capacity": 50_000,
    "sil_value_coef": 0.01,
    "sil_priority": 0.6,
}


def check_choices(options) -> None:
    """Raise ConfigError for the first Literal-typed field of the dataclass `options` whose value is not one of
    its choices (argparse checks the CLI; this checks a config read back from a file or a message)."""
    for name, hint in typing.get_type_hints(type(options)).items():
        if typing.get_origin(hint) is Literal and getattr(options, name) not in typing.get_args(hint):
            choices = ", ".join(typing.get_args(hint))
            raise ConfigError(f"{flag(name)} must be one of {choices}, got {getattr(options, name)!r}")


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def field_docs(cls=Config) -> dict[str, str]:
    """The docstring under each dataclass field, read from the source (CleanRL style)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for node, following in itertools.pairwise(body):
        is_doc = isinstance(following, ast.Expr) and isinstance(getattr(following, "value", None), ast.Constant)
        if isinstance(node, ast.AnnAssign) and is_doc:
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(prog: str = "a3c.train", defaults: bool = True) -> argparse.ArgumentParser:
    """The CLI, one flag per Config field; without defaults, parsing returns only the options given."""
    parser = new_parser(
        prog, "A3C on CarRacing over MPI. Rank 0 applies gradients; ranks 1..N-1 are workers.", defaults
    )
    add_fields(parser, Config, defaults=defaults)
    return parser


def new_parser(prog: str, description: str, defaults: bool = True) -> argparse.ArgumentParser:
    parser = _Parser(
        prog=prog,
        description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        argument_default=None if defaults else argparse.SUPPRESS,
    )
    # So that `--lr -1e-3` reads as a negative number (and is refused as such), not as an unknown option.
    parser._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
    return parser


def add_fields(parser: argparse.ArgumentParser, cls, names=None, defaults: bool = True) -> None:
    """One flag per field of the dataclass cls (or of those in `names`), its help the field's docstring."""
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if names is not None and f.name not in names:
            continue
        hint = hints[f.name]
        kwargs: dict = {"help": docs[f.name], "dest": f.name}
        if defaults:
            kwargs["default"] = f.default
        if typing.get_origin(hint) is Literal:
            kwargs["choices"] = typing.get_args(hint)
            kwargs["type"] = str
        else:
            kwargs["type"] = hint
        old = [flag(o) for o, now in RENAMED.items() if now == f.name] if cls is Config else []
        parser.add_argument(flag(f.name), *old, **kwargs)


def parse_args(argv: list[str] | None = None) -> Config:
    """Parse and validate a command line; raises ConfigError on a value that makes no sense."""
    args = build_parser().parse_args(argv)
    return Config(**vars(args)).validate()


def given_options(argv: list[str]) -> dict:
    """The options a command line sets explicitly, as Config field names and parsed values."""
    return vars(build_parser(defaults=False).parse_args(argv))


# Options that decide the network's shape or its inputs and outputs: a checkpoint only fits its own.
NETWORK_OPTIONS = ("algo", "model", "hidden_size", "frame_stack", "action_set", "torso", "norm", "policy")


def resumed_config(run_dir: Path, given: dict) -> tuple[Config, dict]:
    """The saved config of run_dir with the options given on the command line applied, and those changes.

    Raises ConfigError for a folder that holds no run, and for a change the checkpoint cannot follow.
    """
    path = run_dir / "config.json"
    if not run_dir.is_dir():
        raise ConfigError(f"--resume {run_dir}: no such run folder")
    if not (run_dir / "checkpoints" / "last.pt").is_file():
        raise ConfigError(f"--resume {run_dir}: it holds no checkpoints/last.pt to continue from")
    try:
        saved = Config.from_dict(json.loads(path.read_text())["config"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"--resume {run_dir}: cannot read {path.name} ({e})") from None
    changes = {}
    for name, value in given.items():
        if name in ("resume", "run_dir") or getattr(saved, name) == value:
            continue
        if name in ("init_from", "freeze"):
            raise ConfigError(f"{flag(name)} cannot change on --resume: the run started with {getattr(saved, name)!r}")
        if name in NETWORK_OPTIONS:
            raise ConfigError(
                f"{flag(name)} cannot change on --resume: the checkpoint's network was built with "
                f"{flag(name)} {getattr(saved, name)}"
            )
        changes[name] = {"was": getattr(saved, name), "now": value}
    merged = dataclasses.replace(saved, **{k: v["now"] for k, v in changes.items()})
    merged.resume, merged.run_dir = str(run_dir), str(run_dir)
    return merged.validate(), changes


def check_run_dir(run_dir: Path) -> None:
    """Refuse to mix two runs in one folder."""
    if run_dir.exists() and (any(run_dir.glob("events.out.tfevents.*")) or (run_dir / "config.json").exists()):
        raise ConfigError(f"--run-dir {run_dir} already holds a run; continue it with --resume {run_dir}")
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--run-dir {run_dir} exists and is not a folder")
    if not run_dir.exists():
        # Every rank would otherwise fail on its own, after mpirun has started them all. Making (and removing)
        # a folder where the run's would go proves it can be made, and leaves nothing behind.
        parent = run_dir.absolute().parent
        while not parent.exists():
            parent = parent.parent
        try:
            if not parent.is_dir():
                raise NotADirectoryError(f"{parent} is not a folder")
            Path(tempfile.mkdtemp(prefix=".a3c-probe-", dir=parent)).rmdir()
        except OSError as e:
            raise ConfigError(f"--run-dir {run_dir} cannot be created ({e.strerror or e})") from None


def write_config(
    cfg: Config, run_dir: Path, world_size: int, resumed_at: int | None = None, changes=None, auto=None, init=None
):
    """config.json: the config in force, the seeds, which values were chosen from the worker count, what the
    network of --init-from had cost (`init_record`), and on a resume a record of where and what changed."""
    path = run_dir / "config.json"
    resumes, saved = [], {}
    if resumed_at is not None:
        saved = json.loads(path.read_text()) if path.exists() else {}
        resumes = saved.get("resumes", [])
        seeds = {r: worker_seed(cfg.seed, r, resumed_at) for r in range(1, world_size)}
        resumes.append({"frames": resumed_at, "changes": changes or {}, "world_size": world_size, "seeds": seeds})
    data = {
        "config": cfg.to_dict(),
        "world_size": world_size,
        "seeds": {"master": cfg.seed, "workers": {str(r): worker_seed(cfg.seed, r) for r in range(1, world_size)}},
        "auto": saved.get("auto", {}) if auto is None else auto,
        "init_from": saved.get("init_from", {}) if init is None else init,
        "resumes": resumes,
    }
    write_json(path, data, indent=2)


def init_record(path: Path, state: dict) -> dict:
    """What the network a run starts from cost: the env frames it was trained or pretrained on and the seconds
    that took, from its checkpoint. a3c.tools.efficiency counts those frames in the run's budget."""
    return {
        "checkpoint": str(path),
        "pretrained": "pretrain" in state,
        "frames": int(state.get("frames", 0)),
        "trained_seconds": float(state.get("trained_seconds", 0.0)),
    }


def write_json(path: Path, data, indent: int | None = None) -> None:
    """Write through a temporary file renamed over `path`, so a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=indent) + "\n")
    tmp.replace(path)


# The learning rate 2 workers train well with (runs/reference), and what it becomes for W workers. A gradient
# computed while W - 1 others were applied is stale by about W - 1 steps of this size, so the step shrinks as
# the lag grows. The square root, not 1/lag, because 1/lag measured slower than the full step at 15 workers,
# and 1e-3 / sqrt(14) ~ 2.7e-4 is where the measured optimum at 15 workers lay (runs/baseline/lag-w15).
BASE_LR = 1e-3
# Double DQN's, by the same rule: about the lr DQN implementations step a minibatch of 32 with.
BASE_LR_DDQN = 1e-4


# Self-imitation for W workers. At 16, with 15 gradients of lag, --sil-coef 1 was the one recipe measured to
# reach a moving average of 800 (the plain one stalled under 500); at 2 it removed the falls but reached 800
# 0.7-1.3 M frames later than the plain recipe with the guard, at 1 or at 0.3 (runs/EXPERIMENTS.md, "--sil-coef").
# So it is on where the lag is, from SIL_FROM_WORKERS, at the weight measured at 16.
SIL_COEF = 1.0
SIL_FROM_WORKERS = 4
AUTO = -1.0  # the value of an option whose default is "chosen from the worker count" where 0 is a real choice


def auto_settings(cfg: Config, workers: int) -> dict:
    """The values chosen from the worker count for the options left to it (lr 0, sil_coef -1): {field: value}."""
    chosen = {}
    lag = max(1.0, (workers - 1) ** 0.5)
    if cfg.lr == 0:
        chosen["lr"] = (BASE_LR_DDQN if cfg.algo == "ddqn" else BASE_LR) / lag
    if cfg.sil_coef == AUTO and cfg.algo == "a3c":
        on = workers >= SIL_FROM_WORKERS and cfg.policy == "categorical"
        chosen["sil_coef"] = SIL_COEF if on else 0.0
    return chosen


def describe_auto(chosen: dict, workers: int) -> str:
    settings = ", ".join(f"{flag(k)} {v:,}" if isinstance(v, int) else f"{flag(k)} {v:.3g}" for k, v in chosen.items())
    return f"chosen for {workers} workers: {settings} (give the option to set it yourself)"


# Training env seeds live at or above this, test seeds (a3c.evaluate) below it, so that a policy is never scored
# on a track it trained on, whatever the run's seed, rank count or resume point.
TRAIN_SEEDS_FROM = 2**31


def worker_seed(seed: int, rank: int, start_frame: int = 0, restart: int = 0, env: int = 0) -> int:
    """Rank r's seed for its env, its action space and torch, in [2**31, 2**32); `env` > 0 for its other envs
    (--envs-per-worker).

    A resumed run draws again from the frame it resumed at, so it does not replay its first episodes; an env
    rebuilt after a failure draws from its restart count. A hash, not a sum: seed + 10,000 * rank + resume frame put
    a run resumed near 990 k frames onto the test seeds from 1,000,000 up.
    """
    key = f"{seed}:{rank}:{start_frame}:{restart}{f':{env}' if env else ''}".encode()
    draw = int.from_bytes(hashlib.sha256(key).digest()[:8], "little")
    return TRAIN_SEEDS_FROM + draw % TRAIN_SEEDS_FROM


def hparams_markdown(cfg: Config) -> str:
    rows = "\n".join(f"|{k}|{v}|" for k, v in cfg.to_dict().items())
    return "|param|value|\n|-|-|\n" + rows


def preflight(argv: list[str]) -> Config:
    """The config a command line means, checked as far as possible without torch or MPI."""
    cfg = parse_args(argv)
    if cfg.resume:
        cfg, _ = resumed_config(Path(cfg.resume), given_options(argv))
    else:
        check_run_dir(cfg.resolved_run_dir())
    return cfg


def main(argv: list[str] | None = None) -> int:
    """Check a training command line without starting MPI (mpirun.sh calls this first).

    With --print-run-dir first, also prints the folder the run will use, which mpirun.sh needs to resume it.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    print_dir = argv[:1] == ["--print-run-dir"]
    try:
        cfg = preflight(argv[1:] if print_dir else argv)
    except ConfigError as e:
        print(f"a3c.train: error: {e}", file=sys.stderr)
        return 2
    if print_dir:
        print(cfg.resolved_run_dir())
    return 0


if __name__ == "__main__":
    sys.exit(main())
