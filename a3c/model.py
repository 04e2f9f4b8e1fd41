"""The actor-critic network, and its parameters and gradients laid out as two flat float32 vectors."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.distributions import Beta, Categorical, Independent
from torch.nn import functional as F

# (out_channels, kernel, stride) per conv layer
TORSOS = {
    "a3c": ((16, 8, 4), (32, 4, 2)),
    "nature": ((32, 8, 4), (64, 4, 2), (64, 3, 1)),
}
ACTIVATIONS = {"relu": nn.ReLU, "leaky_relu": nn.LeakyReLU}  # LeakyReLU's slope below 0 is torch's 0.01


def hidden_layers(module: nn.Module) -> list[nn.Module]:
    """The activation modules, in forward order: their outputs are the hidden units."""
    return [m for m in module.modules() if isinstance(m, tuple(ACTIVATIONS.values()))]


def units_fired(out: torch.Tensor) -> torch.Tensor:
    """Per unit of one hidden layer's output over a batch: positive on at least one observation (a conv
    channel: at any position)."""
    positive = out.detach() > 0
    return (positive.flatten(2).any(2) if positive.dim() > 2 else positive).any(0)


def policy_distribution(out: torch.Tensor, policy: str = "categorical"):
    """The policy head's output as a distribution over actions.

    categorical: a softmax over the discrete actions. beta: one Beta distribution per action dimension, over
    [0, 1] (envs maps it onto CarRacing's steer, gas and brake), its two concentrations softplus + 1 so that
    both stay above 1: the density is then unimodal and finite at the bounds, as in PPO with a Beta policy.
    """
    if policy == "beta":
        return Independent(Beta(*beta_concentrations(out)), 1)
    return Categorical(logits=out)


def sample_action(out: torch.Tensor, policy: str = "categorical") -> torch.Tensor:
    """One action per row of the head's output, drawn with torch's global generator.

    For the softmax this is the draw Categorical(logits=out).sample() makes, without building the distribution
    object and validating its arguments: on the acting path, one observation per call, that overhead costs
    more than the draw itself.
    """
    if policy == "beta":
        return policy_distribution(out, policy).sample()
    return torch.multinomial(torch.softmax(out, -1), 1, True).squeeze(-1)


def action_log_prob(out: torch.Tensor, action: torch.Tensor, policy: str = "categorical") -> torch.Tensor:
    """log pi(action | s) per row of the head's output, without building the distribution for the softmax (for
    the same reason as sample_action: it runs on the acting path, once per step)."""
    if policy == "beta":
        return policy_distribution(out, policy).log_prob(action)
    return torch.log_softmax(out, -1).gather(-1, action.unsqueeze(-1)).squeeze(-1)


def beta_concentrations(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(alpha, beta) per action dimension: softplus + 1 of the head's two halves."""
    alpha, beta = (F.softplus(out) + 1.0).chunk(2, -1)
    return alpha, beta


def greedy_action(out: torch.Tensor, policy: str = "categorical") -> torch.Tensor:
    """The action to take when not exploring: the likeliest discrete action, or the Beta policy's mean."""
    if policy == "beta":
        alpha, beta = beta_concentrations(out)
        return alpha / (alpha + beta)
    return out.argmax(-1)


def scaled_pixels(obs: torch.Tensor, center: float = 0.0) -> torch.Tensor:
    """uint8 frames in [0, 255] -> float pixels in [-center, 1 - center], channels-last.

    oneDNN's convolutions, and above all their backward, run faster on channels-last input on CPU; the results
    are the same up to float rounding (tests/test_model.py). The bytes become floats before they are reordered:
    torch reorders four-byte elements faster than single bytes, and the values are the same."""
    x = obs.to(torch.float32, copy=True).contiguous(memory_format=torch.channels_last).div_(255.0)
    return x.sub_(center) if center else x


_SEQUENCE_LSTMS: dict[tuple[int, int], nn.LSTM] = {}
_CELL_NAMES = {
    "weight_ih_l0": "weight_ih",
    "weight_hh_l0": "weight_hh",
    "bias_ih_l0": "bias_ih",
    "bias_hh_l0": "bias_hh",
}


