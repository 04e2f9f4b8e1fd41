"""Throughput against worker count: the real trainer next to the same workers rolling out with no master.

    python -m a3c.bench.scaling --workers 1 2 4 --seconds 60 --out runs/scaling

For each worker count N, one after the other on an otherwise idle machine:

- alone: N processes each run a worker's loop (rollout + gradient) with no MPI and no master, for `--seconds`;
  their frames/s add up. This is what N workers could do if rank 0 cost nothing.
- trainer: `./mpirun.sh -n N+1` (the real trainer, default config, constant lr) for the frames the alone run
  did in the same time. Its frames/s counts from the first gradient to the last.

Efficiency is trainer / alone. The rows also give the policy lag (updates between a gradient's parameters and
its apply), rank 0's busy fraction and its time per gradient. Then `a3c.bench.master` measures rank 0 on its
own against workers that answer instantly, and the worker count at which rank 0 saturates follows:
(gradients/s rank 0 can apply) / (gradients/s one worker sends).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

from a3c import mpienv

os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[2]


def mpi_environment() -> dict:
    """What mpirun.sh sets (a3c/mpi.env), with this Python's environment first on the PATH."""
    env = mpienv.mpi_environment(PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    env.setdefault("VIRTUAL_ENV", str(Path(sys.executable).parents[1]))
    return env


def saturation_point(ms_per_gradient: float, worker_gradients_per_s: float) -> tuple[float, float]:
    """(gradients/s rank 0 can apply, workers whose gradients fill that): rank 0 applies one at a time."""
    capacity = 1000.0 / ms_per_gradient
    return capacity, capacity / worker_gradients_per_s


def _alone(seconds: float, sil_coef: float) -> dict:
    from a3c.bench.worker import measure

    return measure(4, seconds, sil_coef=sil_coef)


def sil_weight(n: int, options: list[str]) -> float:
    """The self-imitation weight the trainer runs with for n workers and these options: the alone loops do the
    same work (self-imitation costs a worker about a fifth of its frames/s)."""
    from a3c import auto, config

    cfg = config.parse_args(options)
    return auto.auto_settings(cfg, n).get("sil_coef", cfg.sil_coef)


def alone(n: int, seconds: float, sil_coef: float = 0.0) -> dict:
    """n worker loops at once, no MPI: summed frames/s and gradients/s."""
    with multiprocessing.get_context("spawn").Pool(n) as pool:
        rows = pool.starmap(_alone, [(seconds, sil_coef)] * n)
    return {
        "fps": sum(r["frames_per_s"] for r in rows),
        "gradients_per_s": sum(r["gradients_per_s"] for r in rows),
    }


def trainer(n: int, frames: int, run_dir: Path, options: list[str]) -> dict:
    cmd = [str(ROOT / "mpirun.sh"), "-n", str(n + 1), "--run-dir", str(run_dir), "--total-frames", str(frames)]
    cmd += ["--lr-schedule", "constant", "--log-interval", "5", "--checkpoint-interval", "1e6", *options]
    log = run_dir.with_suffix(".log")
    with open(log, "w") as out:
        job = subprocess.run(cmd, cwd=ROOT, env=mpi_environment(), stdout=out, stderr=subprocess.STDOUT, check=False)
    rc = job.returncode
    if rc != 0:
        raise RuntimeError(f"the trainer with {n} workers exited with {rc}; see {log}")
    return json.loads((run_dir / "summary.json").read_text())


def master_alone(gradients: int) -> dict:
    """a3c.bench.master with one instant worker: rank 0's own cost per gradient."""
    mpirun = Path(sys.executable).parent / "mpirun"
    cmd = [str(mpirun if mpirun.exists() else "mpirun"), "-n", "2", sys.executable, "-m", "mpi4py"]
    cmd += ["-m", "a3c.bench.master", "--gradients", str(gradients)]
    out = subprocess.run(cmd, cwd=ROOT, env=mpi_environment(), capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"a3c.bench.master failed:\n{out.stdout[-2000:]}{out.stderr[-2000:]}")
    return json.loads(next(line for line in reversed(out.stdout.splitlines()) if line.startswith('{"workers"')))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.bench.scaling", description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4], help="worker counts to run")
    p.add_argument("--seconds", type=float, default=60.0, help="seconds of each alone run (the trainer matches)")
    p.add_argument("--gradients", type=int, default=3000, help="gradients for the rank-0-alone measurement")
    p.add_argument("--out", type=Path, default=Path("runs/scaling"), help="a new folder for the runs and JSON")
    p.add_argument("trainer_options", nargs="*", help="after --: extra options for every trainer run")
    args = p.parse_args(argv)
    if min(args.workers) < 1 or args.seconds <= 0 or args.gradients < 10:
        p.error("--workers must be >= 1, --seconds > 0, --gradients >= 10")
    if args.out.exists() and any(args.out.iterdir()):
        p.error(f"--out {args.out} is not empty; choose a new folder")
    args.out.mkdir(parents=True, exist_ok=True)
    cores = os.cpu_count()
    rows = []
    header = (
        f"{'workers':>7} {'alone f/s':>10} {'trainer f/s':>11} {'per worker':>10} {'efficiency':>10} "
        f"{'lag mean':>8} {'lag max':>7} {'r0 busy':>7} {'r0 ms/grad':>10}"
    )
    print(f"{cores} cores; {args.seconds:g} s per alone run; trainer options: {args.trainer_options}", flush=True)
    print(header, flush=True)
    for n in args.workers:
        solo = alone(n, args.seconds, sil_weight(n, args.trainer_options))
        frames = int(solo["fps"] * args.seconds)
        s = trainer(n, frames, args.out / f"workers-{n}", args.trainer_options)
        row = {
            "workers": n,
            "alone_fps": solo["fps"],
            "alone_gradients_per_s": solo["gradients_per_s"],
            "trainer_fps": s["fps"],
            "efficiency": s["fps"] / solo["fps"],
            **{k: s[k] for k in ("lag_mean", "lag_max", "master_busy_share", "master_ms_per_gradient")},
            "master_cpu_ms_per_gradient": s["master_cpu_ms_per_gradient"],
            "frames": s["frames"],
        }
        rows.append(row)
        print(
            f"{n:7d} {row['alone_fps']:10,.0f} {row['trainer_fps']:11,.0f} {row['trainer_fps'] / n:10,.0f} "
            f"{row['efficiency']:10.2f} {row['lag_mean']:8.2f} {row['lag_max']:7d} "
            f"{row['master_busy_share']:7.1%} {row['master_ms_per_gradient']:10.2f}",
            flush=True,
        )
    rank0 = master_alone(args.gradients)
    per_worker = rows[0]["alone_gradients_per_s"] / rows[0]["workers"]
    capacity, saturation = saturation_point(rank0["ms_per_gradient"], per_worker)
    print(
        f"\nrank 0 alone ({rank0['parameters']:,} parameters): {rank0['ms_per_gradient']:.2f} ms per gradient "
        f"({rank0['cpu_ms_per_gradient']:.2f} ms CPU; optimizer step "
        f"{rank0['optimizer_step_ms']:.2f} {'compiled' if rank0.get('compiled_step') else 'with torch ops'} "
        f"(torch's RMSprop.step: {rank0['torch_optimizer_step_ms']:.2f}), parameter copy {rank0['copy_params_ms']:.2f})"
        f" = {capacity:,.0f} gradients/s; the finite test, made by each worker before it sends, "
        f"{rank0['sender_check_ms']:.2f} ms\none worker sends {per_worker:.1f} gradients/s, so rank 0 saturates at about "
        f"{saturation:,.0f} workers of this machine's speed",
        flush=True,
    )
    result = {
        "cores": cores,
        "seconds": args.seconds,
        "trainer_options": args.trainer_options,
        "rows": rows,
        "rank0_alone": rank0,
        "worker_gradients_per_s": per_worker,
        "rank0_capacity_gradients_per_s": capacity,
        "saturation_workers": saturation,
    }
    (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
