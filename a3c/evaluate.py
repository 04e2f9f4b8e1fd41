"""Score a checkpoint the way the papers do: mean ± std of the raw reward over N stock CarRacing episodes.

    python -m a3c.evaluate runs/reference/model.pt --episodes 100 --json eval.json
    python -m a3c.evaluate --expert                 # a3c.expert's driving from the game's state: the ceiling
    mpirun -n 4 python -m mpi4py -m a3c.evaluate CHECKPOINT      # episodes spread over the ranks

Only the agent's own observation and action wrappers go around gymnasium's stock env. Training-only settings
(reward scaling and anything like it) are never applied here, and the returns come from envs.EpisodeFrames,
which sits directly on the stock env, under every other wrapper.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from a3c import exit_with
from a3c.config import TRAIN_SEEDS_FROM

os.environ.setdefault("OMP_NUM_THREADS", "1")

DEFAULT_SEED = 1_000_000
TAG_RESULT = 21


def parse_args(argv):
    p = argparse.ArgumentParser(prog="a3c.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path, nargs="?", help="a checkpoint (last.pt, best.pt or a shipped model.pt)")
    p.add_argument("--episodes", type=int, default=100, help="test episodes")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the first episode; episode i uses seed+i")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--sample", action="store_true", help="sample actions from the policy instead of taking argmax")
    p.add_argument(
        "--fast",
        action="store_true",
        help="score on FastCarRacing-v0 (pixel-identical, faster) instead of the stock env",
    )
    p.add_argument("--random", action="store_true", help="uniform random actions: the baseline to beat")
    p.add_argument(
        "--expert",
        nargs="?",
        const="continuous",
        choices=["continuous", "discrete"],
        help="score a3c.expert instead of a checkpoint: its own continuous driving every frame, or mapped onto "
        "the default discrete actions at the default action repeat, as it labels states for a learner",
    )
    p.add_argument("--video", type=Path, default=None, help="record the first episodes of rank 0 here (mp4)")
    p.add_argument("--video-episodes", type=int, default=3, help="episodes to record with --video")
    args = p.parse_args(argv)
    if (args.checkpoint is None) == (args.expert is None):
        p.error("give a checkpoint or --expert, not both" if args.expert else "a checkpoint is needed (or --expert)")
    if args.expert and (args.sample or args.random):
        p.error("--expert drives by itself: --sample and --random do not apply")
    if args.episodes < 1:
        p.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.seed < 0:
        p.error(f"--seed must be >= 0, got {args.seed}")
    if args.seed + args.episodes > TRAIN_SEEDS_FROM:
        p.error(
            f"--seed: the test seeds {args.seed}..{args.seed + args.episodes - 1} must stay below {TRAIN_SEEDS_FROM}, "
            "where the training seeds begin"
        )
    if args.json is not None and args.json.exists() and args.json.is_dir():
        p.error(f"--json {args.json} is a folder")
    return args


def make_eval_env(cfg, video_dir=None, video_episodes=3, fast=False, continuous=False):
    """The stock env (or its pixel-identical fast twin) with the agent's observation/action wrappers only;
    `continuous` keeps CarRacing's own actions (a3c.expert's)."""
    import envs

    return envs.make_env(
        envs.FAST_ID if fast else envs.STOCK_ID,
        cfg.action_set,
        cfg.action_repeat,
        cfg.frame_stack,
        video_dir=str(video_dir) if video_dir else None,
        video_episodes=video_episodes,
        policy="continuous" if continuous else cfg.policy,
        road_contrast=getattr(cfg, "road_contrast", 1.0),
    )()


def expert_actor(kind: str, env, action_set):
    """obs -> action of a3c.expert, which reads the game's state and ignores the observation."""
    from a3c.expert import DISCRETE, Expert

    expert = Expert() if kind == "continuous" else Expert(DISCRETE)

    def act(obs):
        if expert.env is None or expert.track is not env.unwrapped.track:  # a new episode, a new track
            expert.reset(env)
        return expert.command() if kind == "continuous" else expert.discrete(action_set)

    return act


def actor(model, policy: str, env=None):
    """obs -> action (an index, or a Beta policy's array): the network's greedy one ("greedy") or a sample
    ("sample"), or uniform ("random", which needs the env for its action space)."""
    import torch

    if policy == "random":
        return lambda obs: env.action_space.sample()

    from a3c.model import greedy_action, sample_action

    greedy = policy == "greedy"
    memory = {}  # a recurrent network's LSTM state, which run_episode clears at each reset

    def act(obs):
        with torch.no_grad():
            if getattr(model, "recurrent", False):
                out, _, memory["state"] = model.step(torch.from_numpy(obs[None]), memory.get("state"))
                action = greedy_action(out, model.policy) if greedy else sample_action(out, model.policy)
            else:
                action = model.act(torch.from_numpy(obs[None]), greedy=greedy)
        return action[0].numpy() if action.dim() > 1 else int(action[0])

    act.new_episode = memory.clear
    return act


