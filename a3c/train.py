"""Entry point: `mpirun -n N python -m mpi4py -m a3c.train [options]` (or ./mpirun.sh [options]).

Exit codes: 0 the budget is trained; 2 bad input (one line, nothing started or overwritten); 3 a worker's
env kept failing; 4 the final checkpoint could not be written; 128 + N stopped by signal N, after last.pt.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")
# SDL would otherwise install its own SIGINT/SIGTERM handlers over ours when pygame starts a display.
os.environ.setdefault("SDL_NO_SIGNAL_HANDLERS", "1")

from a3c import auto, config, doorbell, exit_with, rundir
from a3c.config import ConfigError
from a3c.shutdown import EXIT_BAD_INPUT, EXIT_CHECKPOINT_FAILED, EXIT_WORKER_FAILED, StopRequest


def fail(message: str) -> int:
    print(f"a3c.train: error: {message}", file=sys.stderr, flush=True)
    return EXIT_BAD_INPUT


def checked_checkpoint(path, cfg, option: str, against: str, adds_memory: bool = False) -> dict:
    """The checkpoint at path, refused in one line (ConfigError naming `option`) if it cannot be read or holds
    a network other than the one cfg builds; `against` names where cfg's value comes from, with its verb.
    adds_memory: a feed-forward network fits a --recurrent lstm config too (the cell starts fresh)."""
    import envs
    from a3c.checkpoint import CheckpointError, load_model

    try:
        saved, _, state = load_model(path)  # also proves the weights fit the network they claim
    except CheckpointError as e:
        raise ConfigError(f"{option}: {e}") from None
    for name in rundir.NETWORK_OPTIONS:
        if name == "recurrent" and adds_memory and (saved.recurrent, cfg.recurrent) == ("none", "lstm"):
            continue
        if getattr(saved, name) != getattr(cfg, name):
            raise ConfigError(
                f"{option}: {path} holds a network with {config.flag(name)} {getattr(saved, name)}, "
                f"{against} {getattr(cfg, name)}"
            )
    obs_shape, n_actions = envs.spaces(cfg)
    if tuple(state["obs_shape"]) != tuple(obs_shape) or int(state["n_actions"]) != n_actions:
        raise ConfigError(
            f"{option}: {path} is for observations {tuple(state['obs_shape'])} and {state['n_actions']} actions, "
            f"this run's config gives {tuple(obs_shape)} and {n_actions}"
        )
    return state


def configure_rank() -> None:
    """What every rank sets before it builds a network: one thread, freed memory kept, subnormals flushed."""
    import torch

    from a3c.native import keep_freed_memory

    torch.set_num_threads(1)
    keep_freed_memory()
    # RMSProp's square averages of weights that hardly ever get a gradient decay into float32's subnormal
    # range, where every multiply costs about a hundred times a normal one: late in a run that made rank 0's
    # step 16 times slower (runs/EXPERIMENTS.md, "subnormal square averages"). Flushed to 0, they step as 0.
    torch.set_flush_denormal(True)


def check_memories(cfg, hosts, chosen: dict | None = None, given=()):
    """The config, with a memory capacity the user did not give (not in `given`) cut to what every host can
    hold, and recorded in `chosen` (a new run's choices; None on a resume, which keeps its capacity);
    ConfigError if a host cannot hold its workers' replay or self-imitation memories even so, or at a capacity
    the user gave (a3c/hostmem.py)."""
    from a3c import hostmem

    option = hostmem.sizing_option(cfg)
    if not hosts or not option:
        return cfg
    import envs

    frame = envs.spaces(cfg)[0][1:]
    fits = hostmem.fitting_capacity(cfg, frame, hosts)
    if chosen is not None and option not in given and fits is not None and fits < getattr(cfg, option):
        cut = dataclasses.replace(cfg, **{option: fits})
        try:
            cut.validate()  # a memory too small to hold an episode is refused as the option would be
        except ConfigError:
            pass
        else:
            chosen[option] = fits
            return cut
    hostmem.check(cfg, frame, hosts)
    return cfg


def prepare(argv: list[str], world_size: int, hosts=None):
    """Rank 0's checks before any worker starts: (config, checkpoint state or None, changes on resume). hosts:
    each rank's (host name, memory available there), for check_memories."""
    cfg = config.parse_args(argv)
    if not cfg.resume:
        chosen = auto.auto_settings(cfg, world_size - 1)
        cfg = dataclasses.replace(cfg, **chosen).validate()  # what was chosen may turn another option's meaning off
        cfg = check_memories(cfg, hosts, chosen, config.given_options(argv))
        init = {}
        if cfg.init_from:
            from pathlib import Path

            path = Path(cfg.init_from)
            init = rundir.init_record(
                path, checked_checkpoint(path, cfg, "--init-from", "this run's options give", adds_memory=True)
            )
        run_dir = cfg.resolved_run_dir()
        rundir.check_run_dir(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        cfg.run_dir = str(run_dir)
        rundir.write_config(cfg, run_dir, world_size, auto=chosen, init=init)
        if chosen:
            print(f"a3c: {auto.describe_auto(chosen, world_size - 1)}", flush=True)
        return cfg, None, {}
    from pathlib import Path

    cfg, changes = rundir.resumed_config(Path(cfg.resume), config.given_options(argv))
    check_memories(cfg, hosts)  # a resumed run keeps its capacity: its memory files were written for it
    state = checked_checkpoint(
        Path(cfg.resume) / "checkpoints" / "last.pt", cfg, "--resume", "the run's config.json says"
    )
    rundir.write_config(cfg, Path(cfg.run_dir), world_size, resumed_at=int(state["frames"]), changes=changes)
    return cfg, state, changes


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "-h" in argv or "--help" in argv:
        config.build_parser().print_help()
        return 0
    from mpi4py import MPI

    world = MPI.COMM_WORLD
    stop = StopRequest()  # before anything slow, so an early Ctrl-C is an orderly stop too
    quiet = world.rank != 0
    if world.size < 2:
        return fail("needs at least 2 MPI ranks (rank 0 applies gradients, the rest are workers); use ./mpirun.sh")

    from a3c.hostmem import available_bytes

    hosts = world.gather((MPI.Get_processor_name(), available_bytes()), root=0)
    error = cfg = state = None
    changes: dict = {}
    if world.rank == 0:
        try:
            cfg, state, changes = prepare(argv, world.size, hosts)
        except (ConfigError, OSError) as e:
            error = str(e)
        except SystemExit as e:  # argparse has printed its own one-line message
            error = f"exit {e.code}"
    # A refusal on rank 0 must stop the workers too, before any of them starts an env. The config itself is
    # small and goes with it, so workers use exactly what rank 0 decided (the saved one, on --resume).
    error, data, start_frame = world.bcast(
        (error, cfg.to_dict() if cfg else None, int(state["frames"]) if state else 0), root=0
    )
    if error:
        if quiet or error.startswith("exit "):
            return EXIT_BAD_INPUT
        return fail(error)
    cfg = config.Config.from_dict(data)

    configure_rank()
    bell = doorbell.connect(world, cfg.wake == "doorbell", hosts)
    if world.rank != 0:
        from a3c.worker_loop import run_worker

        return run_worker(cfg, world, stop, start_frame, bell=bell)

    from pathlib import Path

    from a3c.master import Master

    run_dir = Path(cfg.run_dir)
    master = Master(cfg, world, run_dir, stop, resume=state, waiter=bell)
    if state is not None:
        said = ", ".join(f"{k} {v['was']} -> {v['now']}" for k, v in changes.items()) or "no option changed"
        print(f"a3c: resuming {run_dir} at frame {start_frame:,} ({said})", flush=True)
        master.monitor.note("resume", f"resumed at frame {start_frame}: {said}", start_frame)
    print(f"a3c: {world.size - 1} workers, run dir {run_dir}", flush=True)
    try:
        summary = master.run()
    finally:
        if bell is not None:
            bell.close()
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        f"done: {summary['frames']:,} frames in {summary['wall_seconds']:.0f} s "
        f"({summary['fps']:.0f} fps), {summary['updates']:,} updates, "
        f"rank 0 CPU {100 * summary['master_cpu_share']:.1f}%, "
        f"last.pt in {run_dir / 'checkpoints'}",
        flush=True,
    )
    if summary["worker_failed"]:
        return EXIT_WORKER_FAILED
    if not summary["final_checkpoint_written"]:
        print("a3c: the final last.pt could not be written; the previous one is intact", flush=True)
        return EXIT_CHECKPOINT_FAILED
    if stop.requested():
        return stop.exit_code()
    return 0


if __name__ == "__main__":
    exit_with(main())
