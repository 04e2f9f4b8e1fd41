"""The feed-forward model of runs/baseline/reference-spin12/ with an LSTM cell added, as --init-from builds it
for a --recurrent lstm run, written as a checkpoint a3c.evaluate scores: with the cell silent (load_network's
start) or at torch's random initialisation (torch.manual_seed(3), the run's seed, then the network built).
    python runs/baseline/init-lstm-2026-12-24/build.py silent|random OUT.pt"""

import dataclasses
import sys
from pathlib import Path

import torch

from a3c import checkpoint
from a3c.model import build_model


def main(kind: str, out: str) -> None:
    cfg, _, state = checkpoint.load_model(Path("runs/baseline/reference-spin12/model.pt"))
    cfg = dataclasses.replace(cfg, recurrent="lstm")
    torch.manual_seed(cfg.seed)
    net = build_model(cfg, tuple(state["obs_shape"]), int(state["n_actions"]))
    if kind == "silent":
        checkpoint.load_network(net, state["model"])
    else:  # everything but the cell, which keeps its random start
        net.load_state_dict(state["model"], strict=False)
    checkpoint.save(Path(out), {**state, "model": net.state_dict(), "config": cfg.to_dict(), "optimizer": {}})


if __name__ == "__main__":
    main(*sys.argv[1:])