def run_cell(cell: nn.LSTMCell, inputs: torch.Tensor, lengths: list[int], state) -> torch.Tensor:
    """The cell's h at every row of consecutive sequences (sequence i: `lengths[i]` rows of inputs, from row i
    of state's (h, c)), the same as stepping it row by row. torch's LSTM kernel runs on the cell's own
    parameters (torch.func.functional_call), so a gradient's pass costs one call, not one Python step a row,
    and the parameters keep the cell's names in checkpoints. Acting keeps the cell itself: on a single row
    nn.LSTM is several times slower."""
    key = (cell.input_size, cell.hidden_size)
    if key not in _SEQUENCE_LSTMS:  # a template whose own parameters are never used
        _SEQUENCE_LSTMS[key] = nn.LSTM(*key)
    params = {name: getattr(cell, own) for name, own in _CELL_NAMES.items()}
    hx = (state[0][None], state[1][None])
    if len(lengths) == 1:
        out, _ = torch.func.functional_call(_SEQUENCE_LSTMS[key], params, (inputs[:, None], hx))
        return out[:, 0]
    packed = nn.utils.rnn.pack_sequence(torch.split(inputs, lengths), enforce_sorted=False)
    out, _ = torch.func.functional_call(_SEQUENCE_LSTMS[key], params, (packed, hx))
    padded, _ = nn.utils.rnn.pad_packed_sequence(out)  # (longest, sequences, hidden), in the given order
    return torch.cat([padded[:n, i] for i, n in enumerate(lengths)])


def orthogonal(layer: nn.Module, gain: float) -> nn.Module:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def features(obs_shape, model: str, hidden_size: int, act, norm: str) -> tuple[nn.Sequential, nn.Sequential]:
    """(conv torso, dense layer): observations to the hidden_size features the heads read."""
    layers, channels = [], obs_shape[0]
    for out, kernel, stride in TORSOS[model]:
        layers += [orthogonal(nn.Conv2d(channels, out, kernel, stride), np.sqrt(2)), act()]
        channels = out
    layers.append(nn.Flatten())
    torso = nn.Sequential(*layers)
    with torch.no_grad():
        flat = torso(torch.zeros(1, *obs_shape)).shape[1]
    dense = [orthogonal(nn.Linear(flat, hidden_size), np.sqrt(2))]
    if norm == "layer":
        dense.append(nn.LayerNorm(hidden_size))
    return torso, nn.Sequential(*dense, act())


