"""--sil-coef: the self-imitation memory's stacks, returns and priorities, and the loss, against hand
computations; the stacks are checked against gymnasium's own FrameStackObservation."""

import shutil

import numpy as np
import pytest
import torch
from gymnasium.wrappers import FrameStackObservation

from a3c.config import Config, ConfigError, parse_args
from a3c.dqn import ReplayMemory
from a3c.loss import nstep_returns
from a3c.sil import DISK_RESERVE, EPS, EpisodeMemory, SelfImitation, keep_memory, memory_path, restore_memory, sil_loss
from tests.test_dqn import Counter


def drive(memory: EpisodeMemory, episodes: int, lengths, n_steps: int, gamma=0.5, bootstrap=7.0):
    """Feed the counter env to the memory in segments of n_steps, as the worker's rollouts cut it; a truncated
    episode is bootstrapped with `bootstrap`. Returns every observation the agent acted from, by logical slot,
    and every episode's slots."""
    env = FrameStackObservation(Counter(lengths), 4)
    seen, episode_slots = {}, []
    for _ in range(episodes):
        obs, _ = env.reset()
        slots, done = [], False
        while not done:
            seg_obs, seg_actions, seg_rewards = [obs], [], []
            for _ in range(n_steps):
                action = int(obs[-1, 0, 0]) % 3
                seen[memory.memory.added + len(seg_actions)] = obs
                obs, reward, terminated, truncated, _ = env.step(action)
                seg_actions.append(action)
                seg_rewards.append(reward)
                seg_obs.append(obs)
                done = terminated or truncated
                if done:
                    break
            start = memory.memory.added
            slots += list(range(start, start + len(seg_actions)))
            memory.add(np.array(seg_obs), np.array(seg_actions), np.array(seg_rewards, np.float32), done,
                       0.0 if terminated else bootstrap, gamma, start_priority=1.0)  # fmt: skip
        episode_slots.append(slots)
    return seen, episode_slots


def test_discounted_returns_by_hand():
    assert nstep_returns(np.array([1.0, 2.0, 3.0]), 4.0, 0.5).tolist() == [
        1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 4,
        2 + 0.5 * 3 + 0.25 * 4,
        3 + 0.5 * 4,
    ]


def test_a_step_is_sampleable_once_its_episode_ends_with_the_return_that_followed():
    memory = EpisodeMemory(capacity=100, frame_shape=(2, 2), stack=4, seed=0)
    # episode 0 terminates after 3 steps (rewards 1, 2, 3); episode 1 is truncated after 5 (rewards 1..5) and
    # bootstrapped with 7; segments of 2 steps cut both. Slots: 0-2, [3: ep 0's last obs], 4-8, [9]
    _, slots = drive(memory, episodes=2, lengths=[3, 5], n_steps=2, gamma=0.5, bootstrap=7.0)
    assert slots == [[0, 1, 2], [4, 5, 6, 7, 8]]
    assert np.flatnonzero(memory.priority).tolist() == [0, 1, 2, 4, 5, 6, 7, 8]
    assert memory.returns[:3].tolist() == [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3]
    truncated = [sum(r * 0.5**k for k, r in enumerate(range(t, 6))) + 0.5 ** (6 - t) * 7.0 for t in range(1, 6)]
    assert memory.returns[4:9].tolist() == pytest.approx(truncated)
    # a segment that does not end its episode leaves its steps pending
    obs = np.zeros((3, 4, 2, 2), np.uint8)
    memory.add(obs, np.zeros(2, np.int64), np.ones(2, np.float32), False, 0.0, 0.5, 1.0)
    assert np.count_nonzero(memory.priority) == 8 and memory.pending == [10, 11]


def test_stacks_match_gymnasiums_across_segments_episodes_and_the_ring():
    cfg = Config(sil_coef=1.0, sil_capacity=1004, gamma=0.5)
    sil = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    sil.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0)]
    memory = sil.memories[0]
    seen, _ = drive(memory, episodes=22, lengths=[2, 5, 1, 7, 4], n_steps=3)
    ring = memory.memory
    assert ring.added > 2 * ring.capacity  # wrapped twice
    sampleable = np.flatnonzero(memory.priority)
    assert len(sampleable) > 10
    for slot in sampleable:
        logical = ring.added - 1 - ((ring.added - 1 - slot) % ring.capacity)
        assert logical - 3 >= ring.added - ring.capacity or ring.first[(logical - np.arange(4)) % 31].any()
        obs, actions, _, _ = sil.batch(np.array([0]), np.array([slot]))
        np.testing.assert_array_equal(obs[0].numpy(), seen[logical], err_msg=f"slot {slot}")
        assert int(actions[0]) == int(seen[logical][-1, 0, 0]) % 3
    # the slots whose stacks reach into overwritten frames are never drawn
    oldest = ring.added - ring.capacity
    for logical in range(oldest, oldest + 3):
        if not ring.first[logical % 31]:
            assert memory.priority[logical % 31] == 0


