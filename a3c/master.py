"""Rank 0: holds the global network and its optimizer, applies one worker gradient at a time.

Applying gradients one at a time, in arrival order, in this single loop is the lock of A3C: no two updates
ever interleave. Each applied gradient bumps the parameter version, and the worker that sent it gets the new
parameters back at once.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from mpi4py import MPI

import envs
from a3c import checkpoint, comm
from a3c.config import Config
from a3c.model import build_model, flatten_parameters, num_parameters
from a3c.monitor import Monitor


def make_optimizer(cfg: Config, params) -> torch.optim.Optimizer:
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.lr, eps=cfg.optim_eps)
    params = list(params)
    optimizer = torch.optim.RMSprop(params, lr=cfg.lr, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps)
    # torch starts the squared-gradient average at 0, which makes the first steps about 10x lr (measured: every
    # weight moved by ~0.03 in the first 40 updates). TensorFlow's RMSProp, which A3C was tuned with, starts
    # it at 1: a built-in warm-up. Pre-filling the state does the same; torch only fills an empty state.
    for p in params:
        optimizer.state[p] = {"step": torch.tensor(0.0), "square_avg": torch.ones_like(p)}
    return optimizer


def learning_rate(cfg: Config, global_step: int) -> float:
    if cfg.lr_schedule == "constant":
        return cfg.lr
    return cfg.lr * max(0.0, 1.0 - global_step / cfg.total_steps)


class Master:
    def __init__(self, cfg: Config, world: MPI.Comm, run_dir: Path):
        self.cfg, self.world, self.run_dir = cfg, world, run_dir
        self.workers = list(range(1, world.size))
        self.obs_shape, self.n_actions = envs.spaces(cfg)
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg, self.obs_shape, self.n_actions)
        n = num_parameters(self.model)
        self.params, self.grads = np.empty(n, np.float32), np.zeros(n, np.float32)
        flatten_parameters(self.model, self.params, self.grads)
        self.optimizer = make_optimizer(cfg, self.model.parameters())
        self.inbox = [comm.GradientMessage(n) for _ in self.workers]
        self.outbox = [comm.ParamsMessage(n) for _ in self.workers]
        self.sending = [MPI.REQUEST_NULL for _ in self.workers]
        self.global_step = self.updates = self.episodes = self.rejected = 0
        self.best_return = -float("inf")
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        self.monitor = Monitor(cfg, run_dir)

    def reply(self, i: int, command: int) -> None:
        """Send the current parameters to worker i, tagged with their version."""
        comm.wait(self.sending[i], self.cfg.poll_interval)  # the previous send to i must be done with its buffer
        out = self.outbox[i]
        out.ints[comm.P_VERSION], out.ints[comm.P_COMMAND] = self.updates, command
        out.payload[:] = self.params
        self.sending[i] = self.world.Isend(out.buf, dest=self.workers[i], tag=comm.TAG_PARAMS)

    def listen(self, i: int) -> MPI.Request:
        return self.world.Irecv(self.inbox[i].buf, source=self.workers[i], tag=comm.TAG_GRAD)

    def apply(self, msg: comm.GradientMessage) -> bool:
        """Apply one gradient; a non-finite one is counted and dropped."""
        grad = msg.payload
        # Workers clip to max_grad_norm, so the squared norm cannot overflow unless something is non-finite.
        if not np.isfinite(np.dot(grad, grad)):
            self.rejected += 1
            return False
        self.grads[:] = grad
        lr = learning_rate(self.cfg, self.global_step)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.step()
        self.updates += 1
        return True

    def account(self, msg: comm.GradientMessage, lag: int) -> None:
        ints, h = msg.ints, msg.header
        self.global_step += int(ints[comm.G_FRAMES])
        self.monitor.record_update(
            float(h[comm.G_POLICY_LOSS]),
            float(h[comm.G_VALUE_LOSS]),
            float(h[comm.G_ENTROPY]),
            float(h[comm.G_GRAD_NORM]),
            lag,
        )
        for ret, length in msg.episodes():
            self.episodes += 1
            self.monitor.record_episode(ret, length, self.global_step)
        window = self.monitor.returns
        if len(window) >= min(10, self.cfg.return_window) and self.monitor.mean_return() > self.best_return:
            self.best_return = self.monitor.mean_return()
            self.save("best.pt")

    def state(self) -> dict:
        return {
            "model": {k: v.clone() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "global_step": self.global_step,
            "updates": self.updates,
            "episodes": self.episodes,
            "best_return": self.best_return,
            "moving_average_return": self.monitor.mean_return(),
            "rejected_gradients": self.rejected,
            "config": self.cfg.to_dict(),
            "obs_shape": list(self.obs_shape),
            "n_actions": self.n_actions,
            "world_size": self.world.size,
        }

    def save(self, name: str) -> None:
        checkpoint.save(self.run_dir / "checkpoints" / name, self.state())

    def handle(self, i: int, status: MPI.Status) -> bool:
        """Apply worker i's gradient and send it fresh parameters; False once it has been told to stop."""
        msg = self.inbox[i]
        if comm.received_floats(status) != len(msg.buf):
            raise RuntimeError(f"rank {self.workers[i]} sent {comm.received_floats(status)} floats, not {len(msg.buf)}")
        if self.global_step >= self.cfg.total_steps:
            self.reply(i, comm.CMD_STOP)
            return False
        # Updates other workers applied since this gradient's parameters were sent.
        lag = self.updates - int(msg.ints[comm.G_VERSION])
        self.apply(msg)
        self.account(msg, lag)
        self.reply(i, comm.CMD_TRAIN)
        return True

    def periodic(self, now: float, final: bool = False) -> None:
        """Checkpoint and log on their own clocks; cheap enough to call after every message."""
        cfg = self.cfg
        if final or now - self.last_checkpoint >= cfg.checkpoint_interval:
            self.save("last.pt")
            self.last_checkpoint = now
        if final or self.monitor.due(now):
            cpu, wall = time.process_time(), time.monotonic()
            cpu0, wall0, busy0 = self.marks
            extra = {
                "perf/master_cpu": (cpu - cpu0) / max(wall - wall0, 1e-9),
                "perf/master_busy": (self.busy - busy0) / max(wall - wall0, 1e-9),
                "health/rejected_gradients": self.rejected,
            }
            self.marks = (cpu, wall, self.busy)
            lr = learning_rate(cfg, self.global_step)
            self.monitor.log(self.global_step, self.updates, self.episodes, lr, extra, self.best_return)

    def run(self) -> dict:
        poll = self.cfg.poll_interval
        for i in range(len(self.workers)):
            self.reply(i, comm.CMD_TRAIN)
        receiving = [self.listen(i) for i in range(len(self.workers))]
        status = MPI.Status()
        start = self.last_checkpoint = time.monotonic()
        cpu_start, self.busy = time.process_time(), 0.0
        self.marks = (cpu_start, start, 0.0)
        while any(r != MPI.REQUEST_NULL for r in receiving):
            i = comm.wait_any(receiving, poll, timeout=0.5, status=status)
            if i is not None:
                t0 = time.perf_counter()
                receiving[i] = self.listen(i) if self.handle(i, status) else MPI.REQUEST_NULL
                self.busy += time.perf_counter() - t0
            self.periodic(time.monotonic())
        for request in self.sending:
            comm.wait(request, poll)
        wall = time.monotonic() - start
        self.periodic(time.monotonic(), final=True)
        self.monitor.close()
        return {
            "global_step": self.global_step,
            "updates": self.updates,
            "episodes": self.episodes,
            "wall_seconds": wall,
            "fps": self.global_step / wall,
            "master_cpu_share": (time.process_time() - cpu_start) / wall,
            "master_busy_share": self.busy / wall,
            "master_ms_per_gradient": 1000 * self.busy / max(self.updates, 1),
            "rejected_gradients": self.rejected,
            "best_return": self.best_return,
            "mean_return": self.monitor.mean_return(),
        }