def run_episode(env, act, seed: int, after_step=None) -> tuple[float, int]:
    """(raw return, frames) of one episode played by act(obs) -> action; after_step(terminated, truncated), if
    given, is called after every agent step (a3c.tools.episodes reads the game's state there)."""
    import torch

    # Everything random is seeded per episode, so the scores do not depend on how many ranks share the work.
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    torch.manual_seed(seed)
    if hasattr(act, "new_episode"):
        act.new_episode()
    while True:
        obs, _, terminated, truncated, info = env.step(act(obs))
        if after_step is not None:
            after_step(terminated, truncated)
        if terminated or truncated:
            return float(info["episode"]["r"]), int(info["episode"]["l"])


def summarize(returns, lengths, seed: int, checkpoint: Path, policy: str, env_id: str) -> dict:
    import numpy as np

    r = np.asarray(returns, dtype=np.float64)
    return {
        "checkpoint": str(checkpoint),
        "env_id": env_id,
        "policy": policy,
        "episodes": len(r),
        "seed": seed,
        "mean": float(r.mean()),
        "std": float(r.std()),
        "min": float(r.min()),
        "max": float(r.max()),
        "returns": [float(x) for x in r],
        "lengths": [int(x) for x in lengths],
    }


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    import torch

    if args.video:
        try:
            import moviepy  # noqa: F401  (RecordVideo needs it, and fails late without it)
        except ImportError:
            print("a3c.evaluate: error: --video needs moviepy: pip install 'a3c-carracing[video]'", file=sys.stderr)
            return 2
    from mpi4py import MPI

    from a3c.checkpoint import CheckpointError, load_model

    torch.set_num_threads(1)
    world = MPI.COMM_WORLD
    video = args.video if world.rank == 0 else None
    if args.expert:
        import envs
        from a3c.config import Config

        cfg, policy = Config(), f"expert {args.expert}"
        if args.expert == "continuous":  # every frame, in CarRacing's own action space
            cfg = Config(action_repeat=1, frame_stack=1)
        env = make_eval_env(cfg, video, args.video_episodes, args.fast, continuous=args.expert == "continuous")
        act = expert_actor(args.expert, env, envs.ACTION_SETS[cfg.action_set])
    else:
        try:
            cfg, model, _ = load_model(args.checkpoint)
        except CheckpointError as e:
            if world.rank == 0:
                print(f"a3c.evaluate: error: {e}", file=sys.stderr)
            return 2
        if args.sample and cfg.algo == "ddqn":
            if world.rank == 0:
                print(
                    "a3c.evaluate: error: --sample: a ddqn checkpoint is a Q network, scored greedy on Q",
                    file=sys.stderr,
                )
            return 2
        model.eval()
        policy = "random" if args.random else "sample" if args.sample else "greedy"
        env = make_eval_env(cfg, video, args.video_episodes, args.fast)
        act = actor(model, policy, env)
    mine = list(range(world.rank, args.episodes, world.size))
    results: dict[int, tuple[float, int]] = {}
    start = time.monotonic()

    def progress(index, ret, length):
        results[index] = (ret, length)
        done = len(results)
        rate = done / (time.monotonic() - start)
        print(
            f"episode {done}/{args.episodes}  seed {args.seed + index}  return {ret:7.1f}  "
            f"ETA {(args.episodes - done) / rate:4.0f} s",
            flush=True,
        )

    for index in mine:
        ret, length = run_episode(env, act, args.seed + index)
        if world.rank == 0:
            progress(index, ret, length)
            while world.iprobe(source=MPI.ANY_SOURCE, tag=TAG_RESULT):
                progress(*world.recv(source=MPI.ANY_SOURCE, tag=TAG_RESULT))
        else:
            world.send((index, ret, length), dest=0, tag=TAG_RESULT)
    env.close()
    if world.rank == 0:
        while len(results) < args.episodes:
            if world.iprobe(source=MPI.ANY_SOURCE, tag=TAG_RESULT):
                progress(*world.recv(source=MPI.ANY_SOURCE, tag=TAG_RESULT))
            else:
                time.sleep(0.05)  # a blocking recv would spin a core the other ranks need
        order = sorted(results)
        env_id = env.unwrapped.spec.id
        returns, lengths = [results[i][0] for i in order], [results[i][1] for i in order]
        source = args.checkpoint if args.checkpoint else f"a3c.expert ({args.expert})"
        summary = summarize(returns, lengths, args.seed, source, policy, env_id)
        print(
            f"{env_id} over {summary['episodes']} episodes: {summary['mean']:.1f} ± {summary['std']:.1f} "
            f"(min {summary['min']:.1f}, max {summary['max']:.1f})",
            flush=True,
        )
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.json.with_name(args.json.name + ".tmp")
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
            os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    exit_with(main())