def test_a_cut_closes_the_return_and_the_next_segment_goes_on_in_the_same_frame_stack():
    # --after-spin drive-on: one episode of 9 steps whose return is cut after its second step; the car drives
    # on, so the steps after the cut see the frames before it, as gymnasium's stack over the whole episode does
    cfg = Config(sil_coef=1.0, sil_capacity=1004, gamma=0.5)
    sil = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    sil.memories = [memory := EpisodeMemory(capacity=50, frame_shape=(2, 2), stack=4, seed=0)]
    env = FrameStackObservation(Counter([9]), 4)
    obs, _ = env.reset()
    seen = []
    for length, ended, cut in ((2, True, True), (3, False, False), (3, False, False), (1, True, False)):
        seg_obs, seg_actions, seg_rewards = [obs], [], []
        for _ in range(length):
            seen.append(obs)
            obs, reward, *_ = env.step(0)
            seg_obs.append(obs)
            seg_actions.append(0)
            seg_rewards.append(reward)
        memory.add(np.array(seg_obs), np.array(seg_actions), np.array(seg_rewards, np.float32), ended, 0.0, 0.5,
                   start_priority=1.0, cut=cut)  # fmt: skip
        if cut:  # the cut's steps have their return, with nothing after the cut
            assert memory.returns[:2].tolist() == [1 + 0.5 * 2, 2] and memory.priority[:2].tolist() == [1, 1]
            assert memory.pending == [] and memory.memory.added == 2  # no slot for the last observation yet
    ring = memory.memory
    assert ring.added == 10 and ring.acted[:9].all() and not ring.acted[9]  # one slot per step, then the end's
    assert memory.returns[2:9].tolist() == pytest.approx(
        [sum(r * 0.5 ** (r - t) for r in range(t, 10)) for t in range(3, 10)]
    )
    for slot in range(9):
        stacked, *_ = sil.batch(np.array([0]), np.array([slot]))
        np.testing.assert_array_equal(stacked[0].numpy(), seen[slot], err_msg=f"slot {slot}")
    assert seen[3][:, 0, 0].tolist() == [1, 2, 3, 4]  # slot 3 reaches back past the cut (after frame 3) to the reset


def test_draws_follow_the_priorities_and_a_draw_refreshes_them():
    cfg = Config(sil_coef=1.0, sil_priority=1.0)
    sil = SelfImitation(cfg, (2, 2), 4, envs=2, seed=1)
    for memory in sil.memories:
        memory.priority[:] = 0.0
    sil.memories[0].priority[[3, 4]] = [1.0, 3.0]
    sil.memories[1].priority[7] = 4.0
    which, slots = sil.sample(8000)
    assert (np.diff(which) >= 0).all()  # memory by memory, as batch() stacks them
    pairs = list(zip(which.tolist(), slots.tolist()))
    share = {p: pairs.count(p) / len(pairs) for p in set(pairs)}
    assert set(share) == {(0, 3), (0, 4), (1, 7)}
    assert share[(0, 3)] == pytest.approx(1 / 8, abs=0.02) and share[(1, 7)] == pytest.approx(4 / 8, abs=0.02)
    sil.reprioritize(np.array([0, 1]), np.array([3, 7]), np.array([0.0, 9.0]))
    assert sil.memories[0].priority[3] == EPS and sil.memories[1].priority[7] == 9.0 + EPS
    assert sil.max_priority == 9.0 + EPS


