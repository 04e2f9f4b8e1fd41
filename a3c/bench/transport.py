"""The trainer over shared memory against the same trainer over TCP only, side by side.

    python -m a3c.bench.transport --workers 2 4 --frames 30000 --repeats 2 --out runs/transport

Between hosts every message crosses a network; on one host Open MPI uses shared memory. `mpirun.sh --transport
tcp` forbids shared memory, so on one host the messages take the loopback TCP path a cluster would take over
its network. For each worker count the two transports run alternately, `--repeats` times each, with the policy
frozen (lr 1e-12: a learning policy changes what the env draws, and so the frames/s), and the table gives
frames/s for both, their ratio, and what the measured message rate asks of a network: every gradient is one
message to rank 0 and one reply, each the size of the network.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from a3c import comm
from a3c.bench.scaling import trainer


def message_mb(n_params: int) -> tuple[float, float]:
    """(gradient message, parameter reply) in MB."""
    return 4 * (comm.GRAD_HEADER + n_params) / 1e6, 4 * (comm.PARAMS_HEADER + n_params) / 1e6


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.bench.transport", description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, nargs="+", default=[2, 4], help="worker counts to run")
    p.add_argument("--frames", type=int, default=30_000, help="frames per trainer run")
    p.add_argument("--repeats", type=int, default=2, help="runs of each transport per worker count, alternating")
    p.add_argument("--out", type=Path, default=Path("runs/transport"), help="a new folder for the runs and JSON")
    args = p.parse_args(argv)
    if min(args.workers) < 1 or args.frames < 1000 or args.repeats < 1:
        p.error("--workers must be >= 1, --frames >= 1000, --repeats >= 1")
    if args.out.exists() and any(args.out.iterdir()):
        p.error(f"--out {args.out} is not empty; choose a new folder")
    args.out.mkdir(parents=True, exist_ok=True)
    from a3c.config import Config
    from a3c.model import build_model, num_parameters
    from envs import spaces

    n_params = num_parameters(build_model(Config(), *spaces(Config())))
    grad_mb, reply_mb = message_mb(n_params)
    rows = []
    print(f"{n_params:,} parameters: {grad_mb:.2f} MB per gradient, {reply_mb:.2f} MB per reply", flush=True)
    print(
        f"{'workers':>7} {'shm f/s':>9} {'tcp f/s':>9} {'tcp/shm':>8} {'grad/s/worker':>13} "
        f"{'MB/s/worker each way':>21} {'Gbit/s, all workers':>20}",
        flush=True,
    )
    for n in args.workers:
        fps = {"auto": [], "tcp": []}
        gradients_per_s = []
        for r in range(args.repeats):
            for transport in ("auto", "tcp"):
                run_dir = args.out / f"workers-{n}-{transport}-{r}"
                options = ["--transport", transport, "--lr", "1e-12", "--collapse-drop", "0"]
                s = trainer(n, args.frames, run_dir, options)
                fps[transport].append(s["fps"])
                if transport == "tcp":
                    gradients_per_s.append(s["fps"] * s["gradients"] / max(s["frames"], 1) / n)
        shm, tcp = statistics.median(fps["auto"]), statistics.median(fps["tcp"])
        per_worker = statistics.median(gradients_per_s)
        row = {
            "workers": n,
            "shm_fps": fps["auto"],
            "tcp_fps": fps["tcp"],
            "tcp_over_shm": tcp / shm,
            "gradients_per_s_per_worker": per_worker,
            "mb_per_s_per_worker_each_way": per_worker * grad_mb,
            "gbit_per_s_all_workers_each_way": n * per_worker * grad_mb * 8 / 1000,
        }
        rows.append(row)
        print(
            f"{n:7d} {shm:9,.0f} {tcp:9,.0f} {row['tcp_over_shm']:8.2f} {per_worker:13.1f} "
            f"{row['mb_per_s_per_worker_each_way']:21.1f} {row['gbit_per_s_all_workers_each_way']:20.2f}",
            flush=True,
        )
    result = {"parameters": n_params, "gradient_mb": grad_mb, "reply_mb": reply_mb, "frames": args.frames, "rows": rows}
    (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
