"""--recurrent lstm: the LSTM's state runs through an episode's steps, is zeroed at each reset, and the gradient
sees each rollout's observations in the state they were acted in."""

import numpy as np
import pytest
import torch
from test_returns import scripted_rollout

from a3c.config import Config
from a3c.evaluate import run_episode
from a3c.hostmem import worker_bytes
from a3c.model import ActorCritic
from a3c.sil import SelfImitation

SHAPE = (4, 96, 96)


def lstm_network(seed=0):
    torch.manual_seed(seed)
    return ActorCritic(SHAPE, 5, recurrent="lstm")


def frames(rows, seed=1):
    return torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (rows, *SHAPE), dtype=np.uint8))


def test_an_lstm_output_depends_on_the_rows_before_it_and_a_plain_network_does_not():
    obs = frames(3)
    changed = obs.clone()
    changed[0] = 255 - changed[0]
    lstm = lstm_network()
    with torch.no_grad():
        a, b = lstm.unroll(obs, [3])[0], lstm.unroll(changed, [3])[0]
    assert not torch.allclose(a[2], b[2])  # row 2 remembers row 0
    torch.manual_seed(0)
    plain = ActorCritic(SHAPE, 5)
    with torch.no_grad():
        assert torch.equal(plain.unroll(obs, [3])[0][2], plain.unroll(changed, [3])[0][2])


def test_unrolled_sequences_match_stepping_each_from_its_own_state():
    lstm, obs = lstm_network(), frames(5)
    state = (torch.randn(2, 256), torch.randn(2, 256))
    with torch.no_grad():
        logits, values = lstm.unroll(obs, [2, 3], state)
        expected = []
        for rows, i in ((range(2), 0), (range(2, 5), 1)):
            s = (state[0][i : i + 1], state[1][i : i + 1])
            for t in rows:
                out, value, s = lstm.step(obs[t : t + 1], s)
                expected.append((out[0], value[0]))
    for t, (out, value) in enumerate(expected):
        torch.testing.assert_close(logits[t], out)
        torch.testing.assert_close(values[t], value)
    with pytest.raises(ValueError, match="add up to 4"):
        lstm.unroll(obs, [2, 2], state)
    with pytest.raises(TypeError, match="step"):
        lstm(obs)  # a single-observation forward would silently forget the state


def test_the_unrolled_gradient_is_the_gradient_of_stepping_row_by_row():
    """unroll runs torch's sequence kernel on the cell's parameters; its gradient, into the cell, the layers
    before it and the starting state, is the one the row-by-row steps give (sequences of 3 and 2 rows, so the
    longer comes first and the packing reorders nothing, and of 2 and 3, where it does)."""
    for lengths in ([3, 2], [2, 3]):
        lstm, obs = lstm_network(), frames(5)
        state = (torch.randn(2, 256, requires_grad=True), torch.randn(2, 256, requires_grad=True))
        logits, values = lstm.unroll(obs, lengths, state)
        (logits.square().sum() + values.sum()).backward()
        fused = [p.grad.clone() for p in lstm.parameters()] + [state[0].grad.clone(), state[1].grad.clone()]
        lstm.zero_grad()
        state[0].grad = state[1].grad = None
        outs, start = [], 0
        for i, n in enumerate(lengths):
            s = (state[0][i : i + 1], state[1][i : i + 1])
            for t in range(start, start + n):
                out, value, s = lstm.step(obs[t : t + 1], s)
                outs.append((out, value))
            start += n
        sum(out.square().sum() + value.sum() for out, value in outs).backward()
        stepped = [p.grad for p in lstm.parameters()] + [state[0].grad, state[1].grad]
        assert lstm.memory.weight_hh.grad.abs().sum() > 0
        for a, b in zip(fused, stepped):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_each_action_keeps_the_state_it_was_taken_in_and_a_reset_zeroes_it(monkeypatch):
    # 13 frames at repeat 2: agent steps of 2 frames, the 7th of 1, then the episode ends. 3 steps a rollout:
    # rollouts of 3, 3 and 1 step, then a new episode.
    rollout = scripted_rollout(monkeypatch, length=13, ending="terminated", n_steps=3, recurrent="lstm")
    first, second, third, fourth = (rollout.collect()[0][0] for _ in range(4))
    assert [len(s.actions) for s in (first, second, third, fourth)] == [3, 3, 1, 3]
    assert third.ended and not second.ended
    assert [len(s.states[0]) for s in (first, second, third, fourth)] == [3, 3, 1, 3]
    for segment in (first, fourth):  # an episode's first step starts from nothing
        assert not segment.states[0][0].any() and not segment.states[1][0].any()
    # by hand: the LSTM stepped over the episode's observations before each action, the bootstrap rows not
    # among them
    with torch.no_grad():
        s = (torch.zeros(1, 256), torch.zeros(1, 256))
        for segment in (first, second, third):
            for t in range(len(segment.actions)):
                torch.testing.assert_close(segment.states[0][t : t + 1], s[0])
                torch.testing.assert_close(segment.states[1][t : t + 1], s[1])
                _, _, s = rollout.model.step(torch.from_numpy(segment.obs[t : t + 1]), s)
    assert first.obs[0, 0, 0, 0] == 0 and second.obs[0, 0, 0, 0] == 6 and fourth.obs[0, 0, 0, 0] == 0


