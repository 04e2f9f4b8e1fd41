"""Rank 0's cost per gradient, with workers that answer instantly, so rank 0 is the only bottleneck.

    mpirun -n 2 python -m mpi4py -m a3c.bench.master --gradients 3000

Rank 0 is the real `Master` with the default network and optimizer; the other ranks replay one fixed, finite
gradient as fast as rank 0 takes them. Rank 0 prints one JSON line: its busy time per gradient (receive,
check the length and the sender's finite mark, optimizer step, copy and send back the parameters), the same in
CPU time, and the parts of it timed alone in-process. Its inverse is the most gradients per second rank 0 can apply, whatever the worker count.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def parts(master, repeats: int = 200) -> dict:
    """Milliseconds of each step of one apply, timed alone on rank 0's real buffers."""
    import torch

    from a3c import comm, fused
    from a3c.optim import RMSpropTF

    link, grad_t = master.links[0], master.link_grads[0]
    link.inbox.payload[:] = 1e-6
    link.inbox.ints[comm.G_STATUS] = comm.STATUS_OK
    timings: dict = {"compiled_step": fused.native() is not None}
    # the same step with torch's vector operations (what runs without a C compiler), and with torch's own
    # RMSprop.step, which also allocates a new sqrt tensor every step; each on a copy of the parameters
    cfg = master.cfg
    ops_param, torch_param = master.flat.clone(), master.flat.clone()
    ops = RMSpropTF([ops_param], lr=1e-9, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps, compiled=False)
    theirs = torch.optim.RMSprop([torch_param], lr=1e-9, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps)
    ops_param.grad = torch_param.grad = grad_t
    steps = {
        "sender_check_ms": link.inbox.seal,  # the finite test, which the worker makes before it sends
        "optimizer_step_ms": lambda: master.update(grad_t, 1e-9),  # tiny lr: weights stay put
        "copy_params_ms": lambda: link.outbox.payload.__setitem__(slice(None), master.params),
        "torch_ops_step_ms": ops.step,
        "torch_optimizer_step_ms": theirs.step,
    }
    if cfg.optimizer != "rmsprop":
        del steps["torch_ops_step_ms"]
    for name, fn in steps.items():
        fn()
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        timings[name] = 1000 * (time.perf_counter() - start) / repeats
    master.counters.updates = 0
    return timings


def synthetic_worker(world, n_params: int, poll: float) -> None:
    import numpy as np

    from a3c import comm

    grad, params = comm.GradientMessage(n_params), comm.ParamsMessage(n_params)
    grad.payload[:] = np.random.default_rng(world.rank).standard_normal(n_params).astype(np.float32) * 1e-4
    comm.wait(world.Irecv(params.buf, source=0, tag=comm.TAG_PARAMS), poll)
    while params.ints[comm.P_COMMAND] != comm.CMD_STOP:
        grad.write_header(int(params.ints[comm.P_VERSION]), 20, 80, 0.0, 0.0, 0.0, 1.0)
        grad.seal()
        recv = world.Irecv(params.buf, source=0, tag=comm.TAG_PARAMS)
        comm.wait(world.Isend(grad.buf, dest=0, tag=comm.TAG_GRAD), poll)
        comm.wait(recv, poll)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.bench.master", description=__doc__.split("\n\n")[0])
    p.add_argument("--gradients", type=int, default=3000, help="gradients rank 0 applies")
    p.add_argument("--poll", type=float, default=0.0, help="synthetic workers' poll sleep (0: spin)")
    args = p.parse_args(argv)
    import torch
    from mpi4py import MPI

    from a3c.auto import BASE_LR
    from a3c.config import Config
    from a3c.model import build_model, num_parameters
    from a3c.shutdown import StopRequest

    torch.set_num_threads(1)
    world = MPI.COMM_WORLD
    if world.size < 2:
        print("a3c.bench.master: error: needs at least 2 MPI ranks", file=sys.stderr)
        return 2
    cfg = Config(
        lr=BASE_LR,
        total_frames=80 * args.gradients,
        collapse_drop=0.0,
        checkpoint_interval=1e6,
        log_interval=1e6,
        poll_interval=1e-4,
    )
    if world.rank:
        import envs

        synthetic_worker(world, num_parameters(build_model(cfg, *envs.spaces(cfg))), args.poll)
        return 0
    from a3c.master import Master

    with tempfile.TemporaryDirectory() as tmp:
        master = Master(cfg, world, Path(tmp), StopRequest())
        timed = parts(master)
        summary = master.run()
    result = {
        "workers": world.size - 1,
        "parameters": len(master.params),
        "gradients": summary["gradients"],
        "ms_per_gradient": summary["master_ms_per_gradient"],
        "cpu_ms_per_gradient": summary["master_cpu_ms_per_gradient"],
        "busy_share": summary["master_busy_share"],
        **timed,
    }
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
