"""One worker's throughput without MPI: env frames/s of rollout + gradient, and where the time goes.

    python -m a3c.bench.worker --seconds 20 --action-repeat 1 2 4 8
    python -m a3c.bench.worker --action-repeat 4 --anchor-coef 0 1   # the cost of --anchor-coef
    python -m a3c.bench.worker --action-repeat 4 --limits            # against the sum of its parts
    python -m a3c.bench.worker --action-repeat 4 --envs-per-worker 1 4   # one env against four, batched
    python -m a3c.bench.worker --action-repeat 4 --algo a3c ddqn         # A3C's worker against Double DQN's
    python -m a3c.bench.worker --action-repeat 4 --sil-coef 0 1          # the cost of self-imitation
    python -m a3c.bench.worker --action-repeat 4 --recurrent none lstm   # the cost of an LSTM

All settings run one after another in this process, so their ratios are comparable. Unless an option says
otherwise, the worker is the default recipe's: self-imitation at --sil-coef 1 and gradients at the latest
weights, as plain ./mpirun.sh chooses them at every worker count.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from a3c.auto import SIL_COEF


def measure(
    action_repeat: int,
    seconds: float,
    anchor_coef: float = 0.0,
    envs_per_worker: int = 1,
    algo: str = "a3c",
    sil_coef: float = 0.0,
    recurrent: str = "none",
) -> dict:
    import torch

    from a3c import auto, comm
    from a3c.config import Config
    from a3c.native import keep_freed_memory
    from a3c.worker import Rollout

    torch.set_num_threads(1)
    keep_freed_memory()  # as a3c.train's workers do
    if algo == "ddqn":
        from a3c.dqn_worker import QWorker

        cfg = Config(algo="ddqn", action_repeat=action_repeat)
        worker = QWorker(cfg, rank=1)
        # late in a run: epsilon at its end, so the network picks almost every action; a full memory's sampling
        worker.params_msg.ints[comm.P_FRAMES] = cfg.epsilon_frames
        while len(worker.memory) < cfg.learning_starts:
            worker.collect()
    else:
        cfg = Config(
            action_repeat=action_repeat,
            anchor_coef=anchor_coef,
            envs_per_worker=envs_per_worker,
            sil_coef=sil_coef,
            gradient_at=auto.GRADIENT_AT,
            recurrent=recurrent,
        )
        worker = Rollout(cfg, rank=1)
        while worker.sil and not worker.sil.sampleable():  # self-imitation draws from ended episodes only
            worker.gradient(worker.collect()[0])
    frames, collect_time, grad_time = 0, 0.0, 0.0
    env_time, rollouts = 0.0, 0

    def timed(env_step):
        def step(action):
            nonlocal env_time
            t = time.perf_counter()
            out = env_step(action)
            env_time += time.perf_counter() - t
            return out

        return step

    for env in worker.envs:
        env.step = timed(env.step)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        worker.received(version=rollouts)  # as after each receive: the anchor's average folds in the weights
        segments, n, _ = worker.collect()
        t1 = time.perf_counter()
        worker.gradient(segments)
        worker.grad_msg.ints[comm.G_STATUS] = comm.STATUS_OK
        worker.grad_msg.seal()  # the finite test each worker makes before it sends (worker_loop)
        t2 = time.perf_counter()
        frames, collect_time, grad_time = frames + n, collect_time + t1 - t0, grad_time + t2 - t1
        rollouts += 1
    total = collect_time + grad_time
    return {
        "algo": algo,
        "action_repeat": action_repeat,
        "anchor_coef": anchor_coef,
        "envs_per_worker": envs_per_worker,
        "sil_coef": sil_coef,
        "recurrent": recurrent,
        "frames_per_s": frames / total,
        "gradients_per_s": rollouts / total,
        "env_share": env_time / total,
        "forward_share": (collect_time - env_time) / total,
        "gradient_share": grad_time / total,
    }


def network_flops(model, obs_shape) -> tuple[float, float]:
    """(FLOPs of one forward pass on one observation, FLOPs of its first layer), counting a multiply-add as
    two, from the conv and linear layers' shapes: the first layer's share matters because backward needs no
    gradient for the pixels."""
    import torch

    counts = []

    def count(layer, inputs, out):
        per_output = layer.weight[0].numel()  # in_channels * kernel area, or in_features
        counts.append(2.0 * out.numel() * per_output)

    hooks = [
        m.register_forward_hook(count) for m in model.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))
    ]
    try:
        with torch.no_grad():
            model(torch.zeros((1, *obs_shape), dtype=torch.uint8))
    finally:
        for h in hooks:
            h.remove()
    return sum(counts), counts[0]


def matmul_rate(seconds: float) -> float:
    """FLOP/s of one thread's float32 matrix products of 512 x 512 on this core: what the network's layers
    could run at if nothing but arithmetic counted."""
    import torch

    a, b = torch.rand(512, 512), torch.rand(512, 512)
    out, calls = torch.empty(512, 512), 0
    torch.mm(a, b, out=out)
    start = time.process_time()
    while time.process_time() - start < seconds:
        torch.mm(a, b, out=out)
        calls += 1
    return 2 * 512**3 * calls / (time.process_time() - start)


def parts(action_repeat: int, seconds: float, sil_coef: float) -> dict:
    """What one agent step of a worker is made of, each part timed alone in this process, in CPU seconds:
    `physics`, a frame simulated and not drawn; `draw`, a drawn frame over and above its physics; `act`, the
    network's forward on one observation and the sampled action; `learn`, the gradient of one rollout (forward
    and backward over its n_steps + 1 observations and, with sil_coef, the self-imitation batch; the returns,
    the loss), per agent step. `limit` is the frames/s per core of a worker that spent nothing else:
    action_repeat frames for action_repeat physics frames, one drawing, one act and one agent step's share of
    learning. `flops` is the network's arithmetic per agent step, `rate` this core's matrix-product FLOP/s,
    and `floor` the frames/s allowed by the physics, the drawing and that arithmetic at that rate."""
    import numpy as np
    import torch

    from a3c import auto
    from a3c.config import Config
    from a3c.model import sample_action
    from a3c.native import keep_freed_memory
    from a3c.worker import Rollout
    from envs.bench import frames_per_second
    from envs.car_racing import FastCarRacing

    torch.set_num_threads(1)
    keep_freed_memory()
    undrawn = FastCarRacing(action_repeat=1)
    blank = np.zeros((96, 96, 3), dtype=np.uint8)
    undrawn._render = lambda mode: blank  # physics and reward only: no frame is drawn
    # envs.bench's scripted drive; the frame counts aim at about a quarter of `seconds` each
    physics = 1 / frames_per_second(undrawn, 1, max(200, int(1000 * seconds)), fast=True)
    draw = 1 / frames_per_second(FastCarRacing(action_repeat=1), 1, max(20, int(75 * seconds)), fast=True) - physics

    cfg = Config(action_repeat=action_repeat, sil_coef=sil_coef, gradient_at=auto.GRADIENT_AT)
    worker = Rollout(cfg, rank=1)
    obs = torch.from_numpy(np.ascontiguousarray(worker.obs[0][None]))
    calls, start = 0, time.process_time()
    while time.process_time() - start < seconds / 4:
        with torch.no_grad():
            sample_action(worker.model(obs)[0])
        calls += 1
    act = (time.process_time() - start) / calls
    while worker.sil and not worker.sil.sampleable():
        worker.gradient(worker.collect()[0])
    rollouts = [worker.collect() for _ in range(5)]
    steps, done, start = 0, 0, time.process_time()
    while time.process_time() - start < seconds / 4:
        segments = rollouts[done % len(rollouts)][0]
        worker.gradient(segments)
        steps, done = steps + sum(len(s.actions) for s in segments), done + 1
    learn = (time.process_time() - start) / steps
    step = action_repeat * physics + draw + act + learn
    forward, first = network_flops(worker.model, worker.obs[0].shape)
    per_sample = 3 * forward - first  # forward, and backward's two products a layer but one in the first
    n = cfg.n_steps
    flops = forward + per_sample * ((n + 1) / n + (cfg.sil_batch / n if sil_coef > 0 else 0.0))
    rate = matmul_rate(seconds / 8)
    floor = action_repeat / (action_repeat * physics + draw + flops / rate)
    return {
        "physics": physics,
        "draw": draw,
        "act": act,
        "learn": learn,
        "limit": action_repeat / step,
        "flops": flops,
        "rate": rate,
        "floor": floor,
    }


def ran(result: dict | None, limit: float) -> str:
    """How near the measured worker of the parts' setting (one env, no anchor) came to a limit."""
    return "" if result is None else f"; the worker with one env ran at {result['frames_per_s'] / limit:.0%} of it"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.bench.worker", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="seconds per setting")
    p.add_argument("--action-repeat", type=int, nargs="+", default=[1, 2, 4, 8])
    p.add_argument("--anchor-coef", type=float, nargs="+", default=[0.0], help="each value is one setting")
    p.add_argument("--envs-per-worker", type=int, nargs="+", default=[1], help="each value is one setting")
    p.add_argument("--algo", nargs="+", default=["a3c"], choices=["a3c", "ddqn"], help="each value is one setting")
    p.add_argument(
        "--sil-coef", type=float, nargs="+", default=None, help=f"each value is one setting (default {SIL_COEF:g})"
    )
    p.add_argument(
        "--recurrent", nargs="+", default=["none"], choices=["none", "lstm"], help="each value is one setting"
    )
    p.add_argument("--limits", action="store_true", help="also time each part of a step alone, and their sum")
    args = p.parse_args(argv)
    if min(args.envs_per_worker) < 1:
        p.error(f"--envs-per-worker must be at least 1, got {min(args.envs_per_worker)}")
    a3c_only = args.anchor_coef != [0.0] or args.envs_per_worker != [1] or args.sil_coef is not None
    if "ddqn" in args.algo and (a3c_only or args.recurrent != ["none"]):
        p.error(
            "--anchor-coef, --envs-per-worker, --sil-coef and --recurrent are A3C's: measure them without --algo ddqn"
        )
    args.sil_coef = args.sil_coef or [SIL_COEF]
    if min(args.sil_coef) < 0:
        p.error(f"--sil-coef must be >= 0, got {min(args.sil_coef)}")
    print(
        f"{'algo':>5} {'repeat':>6} {'anchor':>6} {'envs':>4} {'sil':>4} {'memory':>6} {'frames/s':>9} {'env':>6} "
        f"{'act':>6} {'grad':>6}"
    )
    for k in args.action_repeat:
        single = None
        for algo in args.algo:
            for coef in args.anchor_coef:
                for count in args.envs_per_worker:
                    # only A3C's: --algo ddqn with them is refused above
                    for sil, memory in ((sil, memory) for sil in args.sil_coef for memory in args.recurrent):
                        r = measure(k, args.seconds, coef, count, algo, sil, memory)
                        one = count == 1 and algo == "a3c" and coef == 0 and memory == "none"
                        if one and sil == args.sil_coef[-1]:
                            single = r  # the setting the parts below describe
                        print(
                            f"{algo:>5} {k:>6} {coef:>6g} {count:>4} {sil:>4g} {memory:>6} {r['frames_per_s']:9.1f} "
                            f"{100 * r['env_share']:5.1f}% {100 * r['forward_share']:5.1f}% "
                            f"{100 * r['gradient_share']:5.1f}%",
                            flush=True,
                        )
        if args.limits:
            q = parts(k, args.seconds, args.sil_coef[-1])
            ms = {name: f"{1000 * q[name]:.3f}" for name in ("physics", "draw", "act", "learn")}
            print(
                f"{'':>6} parts, ms per frame or step: physics {ms['physics']} x {k}, draw {ms['draw']}, "
                f"act {ms['act']}, learn {ms['learn']} (sil {args.sil_coef[-1]:g}): at most {q['limit']:.0f} "
                f"frames/s{ran(single, q['limit'])}",
                flush=True,
            )
            network = q["flops"] / q["rate"]
            print(
                f"{'':>6} limits per core: physics alone {1 / q['physics']:.0f} frames/s; with one drawn frame "
                f"an agent step {k / (k * q['physics'] + q['draw']):.0f}; the network's "
                f"{q['flops'] / 1e6:.1f} MFLOP an agent step at this core's {q['rate'] / 1e9:.1f} GFLOP/s of "
                f"matrix products alone {k / network:.0f}; all three {q['floor']:.0f}{ran(single, q['floor'])}; "
                f"act and learn at {network / (q['act'] + q['learn']):.0%} of that rate",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
