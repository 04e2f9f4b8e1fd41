"""The one training configuration: CLI flags, config.json and tensorboard hparams all come from `Config`.

Beside it: its rules (a3c.checks), the values chosen from the worker count (a3c.auto) and the run folder's
records (a3c.rundir). All four import only the standard library, so `python -m a3c.rundir ARGS` can check a
command line in a few milliseconds before mpirun starts any rank.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import hashlib
import inspect
import itertools
import re
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

# The finished episodes a gradient message has room for: one per env of a worker.
MAX_ENVS_PER_WORKER = 16
MAX_ROAD_CONTRAST = (
    12  # the road band spread 12 times takes 192 of the 256 levels: 64 are left for grass, car and kerbs
)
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
    (not a resume); its network options must be this run's, except that a feed-forward network can start a
    --recurrent lstm run (the cell starts fresh)"""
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
    stall_frames: int = 0
    """training episodes end (truncated, bootstrapped from the critic) after this many env frames without a tile
    visited for the first time, as when the car has turned round and drives back over visited road; 0: never.
    Evaluation always plays the stock episode"""
    spin_frames: int = 0
    """training episodes end (terminated: no bootstrap, so the rest of the lap's value is lost where the car spun)
    once the car has faced more than 90 degrees away from the road's direction for this many env frames in a row,
    as after a spin in a hairpin taken too fast; 0: never. Evaluation always plays the stock episode"""
    after_spin: Literal["end", "drive-on"] = "end"
    """what a spin that --spin-frames counts does to a training episode. end: it ends there. drive-on: the
    return is cut there as at an end (no bootstrap), and the car drives on from where it stands with the LSTM's
    state kept, so the turn back after a real spin is trained; --spin-frames counts again once the car has faced
    the road's way, and the logged return is the whole game's. Needs --spin-frames; A3C only"""
    skip_penalty: float = 0.0
    """training rewards only: each tile the car passes without touching (behind the furthest tile reached round
    the loop) costs this many times a tile's reward on the step the car passes it, and is paid back if the car
    goes back for it, so a cut corner is priced (1 + this) times the tiles it skips, at the step of the cut;
    0: the raw reward. The logged returns stay raw, and evaluation always plays the stock episode"""
    offroad_penalty: float = 0.0
    """training rewards only: each env frame the car ends with none of its four wheels on the road costs this
    much reward (stock pays 1000/N a tile and charges 0.1 a frame), so running wide onto the grass, where a
    spin starts, is priced as it happens; 0: the raw reward. The logged returns stay raw, and evaluation always
    plays the stock episode"""
    reverse_starts: float = 0.0
    """in [0, 1): this share of training episodes begins mid-lap with the car facing back along the road behind
    it, the tiles up to there visited, as after a spin (envs.ReversedStart), so the turn back is trained where
    --spin-frames ends the episodes that spin; their returns stay out of the logged ones (they are no lap), and
    their frames count in the budget. Evaluation always plays the stock episode; 0: every episode starts stock's"""
    road_contrast: float = 1.0
    """in [1, 12]: the observation's gray levels 96-111, where the stock road lies, are spread this many times
    wider, the levels outside them squeezed (monotonically) to fit 0-255. Stock draws a tile 0, 2.55 or 5.1
    levels brighter (by its index mod 3) until the car first touches it, then plain road grey: a faint stripe
    that tells the road not yet driven from the road behind, as when the car faces the wrong way after a spin.
    Training and evaluation both see it, so it is part of the policy; it is tuned to the stock colours, so not
    with --colors random. 1: gymnasium's grayscale unchanged"""
    action_set: Literal["default", "stock5", "graded"] = "default"
    """discrete actions: default = accelerate, brake (0.8), left, right; stock5 = gymnasium's discrete CarRacing
    set; graded = the default's four, then coast, half gas and a soft brake (0.3)"""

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
    gae_lambda: float = 1.0
    """in [0, 1]: the value targets are GAE(lambda)'s returns over each rollout, so the policy's advantages are
    GAE's, weighting the k-step returns by lambda**k; 1: each step's return runs to the rollout's end, A3C's own"""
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
    it (see auto_settings): 1 at any worker count, and off with --policy beta (where it holds the continuous
    actions but has not been trained with from scratch; give it to turn it on) or --algo ddqn"""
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
    """initial learning rate; 0 chooses it from the worker count W: 1e-3 / sqrt(W - 1), at most 1e-3, and at
    most 1e-3 / sqrt(3) with self-imitation on; 1e-3 / sqrt(3) at any W with --gradient-at latest and
    self-imitation; with --algo ddqn 1e-4 / sqrt(W - 1) (see auto_settings)"""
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
    recurrent: Literal["none", "lstm"] = "none"
    """lstm: an LSTM cell on the dense layer's features, its output added to them before the heads, its state
    carried from step to step of an episode (zeroed at each reset) and, in the gradient, through a rollout's
    steps from the state the rollout began with (truncated back-propagation through time); so the policy can
    remember what the frame stack no longer shows, such as which way the road ran before a spin. none: the
    policy reads the frame stack alone"""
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

    gradient_at: Literal["auto", "acting", "latest"] = "auto"
    """auto chooses it (see auto_settings): latest with --algo a3c in --mode async, acting otherwise. async:
    acting computes each gradient at the weights its rollout was acted with, as A3C does, so it
    reaches rank 0 about W - 1 updates after those weights; latest: after its rollout the worker asks rank 0
    for the current weights and computes the gradient at them, the policy term weighted by the truncated
    importance ratio min(1, pi_now(a|s) / pi_acted(a|s)) (IMPALA's rho-bar of 1), so the gradient itself is
    late only by the updates applied during its backward pass, and the staleness moves to the data, where the
    ratio corrects it (one more round trip per gradient)"""

    # Health
    collapse_drop: float = 300.0
    """reward-collapse guard: when the moving-average return of a full window falls this far below its best,
    rank 0 reloads best.pt's weights and optimizer state; 0 turns the guard off"""
    max_rollbacks: int = 3
    """rollbacks to the same best.pt before the guard gives up on it until a new best"""

    # Processes
    poll_interval: float = 0.001
    """seconds a rank sleeps between polls while it waits for a message, so waiting costs no core"""
    wake: Literal["doorbell", "poll"] = "doorbell"
    """how rank 0 waits for the next message. doorbell: each worker on rank 0's host writes a byte to a pipe
    before it sends, and rank 0 sleeps until one comes (a job spanning hosts polls); poll: rank 0 tests every
    --poll-interval, as the workers do"""

    def validate(self) -> Config:
        """Raise ConfigError naming the first option whose value makes no sense (the rules: a3c/checks.py)."""
        from a3c import checks  # it reads this module's DEFAULTS, so it is imported once they exist

        checks.validate(self)
        return self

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


# Options that had another name before, as config.json and the CLI may still give them: {old: now}.
RENAMED = {"total_steps": "total_frames"}
DEFAULTS = {f.name: f.default for f in dataclasses.fields(Config)}
PREDATED = {
    "wake": "poll",
    "delay_compensation": 0.0,
    "gradient_at": "acting",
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
    "stall_frames": 0,
    "spin_frames": 0,
    "after_spin": "end",
    "skip_penalty": 0.0,
    "offroad_penalty": 0.0,
    "road_contrast": 1.0,
    "reverse_starts": 0.0,
    "gae_lambda": 1.0,
    "recurrent": "none",
}


AUTO = (
    -1.0
)  # the value of an option whose default is "chosen from the worker count" (a3c.auto) where 0 is a real choice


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
