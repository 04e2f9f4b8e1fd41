"""--algo ddqn: the Double DQN target, n-step bootstrapping, the replay memory's stacks, the schedules, and the
options each algorithm refuses. The expectations are hand computations; the stacks are checked against
gymnasium's own FrameStackObservation."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import FrameStackObservation

from a3c import comm
from a3c.auto import auto_settings
from a3c.config import Config, ConfigError, parse_args
from a3c.dqn import ReplayMemory, double_dqn_targets, epsilon, expert_beta, target_due, td_loss


def test_the_online_network_picks_the_action_and_the_target_network_values_it():
    returns = np.array([1.0, 0.5], dtype=np.float32)
    discount = np.array([0.99, 0.9801], dtype=np.float32)
    terminal = np.array([False, True])
    online = torch.tensor([[3.0, 1.0], [2.0, 0.0]])
    target = torch.tensor([[10.0, 20.0], [30.0, 40.0]])
    y = double_dqn_targets(returns, discount, terminal, online, target)
    # row 0: online's argmax is action 0, which the target values at 10 (plain DQN's max would take 20);
    # row 1 terminated: the reward alone
    assert y.tolist() == pytest.approx([1.0 + 0.99 * 10.0, 0.5])


def test_the_td_loss_is_huber_with_threshold_1():
    q = torch.tensor([[1.0, 5.0], [1.0, 5.0]], requires_grad=True)
    loss, errors = td_loss(q, np.array([1, 0]), torch.tensor([5.5, 4.0]))
    # errors 0.5 (squared half: 0.125) and 3 (linear beyond 1: 3 - 0.5 = 2.5), averaged
    assert errors.tolist() == pytest.approx([0.5, 3.0])
    assert float(loss.detach()) == pytest.approx((0.125 + 2.5) / 2)
    loss.backward()
    # d/dq of the mean: -error / 2 inside the threshold, -1 / 2 beyond it; the untaken actions get nothing
    assert q.grad.flatten().tolist() == pytest.approx([0.0, -0.25, -0.5, 0.0])


class Counter(gym.Env):
    """Frames that number themselves (a 2x2 frame of the step count), episodes of set lengths that end by
    termination or truncation in turn."""

    observation_space = gym.spaces.Box(0, 255, (2, 2), np.uint8)
    action_space = gym.spaces.Discrete(3)

    def __init__(self, lengths):
        self.lengths, self.episode, self.count = list(lengths), -1, 0

    def frame(self):
        self.count += 1
        return np.full((2, 2), self.count % 256, dtype=np.uint8)

    def reset(self, *, seed=None, options=None):
        self.episode, self.t = self.episode + 1, 0
        return self.frame(), {}

    def step(self, action):
        self.t += 1
        end = self.t >= self.lengths[self.episode % len(self.lengths)]
        terminated, truncated = end and self.episode % 2 == 0, end and self.episode % 2 == 1
        return self.frame(), float(self.t), terminated, truncated, {}


def play(memory, episodes, lengths, stack=4):
    """Drive the counter env under gymnasium's frame stacking into the memory; returns every observation the
    agent saw, by slot."""
    env = FrameStackObservation(Counter(lengths), stack)
    seen = {}
    for _ in range(episodes):
        obs, _ = env.reset()
        seen[memory.added] = obs
        memory.observe(obs, first=True)
        done = False
        while not done:
            action = int(obs[-1, 0, 0]) % 3
            obs, reward, terminated, truncated, _ = env.step(action)
            memory.acted_on(action, reward, terminated)
            seen[memory.added] = obs
            memory.observe(obs, first=False)
            done = terminated or truncated
    return seen


def test_stacks_rebuilt_by_index_match_gymnasiums_across_episode_ends_and_the_ring():
    memory = ReplayMemory(capacity=23, frame_shape=(2, 2), stack=4)
    seen = play(memory, episodes=9, lengths=[2, 5, 1, 7])  # short episodes: stacks pad with their first frame
    held = [slot for slot in seen if slot >= memory.added - memory.capacity]
    assert len(held) == 23  # the ring has wrapped: the older slots are overwritten
    for slot in held:
        if slot - 3 >= memory.added - memory.capacity:  # a stack whose history the ring still holds
            np.testing.assert_array_equal(memory.stacks(np.array([slot]))[0], seen[slot], err_msg=f"slot {slot}")


def test_sampled_slots_have_an_action_and_everything_their_target_reads():
    memory = ReplayMemory(capacity=50, frame_shape=(2, 2), stack=4, seed=3)
    play(memory, episodes=30, lengths=[3, 4])
    index = memory.sample(4000, td_steps=3)
    assert memory.acted[index % memory.capacity].all()
    assert index.min() >= memory.added - memory.capacity + 3 and index.max() <= memory.added - 1 - 3
    # every held slot with an action turns up
    expect = {s for s in range(memory.added - 47, memory.added - 3) if memory.acted[s % memory.capacity]}
    assert set(index.tolist()) == expect


def test_nstep_targets_stop_at_a_termination_and_bootstrap_a_truncation_from_its_last_observation():
    memory = ReplayMemory(capacity=20, frame_shape=(2, 2), stack=4)
    # episode 0 terminates after 2 steps (rewards 1, 2); episode 1 is truncated after 3 (rewards 1, 2, 3);
    # slots: 0 1 [2 = last of ep 0] 3 4 5 [6 = last of ep 1]
    play(memory, episodes=2, lengths=[2, 3])
    g, disc, terminal, nxt = memory.nstep(np.array([0, 1, 3, 4, 5]), td_steps=3, gamma=0.5)
    assert g.tolist() == pytest.approx([1 + 0.5 * 2, 2, 1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3])
    assert terminal.tolist() == [True, True, False, False, False]
    assert nxt[2:].tolist() == [6, 6, 6]  # the truncated episode's real last observation
    assert disc[2:].tolist() == pytest.approx([0.125, 0.25, 0.5])
    g, disc, terminal, nxt = memory.nstep(np.array([0, 3]), td_steps=1, gamma=0.5)
    assert g.tolist() == [1, 1] and disc.tolist() == [0.5, 0.5]
    assert terminal.tolist() == [False, False] and nxt.tolist() == [1, 4]


def test_the_default_memory_fits_sixteen_workers_in_half_of_24_gib():
    memory = ReplayMemory(Config(algo="ddqn").replay_capacity, (96, 96), 4)
    assert memory.nbytes == pytest.approx(0.46e9, rel=0.01)  # the figure config.py's docstring gives
    assert 16 * memory.nbytes < 12 * 2**30


def test_epsilon_falls_linearly_over_its_frames_then_stays():
    cfg = Config(algo="ddqn", epsilon_start=1.0, epsilon_end=0.05, epsilon_frames=1_000_000)
    assert [epsilon(cfg, f) for f in (0, 500_000, 1_000_000, 3_000_000)] == pytest.approx([1.0, 0.525, 0.05, 0.05])


def test_the_experts_share_falls_linearly_to_zero():
    cfg = Config(algo="ddqn", expert_beta=0.8, expert_frames=1_000_000)
    assert [expert_beta(cfg, f) for f in (0, 250_000, 1_000_000, 2_000_000)] == pytest.approx([0.8, 0.6, 0.0, 0.0])
    with pytest.raises(ConfigError, match="--expert-frames sets how long --expert-beta lasts"):
        parse_args(["--algo", "ddqn", "--expert-frames", "5000"])


def test_the_target_follows_the_first_parameters_at_or_past_each_multiple_of_the_interval():
    assert target_due(None, 7, 2000)
    assert target_due(1999, 2000, 2000) and target_due(2000, 4000, 2000)
    assert not target_due(2000, 3999, 2000) and not target_due(2003, 2004, 2000)
    assert target_due(1500, 4500, 2000)  # a worker whose lag skipped version 2000 and 4000 refreshes once


def test_each_algorithm_refuses_the_others_options_in_one_line():
    with pytest.raises(ConfigError, match="--entropy-coef is an option of --algo a3c, not of --algo ddqn"):
        parse_args(["--algo", "ddqn", "--entropy-coef", "0.02"])
    with pytest.raises(ConfigError, match="--replay-capacity is an option of --algo ddqn, not of --algo a3c"):
        parse_args(["--replay-capacity", "1000"])
    with pytest.raises(ConfigError, match="--learning-starts must be at least --batch-size"):
        parse_args(["--algo", "ddqn", "--learning-starts", "10"])
    with pytest.raises(ConfigError, match="--replay-capacity must hold --learning-starts"):
        parse_args(["--algo", "ddqn", "--replay-capacity", "5000"])
    with pytest.raises(ConfigError, match="--epsilon-end is a probability"):
        parse_args(["--algo", "ddqn", "--epsilon-end", "1.5"])
    assert auto_settings(Config(algo="ddqn"), 3) == {"lr": pytest.approx(1e-4 / 2**0.5)}  # W - 1 = 2


def test_a_worker_sends_no_gradient_until_its_memory_fills_then_one_that_lowers_its_loss():
    from a3c.dqn_worker import QWorker

    cfg = Config(algo="ddqn", learning_starts=40, replay_capacity=200, batch_size=16, td_steps=2)
    worker = QWorker(cfg, rank=1)
    worker.params_msg.ints[comm.P_FRAMES] = 0
    worker.received(0)
    np.testing.assert_array_equal(worker.target_weights, worker.params_msg.payload)
    while True:
        steps, frames, _ = worker.collect()
        stats = worker.gradient(steps)
        assert frames == 4 * len(steps[0].actions)
        if len(worker.memory) < 40:
            assert not worker.has_gradient
        else:
            break
    assert worker.has_gradient and stats.epsilon == 1.0 and stats.replay_ratio > 0
    grad = worker.grad_msg.payload.copy()
    assert np.isfinite(grad).all() and np.abs(grad).max() > 0

    def batch_loss():
        worker.memory.rng = np.random.default_rng(0)  # the same minibatch
        return worker.gradient(None).td_loss

    before = batch_loss()
    worker.params_msg.payload[:] -= 1e-3 * grad / np.linalg.norm(grad)  # a small step down the gradient
    assert batch_loss() < before


def test_with_expert_beta_1_every_action_the_memory_holds_is_the_experts():
    from a3c.dqn_worker import QWorker
    from a3c.expert import DISCRETE, Expert
    from envs import ACTION_SETS

    cfg = Config(algo="ddqn", learning_starts=40, replay_capacity=200, train_every=1, expert_beta=1.0)
    worker = QWorker(cfg, rank=2)
    worker.params_msg.ints[comm.P_FRAMES] = 0
    worker.received(0)
    twin = Expert(DISCRETE)  # follows the same drive, so its dither state stays the same as the worker's expert
    for _ in range(60):
        if twin.env is None or twin.track is not worker.env.unwrapped.track:
            twin.reset(worker.env)
        expected = twin.discrete(ACTION_SETS[cfg.action_set])
        steps, _, _ = worker.collect()
        assert steps[0].actions.tolist() == [expected]
        assert worker.memory.actions[(worker.memory.added - 2) % worker.memory.capacity] == expected
    assert worker.gradient(steps).expert_share == 1.0