class ScaleGradient(torch.autograd.Function):
    """The identity forward, bit for bit; backward multiplies the gradient by a constant."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, scale: float) -> torch.Tensor:
        ctx.scale = scale
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return grad * ctx.scale, None


class ActorCritic(nn.Module):
    """Conv torso, one dense layer, a softmax policy head and a linear value head; with torso="separate" the
    value head has a torso and dense layer of its own."""

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        n_actions: int,
        model: str = "a3c",
        hidden_size: int = 256,
        activation="relu",
        norm: str = "none",
        torso: str = "shared",
        policy: str = "categorical",
        critic_torso_scale: float = 1.0,
        pixel_center: float = 0.0,
        recurrent: str = "none",
    ):
        """n_actions: the discrete actions, or with policy="beta" the action's dimensions; critic_torso_scale:
        the factor on the value error's gradient where it enters the shared features (--critic-torso-scale);
        pixel_center: subtracted from the pixels scaled to [0, 1] (--pixel-center); recurrent="lstm": an LSTM
        cell on the dense layer's features, its output added to them before both heads (--recurrent)."""
        super().__init__()
        self.policy, self.critic_torso_scale, self.pixel_center = policy, critic_torso_scale, pixel_center
        self.torso, self.dense = features(obs_shape, model, hidden_size, ACTIVATIONS[activation], norm)
        # registered right after the dense layer, so the flat parameter order is torso, dense, LSTM, heads. The
        # heads read the features plus the cell's output: the cell's h lies in (-1, 1) and starts near 0, so read
        # alone it gave the heads too small an input to learn from in 0.4 M frames (runs/EXPERIMENTS.md); added,
        # the network starts as the feed-forward one and the cell adds what the frames do not show.
        self.memory = nn.LSTMCell(hidden_size, hidden_size) if recurrent == "lstm" else None
        # separate: the value head reads features of its own, which the value error's gradient cannot move
        # under the policy (both parameter sets still travel in one flat buffer)
        self.critic_features = (
            nn.Sequential(*features(obs_shape, model, hidden_size, ACTIVATIONS[activation], norm))
            if torso == "separate"
            else None
        )
        # Small policy weights start the policy near uniform, so early exploration is not biased.
        self.actor = orthogonal(nn.Linear(hidden_size, n_actions * (2 if policy == "beta" else 1)), 0.01)
        self.critic = orthogonal(nn.Linear(hidden_size, 1), 1.0)

    @property
    def recurrent(self) -> bool:
        return self.memory is not None

    def initial_state(self, rows: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The LSTM's (h, c) at an episode's start, one row per env; None for a network without one."""
        if self.memory is None:
            return None
        zeros = torch.zeros(rows, self.memory.hidden_size)
        return zeros, zeros.clone()

    def _heads(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.critic_features is not None:
            h_value = self.critic_features(x)
        elif self.critic_torso_scale != 1.0:
            h_value = ScaleGradient.apply(h, self.critic_torso_scale)
        else:
            h_value = h
        return self.actor(h), self.critic(h_value).squeeze(-1)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 frames in [0, 255] -> (policy logits, state value), each row on its own. A recurrent network
        needs the state each row was reached in: step() or unroll()."""
        if self.memory is not None:
            raise TypeError("a recurrent network reads an observation with its state: use step() or unroll()")
        x = scaled_pixels(obs, self.pixel_center)
        return self._heads(x, self.dense(self.torso(x)))

    def step(self, obs: torch.Tensor, state=None):
        """One step of as many envs as obs has rows: (logits, values, the LSTM's next state), from `state`
        ((h, c), one row per env; None: an episode's start). Without an LSTM the state stays None."""
        if self.memory is None:
            return (*self.forward(obs), None)
        x = scaled_pixels(obs, self.pixel_center)
        inputs = self.dense(self.torso(x))
        h, c = self.memory(inputs, state)
        return (*self._heads(x, inputs + h), (h, c))

    def unroll(self, obs: torch.Tensor, lengths, state=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(logits, values) of consecutive sequences, one per env: obs holds sum(lengths) rows, sequence i's
        `lengths[i]` rows in order, read from state row i (None: every sequence starts an episode). The
        convolutions see all rows at once; the LSTM steps through each sequence, so a row's output depends on
        the rows before it in its sequence and back-propagates into them."""
        if self.memory is None:
            return self.forward(obs)
        if sum(lengths) != len(obs):
            raise ValueError(f"the sequences' lengths add up to {sum(lengths)}, obs has {len(obs)} rows")
        x = scaled_pixels(obs, self.pixel_center)
        inputs = self.dense(self.torso(x))
        h0, c0 = self.initial_state(len(lengths)) if state is None else state
        return self._heads(x, inputs + run_cell(self.memory, inputs, list(lengths), (h0, c0)))

    def get_value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.forward(obs)[1]

    def act(self, obs: torch.Tensor, greedy: bool = False) -> torch.Tensor:
        """The action alone: what evaluation and rollouts need, without the log-prob and entropy."""
        out = self.forward(obs)[0]
        return greedy_action(out, self.policy) if greedy else sample_action(out, self.policy)

    def get_action_and_value(self, obs: torch.Tensor, action: torch.Tensor | None = None, greedy: bool = False):
        out, value = self.forward(obs)
        dist = policy_distribution(out, self.policy)
        if action is None:
            action = greedy_action(out, self.policy) if greedy else dist.sample()
        return action, dist.log_prob(action), dist.entropy(), value


class QNetwork(nn.Module):
    """Double DQN's network (--algo ddqn): the same conv torso and dense layer, and one Q value per discrete
    action."""

    def __init__(self, obs_shape, n_actions: int, model: str = "a3c", hidden_size: int = 256, activation="relu",
                 norm: str = "none", pixel_center: float = 0.0):  # fmt: skip
        super().__init__()
        self.pixel_center = pixel_center
        self.torso, self.dense = features(obs_shape, model, hidden_size, ACTIVATIONS[activation], norm)
        self.q = orthogonal(nn.Linear(hidden_size, n_actions), 1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 frames in [0, 255] -> Q values, one column per action."""
        x = scaled_pixels(obs, self.pixel_center)
        return self.q(self.dense(self.torso(x)))

    def act(self, obs: torch.Tensor, greedy: bool = True) -> torch.Tensor:
        """The greedy action on Q (a Q network has no distribution to sample; exploration is the worker's
        epsilon)."""
        return self.forward(obs).argmax(-1)


def build_model(cfg, obs_shape: tuple[int, ...], n_actions: int) -> ActorCritic | QNetwork:
    if getattr(cfg, "algo", "a3c") == "ddqn":
        return QNetwork(obs_shape, n_actions, cfg.model, cfg.hidden_size, cfg.activation, cfg.norm, cfg.pixel_center)
    return ActorCritic(
        obs_shape, n_actions, cfg.model, cfg.hidden_size, cfg.activation, cfg.norm, cfg.torso, cfg.policy,
        cfg.critic_torso_scale, cfg.pixel_center, getattr(cfg, "recurrent", "none"),
    )  # fmt: skip


def flatten_parameters(module: nn.Module, params: np.ndarray, grads: np.ndarray) -> None:
    """Make every parameter and its .grad a view into the float32 arrays `params` and `grads`.

    The arrays are the MPI message buffers, so sending parameters or gradients is one buffer call with no
    packing, and an optimizer step on the module updates `params` in place. Autograd accumulates into an
    existing .grad in place, so zero `grads` before each backward instead of setting grads to None.
    """
    tensors = list(module.parameters())
    total = sum(p.numel() for p in tensors)
    if params.shape != (total,) or grads.shape != (total,):
        raise ValueError(f"buffers must hold {total} floats, got {params.shape} and {grads.shape}")
    flat_p, flat_g = torch.from_numpy(params), torch.from_numpy(grads)
    offset = 0
    for p in tensors:
        n = p.numel()
        flat_p[offset : offset + n].copy_(p.data.reshape(-1))
        p.data = flat_p[offset : offset + n].view_as(p)
        p.grad = flat_g[offset : offset + n].view_as(p)
        offset += n
    flat_g.zero_()


def torso_size(model: ActorCritic) -> int:
    """How many leading elements of the flat parameter vector are the conv torso's: it comes first in the
    parameter order, so --freeze and --conv-lr-scale act on one leading slice."""
    torso = list(model.torso.parameters())
    assert all(a is b for a, b in zip(torso, model.parameters())), "the torso must lead the parameter order"
    return sum(p.numel() for p in torso)


def frozen_size(model: ActorCritic, freeze: str) -> int:
    """How many leading elements of the flat parameter vector --freeze keeps fixed (so rank 0's optimizer can
    hold the rest as one slice)."""
    return 0 if freeze == "none" else torso_size(model)


def freeze_layers(model: ActorCritic, freeze: str) -> None:
    """Stop autograd at the frozen layers, so a worker's backward pass skips them; their gradient stays 0."""
    if freeze == "conv":
        for p in model.torso.parameters():
            p.requires_grad_(False)


def num_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def shadow_model(cfg, obs_shape: tuple[int, ...], n_actions: int) -> tuple[ActorCritic, np.ndarray]:
    """A second network of cfg's shape that only reads its weights from the flat array returned with it (no
    gradient), built without drawing from torch's global generator, whose stream the worker's actions use."""
    with torch.random.fork_rng(devices=[]):
        model = build_model(cfg, obs_shape, n_actions)
    n = num_parameters(model)
    weights = np.zeros(n, dtype=np.float32)
    flatten_parameters(model, weights, np.zeros(n, dtype=np.float32))
    model.requires_grad_(False)
    return model, weights
