"""Rank 0: holds the global network and its optimizer, applies one worker gradient at a time.

Applying gradients one at a time, in arrival order, in this single loop is the lock of A3C: no two updates
ever interleave. Each applied gradient bumps the parameter version, and the worker that sent it gets the new
parameters back at once. With --mode sync the same loop waits for one gradient from every worker and applies
their average as one update (A2C). The modes are message handlers, in a3c/modes.py.

The optimizer (a3c/optim.py) sees one flat tensor that is the parameter buffer itself, and its gradient is a
view of the receive buffer the worker's message landed in: no per-parameter loop and no copy. What to do with
each new moving average of returns is the guard's decision (a3c/guard.py); the counters are a3c/counters.py,
and what it logs and summarises is a3c/report.py.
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
from a3c.counters import Counters, PhaseClock
from a3c.doorbell import Poller
from a3c.guard import BEST, ROLL_BACK, Guard
from a3c.model import build_model, flatten_parameters, frozen_size, num_parameters, torso_size
from a3c.modes import Modes
from a3c.monitor import Monitor
from a3c.optim import learning_rate, make_optimizer
from a3c.report import Reporting
from a3c.shutdown import StopRequest
from a3c.trust import KLScale


class Master(Modes, Reporting):
    def __init__(
        self, cfg: Config, world: MPI.Comm, run_dir: Path, stop: StopRequest, resume: dict | None = None, waiter=None
    ):
        self.cfg, self.world, self.run_dir, self.stop = cfg, world, run_dir, stop
        self.waiter = waiter or Poller()  # how the loop sleeps between messages (a3c/doorbell.py)
        self.ckpt_dir = run_dir / "checkpoints"
        self.obs_shape, self.n_actions = envs.spaces(cfg)
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg, self.obs_shape, self.n_actions)
        n = num_parameters(self.model)
        self.params, self.grads = np.empty(n, np.float32), np.zeros(n, np.float32)
        flatten_parameters(self.model, self.params, self.grads)
        self.flat = torch.from_numpy(self.params)
        if cfg.init_from and resume is None:
            checkpoint.load_network(self.model, checkpoint.load(Path(cfg.init_from))["model"])
        # --freeze: the leading elements (the conv torso) are never stepped, so the optimizer holds only the rest
        self.frozen = frozen_size(self.model, cfg.freeze)
        self.trainable = self.flat[self.frozen :]
        self.optimizer = make_optimizer(cfg, [self.trainable])
        # --conv-lr-scale: the conv weights before each step (they lead the flat vector, as --freeze's do)
        self.conv_before = torch.empty(torso_size(self.model)) if cfg.conv_lr_scale != 1 else None
        self.links = [comm.WorkerLink(world, rank, n) for rank in range(1, world.size)]
        self.link_grads = [torch.from_numpy(link.inbox.payload) for link in self.links]
        # where a step may write the new trainable weights for the worker it answers (Modes.update)
        self.link_outs = [torch.from_numpy(link.outbox.payload)[self.frozen :] for link in self.links]
        self.mean_grad = torch.from_numpy(self.grads)  # sync mode's average
        self.drift = torch.empty_like(self.flat) if cfg.delay_compensation else None  # --delay-compensation's
        self.on_message = {"async": self.on_async, "sync": self.on_sync, "merge": self.on_merge}[cfg.mode]
        self.ready: list[int] = []  # sync mode: workers whose gradient for this round is in

        self.counters = Counters()
        self.guard = Guard(cfg.return_window, cfg.collapse_drop, cfg.max_rollbacks)
        self.kl_scale = KLScale(cfg.kl_target, cfg.kl_target_start)
        returns = self.restore(resume) if resume is not None else []
        self.start_frame = self.counters.frames
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        self.monitor = Monitor(cfg, run_dir, self.start_frame, returns, resumed=resume is not None)

        # this segment's gradients received and their lags, and rank 0's time applying them
        self.gradients = self.lag_sum = self.lag_max = 0
        self.busy = self.busy_cpu = 0.0
        self.phases = PhaseClock()  # where rank 0's CPU goes, for summary.json
        self.update_clipped = 0  # elements bounded by --update-clip since the last log point
        self.segment_start = self.last_checkpoint = self.last_frame_time = time.monotonic()
        self.cpu_start = time.process_time()
        self.first_gradient: tuple[float, int] | None = None  # (time, frames) at the first gradient's arrival
        self.marks = (self.cpu_start, self.segment_start, 0.0, self.counters.updates)  # at the last log point
        self.stopping = ""  # why the run is ending early, once it is
        self.stop_saved = self.failed = False
        self.stop_deadline = 0.0

    def restore(self, state: dict) -> list[float]:
        """Continue from a checkpoint: weights, optimizer, counters and the lr schedule's position (frames).

        Rank 0 draws no random numbers after building the network, so only torch's generator is restored; the
        workers reseed from (seed, rank, resume frame), see config.worker_seed.
        """
        self.model.load_state_dict(state["model"])  # copies into the tensors that view self.params
        self.optimizer.load_state_dict(state["optimizer"])
        self.counters = Counters.restore(state)
        self.guard.restore(state, have_best=(self.ckpt_dir / "best.pt").exists())
        self.kl_scale.restore(state)
        if "torch_rng" in state:
            torch.set_rng_state(state["torch_rng"])
        return [float(r) for r in state.get("returns", [])]

    # -- one gradient (the update rules of the three modes are a3c/modes.py's)

    def reply(self, i: int, command: int) -> None:
        """Send the current parameters to worker i, tagged with their version, the frames and the lr."""
        with self.phases("reply"):
            link = self.links[i]
            c = self.counters
            # the version names the weights: a rollback changes them outside a step, and moves the version on
            link.reply(
                c.updates, command, self.params, self.cfg.poll_interval, self.past_deadline, self.current_lr(), c.frames,
                held=c.updates,
            )  # fmt: skip

    def current_lr(self) -> float:
        """The schedule's lr (optim.learning_rate), times --kl-target's factor."""
        return learning_rate(self.cfg, self.counters.frames, self.guard.best_return) * self.kl_scale.scale

    def account(self, msg: comm.GradientMessage, lag: int) -> None:
        """Count a gradient's frames and episodes, and act on the guard's verdict on the moving average."""
        with self.phases("account"):
            c = self.counters
            self.gradients, self.lag_sum, self.lag_max = self.gradients + 1, self.lag_sum + lag, max(self.lag_max, lag)
            self.last_frame_time = time.monotonic()
            c.frames += int(msg.ints[comm.G_FRAMES])
            if self.first_gradient is None:
                self.first_gradient = (self.last_frame_time, c.frames)
            c.env_restarts += int(msg.ints[comm.G_ENV_RESTARTS])
            if msg.has_gradient():  # a filling replay memory has nothing to report
                self.monitor.record_update(msg.header[comm.G_STATS], lag)
                self.kl_scale.update(float(msg.header[comm.G_KL_PREDICTED]), self.guard.best_return)
            for ret, length in msg.episodes():
                c.episodes += 1
                self.monitor.record_episode(ret, length, c.frames)
            if not self.monitor.returns:
                return
            mean = self.monitor.mean_return()
            verdict = self.guard.judge(mean, len(self.monitor.returns))
            if verdict == BEST:
                self.guard.saved_best(self.save("best.pt"))
            elif verdict == ROLL_BACK:
                self.roll_back(mean)

    def roll_back(self, mean: float) -> None:
        path = self.ckpt_dir / "best.pt"
        try:
            best = checkpoint.load(path)
            self.model.load_state_dict(best["model"])
            self.optimizer.load_state_dict(best["optimizer"])
        except (checkpoint.CheckpointError, RuntimeError, ValueError, KeyError) as e:
            print(f"a3c: reward-collapse guard: cannot load {path} ({e}); carrying on", flush=True)
            self.guard.cannot_roll_back()
            return
        self.guard.rolled_back()
        # The version moves on, never back: workers' lag stays meaningful, and gradients computed on the
        # collapsed parameters are recognisable by their older version.
        self.counters.updates += 1
        self.counters.rollback_version = self.counters.updates
        self.monitor.returns.clear()  # the guard judges the restored policy on its own episodes
        print(
            f"a3c: reward collapse at frame {self.counters.frames:,}: moving average {mean:.1f} against best "
            f"{self.guard.best_return:.1f}; reloaded best.pt (rollback {self.guard.rollbacks_to_best} of at most "
            f"{self.cfg.max_rollbacks} to it)",
            flush=True,
        )

    def admit(self, i: int, status: MPI.Status) -> bool:
        """Check worker i's message; False (and the worker told to stop) if the run is ending."""
        link = self.links[i]
        self.waiter.taken()
        with self.phases("check"):
            link.check(status)
        if link.failed():
            self.fail(f"rank {link.rank}'s env failed {int(link.inbox.ints[comm.G_ENV_RESTARTS])} times in a row")
        if self.stopping or self.counters.frames >= self.cfg.total_frames:
            self.reply(i, comm.CMD_STOP)
            return False
        return True

    # -- checkpoints, logging, stopping

    def state(self) -> dict:
        counters = self.counters.state()
        counters["trained_seconds"] += time.monotonic() - self.segment_start
        return {
            "model": {k: v.clone() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            **counters,
            **self.guard.state(),
            **self.kl_scale.state(),
            "moving_average_return": self.monitor.mean_return(),
            "returns": list(self.monitor.returns),
            "torch_rng": torch.get_rng_state(),
            "config": self.cfg.to_dict(),
            "obs_shape": list(self.obs_shape),
            "n_actions": self.n_actions,
            "world_size": self.world.size,
        }

    def save(self, name: str) -> bool:
        """Write a checkpoint; a failure (a full disk) keeps the previous file, is reported, and is retried."""
        try:
            with self.phases(f"checkpoint {name}"):
                checkpoint.save(self.ckpt_dir / name, self.state())
            return True
        except OSError as e:
            self.counters.checkpoint_failures += 1
            print(f"a3c: could not write {name} ({e.strerror or e}); the previous {name} is kept", flush=True)
            return False

    def fail(self, reason: str) -> None:
        print(f"a3c: {reason}; stopping the run (its traceback is above)", flush=True)
        self.failed = True
        self.begin_stop(reason)

    def begin_stop(self, reason: str) -> None:
        """Write last.pt first, in case the stop is mpirun's SIGTERM with its SIGKILL a quarter second behind.

        No gradient is applied after this, so that checkpoint is the final one.
        """
        if self.stopping:
            return
        self.stopping = reason
        self.stop_saved = self.save("last.pt")
        self.stop_deadline = time.monotonic() + comm.STOP_GRACE  # then give up on workers that do not report in
        frame = self.counters.frames
        print(f"a3c: {reason}: last.pt written at frame {frame:,}; stopping the workers", flush=True)

    def past_deadline(self) -> bool:
        return bool(self.stopping) and time.monotonic() > self.stop_deadline

    def periodic(self, now: float, final: bool = False) -> bool:
        """Checkpoint and log on their own clocks; cheap enough to call after every message.

        Returns False if the final checkpoint could not be written.
        """
        saved = self.stop_saved if self.stopping else True
        if not self.stopping and (final or now - self.last_checkpoint >= self.cfg.checkpoint_interval):
            saved = self.save("last.pt")
            self.last_checkpoint = now
        if final or self.monitor.due(now):
            self.log_point()
        return saved

    def run(self) -> dict:
        poll, ckpts = self.cfg.poll_interval, self.ckpt_dir
        start = self.segment_start = self.last_checkpoint = self.last_frame_time = time.monotonic()
        self.cpu_start = time.process_time()
        self.marks = (self.cpu_start, start, 0.0, self.counters.updates)
        for stale in ckpts.glob(".*.tmp*"):  # left by a writer killed mid-write
            stale.unlink(missing_ok=True)
        # A checkpoint from the first second on, so that a crash at any moment leaves something to resume.
        if not (ckpts / "last.pt").exists():
            self.save("last.pt")
        start_digest = checkpoint.params_digest(self.params)
        for i in range(len(self.links)):
            self.reply(i, comm.CMD_TRAIN)
        receiving = [link.listen() for link in self.links]
        status = MPI.Status()
        while any(r != MPI.REQUEST_NULL for r in receiving) or self.ready:
            if self.stop.requested():
                self.begin_stop(self.stop.name())
            if self.stopping:
                for i in self.ready:
                    self.reply(i, comm.CMD_STOP)
                self.ready.clear()
            if self.past_deadline():
                silent = [link.rank for link, r in zip(self.links, receiving) if r != MPI.REQUEST_NULL]
                print(f"a3c: ranks {silent} did not report within {comm.STOP_GRACE:.0f} s; leaving them", flush=True)
                for r in receiving:
                    if r != MPI.REQUEST_NULL:
                        r.Cancel()
                break
            # a stop signal cuts the wait short: under mpirun's SIGTERM, last.pt has a quarter second
            give_up = None if self.stopping else self.stop.requested
            sends = [link.sending for link in self.links]
            i = comm.wait_any(receiving, poll, 0.5, status, give_up=give_up, waiter=self.waiter, sends=sends)
            if i is not None:
                t0, c0 = time.perf_counter(), time.process_time()
                with self.phases("handler"):
                    self.on_message(i, status, receiving)
                self.busy += time.perf_counter() - t0
                self.busy_cpu += time.process_time() - c0
            self.periodic(time.monotonic())
        for link in self.links:
            comm.wait(link.sending, poll, give_up=self.past_deadline)
        wall = time.monotonic() - start
        saved = self.periodic(time.monotonic(), final=True)
        self.monitor.close()
        return self.summary(wall, start_digest, saved)
