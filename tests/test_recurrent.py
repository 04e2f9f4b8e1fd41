"""--recurrent lstm: the LSTM's state runs through an episode's steps, is zeroed at each reset, and the gradient
sees each rollout's observations in the state they were acted in."""

import numpy as np
import pytest
import torch
from test_returns import scripted_rollout

from a3c.auto import auto_settings
from a3c.config import Config
from a3c.evaluate import run_episode
from a3c.model import ActorCritic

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


def test_a_rollout_begins_in_the_state_its_episode_left_and_a_reset_zeroes_it(monkeypatch):
    # 13 frames at repeat 2: agent steps of 2 frames, the 7th of 1, then the episode ends. 3 steps a rollout:
    # rollouts of 3, 3 and 1 step, then a new episode.
    rollout = scripted_rollout(monkeypatch, length=13, ending="terminated", n_steps=3, recurrent="lstm")
    first, second, third, fourth = (rollout.collect()[0][0] for _ in range(4))
    assert [len(s.actions) for s in (first, second, third, fourth)] == [3, 3, 1, 3]
    assert third.ended and not second.ended
    zeros = torch.zeros(1, 256)
    for state in (first.state, fourth.state):
        assert torch.equal(state[0], zeros) and torch.equal(state[1], zeros)
    # by hand: the LSTM stepped over the episode's observations so far, the bootstrap rows not among them
    with torch.no_grad():
        s = None
        for segment, following in ((first, second), (second, third)):
            for t in range(len(segment.actions)):
                _, _, s = rollout.model.step(torch.from_numpy(segment.obs[t : t + 1]), s)
            torch.testing.assert_close(following.state[0], s[0])
            torch.testing.assert_close(following.state[1], s[1])
    assert first.obs[0, 0, 0, 0] == 0 and second.obs[0, 0, 0, 0] == 6 and fourth.obs[0, 0, 0, 0] == 0


def test_the_gradient_reads_the_rollout_in_the_state_it_was_acted_in(monkeypatch):
    """At unchanged weights, --gradient-at latest's ratio pi_now / pi_acted is exactly 1 only if the gradient's
    pass gives every step the logits its action was drawn from: the same LSTM state, row by row."""
    rollout = scripted_rollout(
        monkeypatch, length=100, ending="running", n_steps=4, recurrent="lstm", gradient_at="latest"
    )
    with torch.no_grad():
        rollout.model.actor.weight.mul_(1e4)  # a policy far from uniform, so that its state shows in it
    rollout.collect()  # so the next rollout starts from a state that is not zero
    segments, _, _ = rollout.collect()
    assert segments[0].state[0].abs().sum() > 0
    stats = rollout.gradient(segments)
    assert stats.importance == pytest.approx(1.0, abs=1e-6)
    assert np.abs(rollout.grad_msg.payload).sum() > 0
    # the same rollout read from a zero state is not what was acted on
    forgot = segments[0]._replace(state=(torch.zeros(1, 256), torch.zeros(1, 256)))
    assert rollout.gradient([forgot]).importance < 0.99


def test_envs_of_one_worker_each_carry_their_own_state(monkeypatch):
    rollout = scripted_rollout(monkeypatch, length=[100, 5], ending="terminated", n_steps=3, recurrent="lstm",
                               envs_per_worker=2)  # fmt: skip
    rollout.collect()
    segments, _, _ = rollout.collect()
    running, restarted = segments
    assert running.state[0].abs().sum() > 0  # 3 steps into its episode
    assert not restarted.state[0].any()  # its first episode ended in the first rollout (steps of 2, 2, 1 frames)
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


def test_auto_leaves_self_imitation_off_with_an_lstm():
    assert auto_settings(Config(recurrent="lstm"), workers=2)["sil_coef"] == 0.0
    assert auto_settings(Config(), workers=2)["sil_coef"] == 1.0