def test_the_gradient_reads_the_rollout_in_the_state_it_was_acted_in(monkeypatch):
    """--gradient-at latest keeps each action's log-probability as drawn: the rollout's first state, run
    through its observations, gives every action that log-probability again, a zero state does not, and the
    gradient unrolls from exactly that first state."""
    rollout = scripted_rollout(
        monkeypatch, length=100, ending="running", n_steps=4, recurrent="lstm", gradient_at="latest"
    )
    with torch.no_grad():
        rollout.model.actor.weight.mul_(1e4)  # a policy far from uniform, so that its state shows in it
    rollout.collect()  # so the next rollout starts from a state that is not zero
    segments, _, _ = rollout.collect()
    (segment,) = segments
    first = (segment.states[0][:1], segment.states[1][:1])
    assert first[0].abs().sum() > 0
    obs, taken = torch.from_numpy(segment.obs), torch.from_numpy(segment.actions)
    with torch.no_grad():
        for state, same in ((first, True), (None, False)):
            logits = rollout.model.unroll(obs, [len(obs)], state)[0][:-1]  # the last row is the bootstrap's
            again = torch.log_softmax(logits, -1)[torch.arange(4), taken].numpy()
            assert np.allclose(again, segment.log_probs, rtol=1e-5, atol=1e-6) is same
    seen, unroll = [], rollout.model.unroll
    monkeypatch.setattr(
        rollout.model, "unroll", lambda o, lengths, state: seen.append(state) or unroll(o, lengths, state)
    )
    stats = rollout.gradient(segments)
    assert torch.equal(seen[0][0], first[0]) and torch.equal(seen[0][1], first[1])
    assert stats.importance == pytest.approx(1.0, abs=1e-6)
    assert np.abs(rollout.grad_msg.payload).sum() > 0


def test_envs_of_one_worker_each_carry_their_own_state(monkeypatch):
    rollout = scripted_rollout(monkeypatch, length=[100, 5], ending="terminated", n_steps=3, recurrent="lstm",
                               envs_per_worker=2)  # fmt: skip
    rollout.collect()
    segments, _, _ = rollout.collect()
    running, restarted = segments
    assert running.states[0][0].abs().sum() > 0  # 3 steps into its episode
    assert not restarted.states[0][0].any()  # its first episode ended in the first rollout (steps of 2, 2, 1)
    stats = rollout.gradient(segments)
    assert np.isfinite(stats.policy_loss) and np.abs(rollout.grad_msg.payload).sum() > 0


def test_evaluation_clears_the_state_at_every_episode():
    class Actor:
        cleared = 0

        def __call__(self, obs):
            return 0

        def new_episode(self):
            self.cleared += 1

    class OneStep:
        def reset(self, seed=None):
            return np.zeros(SHAPE, np.uint8), {}

        def step(self, action):
            return np.zeros(SHAPE, np.uint8), 1.0, True, False, {"episode": {"r": 1.0, "l": 1}}

        class action_space:
            @staticmethod
            def seed(seed):
                pass

    act = Actor()
    for seed in range(3):
        run_episode(OneStep(), act, seed)
    assert act.cleared == 3


def test_self_imitation_replays_a_step_in_the_state_it_was_acted_in(tmp_path):
    cfg = Config(recurrent="lstm", hidden_size=8, sil_coef=1.0, sil_capacity=2008, gamma=0.5)
    sil = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    obs = np.arange(4 * 4 * 2 * 2, dtype=np.uint8).reshape(4, 4, 2, 2)
    h, c = torch.arange(24.0).reshape(3, 8), -torch.arange(24.0).reshape(3, 8)
    # three actions, then the episode ends: rewards 1, 0, 2 give returns 1.5, 1 and 2 with gamma 0.5
    sil.add(0, obs, np.array([0, 1, 2]), np.array([1.0, 0.0, 2.0], np.float32), True, 0.0, (h, c))
    _, actions, returns, (h_back, c_back) = sil.batch(np.zeros(2, np.int64), np.array([2, 0]))
    assert actions.tolist() == [2, 0] and returns.tolist() == [2.0, 1.5]
    assert torch.equal(h_back, h[[2, 0]]) and torch.equal(c_back, c[[2, 0]])
    # the states go to disk with the memory and come back; a memory without them refuses the file
    path = tmp_path / "sil-rank1.npz"
    sil.save(path, frames=100)
    back = SelfImitation(cfg, (2, 2), 4, envs=1, seed=0)
    assert back.load(path) == 100
    np.testing.assert_array_equal(back.memories[0].states, sil.memories[0].states)
    plain = SelfImitation(Config(hidden_size=8, sil_coef=1.0, sil_capacity=2008), (2, 2), 4, envs=1, seed=0)
    with pytest.raises(ValueError, match="--recurrent changed"):
        plain.load(path)


