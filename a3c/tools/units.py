"""Which hidden units of saved networks still fire, on one fixed set of observations.

python -m a3c.tools.units CHECKPOINT ... [--driver runs/reference/model.pt] [--steps 300] [--seeds 5 6]

Every network is shown the same observations: those a driver policy (by default the shipped reference model)
sees on the given tracks. A network's own observations would not do: a policy that stands still sees one
picture, and would show few units firing whatever the state of its weights. A unit is alive when it is
positive on at least one observation (a conv channel: at any position); the policy's spread across states
tells whether it still reads the track at all.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

import envs
from a3c.checkpoint import CheckpointError, load_model
from a3c.model import greedy_action, hidden_layers, policy_distribution, units_fired


def driven_observations(driver: Path, steps: int, seeds: list[int]) -> torch.Tensor:
    from a3c.evaluate import actor

    cfg, model, _ = load_model(driver)
    env = envs.make_env_from_config(cfg)()
    act = actor(model, "sample")
    frames = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        torch.manual_seed(seed)
        act.new_episode()
        for _ in range(steps):
            frames.append(obs)
            obs, _, terminated, truncated, _ = env.step(act(obs))
            if terminated or truncated:
                break
    env.close()
    return torch.from_numpy(np.stack(frames))


def unit_report(model: torch.nn.Module, obs: torch.Tensor) -> dict:
    """Fraction of each hidden layer's units alive on obs, and the policy's entropy and spread over them."""
    outputs = []
    hooks = [m.register_forward_hook(lambda _m, _i, out: outputs.append(out)) for m in hidden_layers(model)]
    with torch.no_grad():
        logits, value = model(obs)
    for h in hooks:
        h.remove()
    alive = [float(units_fired(o).float().mean()) for o in outputs]
    # what the policy does in each state: its action probabilities, or a Beta policy's mean action
    chosen = greedy_action(logits, model.policy) if model.policy == "beta" else torch.softmax(logits, -1)
    return {
        "alive": alive,
        "entropy": float(policy_distribution(logits, model.policy).entropy().mean()),
        # the mean over actions (or action dimensions) of its standard deviation across the observations
        "policy_spread": float(chosen.std(0).mean()),
        "value_mean": float(value.mean()),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.tools.units", description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", type=Path, nargs="+")
    p.add_argument("--driver", type=Path, default=Path("runs/reference/model.pt"), help="the policy that drives")
    p.add_argument("--steps", type=int, default=300, help="agent steps per track")
    p.add_argument("--seeds", type=int, nargs="+", default=[5, 6], help="track seeds")
    args = p.parse_args(argv)
    try:
        obs = driven_observations(args.driver, args.steps, args.seeds)
        rows = [(path, *load_model(path)[1:]) for path in args.checkpoints]
        for path, model, _ in rows:
            if getattr(model, "recurrent", False):
                raise CheckpointError(
                    f"{path}: an LSTM network's units depend on its state; this tool reads single frames"
                )
    except CheckpointError as e:
        print(f"a3c.tools.units: error: {e}", file=sys.stderr)
        return 2
    print(f"{len(obs)} observations driven by {args.driver}; alive = positive on at least one")
    print(f"{'frames':>10} {'alive per layer':>24} {'entropy':>8} {'spread':>7} {'V':>7}  checkpoint")
    for path, model, state in rows:
        r = unit_report(model, obs)
        alive = " ".join(f"{a:.2f}" for a in r["alive"])
        step = state.get("frames", 0)
        print(f"{step:>10,} {alive:>24} {r['entropy']:8.2f} {r['policy_spread']:7.2f} {r['value_mean']:7.1f}  {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
