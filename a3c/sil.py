"""Self-imitation (--sil-coef): each worker replays its own past steps whose return beat the critic's value.

Oh et al. 2018 (Self-Imitation Learning) add to A2C's loss, on transitions (s, a, R) sampled from a memory of
the agent's own episodes, with R the discounted return that followed:

    sil loss = -log pi(a|s) * (R - V(s))+  +  value_coef * (R - V(s))+ ** 2 / 2

Only steps that turned out better than the critic expects are imitated, and the critic is pulled up to them,
never down. This is aimed at the fall this project's runs end in (runs/EXPERIMENTS.md): a policy that has
stopped driving earns a return the critic predicts well, so its advantages are near 0 and the policy gradient
of the action it no longer takes, (1 - pi) * pi, vanishes with pi. The memory still holds the episodes it drove
in; their returns are far above the fallen critic's values, and the imitation gradient of a stored action,
onehot(a) - pi, does not vanish as that action's probability does.

The memory is one a3c.dqn.ReplayMemory per env (single uint8 frames, stacks rebuilt by index). A step becomes
sampleable when its episode ends and its return is known: 0 after a termination; after a truncation the
critic's value of the real last observation, as the n-step returns do. Steps are drawn in proportion to
((R - V)+ + EPS) ** --sil-priority, with (R - V)+ refreshed each time a step is drawn, as in prioritized
replay; a new step starts at the largest weight held, so it is seen soon. The weights are stored already
raised to the power, so a draw costs no pass of pow over the memory.

The memories are what a worker has learned from that the network has not absorbed yet, so a run stopped in
order before its budget (Ctrl-C, a scheduler's signal, a failed worker) keeps each rank's in
checkpoints/sil-rank<R>.npz when the disk has room for every worker's beside DISK_RESERVE, and --resume
reads it back. A memory file is used once: a later resume from a kill -9 finds none and starts empty, rather
than reading memories older than last.pt.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from a3c.dqn import ReplayMemory
from a3c.loss import nstep_returns
from a3c.model import policy_distribution

EPS = 1e-3  # keeps every sampleable step drawable once its (R - V)+ is 0
# what the memory files leave free on their disk: rank 0's summary and events are written after them, and a
# full disk would cost the host's other writers too
DISK_RESERVE = 2**30


def memory_path(run_dir, rank: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"sil-rank{rank}.npz"


class EpisodeMemory:
    """One env's steps and, once their episode has ended, their returns and priorities."""

    # beside the ring's own: each step's return, and its draw weight, ((R - V)+ + EPS) ** --sil-priority (0: not
    # sampleable: no return yet, overwritten, or no action)
    SLOT: ClassVar[dict] = {"returns": np.float32, "priority": np.float64}

    def __init__(
        self, capacity: int, frame_shape: tuple[int, ...], stack: int, seed: int, action_shape=(), state_size: int = 0
    ):
        """state_size: an LSTM's units (--recurrent): each step also keeps the (h, c) it was acted in."""
        self.memory = ReplayMemory(capacity, frame_shape, stack, seed, action_shape)
        self.returns = np.zeros(capacity, dtype=self.SLOT["returns"])
        self.priority = np.zeros(capacity, dtype=self.SLOT["priority"])
        self.states = np.zeros((2, capacity, state_size), dtype=np.float32) if state_size else None
        self.pending: list[int] = []  # logical slots of the episode still running
        self.episode_start = True

    @classmethod
    def slot_bytes(cls, frame_shape: tuple[int, ...], action_shape=(), state_size: int = 0) -> int:
        fields = sum(np.dtype(d).itemsize for d in cls.SLOT.values())
        return ReplayMemory.slot_bytes(frame_shape, action_shape) + fields + 2 * 4 * state_size

    @property
    def nbytes(self) -> int:
        held = self.memory.nbytes + self.returns.nbytes + self.priority.nbytes
        return held + (0 if self.states is None else self.states.nbytes)

    def _observe(self, frame_stack: np.ndarray, first: bool) -> int:
        memory = self.memory
        slot = memory.added
        memory.observe(frame_stack, first)
        self.priority[slot % memory.capacity] = 0.0
        # the oldest slots' stacks reach back into frames just overwritten
        for old in range(slot - memory.capacity + 1, slot - memory.capacity + memory.stack):
            if old >= 0:
                self.priority[old % memory.capacity] = 0.0
        return slot

    def add(self, obs, actions, rewards, ended: bool, bootstrap: float, gamma: float, start_priority: float,
            states=None, cut: bool = False):  # fmt: skip
        """A segment: observations (one more than its actions), actions, scaled rewards; ended: its last
        observation is its episode's last, and bootstrap is that episode's return after it; states: with an
        LSTM, the (h, c) each action was taken in, a row per action; cut: the return ended there but the
        episode drives on (--after-spin drive-on), so the next segment begins at this one's last observation,
        in the same frame stack."""
        memory = self.memory
        for t in range(len(actions)):
            slot = self._observe(obs[t], first=self.episode_start and t == 0)
            memory.acted_on(actions[t], rewards[t], terminated=False)
            if self.states is not None:
                self.states[:, slot % memory.capacity] = states[0][t], states[1][t]
            self.pending.append(slot)
        self.episode_start = False
        if not ended:
            return
        if not cut:  # after a cut, the next segment stores this observation with the action taken from it
            self._observe(obs[len(actions)], first=False)  # the episode's last observation: no action
        slots = np.array(self.pending, dtype=np.int64)
        if len(slots):
            where = slots % memory.capacity
            self.returns[where] = nstep_returns(memory.rewards[where], bootstrap, gamma)
            self.priority[where] = start_priority
        self.pending, self.episode_start = [], not cut