def test_the_loss_imitates_only_steps_whose_return_beat_the_value():
    logits = torch.tensor([[0.0, 0.0], [0.0, np.log(3.0)]], requires_grad=True)
    values = torch.tensor([1.0, 5.0], requires_grad=True)
    returns = torch.tensor([3.0, 4.0])  # gaps 2 and -1: only the first step counts
    loss, share = sil_loss(logits, values, torch.tensor([1, 1]), returns, value_coef=0.1)
    # -log(1/2) * 2 / 2 for the policy, 0.1 * 2**2 / 2 / 2 for the value
    assert float(loss.detach()) == pytest.approx(np.log(2.0) + 0.1) and share == 0.5
    loss.backward()
    # d/dlogits of -log pi(1) * 2 / 2 = (pi - onehot(1)) for row 0; nothing for row 1
    assert logits.grad.flatten().tolist() == pytest.approx([0.5, -0.5, 0.0, 0.0])
    # the value is pulled up where R > V: d/dV of 0.1 * (R - V)**2 / 4 = -0.1 * 2 / 2; not down where R < V
    assert values.grad.tolist() == pytest.approx([-0.1, 0.0])


def test_the_imitation_gradient_does_not_vanish_with_the_actions_probability():
    """Where the policy gradient of a stored action fades as pi(a) -> 0, self-imitation's stays near 1."""
    for p in (0.1, 1e-3, 1e-6):
        logits = torch.tensor([[np.log(p), np.log(1 - p)]], requires_grad=True)
        loss, _ = sil_loss(logits, torch.tensor([0.0]), torch.tensor([0]), torch.tensor([1.0]), value_coef=0.0)
        loss.backward()
        assert float(logits.grad[0, 0]) == pytest.approx(p - 1, rel=1e-4)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--sil-coef", "0", "--sil-batch", "16"], "--sil-batch shapes self-imitation, which is off: give --sil-coef"),
        (["--sil-coef", "-0.5"], "--sil-coef must be >= 0 \\(0 is off\\), or -1 to choose it from the worker count"),
        (["--sil-coef", "1", "--sil-batch", "0"], "--sil-batch must be >= 1"),
        (["--sil-coef", "1", "--sil-capacity", "3000", "--envs-per-worker", "4"], "--sil-capacity must give"),
        (["--sil-coef", "1", "--sil-priority", "-0.5"], "--sil-priority must be >= 0"),
        (["--algo", "ddqn", "--sil-coef", "1"], "--sil-coef is an option of --algo a3c"),
    ],
)
def test_bad_self_imitation_options_are_refused_in_one_line(argv, message):
    with pytest.raises(ConfigError, match=message):
        parse_args(argv)


def test_the_default_memory_is_the_size_the_docstring_gives():
    sil = SelfImitation(Config(sil_coef=1.0), (96, 96), 4, envs=1, seed=0)
    assert sil.nbytes == pytest.approx(0.46e9, rel=0.02)


def test_a_saved_memory_comes_back_whole_and_the_running_episode_does_not(tmp_path):
    cfg = Config(sil_coef=1.0, gamma=0.5)
    sil = SelfImitation(cfg, (2, 2), 4, envs=2, seed=0)
    sil.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=j) for j in range(2)]
    drive(sil.memories[0], episodes=9, lengths=[2, 5, 1, 7, 4], n_steps=3)  # wraps the ring
    drive(sil.memories[1], episodes=2, lengths=[3, 4], n_steps=2)
    # an episode still running at the stop: its steps have no return yet
    sil.memories[1].add(
        np.full((3, 4, 2, 2), 200, np.uint8), np.array([1, 2]), np.ones(2, np.float32), False, 0, 0.5, 1
    )
    sil.max_priority = 2.5
    before = [(m.priority.copy(), m.returns.copy(), m.memory.added) for m in sil.memories]
    which = np.concatenate([np.full(np.count_nonzero(m.priority), j) for j, m in enumerate(sil.memories)])
    slots = np.concatenate([np.flatnonzero(m.priority) for m in sil.memories])
    drawn = sil.batch(which, slots)

    path = tmp_path / "checkpoints" / "sil-rank1.npz"
    assert sil.save(path, frames=12_300) == path.stat().st_size
    assert [p.name for p in path.parent.iterdir()] == ["sil-rank1.npz"]  # no temporary file left
    # memory 0 has wrapped and is written whole; memory 1 holds 3 + 1 + 4 + 1 + 2 slots and only those are
    with np.load(path) as saved:
        assert len(saved["m0_frames"]) == len(saved["m0_priority"]) == 31
        assert len(saved["m1_frames"]) == len(saved["m1_returns"]) == sil.memories[1].memory.added == 11
    back = SelfImitation(cfg, (2, 2), 4, envs=2, seed=5)
    back.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=9) for _ in range(2)]
    assert back.load(path) == 12_300 and back.max_priority == 2.5
    for m, (priority, returns, added) in zip(back.memories, before):
        np.testing.assert_array_equal(m.priority, priority)
        np.testing.assert_array_equal(m.returns, returns)
        assert m.memory.added == added and m.pending == [] and m.episode_start
    for a, b in zip(back.batch(which, slots)[:3], drawn[:3]):
        np.testing.assert_array_equal(a.numpy(), b.numpy())
    assert drawn[3] is None  # no LSTM, no states
    # the resumed env's first observation starts an episode: its stack is its own frame four times, as
    # FrameStackObservation gives at a reset, never the frames of the episode cut off by the stop
    first = np.full((4, 2, 2), 77, np.uint8)
    back.memories[1].add(np.stack([first, first]), np.array([0]), np.ones(1, np.float32), True, 0.0, 0.5, 1.0)
    slot = back.memories[1].memory.added - 2
    np.testing.assert_array_equal(back.memories[1].memory.stacks(np.array([slot]))[0], first)
    assert back.memories[1].returns[slot % 31] == 1.0


