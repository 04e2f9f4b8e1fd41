"""Entry point: `mpirun -n N python -m mpi4py -m a3c.train [options]` (or ./mpirun.sh [options])."""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

from a3c import exit_with
from a3c.config import ConfigError, build_parser, check_run_dir, parse_args, write_config


def fail(message: str) -> int:
    print(f"a3c.train: error: {message}", file=sys.stderr, flush=True)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "-h" in argv or "--help" in argv:
        build_parser().print_help()
        return 0
    from mpi4py import MPI

    world = MPI.COMM_WORLD
    quiet = world.rank != 0
    try:
        cfg = parse_args(argv)
    except (ConfigError, SystemExit) as e:
        # Every rank parses the same argv, so every rank refuses it; only rank 0 says so.
        return 2 if quiet else (fail(str(e)) if isinstance(e, ConfigError) else int(e.code or 2))
    if world.size < 2:
        return fail("needs at least 2 MPI ranks (rank 0 applies gradients, the rest are workers); use ./mpirun.sh")

    error = None
    if world.rank == 0:
        run_dir = cfg.resolved_run_dir()
        try:
            check_run_dir(run_dir)
            run_dir.mkdir(parents=True, exist_ok=True)
            cfg.run_dir = str(run_dir)
            write_config(cfg, run_dir, world.size)
        except (ConfigError, OSError) as e:
            error = str(e)
    # A refusal on rank 0 must stop the workers too, before any of them starts an env.
    error = world.bcast(error, root=0)
    if error:
        return 2 if quiet else fail(error)

    import torch

    torch.set_num_threads(1)
    if world.rank == 0:
        from a3c.master import Master

        print(f"a3c: {world.size - 1} workers, run dir {cfg.run_dir}", flush=True)
        summary = Master(cfg, world, run_dir).run()
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        print(
            f"done: {summary['global_step']:,} frames in {summary['wall_seconds']:.0f} s "
            f"({summary['fps']:.0f} fps), {summary['updates']:,} updates, "
            f"rank 0 CPU {100 * summary['master_cpu_share']:.1f}%, "
            f"last.pt in {run_dir / 'checkpoints'}",
            flush=True,
        )
    else:
        from a3c.worker import run_worker

        run_worker(cfg, world)
    return 0


if __name__ == "__main__":
    exit_with(main())
