"""A worker rank's loop with rank 0, for either algorithm's worker (a3c/worker.py's Rollout, a3c/dqn_worker.py's
QWorker): parameters in, a rollout and its gradient, the gradient out; an env that fails rebuilt, a stop obeyed,
the self-imitation memory kept at an orderly one."""

from __future__ import annotations

import os
import time
import traceback

import numpy as np
import torch
from mpi4py import MPI

from a3c import comm
from a3c.config import Config
from a3c.shutdown import StopRequest
from a3c.sil import keep_memory, restore_memory
from a3c.worker import Rollout

MAX_ENV_FAILURES = 3
# After a stop signal, how long a worker waits for rank 0's word before it leaves on its own.
STOP_GRACE = comm.STOP_GRACE + comm.WORKER_EXTRA


def injected_faults(rank: int) -> dict[str, int]:
    """Test hook: A3C_FAULT="nan_gradient:1:3,env_error:2:5" makes rank 1 send a NaN gradient as its 3rd and
    rank 2's env raise in its 5th rollout; env_error:R:0 makes every rollout of rank R raise."""
    faults = {}
    for item in filter(None, os.environ.get("A3C_FAULT", "").split(",")):
        kind, r, n = item.split(":")
        if int(r) == rank:
            faults[kind] = int(n)
    return faults


def ask_for_parameters(worker, world: MPI.Comm, poll: float, give_up, bell) -> bool:
    """--gradient-at latest: a header-only request, answered with the current parameters (or a stop) in
    params_msg; False if rank 0 went silent after a stop signal."""
    recv = world.Irecv(worker.params_msg.buf, source=0, tag=comm.TAG_PARAMS)
    if bell is not None:
        bell.ring()
    if not comm.wait(world.Isend(worker.grad_msg.request(), dest=0, tag=comm.TAG_GRAD), poll, give_up=give_up):
        return False
    return comm.wait(recv, poll, give_up=give_up)


def run_worker(cfg: Config, world: MPI.Comm, stop: StopRequest, start_frame: int = 0, bell=None) -> int:
    """Roll out and send gradients until rank 0 says stop; returns the process exit code. `bell`: rank 0's
    doorbell (a3c/doorbell.py's Ring), rung before every message."""
    torch.set_num_threads(1)
    if cfg.algo == "ddqn":
        from a3c.dqn_worker import QWorker

        worker = QWorker(cfg, world.rank, start_frame)
    else:
        worker = Rollout(cfg, world.rank, start_frame)
    sil = getattr(worker, "sil", None)
    if sil is not None and start_frame:
        restore_memory(sil, cfg.run_dir, world.rank)
    faults = injected_faults(world.rank)
    poll, rollouts, failures, reported = cfg.poll_interval, 0, 0, 0
    stopped_at = []

    def give_up() -> bool:
        """Rank 0 normally answers within a rollout; after a stop signal a silent rank 0 is not waited for."""
        if stop.requested() and not stopped_at:
            stopped_at.append(time.monotonic())
        return bool(stopped_at) and time.monotonic() - stopped_at[0] > STOP_GRACE

    if not comm.wait(world.Irecv(worker.params_msg.buf, source=0, tag=comm.TAG_PARAMS), poll, give_up=give_up):
        return stop.exit_code()
    while worker.params_msg.ints[comm.P_COMMAND] != comm.CMD_STOP:
        version = int(worker.params_msg.ints[comm.P_VERSION])
        worker.received(version)
        rollouts += 1
        try:
            if faults.get("env_error") in (0, rollouts):
                raise RuntimeError(f"injected env failure (A3C_FAULT) in rollout {rollouts}")
            segments, frames, episodes = worker.collect()
            if cfg.gradient_at == "latest":
                if not ask_for_parameters(worker, world, poll, give_up, bell):
                    return stop.exit_code()
                if worker.params_msg.ints[comm.P_COMMAND] == comm.CMD_STOP:
                    break
                version = int(worker.params_msg.ints[comm.P_VERSION])
                worker.received(version)
            stats = worker.gradient(segments)
        except Exception:  # noqa: BLE001 - any env error; the traceback is printed, the env rebuilt
            failures += 1
            print(f"rank {world.rank}: env failed ({failures} in a row):\n{traceback.format_exc()}", flush=True)
            if failures < MAX_ENV_FAILURES:
                worker.restart_env()
                continue
            # no gradient: rank 0 is told the env is broken, and answers with stop
            worker.grad_msg.ints[[comm.G_STATUS, comm.G_ENV_RESTARTS]] = comm.STATUS_FAILED, failures
        else:
            failures = 0
            restarts, reported = worker.restarts - reported, worker.restarts
            steps = sum(len(s.actions) for s in segments)
            status = comm.STATUS_OK if worker.has_gradient else comm.STATUS_NO_GRADIENT
            worker.grad_msg.write_header(
                version, steps, frames, *stats, episodes=episodes, env_restarts=restarts, status=status
            )
            if faults.get("nan_gradient") == rollouts:
                worker.grad_msg.payload[::7] = np.nan
            worker.grad_msg.seal()
        # Post the receive first so rank 0's reply never waits for us.
        recv = world.Irecv(worker.params_msg.buf, source=0, tag=comm.TAG_PARAMS)
        if bell is not None:
            bell.ring()
        if not comm.wait(world.Isend(worker.grad_msg.buf, dest=0, tag=comm.TAG_GRAD), poll, give_up=give_up):
            return stop.exit_code()
        if not comm.wait(recv, poll, give_up=give_up):
            return stop.exit_code()
    stopped_at_frame = int(worker.params_msg.ints[comm.P_FRAMES])
    if sil is not None and stopped_at_frame < cfg.total_frames:
        keep_memory(sil, cfg.run_dir, world.rank, stopped_at_frame, writers=world.Get_size() - 1)
    for env in worker.envs:
        env.close()
    return 0
