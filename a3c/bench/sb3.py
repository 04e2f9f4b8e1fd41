"""A3C against Stable-Baselines3's A2C (and this project's Double DQN) on this machine: the same wall-clock
budget, observations, actions and test seeds.

    pip install -e '.[bench]'
    python -m a3c.bench.sb3 --minutes 60 --episodes 100 --out runs/sb3-vs-a3c
    python -m a3c.bench.sb3 --minutes 60 --methods a3c ddqn --out runs/ddqn-vs-a3c   # no SB3 needed

One method after the other, never both at once, so each has every core:

- A3C: `./mpirun.sh` (cores + 1 ranks, the default config, so its 6 M-frame budget and linear lr decay) in its
  own run folder; if the clock runs out first it is stopped with SIGTERM (the orderly stop, which writes last.pt);
- DDQN: the same with `./mpirun.sh --algo ddqn` and its defaults; scored greedy on Q;
- SB3 A2C with its default hyperparameters: a SubprocVecEnv of one env per core, each env exactly what an A3C
  worker steps (FastCarRacing, the 4 discrete actions, repeat 4, grayscale, 4 frames stacked, the training
  reward ×0.1), stopped by a callback when the budget is up.

Each method runs its own defaults: SB3's lr is constant, A3C's decays linearly to zero at its frame budget; an
A3C that finishes its frames before the clock gets no extra time. The budget counts from launch, so start-up is
charged to each. Then both
are scored the same way: greedy, the raw reward, seeds 1,000,000 + i, on FastCarRacing, which returns what
the stock CarRacing-v3 returns (tests/test_envs.py). Frames are env frames.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from a3c.bench.scaling import mpi_environment
from a3c.evaluate import DEFAULT_SEED, actor, make_eval_env, run_episode, summarize

ROOT = Path(__file__).resolve().parents[2]


def run_project(out: Path, seconds: float, cores: int, algo: str) -> dict:
    """`./mpirun.sh [--algo ALGO]` in out/ALGO, stopped with SIGTERM when the clock runs out."""
    run_dir = out / algo
    cmd = [str(ROOT / "mpirun.sh"), "-n", str(cores + 1), "--run-dir", str(run_dir)]
    cmd += ["--log-interval", "30"] + (["--algo", algo] if algo != "a3c" else [])
    env = mpi_environment()
    with open(out / f"{algo}.log", "w") as log:
        start = time.monotonic()
        job = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        while time.monotonic() - start < seconds and job.poll() is None:
            time.sleep(0.5)
        if job.poll() is None:
            # TERM, not INT: a job started in the background inherits an ignored SIGINT
            job.send_signal(signal.SIGTERM)
        rc = job.wait(timeout=120)
    if rc not in (0, 143):
        raise RuntimeError(f"{algo} run failed with exit code {rc}; see {out / (algo + '.log')}")
    result = json.loads((run_dir / "summary.json").read_text())
    return {
        "frames": result["frames"],
        "seconds": time.monotonic() - start,
        "model": run_dir / "checkpoints/last.pt",
    }


def run_sb3(out: Path, seconds: float, cores: int, seed: int) -> dict:
    import torch
    from stable_baselines3 import A2C
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from a3c.config import Config

    cfg = Config()

    class Budget(BaseCallback):
        """Stops at the wall-clock budget and counts env frames (FastCarRacing reports them per step)."""

        def __init__(self, start: float):
            super().__init__()
            self.start, self.frames = start, 0

        def _on_step(self) -> bool:
            self.frames += sum(int(info.get("frames", cfg.action_repeat)) for info in self.locals["infos"])
            return time.monotonic() - self.start < seconds

    torch.set_num_threads(1)  # like each A3C rank: the cores are for the envs
    start = time.monotonic()
    venv = SubprocVecEnv([training_env(cfg, seed + i) for i in range(cores)])
    model = A2C("CnnPolicy", venv, seed=seed, device="cpu", verbose=0)
    budget = Budget(start)
    model.learn(total_timesteps=10**12, callback=budget)
    elapsed = time.monotonic() - start
    venv.close()
    path = out / "sb3_a2c.zip"
    model.save(path)
    return {"frames": budget.frames, "seconds": elapsed, "model": path}


def training_env(cfg, seed: int):
    """An A3C worker's env, built in the SubprocVecEnv child."""

    def thunk():
        import gymnasium as gym

        import envs

        env = envs.make_env_from_config(cfg)()
        env = gym.wrappers.TransformReward(env, lambda r: r * cfg.reward_scale)
        env.reset(seed=seed)
        return env

    return thunk