def keep_a_memory(tmp_path, rank: int) -> Config:
    """A one-env memory of three 4-step episodes in a ring of 31, kept for --resume at frame 500."""
    cfg = Config(sil_coef=1.0)
    sil = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    sil.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0)]
    drive(sil.memories[0], episodes=3, lengths=[4], n_steps=2)
    keep_memory(sil, tmp_path, rank=rank, frames=500)
    return cfg


def test_a_memory_that_does_not_fit_is_refused_and_changes_nothing(tmp_path, capsys):
    cfg = keep_a_memory(tmp_path, rank=2)
    path = memory_path(tmp_path, 2)
    assert f"rank 2: self-imitation memory kept for --resume in {path}" in capsys.readouterr().out
    for other in (
        [EpisodeMemory(capacity=40, frame_shape=(2, 2), stack=4, seed=0)],
        [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0) for _ in range(2)],
    ):
        fresh = SelfImitation(cfg, (2, 2), 4, envs=len(other), seed=0)
        fresh.memories = other
        restore_memory(fresh, tmp_path, rank=2)
        assert "not used" in capsys.readouterr().out and fresh.sampleable() == 0 and path.exists()
    # the one that fits is used once: a second resume (after a kill -9, say) starts empty
    for expected in ("restored from the stop at frame 500: 12 steps to draw from", "it starts empty"):
        fresh = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
        fresh.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0)]
        restore_memory(fresh, tmp_path, rank=2)
        assert expected in capsys.readouterr().out
    assert not path.exists() and fresh.sampleable() == 0


def test_a_beta_policys_memory_holds_its_continuous_actions_and_imitates_them():
    """--policy beta: each slot holds the (steer, gas, brake) sample in [0, 1]^3 as float32, and the batch gives it
    back as it was stored. The loss by hand: concentrations softplus(x) + 1 = 2 where x = log(e - 1), and
    Beta(2, 2)'s density at 0.5 is 6 * 0.5 * 0.5 = 1.5 in each of the three dimensions; with R = 1 and V = 0 the
    gap is 1, so the loss is -3 log 1.5 + value_coef * 1 / 2."""
    cfg = Config(sil_coef=1.0, policy="beta", gamma=0.5)
    sil = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0, action_shape=(3,))
    memory = sil.memories[0]
    obs = np.arange(4 * 4 * 4, dtype=np.uint8).reshape(4, 4, 2, 2)  # 3 steps and the episode's last observation
    actions = np.array([[0.1, 0.9, 0.0], [0.5, 0.25, 0.75], [1e-6, 1 - 1e-6, 0.3]], dtype=np.float32)
    memory.add(obs, actions, np.array([1.0, 2.0, 3.0], np.float32), True, 0.0, cfg.gamma, start_priority=1.0)
    _, got, returns, _ = sil.batch(np.zeros(3, dtype=np.int64), np.arange(3))
    assert got.dtype == torch.float32 and got.tolist() == torch.from_numpy(actions).tolist()
    assert returns.tolist() == [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3]
    logits = torch.full((1, 6), float(np.log(np.e - 1)), requires_grad=True)
    loss, share = sil_loss(
        logits, torch.tensor([0.0]), torch.tensor([[0.5, 0.5, 0.5]]), torch.tensor([1.0]), 0.01, "beta"
    )
    assert float(loss.detach()) == pytest.approx(-3 * np.log(1.5) + 0.01 * 0.5, rel=1e-5) and share == 1.0
    # a memory of discrete actions is no memory for this worker
    discrete = EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0)
    assert EpisodeMemory.slot_bytes((2, 2), (3,)) == EpisodeMemory.slot_bytes((2, 2)) - 8 + 12
    assert memory.memory.actions.shape == (Config().sil_capacity, 3) and discrete.memory.actions.dtype == np.int64


