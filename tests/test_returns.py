"""n-step returns, and which bootstrap a rollout uses at termination, truncation and mid-episode."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import RepeatAction

import envs
from a3c.config import Config
from a3c.loss import lambda_returns, nstep_returns
from a3c.worker import Rollout


def test_nstep_returns_by_hand():
    # R2 = 3 + 0.9 * 10 = 12;  R1 = 2 + 0.9 * 12 = 12.8;  R0 = 1 + 0.9 * 12.8 = 12.52
    np.testing.assert_allclose(nstep_returns(np.array([1.0, 2.0, 3.0]), 10.0, 0.9), [12.52, 12.8, 12.0], rtol=1e-6)


def test_nstep_returns_terminal_bootstrap_zero():
    # With bootstrap 0 and gamma 0.5: R2 = 4, R1 = 2 + 2 = 4, R0 = 0 + 2 = 2
    np.testing.assert_allclose(nstep_returns(np.array([0.0, 2.0, 4.0]), 0.0, 0.5), [2.0, 4.0, 4.0])


def test_nstep_returns_gamma_one_is_plain_sum():
    np.testing.assert_allclose(nstep_returns(np.ones(5), 0.0, 1.0), [5, 4, 3, 2, 1])


def test_lambda_returns_by_hand():
    # gamma 0.5, V = (0.5, 1), bootstrap 2: delta1 = 2 + 0.5 * 2 - 1 = 2, delta0 = 1 + 0.5 * 1 - 0.5 = 1.
    # lambda 0.5: A1 = 2, A0 = 1 + 0.25 * 2 = 1.5, so the targets A + V are 2 and 3.
    rewards, values = np.array([1.0, 2.0]), np.array([0.5, 1.0])
    np.testing.assert_allclose(lambda_returns(rewards, values, 2.0, 0.5, 0.5), [2.0, 3.0])
    # lambda 0: one-step TD targets, r + gamma * V(next): 1 + 0.5, 2 + 1
    np.testing.assert_allclose(lambda_returns(rewards, values, 2.0, 0.5, 0.0), [1.5, 3.0])
    # lambda 1: the n-step returns, whatever the values: 1 + 0.5 * 2 + 0.25 * 2, 2 + 0.5 * 2
    np.testing.assert_allclose(lambda_returns(rewards, values, 2.0, 0.5, 1.0), [2.5, 3.0])


class ScriptedEnv(gym.Env):
    """Reward 1 per frame; obs carries the frame index; ends after `length` frames by `ending`."""

    observation_space = gym.spaces.Box(0, 255, (4, 96, 96), np.uint8)
    action_space = gym.spaces.Box(-1, 1, (3,), np.float32)

    def __init__(self, length: int, ending: str):
        self.length, self.ending = length, ending

    def obs(self):
        return np.full((4, 96, 96), self.t, np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.obs(), {}

    def step(self, action):
        self.t += 1
        done = self.t >= self.length
        return self.obs(), 1.0, done and self.ending == "terminated", done and self.ending == "truncated", {}


def scripted_rollout(monkeypatch, length, ending, n_steps=5, repeat=2, value=7.0, scripted=ScriptedEnv, **options):
    """A Rollout over ScriptedEnvs with a critic of V = value; `length` and `ending` may be lists, one per env
    (--envs-per-worker), in the order the worker builds its envs."""
    lengths = list(length) if isinstance(length, (list, tuple)) else [length]
    endings = list(ending) if isinstance(ending, (list, tuple)) else [ending] * len(lengths)
    built = []

    def make(cfg, **kwargs):
        def one():
            j = len(built) % len(lengths)
            built.append(j)
            return RepeatAction(
                envs.DiscreteActions(envs.EpisodeFrames(scripted(lengths[j], endings[j])), envs.ACTION_SETS["default"]),
                repeat,
            )

        return one

    monkeypatch.setattr(envs, "make_env_from_config", make)
    options.setdefault("sil_coef", 0.0)  # the plain A3C worker, unless a test asks for self-imitation
    cfg = Config(n_steps=n_steps, action_repeat=repeat, gamma=0.5, reward_scale=0.5, value_coef=1.0, **options)
    rollout = Rollout(cfg, rank=1)
    # A critic that says V(s) = value everywhere makes the bootstrap visible in the value loss.
    with torch.no_grad():
        rollout.model.critic.weight.zero_()
        rollout.model.critic.bias.fill_(value)
    return rollout


# gamma 0.5, by hand: terminated, rewards 1, 1, 0.5 and nothing after: 0.5, 1 + 0.25, 1 + 0.625;
# truncated, the same rewards and V = 7 after: 0.5 + 3.5, 1 + 2, 1 + 1.5; running, five rewards of 1 and V = 7.
@pytest.mark.parametrize(
    "ending, terminated, returns",
    [
        ("terminated", True, [1.625, 1.25, 0.5]),
        ("truncated", False, [2.5, 3.0, 4.0]),
        ("running", False, [2.15625, 2.3125, 2.625, 3.25, 4.5]),
    ],
)
def test_rollout_bootstrap(monkeypatch, ending, terminated, returns):
    # 5 frames with action repeat 2: agent steps of 2, 2 and 1 frames, then the episode ends.
    rollout = scripted_rollout(monkeypatch, length=5 if ending != "running" else 100, ending=ending)
    segments, frames, episodes = rollout.collect()
    ((obs, actions, rewards, term, ended, acted, state, cut),) = segments
    assert not cut  # only --after-spin drive-on cuts a return without an episode's end
    assert acted is None  # only --gradient-at latest keeps the acting log-probabilities
    assert state is None  # only --recurrent keeps the LSTM's state
    steps = 3 if ending != "running" else 5
    assert len(actions) == steps and term is terminated and ended is (ending != "running")
    assert frames == (5 if ending != "running" else 10)
    np.testing.assert_allclose(rewards, [1.0] * (steps - 1) + [0.5 if ending != "running" else 1.0])
    # The bootstrap state is the real last state (frame 5), not the state after the automatic reset.
    assert obs[-1, 0, 0, 0] == (5 if ending != "running" else 10)
    if ending != "running":
        assert episodes == [(5.0, 5)]  # raw reward and raw frames, not scaled
        assert rollout.obs[0][0, 0, 0] == 0  # the env was reset for the next rollout
    _, value_loss, *_ = rollout.gradient(segments)
    assert value_loss == pytest.approx(np.mean((np.array(returns) - 7.0) ** 2), rel=1e-5)


class ReversedScriptedEnv(ScriptedEnv):
    """ScriptedEnv as envs.ReversedStart reports an episode begun mid-lap."""

    def step(self, action):
        *out, info = super().step(action)
        return *out, {**info, "reversed_start": True}


def test_an_episode_begun_mid_lap_counts_its_frames_but_logs_no_return(monkeypatch):
    for scripted, logged in ((ScriptedEnv, [(5.0, 5)]), (ReversedScriptedEnv, [])):
        rollout = scripted_rollout(monkeypatch, length=5, ending="terminated", scripted=scripted)
        segments, frames, episodes = rollout.collect()
        assert frames == 5 and episodes == logged and segments[0].terminated  # trained on all the same


def test_envs_of_one_worker_each_end_their_own_part_of_the_rollout(monkeypatch):
    """Three envs, 5 agent steps of 2 frames: the first terminates after 5 frames (steps of 2, 2, 1), the
    second is truncated after 3 (2, 1), the third runs on. Each env's part has its own bootstrap: the
    returns are those of test_rollout_bootstrap for the first and third, and for the second, rewards 1 and
    0.5 with V = 7 after: 0.5 + 3.5 = 4, 1 + 2 = 3. The value loss is the mean over all 10 steps."""
    rollout = scripted_rollout(monkeypatch, [5, 3, 100], ["terminated", "truncated", "running"], envs_per_worker=3)
    segments, frames, episodes = rollout.collect()
    assert [len(s.actions) for s in segments] == [3, 2, 5]
    assert [s.terminated for s in segments] == [True, False, False]
    assert frames == 5 + 3 + 10
    assert sorted(episodes) == [(3.0, 3), (5.0, 5)]
    # each part ends on its real last state; the two finished envs were reset, the running one was not
    assert [int(s.obs[-1, 0, 0, 0]) for s in segments] == [5, 3, 10]
    assert [int(o[0, 0, 0]) for o in rollout.obs] == [0, 0, 10]
    returns = [1.625, 1.25, 0.5] + [4.0, 3.0] + [2.15625, 2.3125, 2.625, 3.25, 4.5]
    _, value_loss, *_ = rollout.gradient(segments)
    assert value_loss == pytest.approx(np.mean((np.array(returns) - 7.0) ** 2), rel=1e-5)


def test_with_gae_each_envs_part_of_the_rollout_gets_its_own_lambda_returns(monkeypatch):
    """The three envs of the test above with --gae-lambda 0.5 (gamma 0.5, V = 7, so gamma * lambda = 0.25).
    Terminated, rewards 1, 1, 0.5: deltas -2.5, -2.5, 0.5 - 7 = -6.5; A = -6.5, -2.5 - 1.625 = -4.125,
    -2.5 - 1.03125 = -3.53125. Truncated, rewards 1, 0.5 and V = 7 after: deltas -2.5, -3; A = -3, -3.25.
    Running, five rewards of 1 and V = 7 after: every delta -2.5, A = -2.5, -3.125, -3.28125, -3.3203125,
    -3.330078125. Each target is A + 7, and the value loss the mean of A squared over the 10 steps."""
    rollout = scripted_rollout(
        monkeypatch, [5, 3, 100], ["terminated", "truncated", "running"], envs_per_worker=3, gae_lambda=0.5
    )
    segments, *_ = rollout.collect()
    advantages = [-3.53125, -4.125, -6.5] + [-3.25, -3.0] + [-3.330078125, -3.3203125, -3.28125, -3.125, -2.5]
    _, value_loss, *_ = rollout.gradient(segments)
    assert value_loss == pytest.approx(np.mean(np.array(advantages) ** 2), rel=1e-5)


def test_the_envs_of_a_worker_start_from_different_seeds(monkeypatch):
    from a3c.config import worker_seed

    seeds = {worker_seed(7, 1, env=j) for j in range(4)} | {worker_seed(7, 2)}
    assert len(seeds) == 5
    assert worker_seed(7, 1, env=0) == worker_seed(7, 1)  # one env per worker keeps the seeds it always had


def test_a_frozen_torso_gets_no_gradient_from_a_worker(monkeypatch):
    """--freeze conv: the worker's backward pass stops at the torso, so its part of the gradient sent is 0 and
    the layers after it still get theirs."""
    rollout = scripted_rollout(monkeypatch, length=100, ending="running", init_from="some.pt", freeze="conv")
    rollout.gradient(rollout.collect()[0])
    torso = sum(p.numel() for p in rollout.model.torso.parameters())
    assert not rollout.grad_msg.payload[:torso].any()
    assert rollout.grad_msg.payload[torso:].any()


@pytest.mark.parametrize("torso", ["shared", "separate"])
def test_during_the_critic_warmup_a_worker_sends_only_the_critics_gradient(monkeypatch, torso):
    """--critic-warmup F: while rank 0's frame count (in the parameters' header) is below F, every element of
    the gradient outside the critic (its head, and its own torso with --torso separate) is 0; from F on, the
    gradient is the plain one."""
    from a3c import comm

    plain = scripted_rollout(monkeypatch, length=100, ending="running", torso=torso)
    warm = scripted_rollout(monkeypatch, length=100, ending="running", torso=torso, critic_warmup=1000)
    data = warm.collect()[0]
    critic = {id(p) for p in warm.model.critic.parameters()}
    if torso == "separate":
        critic |= {id(p) for p in warm.model.critic_features.parameters()}
    for frames, warming in ((999, True), (1000, False)):
        warm.params_msg.ints[comm.P_FRAMES] = frames
        warm.received(version=0)
        # neither gradient reaches the clip of 40 here, so the critic's part is the same in both
        assert plain.gradient(data).grad_norm < 40 and warm.gradient(data).grad_norm < 40
        for p, q in zip(warm.model.parameters(), plain.model.parameters()):
            if id(p) in critic or not warming:
                assert torch.allclose(p.grad, q.grad, rtol=1e-5, atol=1e-7)
            else:
                assert not p.grad.any()


def test_at_the_latest_weights_the_rollout_keeps_each_actions_log_probability_and_unchanged_weights_give_ratio_one(
    monkeypatch,
):
    """--gradient-at latest: the log-probability of each action as it was drawn is kept with the rollout, and
    a gradient at the same weights weights every step by exactly 1, so it is the plain A3C gradient."""
    rollout = scripted_rollout(monkeypatch, length=100, ending="running", gradient_at="latest")
    plain = scripted_rollout(monkeypatch, length=100, ending="running")
    plain.model.load_state_dict(rollout.model.state_dict())
    segments, _, _ = rollout.collect()
    (segment,) = segments
    with torch.no_grad():
        logits, _ = rollout.model(torch.from_numpy(segment.obs[:-1]))
    expected = torch.log_softmax(logits, -1)[torch.arange(5), torch.from_numpy(segment.actions)]
    np.testing.assert_allclose(segment.log_probs, expected.numpy(), rtol=1e-5)
    stats = rollout.gradient(segments)
    assert stats.importance == pytest.approx(1.0, abs=1e-6)
    assert plain.gradient(segments)[:3] == pytest.approx(stats[:3], rel=1e-5)
    np.testing.assert_allclose(rollout.grad_msg.payload, plain.grad_msg.payload, rtol=1e-4, atol=1e-7)


class CutEnv(ScriptedEnv):
    """ScriptedEnv whose frame `cut` is marked as --after-spin drive-on's SpinLimit marks a spin."""

    cut = 4

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, {"cut": True} if self.t == self.cut else info