class SelfImitation:
    """A worker's memory of its own episodes, and the self-imitation loss on a batch drawn from it."""

    def __init__(self, cfg, frame_shape: tuple[int, ...], stack: int, envs: int, seed: int, action_shape=()):
        """action_shape: the env's action space's, () for a discrete action, (3,) for --policy beta's."""
        self.cfg = cfg
        per_env = cfg.sil_capacity // envs
        size = state_size(cfg)
        self.memories = [EpisodeMemory(per_env, frame_shape, stack, seed + j, action_shape, size) for j in range(envs)]
        self.rng = np.random.default_rng(seed)
        self.max_priority = 1.0  # the largest draw weight given so far: a new step's

    @property
    def nbytes(self) -> int:
        return sum(m.nbytes for m in self.memories)

    def add(self, j: int, obs, actions, rewards, ended: bool, bootstrap: float, states=None, cut: bool = False) -> None:
        self.memories[j].add(obs, actions, rewards, ended, bootstrap, self.cfg.gamma, self.max_priority, states, cut)

    def step(self, model, segments, bootstraps):
        """Store a rollout's segments (bootstraps: the critic's value of each one's last observation), then
        (the self-imitation loss on a batch drawn from the memory, with its graph, and the share of the batch
        imitated), or (None, 0.0) while nothing is sampleable."""
        for j, (segment, value) in enumerate(zip(segments, bootstraps)):
            bootstrap = 0.0 if segment.terminated else float(value)
            self.add(
                j, segment.obs, segment.actions, segment.rewards, segment.ended, bootstrap, segment.states, segment.cut
            )
        drawn = self.sample(self.cfg.sil_batch)
        if drawn is None:
            return None, 0.0
        obs, actions, returns, states = self.batch(*drawn)
        # an LSTM reads each drawn step from the state it was acted in, as the acting weights left it (R2D2's
        # stored state); the weights since then would have left a slightly different one
        logits, values = model(obs) if states is None else model.step(obs, states)[:2]
        loss, share = sil_loss(logits, values, actions, returns, self.cfg.sil_value_coef, self.cfg.policy)
        self.reprioritize(*drawn, (returns - values.detach()).clamp(min=0.0).numpy())
        return loss, share

    def _arrays(self, frames: int) -> dict:
        """What save() writes: each ring's filled slots (a ring that has not wrapped holds its steps in its
        first slots) and what load() needs to put them back."""
        arrays = {"frames_trained": np.array(frames), "max_priority": np.array(self.max_priority)}
        for j, m in enumerate(self.memories):
            filled = len(m.memory)
            for name in ReplayMemory.ARRAYS:
                arrays[f"m{j}_{name}"] = getattr(m.memory, name)[:filled]
            arrays[f"m{j}_added"] = np.array(m.memory.added)
            arrays[f"m{j}_capacity"] = np.array(m.memory.capacity)
            arrays[f"m{j}_stack"] = np.array(m.memory.stack)
            arrays[f"m{j}_returns"], arrays[f"m{j}_priority"] = m.returns[:filled], m.priority[:filled]
            if m.states is not None:
                arrays[f"m{j}_states"] = m.states[:, :filled]
        return arrays

    def file_bytes(self) -> int:
        """The bytes save() would write now, less the npz format's headers (a few hundred an array)."""
        return sum(a.nbytes for a in self._arrays(0).values())

    def save(self, path: Path, frames: int) -> int:
        """Write every memory's filled slots to path, uncompressed (frames of road compress, but a stop should
        not wait on zlib), through a temporary file so that a write cut short leaves no file; returns its
        bytes."""
        arrays = self._arrays(frames)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")  # the name rank 0 clears at start if a writer died
        try:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path.stat().st_size

    def load(self, path: Path) -> int:
        """Restore what save() wrote; returns the run frame it was saved at. The episodes that were still
        running stay unsampleable (their returns never came) and the next step starts a new episode, as the
        resumed envs do. ValueError, with nothing changed, if the file does not fit these memories."""
        with np.load(path) as saved:
            data = {k: saved[k] for k in saved.files}
        held = sum(k.endswith("_added") for k in data)
        if held != len(self.memories):
            raise ValueError(f"it holds {held} env memories, this worker has {len(self.memories)}")
        for j, m in enumerate(self.memories):
            frames_held = data[f"m{j}_frames"]
            # files written before partial saves hold the whole ring (and no capacity), filled or not
            whole = f"m{j}_capacity" not in data
            capacity = len(frames_held) if whole else int(data[f"m{j}_capacity"])
            shape, stack = (capacity, *frames_held.shape[1:]), int(data[f"m{j}_stack"])
            if shape != m.memory.frames.shape or stack != m.memory.stack:
                raise ValueError(
                    f"it holds {shape} frames in stacks of {stack}, this worker {m.memory.frames.shape} in stacks "
                    f"of {m.memory.stack} (--sil-capacity changed?)"
                )
            actions_held, actions_here = data[f"m{j}_actions"], m.memory.actions
            if actions_held.shape[1:] != actions_here.shape[1:] or actions_held.dtype != actions_here.dtype:
                raise ValueError(
                    f"it holds actions of shape {actions_held.shape[1:]} ({actions_held.dtype}), this worker's are "
                    f"{actions_here.shape[1:]} ({actions_here.dtype}) (--policy changed?)"
                )
            states_held = data.get(f"m{j}_states")
            size_held = 0 if states_held is None else states_held.shape[-1]
            size_here = 0 if m.states is None else m.states.shape[-1]
            if size_held != size_here:
                raise ValueError(
                    f"it holds LSTM states of {size_held} units a step, this worker's are {size_here} (--recurrent changed?)"
                )
            if not whole and len(frames_held) != min(int(data[f"m{j}_added"]), capacity):
                raise ValueError(f"its memory {j} holds {len(frames_held)} slots of the {capacity} it says it filled")
        for j, m in enumerate(self.memories):
            filled = len(data[f"m{j}_frames"])
            for name in ReplayMemory.ARRAYS:
                getattr(m.memory, name)[:filled] = data[f"m{j}_{name}"]
            m.memory.added = int(data[f"m{j}_added"])
            m.returns[:filled], m.priority[:filled] = data[f"m{j}_returns"], data[f"m{j}_priority"]
            m.returns[filled:], m.priority[filled:] = 0.0, 0.0
            if m.states is not None:
                m.states[:, :filled] = data[f"m{j}_states"]
            m.pending, m.episode_start = [], True
        self.max_priority = float(data["max_priority"])
        return int(data["frames_trained"])

    def sampleable(self) -> int:
        return int(sum(np.count_nonzero(m.priority) for m in self.memories))

    def sample(self, batch: int):
        """(memory index, slot) of `batch` steps drawn by priority, ordered memory by memory as batch() returns
        them, or None while none is sampleable."""
        weights = (
            np.concatenate([m.priority for m in self.memories]) if len(self.memories) > 1 else self.memories[0].priority
        )
        total = weights.sum()
        if total <= 0:
            return None
        flat = np.sort(self.rng.choice(len(weights), size=batch, p=weights / total))
        per = len(self.memories[0].priority)
        return flat // per, flat % per

    def batch(self, which, slots):
        """(observations, actions, returns, LSTM states (h, c) or None) of the drawn steps, as tensors."""
        obs, actions, returns, states = [], [], [], []
        for j, memory in enumerate(self.memories):
            mine = slots[which == j]
            if not len(mine):
                continue
            ring = memory.memory
            # the ring slot's logical index: the newest write at or before `added - 1` that lands on it
            logical = ring.added - 1 - ((ring.added - 1 - mine) % ring.capacity)
            obs.append(ring.stacks(logical))
            actions.append(ring.actions[mine])
            returns.append(memory.returns[mine])
            if memory.states is not None:
                states.append(memory.states[:, mine])
        held = torch.from_numpy(np.concatenate(states, axis=1)) if states else None
        return (
            torch.from_numpy(np.concatenate(obs)),
            torch.from_numpy(np.concatenate(actions)),
            torch.from_numpy(np.concatenate(returns).astype(np.float32)),
            None if held is None else (held[0], held[1]),
        )

    def reprioritize(self, which, slots, gaps: np.ndarray) -> None:
        """The drawn steps' fresh (R - V)+, as draw weights; a step drawn twice keeps the last."""
        weights = (gaps + EPS) ** self.cfg.sil_priority
        for j, memory in enumerate(self.memories):
            mine = which == j
            memory.priority[slots[mine]] = weights[mine]
        self.max_priority = max(self.max_priority, float(weights.max(initial=0.0)))


