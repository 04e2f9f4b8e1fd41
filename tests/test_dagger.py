"""a3c.dagger and a3c.pretrain's options: the β schedule, the episode message, the critic's targets, the dataset
and the supervised step, by hand (no MPI)."""

import numpy as np
import pytest
import torch

from a3c.config import Config, ConfigError
from a3c.dagger import Dataset, EpisodeMessage, Pretrain, beta, max_steps, supervised_epoch, targets
from a3c.model import build_model
from a3c.pretrain import parse_args, split


def test_beta_halves_each_round_from_the_expert_alone():
    options = Pretrain(beta_decay=0.5)
    assert [beta(options, r) for r in range(4)] == [1.0, 0.5, 0.25, 0.125]
    assert beta(Pretrain(beta_decay=0.0), 0) == 1.0 and beta(Pretrain(beta_decay=0.0), 1) == 0.0


def test_episodes_are_split_over_the_workers():
    assert split(8, 3) == [3, 3, 2]
    assert split(2, 3) == [1, 1, 0]
    assert sum(split(17, 5)) == 17


def test_an_episode_is_at_most_a_thousand_frames_of_agent_steps():
    assert max_steps(4) == 250 and max_steps(3) == 334 and max_steps(1) == 1000


def test_targets_bootstrap_only_at_the_time_limit():
    # gamma 0.5, scaled rewards 1, 0, 2: after a completed lap 1 + 0.5 * (0 + 0.5 * 2) = 1.5, 0 + 0.5 * 2 = 1, 2;
    # at the time limit with V(final) = 4 the last step becomes 2 + 0.5 * 4 = 4, then 2, then 2
    rewards = np.array([1.0, 0.0, 2.0], dtype=np.float32)
    assert targets(rewards, truncated=False, last_value=4.0, gamma=0.5).tolist() == [1.5, 1.0, 2.0]
    assert targets(rewards, truncated=True, last_value=4.0, gamma=0.5).tolist() == [2.0, 2.0, 4.0]


def test_an_episode_message_carries_its_bytes_exactly():
    shape = (2, 3, 5)  # 30 bytes a step: not a whole number of float32 words
    msg = EpisodeMessage(shape, action_repeat=4, n_actions=3)
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (7, *shape), dtype=np.uint8)
    labels, values = rng.dirichlet(np.ones(3), 7).astype(np.float32), rng.normal(size=7).astype(np.float32)
    msg.write(obs, labels, values, truncated=True, expert_steps=3, frames=28, ret=-12.5)
    copy = EpisodeMessage(shape, action_repeat=4, n_actions=3)
    copy.buf[:] = msg.buf  # what the receive buffer holds after the transfer
    assert copy.steps() == 7 and copy.ints[copy.TRUNCATED] == 1 and copy.ints[copy.EXPERT] == 3
    assert copy.ints[copy.FRAMES] == 28 and copy.buf[copy.RETURN] == -12.5
    assert np.array_equal(copy.obs[:7], obs) and np.array_equal(copy.labels[:7], labels)
    assert np.array_equal(copy.targets[:7], values)
    with pytest.raises(ValueError, match="251 steps"):
        msg.write(np.zeros((251, *shape), np.uint8), np.zeros((251, 3)), np.zeros(251), False, 0, 1000, 0.0)


def test_the_dataset_keeps_the_newest_states_once_full():
    data = Dataset(capacity=5, obs_shape=(1,), n_actions=2)

    def add(first, last):  # states first..last-1, each with the label (i, -i) and the target i
        i = np.arange(first, last)
        data.add(i.astype(np.uint8)[:, None], np.stack([i, -i], axis=1), i.astype(np.float32))

    add(0, 3)
    assert data.size == 3
    add(3, 7)
    # 7 states into 5 slots: 0 and 1 were replaced by 5 and 6
    assert data.size == 5 and data.added == 7
    assert sorted(data.labels[:, 0].tolist()) == [2, 3, 4, 5, 6]
    assert all(data.obs[i, 0] == data.labels[i, 0] == -data.labels[i, 1] == data.targets[i] for i in range(5))
    add(10, 22)
    assert sorted(data.labels[:, 0].tolist()) == [17, 18, 19, 20, 21]  # more than it holds at once: the last five


def test_supervised_steps_learn_the_labels_and_the_targets():
    """Labels that a pixel decides, targets that another decides: a few epochs fit both, and without the
    critic the value head is left as it was."""
    cfg = Config(hidden_size=32)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    data = Dataset(64, (4, 84, 84), 4)
    obs = np.zeros((64, 4, 84, 84), dtype=np.uint8)
    labels = rng.integers(0, 4, 64)
    for i, label in enumerate(labels):
        obs[i, :, 20 * label : 20 * label + 20, :] = 255
    data.add(obs, np.eye(4)[labels], (2.0 * (labels == 1)).astype(np.float32))
    for critic in (True, False):
        model = build_model(cfg, (4, 84, 84), 4)
        head = model.critic.weight.detach().clone()
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        first = supervised_epoch(model, optimizer, data, 16, 0.5, critic, rng)
        for _ in range(30):
            last = supervised_epoch(model, optimizer, data, 16, 0.5, critic, rng)
        assert last[2] == 1.0 and last[0] < 0.1 * first[0]
        if critic:
            assert last[1] < 0.05
        else:
            assert torch.equal(model.critic.weight, head)


def test_soft_labels_are_learned_as_frequencies():
    """Cross-entropy against a distribution is smallest where the softmax equals it: a picture whose label is
    70% accelerate and 30% right ends with those probabilities, and the argmax counts as right when it is
    accelerate."""
    cfg = Config(hidden_size=32)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    data = Dataset(64, (4, 84, 84), 4)
    obs = np.zeros((64, 4, 84, 84), dtype=np.uint8)
    kind = np.arange(64) % 2
    obs[kind == 1, :, :20, :] = 255
    wanted = np.array([[0.7, 0.0, 0.0, 0.3], [0.0, 1.0, 0.0, 0.0]], dtype=np.float32)
    data.add(obs, wanted[kind], np.zeros(64, np.float32))
    model = build_model(cfg, (4, 84, 84), 4)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    for _ in range(40):
        loss, _, accuracy = supervised_epoch(model, optimizer, data, 16, 0.5, False, rng)
    with torch.no_grad():
        probs = torch.softmax(model(torch.from_numpy(obs[:2]))[0], dim=-1).numpy()
    assert np.allclose(probs, wanted, atol=0.03)
    # the floor of the loss is the labels' entropy: half the states carry -(0.7 ln 0.7 + 0.3 ln 0.3) = 0.611
    assert loss == pytest.approx(0.5 * 0.611, abs=0.02) and accuracy == 1.0


def test_bad_options_are_refused_in_one_line():
    cfg, options = parse_args(["--rounds", "2", "--hidden-size", "64"])
    assert options.rounds == 2 and cfg.hidden_size == 64
    assert options.labels == "soft" and parse_args(["--labels", "dithered"])[1].labels == "dithered"
    for argv, name in ((["--rounds", "0"], "--rounds"), (["--beta-decay", "1.5"], "--beta-decay")):
        with pytest.raises(ConfigError, match=name):
            parse_args(argv)
    for argv in (["--entropy-coef", "0.1"], ["--labels", "fuzzy"]):  # an A3C option, a choice not offered
        with pytest.raises(SystemExit):  # argparse's own one-line refusal
            parse_args(argv)