def test_a_cut_ends_the_segment_s_return_without_a_reset_or_a_logged_episode(monkeypatch):
    # repeat 2, 3 steps a rollout: frame 4 ends the second agent step with a cut
    rollout = scripted_rollout(monkeypatch, length=100, ending="running", n_steps=3, scripted=CutEnv, recurrent="lstm")
    (first,), frames, episodes = rollout.collect()
    assert len(first.actions) == 2 and first.terminated and first.ended and first.cut  # no bootstrap after it
    assert frames == 4 and episodes == []  # the game goes on: no episode ended
    assert first.obs[-1, 0, 0, 0] == 4
    (second,), frames, episodes = rollout.collect()
    assert second.obs[0, 0, 0, 0] == 4 and second.obs[1, 0, 0, 0] == 6  # driven on from frame 4, not reset
    assert second.states[0][0].any() and second.states[1][0].any()  # the memory of the steps before is kept
    assert not second.terminated and not second.ended and not second.cut and frames == 6
    # gamma 0.5, reward scale 0.5: two steps of 2 frames pay 1 each. Bootstrap 0 after the cut, by hand:
    # returns 1 + 0.5 * 1 = 1.5 and 1 against V = 7 (with V = 7 after it, they would be 4.5 and 3.25 or more)
    _, value_loss, *_ = rollout.gradient([first])
    assert value_loss == pytest.approx(((1.5 - 7.0) ** 2 + (1.0 - 7.0) ** 2) / 2, rel=1e-5)