def score(act, episodes: int, seed: int) -> dict:
    """Greedy returns over the test seeds, the way a3c.evaluate plays them; act(obs) -> action index."""
    from a3c.config import Config

    env = make_eval_env(Config(), fast=True)
    results = [run_episode(env, act, seed + i) for i in range(episodes)]
    env.close()
    returns, lengths = zip(*results)
    return summarize(returns, lengths, seed, Path("-"), "greedy", env.unwrapped.spec.id)


def checkpoint_policy(path: Path):
    from a3c.checkpoint import load_model

    _, model, _ = load_model(path)
    model.eval()
    return actor(model, "greedy")


def sb3_policy(path: Path):
    from stable_baselines3 import A2C

    model = A2C.load(path, device="cpu")
    return lambda obs: model.predict(obs, deterministic=True)[0]


# --methods: the table's name for each, and how to load what it trained as a greedy policy
METHODS = {
    "a3c": ("A3C (this project)", checkpoint_policy),
    "ddqn": ("DDQN (this project)", checkpoint_policy),
    "sb3": ("SB3 A2C", sb3_policy),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.bench.sb3", description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=60.0, help="wall-clock training budget of each method")
    p.add_argument("--episodes", type=int, default=100, help="test episodes for each method")
    p.add_argument("--cores", type=int, default=os.cpu_count(), help="A3C workers and SB3 envs")
    p.add_argument("--seed", type=int, default=1, help="SB3's seed (A3C uses its default config)")
    p.add_argument("--out", type=Path, default=Path("runs/sb3-vs-a3c"), help="a new folder for the runs")
    p.add_argument(
        "--methods", nargs="+", choices=list(METHODS), default=["a3c", "sb3"], help="which to train, in this order"
    )
    args = p.parse_args(argv)
    if args.minutes <= 0 or args.episodes < 1 or args.cores < 1:
        p.error("--minutes must be > 0, --episodes and --cores >= 1")
    if args.out.exists() and any(args.out.iterdir()):
        p.error(f"--out {args.out} is not empty; choose a new folder")
    if "sb3" in args.methods:
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            p.error("--methods sb3 needs Stable-Baselines3: pip install -e '.[bench]'")
    args.out.mkdir(parents=True, exist_ok=True)
    seconds = 60 * args.minutes
    rows = {}
    for method in dict.fromkeys(args.methods):
        name, policy = METHODS[method]
        print(f"{name}: training for {args.minutes:g} min ...", flush=True)
        if method == "sb3":
            trained = run_sb3(args.out, seconds, args.cores, args.seed)
        else:
            trained = run_project(args.out, seconds, args.cores, method)
        scored = score(policy(trained["model"]), args.episodes, DEFAULT_SEED)
        rows[name] = {
            "frames": trained["frames"],
            "seconds": trained["seconds"],
            "fps": trained["frames"] / trained["seconds"],
            "score_mean": scored["mean"],
            "score_std": scored["std"],
            "returns": scored["returns"],
        }
    (args.out / "results.json").write_text(json.dumps({"cores": args.cores, "minutes": args.minutes, **rows}, indent=2))
    print(
        f"\n{args.cores} cores, {args.minutes:g} min each, {args.episodes} greedy test episodes (seeds {DEFAULT_SEED}+)"
    )
    print(f"{'method':<20} {'frames/s':>9} {'frames':>12} {'score':>16}")
    for name, row in rows.items():
        score_text = f"{row['score_mean']:.1f} ± {row['score_std']:.1f}"
        print(f"{name:<20} {row['fps']:9.0f} {row['frames']:12,} {score_text:>16}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
