"""Checkpoints: exact round trip, atomic writes, and one-line refusals of anything unusable."""

import os
import pickle

import pytest
import torch

from a3c import checkpoint
from a3c.checkpoint import CheckpointError
from a3c.config import Config
from a3c.model import ActorCritic
from a3c.optim import make_optimizer


def make_state(cfg=None, n_actions=4, seed=0):
    cfg = cfg or Config(lr=1e-3)
    torch.manual_seed(seed)
    model = ActorCritic((4, 96, 96), n_actions, cfg.model, cfg.hidden_size)
    optimizer = make_optimizer(cfg, model.parameters())
    model(torch.zeros(1, 4, 96, 96))[1].sum().backward()
    optimizer.step()
    state = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "frames": 1234,
        "updates": 5,
        "config": cfg.to_dict(),
        "obs_shape": [4, 96, 96],
        "n_actions": n_actions,
    }
    return model, state


def test_round_trip_keeps_parameters_and_actions(tmp_path):
    model, state = make_state()
    path = tmp_path / "last.pt"
    checkpoint.save(path, state)
    raw = torch.load(path, weights_only=True)  # a plain dict, as promised
    assert raw["frames"] == 1234 and raw["updates"] == 5
    cfg, loaded, _ = checkpoint.load_model(path)
    assert cfg == Config(lr=1e-3)
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k
    obs = torch.randint(0, 256, (16, 4, 96, 96), dtype=torch.uint8)
    act = lambda m: m.get_action_and_value(obs, greedy=True)[0]
    assert torch.equal(act(model), act(loaded))
    assert not [p for p in tmp_path.iterdir() if p.name != "last.pt"], "temporary file left behind"


def test_failed_write_keeps_old_checkpoint(tmp_path, monkeypatch):
    _, state = make_state()
    path = tmp_path / "last.pt"
    checkpoint.save(path, state)
    good = path.read_bytes()

    def disk_full(obj, f):
        f.write(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(OSError):
        checkpoint.save(path, {**state, "frames": 9999})
    assert path.read_bytes() == good
    assert os.listdir(tmp_path) == ["last.pt"]


def test_missing_truncated_and_foreign_files_are_refused(tmp_path):
    _, state = make_state()
    good = tmp_path / "good.pt"
    checkpoint.save(good, state)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:50_000])
    text = tmp_path / "notes.pt"
    text.write_text("hello")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    cases = {
        tmp_path / "nope.pt": "no such",
        truncated: "truncated or corrupt",
        text: "refused|truncated",
        foreign: "not an a3c checkpoint",
    }
    for path, words in cases.items():
        with pytest.raises(CheckpointError, match=words) as err:
            checkpoint.load_model(path)
        assert "\n" not in str(err.value)


class Evil:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_pickle_carrying_code_is_not_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.pt"
    torch.save({"model": Evil()}, path, pickle_module=pickle)
    with pytest.raises(CheckpointError, match="refused"):
        checkpoint.load_model(path)
    assert not (tmp_path / "pwned").exists()


def test_other_network_shape_or_action_set_refused(tmp_path):
    _, state = make_state(n_actions=5)
    state["n_actions"] = 4  # weights for 5 actions claimed as a 4-action network
    path = tmp_path / "mismatch.pt"
    checkpoint.save(path, state)
    with pytest.raises(CheckpointError, match="do not fit"):
        checkpoint.load_model(path)
    _, state = make_state()
    state["config"]["hidden_size"] = 128
    checkpoint.save(path, state)
    with pytest.raises(CheckpointError, match="do not fit"):
        checkpoint.load_model(path)


def test_a_checkpoint_from_before_the_frames_rename_loads_with_its_frames(tmp_path):
    _, state = make_state()
    state["global_step"] = state.pop("frames")
    path = tmp_path / "old.pt"
    checkpoint.save(path, state)
    loaded = checkpoint.load(path)
    assert loaded["frames"] == 1234 and "global_step" not in loaded
