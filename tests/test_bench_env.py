"""envs.bench's driving workload: a policy's recorded actions replayed into stock and fast CarRacing."""

import numpy as np
import torch

import envs
from a3c import checkpoint
from a3c.config import Config
from a3c.model import ActorCritic
from envs import bench


def test_a_recorded_drive_replays_the_same_in_stock_and_fast(tmp_path):
    torch.manual_seed(0)
    cfg = Config(action_repeat=4)
    model = ActorCritic((4, 96, 96), 4)
    path = tmp_path / "model.pt"
    state = {"model": model.state_dict(), "optimizer": {}, "frames": 0, "updates": 0, "config": cfg.to_dict()}
    state.update(obs_shape=[4, 96, 96], n_actions=4)
    checkpoint.save(path, state)
    k, episodes = bench.driven(path, 120)
    assert k == 4 and sum(len(played) for _, played in episodes) == 120
    played = episodes[0][1]
    assert played.shape[1] == 3 and played.dtype == np.float32
    # each agent action is held for its 4 frames, and is one of the discrete set's (steer, gas, brake)
    assert all((played[t : t + 4] == played[t]).all() for t in range(0, len(played), 4))
    allowed = {tuple(np.float32(v) for v in a) for a in envs.ACTION_SETS["default"]}
    assert {tuple(a) for a in played} <= allowed
    # the greedy policy's recorded episode is replayed step for step; both envs earn the same reward
    (_, stock), (_, fast) = (
        bench.replay(bench.make(kind, 4), 4, episodes, kind == "fast") for kind in ("stock", "fast")
    )
    assert stock == fast and stock != 0.0


def test_driver_must_be_a_checkpoint(capsys, tmp_path):
    import pytest

    with pytest.raises(SystemExit) as e:
        bench.main(["--driver", str(tmp_path / "missing.pt")])
    assert e.value.code == 2 and "--driver" in capsys.readouterr().err


def test_taking_turns_in_chunks_drives_the_same_workload_as_one_run():
    """side_by_side interleaves the envs a few hundred frames at a time; each env still drives the whole plan,
    so its frames and its reward are those of a run in one go."""
    frames = 600
    alone = bench.Scripted(bench.make("fast", 4), 4, frames, fast=True)
    alone.run(frames)
    runs = [bench.Scripted(bench.make("fast", 4), 4, frames, fast=True) for _ in range(2)]
    rates = bench.side_by_side(runs, chunk=100)
    assert all(r.finished() and r.frames == alone.frames for r in runs) and all(rate > 0 for rate in rates)
    episodes = [(0, bench.actions(200))]
    whole = bench.Replay(bench.make("fast", 4), 4, episodes, fast=True)
    whole.run(10_000)
    parts = [bench.Replay(bench.make(kind, 4), 4, episodes, fast=kind == "fast") for kind in ("stock", "fast")]
    bench.side_by_side(parts, chunk=40)
    assert [p.frames for p in parts] == [whole.frames] * 2
    assert [p.reward for p in parts] == [whole.reward] * 2


def test_an_lstm_driver_starts_every_episode_afresh(tmp_path):
    """The second episode of a drive is the one a fresh drive from its seed makes: the state the first episode
    left in the LSTM is cleared at the reset, as a3c.evaluate clears it."""
    torch.manual_seed(0)
    cfg = Config(action_repeat=4, recurrent="lstm")
    model = ActorCritic((4, 96, 96), 4, recurrent="lstm")
    with torch.no_grad():  # a cell whose state matters: large enough weights that h moves the greedy action
        model.memory.weight_hh.normal_(0, 0.5)
        model.actor.weight.normal_(0, 1.0)
    path = tmp_path / "model.pt"
    state = {"model": model.state_dict(), "optimizer": {}, "frames": 0, "updates": 0, "config": cfg.to_dict()}
    state.update(obs_shape=[4, 96, 96], n_actions=4)
    checkpoint.save(path, state)
    _, episodes = bench.driven(path, 1100)
    (first, _), (second, played) = episodes[:2]
    _, alone = bench.driven(path, len(played), seed=second)
    assert (first, second) == (0, 1) and alone[0][0] == 1
    np.testing.assert_array_equal(alone[0][1], played)