def state_size(cfg) -> int:
    """The floats of h (and of c) a stored step keeps: an LSTM's units, or 0 without one."""
    return cfg.hidden_size if getattr(cfg, "recurrent", "none") == "lstm" else 0


def disk_budget(directory: Path) -> int:
    """The bytes the memory files of one stop may share: the disk's free space plus what the memory files and
    their temporary files in directory already hold (this stop's, which the check must not count twice, and
    older ones, which a new file replaces). It stays the same while the ranks write, so every rank of a stop
    sees the same budget whichever order they check in."""
    held = sum(f.stat().st_size for pattern in ("sil-rank*.npz", ".sil-rank*.tmp") for f in directory.glob(pattern))
    return shutil.disk_usage(directory).free + held


def keep_memory(sil: SelfImitation, run_dir, rank: int, frames: int, writers: int = 1) -> None:
    """At an orderly stop before the budget: the memory goes to disk for --resume, if the `writers` ranks
    writing theirs at this stop leave DISK_RESERVE free. All of them are counted at this rank's size, since a
    rank cannot see how full the others are; on a shared file system they share one disk."""
    path = memory_path(run_dir, rank)
    need = sil.file_bytes()
    path.parent.mkdir(parents=True, exist_ok=True)
    budget = disk_budget(path.parent)
    if budget - writers * need < DISK_RESERVE:
        print(
            f"rank {rank}: self-imitation memory not kept: {writers} ranks would write {writers * need / 2**30:,.1f} "
            f"GiB to {path.parent}, which has {budget / 2**30:,.1f} GiB for them and must keep "
            f"{DISK_RESERVE / 2**30:,.0f} GiB free; a resume starts it empty",
            flush=True,
        )
        return
    try:
        size = sil.save(path, frames)
    except OSError as e:
        print(f"rank {rank}: could not keep the self-imitation memory ({e}); a resume starts it empty", flush=True)
    else:
        print(f"rank {rank}: self-imitation memory kept for --resume in {path} ({size / 2**20:,.0f} MiB)", flush=True)