def test_a_stored_step_costs_its_two_state_vectors():
    # h and c, 256 float32 each: 2 * 256 * 4 = 2,048 bytes beside the 9,243 of a plain self-imitation step
    assert worker_bytes(Config(sil_coef=1.0, recurrent="lstm"), (96, 96)) == 50_000 * (9243 + 2048)
    memory = SelfImitation(Config(sil_coef=1.0, recurrent="lstm", sil_capacity=2000), (96, 96), 4, envs=1, seed=0)
    assert memory.nbytes == 2000 * (9243 + 2048)


def test_a_recurrent_worker_imitates_its_own_past_steps(monkeypatch):
    # a critic of V = -5 everywhere: every return of the scripted env (rewards of 1) beats it
    rollout = scripted_rollout(monkeypatch, length=12, ending="terminated", n_steps=3, value=-5.0, recurrent="lstm",
                               sil_coef=1.0, sil_capacity=2000)  # fmt: skip
    first = rollout.gradient(rollout.collect()[0])
    assert first.sil_share == 0.0  # the episode has not ended: no step has a return yet
    after = rollout.gradient(rollout.collect()[0])  # 12 frames, steps of 2: the second rollout ends it
    assert after.sil_share == 1.0 and after.sil_loss != 0.0
    assert rollout.sil.memories[0].states[0, :3].any()  # its steps after the first were acted with a state


def test_only_init_from_may_add_an_lstm_to_a_feed_forward_checkpoint():
    """--init-from a feed-forward network into a --recurrent lstm run is accepted (the cell starts fresh); a
    resume cannot add one, and an LSTM network cannot start a run without its cell."""
    from pathlib import Path

    from a3c.config import ConfigError
    from a3c.train import checked_checkpoint

    runs = Path(__file__).parent.parent / "runs"
    feed_forward, lstm = runs / "baseline" / "reference-spin12" / "model.pt", runs / "reference" / "model.pt"
    lstm_cfg = Config(recurrent="lstm", spin_frames=12)
    assert checked_checkpoint(feed_forward, lstm_cfg, "--init-from", "gives", adds_memory=True)["frames"] > 0
    with pytest.raises(ConfigError, match="--resume: .* --recurrent none, the run's config.json says lstm"):
        checked_checkpoint(feed_forward, lstm_cfg, "--resume", "the run's config.json says")
    with pytest.raises(ConfigError, match="--init-from: .* --recurrent lstm, gives none"):
        checked_checkpoint(lstm, Config(spin_frames=12), "--init-from", "gives", adds_memory=True)


def test_an_added_cell_starts_silent_so_the_network_acts_as_the_feed_forward_one():
    """load_network puts a feed-forward network's weights into the same network with a cell: the cell's output
    is exactly 0 from any observations, so logits and values are the feed-forward network's, bit for bit. Its
    candidate gate still gets a gradient, so it can learn; other missing weights are refused."""
    from a3c.checkpoint import load_network

    torch.manual_seed(0)
    plain = ActorCritic(SHAPE, 5)
    lstm = lstm_network(seed=1)
    assert sorted(load_network(lstm, plain.state_dict())) == [
        "memory.bias_hh", "memory.bias_ih", "memory.weight_hh", "memory.weight_ih",
    ]  # fmt: skip
    obs = frames(6)
    logits, values = lstm.unroll(obs, [4, 2])
    with torch.no_grad():
        expected_logits, expected_values = plain(obs)
        state = lstm.initial_state(1)
        for t in range(3):  # acting, a row at a time from an episode's start: the state stays 0
            out, value, state = lstm.step(obs[t : t + 1], state)
            alone = plain(obs[t : t + 1])
            assert torch.equal(out, alone[0]) and torch.equal(value, alone[1])
            assert not state[0].any() and not state[1].any()
    assert torch.equal(logits.detach(), expected_logits) and torch.equal(values.detach(), expected_values)
    (logits.square().sum() + values.sum()).backward()
    candidate = lstm.memory.weight_ih.grad[512:768]  # gate order: input, forget, candidate, output
    assert candidate.abs().sum() > 0 and lstm.memory.weight_ih.grad[:512].abs().sum() == 0
    with pytest.raises(RuntimeError, match="actor.weight"):
        load_network(lstm_network(), {k: v for k, v in plain.state_dict().items() if k != "actor.weight"})
