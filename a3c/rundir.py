"""The run folder: which one a command line's run uses, whether it may, what a resume continues, and the
records written in it (config.json). `python -m a3c.rundir ARGS` checks a training command line in a few
milliseconds, importing only the standard library, before mpirun starts any rank."""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

from a3c.config import Config, ConfigError, flag, given_options, parse_args, worker_seed

# Options that decide the network's shape or its inputs and outputs: a checkpoint only fits its own.
NETWORK_OPTIONS = (
    "algo", "model", "hidden_size", "frame_stack", "action_set", "torso", "norm", "policy", "recurrent",
)  # fmt: skip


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
        if name in ("init_from", "freeze", "road_contrast"):  # road_contrast: what the network was trained to see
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