def test_a_memory_of_another_policys_actions_is_refused(tmp_path, capsys):
    keep_a_memory(tmp_path, rank=1)
    beta = SelfImitation(Config(sil_coef=1.0, policy="beta"), (2, 2), 4, envs=1, seed=0, action_shape=(3,))
    beta.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0, action_shape=(3,))]
    restore_memory(beta, tmp_path, rank=1)
    out = capsys.readouterr().out
    assert "not used: it holds actions of shape () (int64), this worker's are (3,) (float32)" in out
    assert beta.sampleable() == 0 and memory_path(tmp_path, 1).exists()


def test_a_memory_file_of_the_whole_ring_as_first_written_still_loads(tmp_path):
    """Files kept before only the filled slots were written hold every array at its full capacity."""
    cfg = Config(sil_coef=1.0, gamma=0.5)
    sil = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    sil.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0)]
    drive(sil.memories[0], episodes=2, lengths=[3, 4], n_steps=2)
    m = sil.memories[0]
    arrays = {"frames_trained": np.array(900), "max_priority": np.array(1.0), "m0_added": np.array(m.memory.added)}
    arrays |= {f"m0_{name}": getattr(m.memory, name) for name in ReplayMemory.ARRAYS}
    arrays |= {"m0_stack": np.array(4), "m0_returns": m.returns, "m0_priority": m.priority}
    path = tmp_path / "old.npz"
    np.savez(path, **arrays)
    back = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    back.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0)]
    assert back.load(path) == 900
    np.testing.assert_array_equal(back.memories[0].priority, m.priority)
    np.testing.assert_array_equal(back.memories[0].memory.frames, m.memory.frames)


def test_a_stop_keeps_no_memory_that_would_leave_the_disk_under_its_reserve(tmp_path, capsys, monkeypatch):
    cfg = Config(sil_coef=1.0)
    sil = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    sil.memories = [EpisodeMemory(capacity=31, frame_shape=(2, 2), stack=4, seed=0)]
    drive(sil.memories[0], episodes=3, lengths=[4], n_steps=2)
    # three episodes of 4 steps and a last observation: 15 slots of a 2*2 uint8 frame, an int64 action, a float32
    # reward, three bools, a float32 return and a float64 priority; and five 8-byte scalars (the frame count,
    # the largest priority, and the ring's writes, capacity and stack)
    slot = 4 + 8 + 4 + 3 * 1 + 4 + 8
    assert sil.file_bytes() == 15 * slot + 5 * 8
    sil.save(tmp_path / "probe.npz", frames=0)
    # beside them, npz's headers: a zip entry and an npy header for each of the 13 arrays
    assert 0 < (tmp_path / "probe.npz").stat().st_size - sil.file_bytes() < 13 * 400
    need = sil.file_bytes()
    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()
    # another rank of this stop has written its file already: the disk's free space is that much smaller, and
    # the budget is not
    (ckpts / "sil-rank1.npz").write_bytes(b"x" * need)
    free = DISK_RESERVE + 3 * need - need
    monkeypatch.setattr("a3c.sil.shutil.disk_usage", lambda _: shutil._ntuple_diskusage(10**12, 10**12 - free, free))
    keep_memory(sil, tmp_path, rank=2, frames=500, writers=3)
    assert "self-imitation memory kept for --resume" in capsys.readouterr().out
    memory_path(tmp_path, 2).unlink()
    # the same free space with no other file of the stop on the disk: three files no longer fit beside the reserve
    memory_path(tmp_path, 1).unlink()
    keep_memory(sil, tmp_path, rank=2, frames=500, writers=3)
    out = capsys.readouterr().out
    assert out.startswith("rank 2: self-imitation memory not kept: 3 ranks would write") and out.count("\n") == 1
    assert "must keep 1 GiB free; a resume starts it empty" in out
    assert not memory_path(tmp_path, 2).exists()
