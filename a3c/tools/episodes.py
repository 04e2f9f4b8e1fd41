"""Why episodes fail: replay a checkpoint's evaluation episodes and say what happened in each.

    python -m a3c.tools.episodes runs/reference/model.pt --episodes 100 --json runs/reference/episodes.json
    python -m a3c.tools.episodes runs/reference/model.pt --seeds 1000050 1000008
    python -m a3c.tools.episodes --from-json runs/reference/episodes.json     # the table again

Each episode is played as a3c.evaluate plays it (same seeds, greedy policy, the same wrappers), by default on
FastCarRacing, whose pixels, and so whose actions and returns, are the stock env's; --stock uses the stock env.
Per agent step it reads the game's state: the car's pose and speed, the tile nearest to it and whether a wheel
is on the road. An episode then gets one outcome:

  clean          every tile visited, the episode ends there (its frames cap its score: 1000 - 0.1 frames)
  off playfield  the car left the playfield: -100 and the end
  skipped        at the 1000-frame limit with tiles left behind: tiles the car passed without touching, and
                 never came back for (gymnasium's lap check never fires, so only every tile ends an episode)
  wrong way      turned round (after a spin) and drove against the loop's direction for WRONG_WAY_STEPS or more
  short          at the limit without skipping, still on its way round: too slow, or lost time spinning

A spin is a stretch of at least SPIN_STEPS agent steps with the car heading more than 90 degrees away from the
road's direction. For each one it records where the car last had all four wheels on the road, its speed there,
and how far the road turns around that point (degrees, CORNER_SPAN), which tells a hairpin taken too fast from
a wobble on a straight. Skipped tiles are reported with the road's turn around them (degrees over 5 tiles
either side), which tells a cut corner from a straight.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from a3c import exit_with
from envs import facing_back, track_arrays

os.environ.setdefault("OMP_NUM_THREADS", "1")

SPIN_STEPS = 3  # agent steps facing backwards: 12 frames at the default repeat, longer than a wobble
TURN_SPAN = 5  # tiles either side of a skipped one over which the track's turn is measured
WRONG_WAY_STEPS = 25  # agent steps facing backwards (100 frames): no longer a spin, the car drives the wrong way
CORNER_SPAN = 8  # a spin's corner: the road's turn from 12 tiles before the last tile under all four wheels to 4 after
START_STEPS = 10  # agent steps at the start in which the tiles behind the car may be touched


def track_turn(betas: np.ndarray, index: int, span: int = TURN_SPAN) -> float:
    """Degrees the track turns from `span` tiles before `index` to `span` tiles after it (the track is a loop)."""
    n = len(betas)
    before, after = betas[(index - span) % n], betas[(index + span) % n]
    d = (after - before + math.pi) % (2 * math.pi) - math.pi
    return abs(math.degrees(d))


def runs_of(indices: list[int]) -> list[list[int]]:
    """Consecutive stretches of sorted tile indices: [3, 4, 9] -> [[3, 4], [9]]."""
    out: list[list[int]] = []
    for i in indices:
        if out and i == out[-1][-1] + 1:
            out[-1].append(i)
        else:
            out.append([i])
    return out


def classify(visited: np.ndarray, furthest: int, terminated: bool, off_playfield: bool, backwards: int) -> str:
    """The outcome of one episode from its end state and its longest stretch facing backwards (see the module
    docstring)."""
    if off_playfield:
        return "off playfield"
    if terminated and visited.all():
        return "clean"
    if backwards >= WRONG_WAY_STEPS:
        return "wrong way"
    behind = np.flatnonzero(~visited[: furthest + 1])
    return "skipped" if len(behind) else "short"


class Reader:
    """Reads the game's state after each agent step of one episode (a3c.evaluate.run_episode's after_step)."""

    def __init__(self, env):
        self.game = env.unwrapped
        self.steps = 0

    def _start(self) -> None:
        """After the reset: the new track, and nothing seen on it yet."""
        track = self.game.track
        self.points, self.betas = track_arrays(track)
        n = len(track)
        self.first_visit = np.full(n, -1)
        self.forward_visit = np.zeros(n, dtype=bool)  # first touched with the nose along the loop's direction
        self.backwards, self.longest_backwards, self.off_road, self.speeds, self.seen = 0, 0, 0, [], 0
        self.spins, self.on_road_at = [], (0, 0, 0.0)  # the last step with four wheels on the road: step, tile, speed

    def __call__(self, terminated: bool, truncated: bool) -> None:
        if self.steps == 0:
            self._start()
        self.steps += 1
        game, steps = self.game, self.steps
        car = game.car.hull
        self.x, self.y = car.position
        nearest, back = facing_back(car, self.points, self.betas)
        if game.tile_visited_count != self.seen:
            self.seen = game.tile_visited_count
            new = np.flatnonzero(np.array([tile.road_visited for tile in game.road]) & (self.first_visit < 0))
            self.first_visit[new], self.forward_visit[new] = steps, not back
        speed = float(np.hypot(*car.linearVelocity))
        self.speeds.append(speed)
        wheels_on_road = sum(bool(w.tiles) for w in game.car.wheels)
        if wheels_on_road == 4 and not back:
            self.on_road_at = (steps, nearest, speed)
        if back:
            self.backwards += 1
            if self.backwards == SPIN_STEPS:  # where the car last had the road under it, and how fast it went
                step, tile, speed = self.on_road_at
                turn = round(track_turn(self.betas, tile - CORNER_SPAN // 2, CORNER_SPAN), 1)
                self.spins.append(
                    {
                        "step": steps - SPIN_STEPS + 1,
                        "left_road_step": step,
                        "tile": tile,
                        "turn_degrees": turn,
                        "speed": speed,
                    }
                )
            self.longest_backwards = max(self.longest_backwards, self.backwards)
        else:
            self.backwards = 0
        self.off_road += wheels_on_road == 0
        self.terminated = bool(terminated)

    def record(self, seed: int, ret: float, frames: int) -> dict:
        """The episode's record, once it has ended."""
        from gymnasium.envs.box2d.car_racing import PLAYFIELD

        n, first_visit = len(self.betas), self.first_visit
        visited = first_visit >= 0
        # Progress is the furthest tile touched driving forwards, leaving out the loop's last tiles, which the
        # car's rear can touch at the start (it starts on tile 0, facing the loop's direction).
        tail_at_start = (np.arange(n) > n // 2) & (first_visit >= 0) & (first_visit <= START_STEPS)
        reached = np.flatnonzero(self.forward_visit & ~tail_at_start)
        furthest = int(reached.max()) if len(reached) else 0
        off_playfield = self.terminated and (abs(self.x) > PLAYFIELD or abs(self.y) > PLAYFIELD)
        skipped = [int(i) for i in np.flatnonzero(~visited[: furthest + 1])]
        return {
            "seed": seed,
            "return": ret,
            "frames": frames,
            "outcome": classify(visited, furthest, self.terminated, off_playfield, self.longest_backwards),
            "tiles": n,
            "visited": int(visited.sum()),
            "skipped": [
                {"tiles": run, "turn_degrees": round(track_turn(self.betas, run[len(run) // 2]), 1)}
                for run in runs_of(skipped)
            ],
            "unreached": int(n - 1 - furthest) if not visited.all() else 0,
            "spins": self.spins,
            "longest_backwards_steps": int(self.longest_backwards),
            "off_road_share": self.off_road / self.steps,
            "mean_speed": float(np.mean(self.speeds)),
        }


def play(env, act, seed: int) -> dict:
    """One episode played by a3c.evaluate.run_episode itself, with the game's state read at every agent step."""
    from a3c.evaluate import run_episode

    reader = Reader(env)
    ret, frames = run_episode(env, act, seed, after_step=reader)
    return reader.record(seed, ret, frames)


HAIRPIN_DEGREES = 60  # skipped tiles where the road turns at least this much: a corner cut


def cause(r: dict) -> str:
    """What cost an episode its clean lap: the first spin, if there was one, else where the tiles were skipped."""
    spun = " after a spin" if r["spins"] else ""
    if r["outcome"] != "skipped":
        return r["outcome"] + spun
    if spun:
        return "skipped" + spun
    if any(s["turn_degrees"] >= HAIRPIN_DEGREES for s in r["skipped"]):
        return "skipped: a hairpin cut"
    return "skipped: a bend under 60°"


def causes(results: list[dict]) -> list[str]:
    """Episodes per cause, and the points each cause cost against the clean laps' mean."""
    clean = [r["return"] for r in results if r["outcome"] == "clean"]
    par = float(np.mean(clean)) if clean else 1000.0
    groups: dict[str, list[float]] = {}
    for r in results:
        groups.setdefault(cause(r), []).append(r["return"])
    lines = [f"{'cause':<28} {'episodes':>8} {'mean':>7} {'min':>7} {'points lost':>11}  (against {par:.1f})"]
    for name, rets in sorted(groups.items(), key=lambda kv: -sum(par - x for x in kv[1])):
        rets = np.array(rets)
        lines.append(f"{name:<28} {len(rets):>8} {rets.mean():7.1f} {rets.min():7.1f} {np.sum(par - rets):11.0f}")
    return lines


def table(results: list[dict]) -> str:
    """Counts per outcome, the clean laps' frames, and one line per episode that is not clean, worst first."""
    lines = []
    returns = np.array([r["return"] for r in results])
    for name in ("clean", "skipped", "wrong way", "short", "off playfield"):
        picked = [r for r in results if r["outcome"] == name]
        if picked:
            rets = np.array([r["return"] for r in picked])
            lines.append(f"{name:<14} {len(picked):>4} episodes, return {rets.mean():7.1f} (min {rets.min():.1f})")
    clean = np.array([r["frames"] for r in results if r["outcome"] == "clean"])
    if len(clean):
        lines.append(
            f"clean laps: {clean.mean():.0f} frames on average ({clean.min()}-{clean.max()}), so a score of "
            f"{1000 - 0.1 * clean.mean():.1f} if every episode were one"
        )
    lines.append(f"all: {returns.mean():.1f} ± {returns.std():.1f} over {len(results)} episodes")
    lines.extend(causes(results))
    first = [r["spins"][0] for r in results if r["spins"]]  # later ones follow from the first
    if first:
        turns = np.array([spin["turn_degrees"] for spin in first])
        speeds = np.array([spin["speed"] for spin in first])
        lines.append(
            f"first spins: {len(first)} episodes; the road turned {np.median(turns):.0f} degrees where the car "
            f"left it (median; {np.mean(turns >= 60):.0%} at 60 or more), at a speed of {np.median(speeds):.0f} "
            f"(median; the episodes' mean speed {np.median([r['mean_speed'] for r in results]):.0f})"
        )
    lines.append(
        f"{'seed':>8} {'return':>7} {'outcome':<14} {'visited':>8} {'spins':>5} {'back':>5} {'off road':>8}  "
        "first spin (road's turn, speed); skipped tiles (first+count at the road's turn there); tiles not reached"
    )
    for r in sorted(results, key=lambda r: r["return"]):
        if r["outcome"] == "clean":
            continue
        notes = []
        if r["spins"]:
            notes.append(f"first spin at {r['spins'][0]['turn_degrees']:.0f}°, speed {r['spins'][0]['speed']:.0f}")
        if r["skipped"]:
            notes.append(
                ", ".join(f"{s['tiles'][0]}+{len(s['tiles'])} at {s['turn_degrees']:.0f}°" for s in r["skipped"])
            )
        if r["unreached"] and r["outcome"] != "off playfield":
            notes.append(f"{r['unreached']} not reached")
        lines.append(
            f"{r['seed']:>8} {r['return']:7.1f} {r['outcome']:<14} {r['visited']:>4}/{r['tiles']:<3} {len(r['spins']):>5} "
            f"{r['longest_backwards_steps']:>5} {r['off_road_share']:8.0%}  " + "; ".join(notes)
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    from a3c.evaluate import DEFAULT_SEED

    p = argparse.ArgumentParser(prog="a3c.tools.episodes", description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path, nargs="?", help="the checkpoint to play (not with --from-json)")
    p.add_argument("--episodes", type=int, default=100, help="episodes from --seed on, as a3c.evaluate plays them")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the first episode")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="these seeds instead of --episodes")
    p.add_argument("--stock", action="store_true", help="play on the stock env (slower, the same episodes)")
    p.add_argument("--json", type=Path, default=None, help="write every episode's record here")
    p.add_argument("--from-json", type=Path, default=None, help="print the table of a saved --json, playing nothing")
    args = p.parse_args(argv)
    if args.from_json:
        print(table(json.loads(args.from_json.read_text())["episodes"]))
        return 0
    if args.checkpoint is None:
        p.error("give a checkpoint to play, or --from-json")
    if args.episodes < 1:
        p.error(f"--episodes must be at least 1, got {args.episodes}")
    import torch

    from a3c.checkpoint import CheckpointError, load_model
    from a3c.evaluate import actor, make_eval_env

    torch.set_num_threads(1)
    try:
        cfg, model, _ = load_model(args.checkpoint)
    except CheckpointError as e:
        print(f"a3c.tools.episodes: error: {e}", file=sys.stderr)
        return 2
    model.eval()
    env = make_eval_env(cfg, fast=not args.stock)
    act = actor(model, "greedy", env)
    seeds = args.seeds or [args.seed + i for i in range(args.episodes)]
    results = []
    for seed in seeds:
        results.append(play(env, act, seed))
        r = results[-1]
        print(f"seed {seed}  return {r['return']:7.1f}  {r['outcome']}", file=sys.stderr, flush=True)
    env.close()
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), "episodes": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    exit_with(main())
