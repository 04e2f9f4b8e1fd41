"""Does a model turn back when it finds itself facing the wrong way mid-lap? Each episode is an
envs.ReversedStart one (the tiles up to a point visited, the car there facing back), played greedily with the
model's own observation wrappers and no limit but stock's 1000 frames. Per model: the share of episodes in
which the car faces the road's way within 25 agent steps (100 frames, where a3c.tools.episodes starts calling a
stretch wrong way), the median steps it takes, and the new tiles it reaches in the episode.

    python runs/scaling/turn_back.py --episodes 50 runs/scaling/w2-1h-lstm-skip1-seed2/model.pt ...
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's envs, not the one pip installed
import envs
from a3c.checkpoint import load_model
from a3c.evaluate import actor


def play(path: str, episodes: int, seed: int) -> dict:
    cfg, model, _ = load_model(path)
    model.eval()
    env = envs.make_env(
        envs.FAST_ID, cfg.action_set, cfg.action_repeat, cfg.frame_stack, policy=cfg.policy,
        road_contrast=getattr(cfg, "road_contrast", 1.0), reverse_starts=0.999,
    )()  # fmt: skip
    act = actor(model, "greedy")
    turned_at, new_tiles = [], []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        assert info["reversed_start"]
        game = env.unwrapped
        points, betas = envs.track_arrays(game.track)
        start_tiles, turned, steps = game.tile_visited_count, None, 0
        torch.manual_seed(seed + k)
        act.new_episode()
        while True:
            obs, _, terminated, truncated, _ = env.step(act(obs))
            steps += 1
            if turned is None and not envs.facing_back(game.car.hull, points, betas)[1]:
                turned = steps
            if terminated or truncated:
                break
        turned_at.append(turned if turned is not None else np.inf)
        new_tiles.append((game.tile_visited_count - start_tiles) / (len(game.track) - start_tiles))
    turned_at = np.array(turned_at, dtype=float)
    return {
        "model": path,
        "episodes": episodes,
        "seed": seed,
        "turned_within_25_steps": float(np.mean(turned_at <= 25)),
        "turned_at_all": float(np.mean(np.isfinite(turned_at))),
        "median_steps_to_turn": float(np.median(turned_at)),
        "share_of_remaining_tiles_reached": float(np.mean(new_tiles)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=3_000_000, help="track seeds from here (none a training seed)")
    p.add_argument("--json")
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = [play(m, args.episodes, args.seed) for m in args.models]
    for r in rows:
        print(
            f"{r['model']}: turned within 25 steps {r['turned_within_25_steps']:.0%}, at all {r['turned_at_all']:.0%}"
            f" (median {r['median_steps_to_turn']:.0f} steps); reached {r['share_of_remaining_tiles_reached']:.0%}"
            " of the tiles left"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
