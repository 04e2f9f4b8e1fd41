"""Behaviour cloning, then DAgger, from a3c.expert: `./mpirun.sh --pretrain [options]`, which runs
`mpirun -n N python -m mpi4py -m a3c.pretrain [options]`.

Every worker drives its own env with the round's mixture of expert and learner and sends each episode's
states, the expert's labels for them and the critic's targets to rank 0 (a3c/dagger.py). Rank 0 adds them to
one dataset, trains the network on all of it, and sends the new weights out for the next round. It writes
checkpoints/last.pt after every round: `python -m a3c.evaluate` scores it, and `./mpirun.sh --init-from` starts
A3C from it. A stopped pretraining keeps the last round's checkpoint; it does not resume.

Exit codes as a3c.train's: 0 done, 2 bad input (one line, nothing started), 128 + N stopped by signal N.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SDL_NO_SIGNAL_HANDLERS", "1")

from a3c import config, exit_with, rundir
from a3c.config import Config, ConfigError
from a3c.dagger import CONFIG_OPTIONS, Pretrain
from a3c.shutdown import EXIT_BAD_INPUT, StopRequest

TAG_ROUND, TAG_EPISODE = 21, 22
# rank 0 -> worker: [version, command, round, episodes (int32) | beta | weights]
R_VERSION, R_COMMAND, R_ROUND, R_EPISODES, R_BETA = 0, 1, 2, 3, 4
ROUND_HEADER = 5
CMD_DRIVE, CMD_STOP = 0, 1


def build_parser(defaults: bool = True):
    parser = config.new_parser(
        "a3c.pretrain",
        "Behaviour cloning and DAgger from a3c.expert over MPI; rank 0 trains, the rest drive.",
        defaults,
    )
    config.add_fields(parser, Config, names=CONFIG_OPTIONS, defaults=defaults)
    config.add_fields(parser, Pretrain, defaults=defaults)
    return parser


def parse_args(argv: list[str]) -> tuple[Config, Pretrain]:
    args = vars(build_parser().parse_args(argv))
    pre = {f.name for f in dataclasses.fields(Pretrain)}
    cfg = Config(**{k: v for k, v in args.items() if k not in pre}).validate()
    return cfg, Pretrain(**{k: v for k, v in args.items() if k in pre}).validate()


def check_new_run_dir(cfg: Config):
    run_dir = cfg.resolved_run_dir()
    try:
        rundir.check_run_dir(run_dir)
    except ConfigError as e:
        if "already holds a run" in str(e):  # its own advice, --resume, is a3c.train's
            raise ConfigError(
                f"--run-dir {run_dir} already holds a run; pretraining does not resume: give another"
            ) from None
        raise
    return run_dir


def prepare(argv: list[str], world_size: int) -> tuple[Config, Pretrain]:
    cfg, options = parse_args(argv)
    run_dir = check_new_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg.run_dir = str(run_dir)
    rundir.write_json(
        run_dir / "config.json",
        {"config": cfg.to_dict(), "pretrain": dataclasses.asdict(options), "world_size": world_size},
        indent=2,
    )
    return cfg, options


def split(episodes: int, workers: int) -> list[int]:
    """Episodes per worker for one round: as even as it goes, the first workers taking the remainder."""
    return [episodes // workers + (w < episodes % workers) for w in range(workers)]


def run_worker(cfg: Config, options: Pretrain, world, stop: StopRequest) -> int:
    import numpy as np
    import torch

    import envs
    from a3c import comm
    from a3c.config import worker_seed
    from a3c.dagger import EpisodeMessage, targets
    from a3c.expert import DISCRETE, Expert, soft_label
    from a3c.model import build_model, flatten_parameters, num_parameters, sample_action

    env = envs.make_env_from_config(cfg)()
    action_set = envs.ACTION_SETS[cfg.action_set]
    model = build_model(cfg, env.observation_space.shape, len(action_set))
    n = num_parameters(model)
    orders = comm.Message(ROUND_HEADER, n)
    msg, ints = orders.buf, orders.ints
    flatten_parameters(model, orders.payload, np.zeros(n, np.float32))
    model.requires_grad_(False)
    out = EpisodeMessage(env.observation_space.shape, cfg.action_repeat, len(action_set))
    one_hot = np.eye(len(action_set), dtype=np.float32)
    expert, rng = Expert(DISCRETE), np.random.default_rng(worker_seed(cfg.seed, world.rank))
    torch.manual_seed(worker_seed(cfg.seed, world.rank))  # the learner's samples
    driven, poll = 0, cfg.poll_interval

    def give_up():
        return stop.requested()

    while True:
        if not comm.wait(world.Irecv(msg, source=0, tag=TAG_ROUND), poll, give_up=give_up):
            return stop.exit_code()
        if ints[R_COMMAND] == CMD_STOP:
            env.close()
            return 0
        for _ in range(int(ints[R_EPISODES])):
            obs, _ = env.reset(seed=worker_seed(cfg.seed, world.rank, restart=driven))
            expert.reset(env)
            driven += 1
            observations, labels, rewards, from_expert = [], [], [], 0
            while True:
                command = expert.command()
                chosen = expert.discrete(action_set, command)
                if rng.random() < msg[R_BETA]:
                    action, from_expert = chosen, from_expert + 1
                else:
                    with torch.no_grad():
                        logits = model(torch.from_numpy(obs[None]))[0]
                    action = int(sample_action(logits) if options.learner == "sample" else logits.argmax())
                observations.append(obs)
                labels.append(soft_label(command, action_set) if options.labels == "soft" else one_hot[chosen])
                obs, reward, terminated, truncated, info = env.step(action)
                rewards.append(reward)
                if terminated or truncated:
                    break
            last = 0.0
            if truncated:
                with torch.no_grad():
                    last = float(model(torch.from_numpy(obs[None]))[1][0])
            scaled = np.asarray(rewards, dtype=np.float32) * cfg.reward_scale
            out.write(
                np.stack(observations), labels, targets(scaled, truncated, last, cfg.gamma), truncated,
                from_expert, int(info["episode"]["l"]), float(info["episode"]["r"]),
            )  # fmt: skip
            if not comm.wait(world.Isend(out.buf, dest=0, tag=TAG_EPISODE), poll, give_up=give_up):
                return stop.exit_code()


def run_master(cfg: Config, options: Pretrain, world, stop: StopRequest) -> dict:
    from pathlib import Path

    import numpy as np
    import torch
    from mpi4py import MPI
    from torch.utils.tensorboard import SummaryWriter

    import envs
    from a3c import checkpoint, comm
    from a3c.dagger import Dataset, EpisodeMessage, beta, supervised_epoch
    from a3c.model import build_model, flatten_parameters, num_parameters

    run_dir = Path(cfg.run_dir)
    (run_dir / "checkpoints").mkdir(exist_ok=True)
    obs_shape, n_actions = envs.spaces(cfg)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg, obs_shape, n_actions)
    n = num_parameters(model)
    orders = comm.Message(ROUND_HEADER, n)
    out = orders.buf
    flatten_parameters(model, orders.payload, np.zeros(n, np.float32))
    optimizer = torch.optim.Adam(model.parameters(), lr=options.bc_lr)
    data, rng = Dataset(options.max_states, obs_shape, n_actions), np.random.default_rng(cfg.seed)
    inboxes = [EpisodeMessage(obs_shape, cfg.action_repeat, n_actions) for _ in range(1, world.size)]
    writer = SummaryWriter(log_dir=str(run_dir))
    writer.add_text("hyperparameters", config.hparams_markdown(cfg))
    start, frames, updates, rounds, poll = time.monotonic(), 0, 0, [], cfg.poll_interval
    state = {}

    def send_all(command: int, round_index: int, b: float, counts: list[int]) -> None:
        """The round's orders (or stop) to every worker; a stop gives up on a worker gone within STOP_GRACE."""
        out_ints = orders.ints
        sends, deadline = [], time.monotonic() + comm.STOP_GRACE

        def gone() -> bool:
            return command == CMD_STOP and time.monotonic() > deadline

        for w, count in enumerate(counts):
            out_ints[[R_VERSION, R_COMMAND, R_ROUND, R_EPISODES]] = updates, command, round_index, count
            out[R_BETA] = b
            sends.append(world.Isend(out.copy(), dest=w + 1, tag=TAG_ROUND))
        for request in sends:
            comm.wait(request, poll, give_up=gone)

    for r in range(options.rounds):
        if stop.requested():
            break
        b = beta(options, r)
        counts = split(options.episodes_per_round, world.size - 1)
        send_all(CMD_DRIVE, r, b, counts)
        waiting = {w: counts[w] for w in range(len(counts)) if counts[w]}
        receiving = [inboxes[w].buf for w in range(len(counts))]
        requests = [
            world.Irecv(receiving[w], source=w + 1, tag=TAG_EPISODE) if w in waiting else MPI.REQUEST_NULL
            for w in range(len(counts))
        ]
        returns, expert_share, status = [], [], MPI.Status()
        while waiting and not stop.requested():
            w = comm.wait_any(requests, poll, timeout=0.5, status=status, give_up=stop.requested)
            if w is None:
                continue
            msg = inboxes[w]
            steps = msg.steps()
            data.add(msg.obs[:steps], msg.labels[:steps], msg.targets[:steps])
            frames += int(msg.ints[msg.FRAMES])
            returns.append(float(msg.buf[msg.RETURN]))
            expert_share.append(int(msg.ints[msg.EXPERT]) / steps)
            writer.add_scalar("pretrain/episode_return", returns[-1], frames)
            waiting[w] -= 1
            if waiting[w]:
                requests[w] = world.Irecv(receiving[w], source=w + 1, tag=TAG_EPISODE)
            else:
                del waiting[w]
                requests[w] = MPI.REQUEST_NULL
        if waiting:  # stopped mid-round: the episodes not in yet are dropped
            break
        for _ in range(options.epochs):
            policy_loss, value_loss, accuracy = supervised_epoch(
                model, optimizer, data, options.batch_size, cfg.value_coef, options.critic == "returns", rng
            )
            updates += -(-data.size // options.batch_size)
        record = {
            "round": r, "beta": b, "episodes": len(returns), "mean_return": float(np.mean(returns)),
            "expert_share": float(np.mean(expert_share)), "states": data.size, "states_added": data.added,
            "policy_loss": policy_loss, "value_loss": value_loss, "accuracy": accuracy, "frames": frames,
        }  # fmt: skip
        rounds.append(record)
        for key in ("beta", "mean_return", "expert_share", "states", "policy_loss", "value_loss", "accuracy"):
            writer.add_scalar(f"pretrain/{key}", record[key], r)
        writer.flush()
        state = {
            "model": {k: v.clone() for k, v in model.state_dict().items()},
            "optimizer": optimizer.state_dict(), "frames": frames, "updates": updates, "config": cfg.to_dict(),
            "trained_seconds": time.monotonic() - start,
            "obs_shape": list(obs_shape), "n_actions": n_actions, "pretrain": dataclasses.asdict(options),
            "rounds": rounds, "episodes": sum(x["episodes"] for x in rounds), "returns": [],
        }  # fmt: skip
        checkpoint.save(run_dir / "checkpoints" / "last.pt", state)
        print(
            f"a3c.pretrain: round {r} (beta {b:.3f}): {len(returns)} episodes, mean return "
            f"{record['mean_return']:.1f} ({100 * record['expert_share']:.0f}% expert steps); dataset "
            f"{data.size:,} states; accuracy {accuracy:.3f}, policy loss {policy_loss:.3f}, value loss "
            f"{value_loss:.3f}",
            flush=True,
        )
    send_all(CMD_STOP, len(rounds), 0.0, [0] * (world.size - 1))
    writer.close()
    return {
        "rounds": rounds, "frames": frames, "updates": updates, "wall_seconds": time.monotonic() - start,
        "stopped_early": stop.name() if stop.requested() else "", "checkpoint_written": bool(state),
    }  # fmt: skip


def preflight(argv: list[str]) -> int:
    """`--print-run-dir ARGS`: check ARGS as rank 0 will and print the run folder, before mpirun starts any rank
    (./mpirun.sh --pretrain)."""
    try:
        cfg, _ = parse_args(argv)
        check_new_run_dir(cfg)
    except ConfigError as e:
        print(f"a3c.pretrain: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SystemExit as e:  # argparse has printed its own one-line message
        return int(e.code or 0)
    print(cfg.resolved_run_dir())
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "-h" in argv or "--help" in argv:
        build_parser().print_help()
        return 0
    if argv[:1] == ["--print-run-dir"]:
        return preflight(argv[1:])
    from mpi4py import MPI

    world = MPI.COMM_WORLD
    stop = StopRequest()
    if world.size < 2:
        print("a3c.pretrain: error: needs at least 2 MPI ranks (rank 0 trains, the rest drive)", file=sys.stderr)
        return EXIT_BAD_INPUT
    error = cfg = options = None
    if world.rank == 0:
        try:
            cfg, options = prepare(argv, world.size)
        except (ConfigError, OSError) as e:
            error = str(e)
        except SystemExit as e:  # argparse has printed its own one-line message
            error = f"exit {e.code}"
    error, data = world.bcast((error, (cfg.to_dict(), dataclasses.asdict(options)) if cfg else None), root=0)
    if error:
        if world.rank == 0 and not error.startswith("exit "):
            print(f"a3c.pretrain: error: {error}", file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT
    cfg, options = Config.from_dict(data[0]), Pretrain(**data[1])
    import torch

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as a3c.train's ranks: subnormal optimizer state steps 16x slower
    if world.rank != 0:
        return run_worker(cfg, options, world, stop)
    from pathlib import Path

    summary = run_master(cfg, options, world, stop)
    (Path(cfg.run_dir) / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"a3c.pretrain: done, {summary['frames']:,} frames; {cfg.run_dir}/checkpoints/last.pt", flush=True)
    return stop.exit_code() if stop.requested() else 0


if __name__ == "__main__":
    exit_with(main())