def restore_memory(sil: SelfImitation, run_dir, rank: int) -> None:
    """On --resume: the memory the last orderly stop kept, if it fits; the file is used once."""
    path = memory_path(run_dir, rank)
    if not path.exists():
        print(f"rank {rank}: no self-imitation memory was kept by the last stop; it starts empty", flush=True)
        return
    try:
        frames = sil.load(path)
    except (OSError, ValueError, KeyError) as e:
        print(f"rank {rank}: self-imitation memory {path} not used: {e}; it starts empty", flush=True)
        return
    path.unlink()
    print(
        f"rank {rank}: self-imitation memory restored from the stop at frame {frames:,}: "
        f"{sil.sampleable():,} steps to draw from",
        flush=True,
    )


def sil_loss(logits, values, actions, returns, value_coef: float, policy: str = "categorical"):
    """(loss, the share of steps whose return beat the value): -log pi(a|s) * (R - V)+ + value_coef *
    ((R - V)+)**2 / 2, each averaged over the batch. The gap is a constant in the policy term; the value term's
    gradient pulls V up to R where R > V and is 0 elsewhere."""
    gap = (returns - values).clamp(min=0.0)
    log_prob = policy_distribution(logits, policy).log_prob(actions)
    loss = -(log_prob * gap.detach()).mean() + value_coef * 0.5 * gap.pow(2).mean()
    return loss, float((gap > 0).float().mean())
