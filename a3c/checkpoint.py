"""Checkpoints: plain dicts of tensors and numbers, written atomically, read with weights_only=True."""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

import numpy as np
import torch

from a3c.config import Config, ConfigError
from a3c.model import build_model

FORMAT = 1
REQUIRED = ("model", "optimizer", "frames", "updates", "config", "obs_shape", "n_actions")
# Keys that checkpoints written before a rename still carry: {old name: name now}.
RENAMED = {"global_step": "frames"}


class CheckpointError(Exception):
    """A checkpoint that cannot be used; the message is one line for the user."""


def save(path: Path, state: dict) -> None:
    """Write to a temporary file in the same folder, then rename over `path`.

    A crash or a full disk mid-write leaves the old checkpoint untouched: rename is atomic on POSIX. A failed
    write raises OSError.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save({"format": FORMAT, **state}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except RuntimeError as e:
        # torch's zip writer turns a failed write (a full disk) into a RuntimeError raised over the OSError
        cause = e.__context__ if isinstance(e.__context__, OSError) else None
        raise OSError(getattr(cause, "errno", None), getattr(cause, "strerror", None) or str(e)[:200]) from e
    finally:
        tmp.unlink(missing_ok=True)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def load(path: Path) -> dict:
    """Read and sanity-check a checkpoint; every failure is a CheckpointError with a one-line reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # Also what a pickle carrying code looks like under weights_only=True: it is refused, never run.
        raise CheckpointError(f"{path}: not a checkpoint of tensors and plain data; refused") from None
    # torch.load raises many exception types on a damaged file; to a user they all mean the same.
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({type(e).__name__})") from None
    if isinstance(state, dict):
        for old, new in RENAMED.items():
            if old in state and new not in state:
                state[new] = state.pop(old)
    if not isinstance(state, dict) or any(key not in state for key in REQUIRED):
        raise CheckpointError(f"{path}: not an a3c checkpoint (expected keys {', '.join(REQUIRED)})")
    if state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {state.get('format')!r}, this version reads {FORMAT}")
    return state


def load_model(path: Path):
    """(config, model with the checkpoint's weights, checkpoint dict)."""
    state = load(path)
    try:
        cfg = Config.from_dict(state["config"]).validate()
    except (ConfigError, TypeError) as e:
        raise CheckpointError(f"{path}: bad config in checkpoint ({e})") from None
    model = build_model(cfg, tuple(state["obs_shape"]), int(state["n_actions"]))
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise CheckpointError(f"{path}: weights do not fit the network ({' '.join(first[:2])[:200]})") from None
    return cfg, model, state


def load_network(model: torch.nn.Module, weights: dict) -> list[str]:
    """Copy a checkpoint's network weights into model, which may be the same network with an LSTM cell added
    (--init-from a feed-forward checkpoint into a --recurrent lstm run); returns the names of the cell's
    weights where the checkpoint had none.

    Such a cell starts silent: all its weights 0, except a forget-gate bias of 1. Its candidate gate is then
    tanh(0) = 0, so its state and output stay exactly 0 and the network acts as the feed-forward one, bit for
    bit (the heads read the features plus the cell's output). The candidate gate's weights still get a gradient
    (through the input and output gates, both 0.5), so the cell starts to learn from the first update. A cell
    at torch's random initialisation instead moved the loaded policy: measured in runs/EXPERIMENTS.md."""
    missing, unexpected = model.load_state_dict(weights, strict=False)
    cell = getattr(model, "memory", None)
    cell_names = set() if cell is None else {f"memory.{name}" for name, _ in cell.named_parameters()}
    if unexpected or (missing and set(missing) != cell_names):
        model.load_state_dict(weights)  # raises, naming what does not fit
    if missing:
        with torch.no_grad():
            for p in cell.parameters():
                p.zero_()
            cell.bias_ih[cell.hidden_size : 2 * cell.hidden_size] = 1.0  # gate order: input, forget, cell, output
    return missing


def params_digest(params: np.ndarray) -> str:
    """sha256 of a flat float32 parameter vector, to show two copies of a network are the same bits."""
    return hashlib.sha256(np.ascontiguousarray(params, dtype=np.float32).tobytes()).hexdigest()


def model_digest(model: torch.nn.Module) -> str:
    """params_digest of a model, its parameters in the order rank 0 and the workers lay them out."""
    return params_digest(np.concatenate([p.detach().cpu().numpy().ravel() for p in model.parameters()]))
