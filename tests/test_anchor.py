"""--anchor-coef: the KL pull towards a slow average of the parameters, by hand."""

import math

import numpy as np
import pytest
import torch

from a3c.config import Config
from a3c.loss import PolicyAnchor, anchor_kl
from a3c.model import num_parameters


def test_the_kl_from_the_anchor_and_its_gradient_by_hand():
    # anchor uniform q = (1/2, 1/2); policy logits (log 3, 0), so p = (3/4, 1/4).
    # KL(q || p) = 1/2 log((1/2)/(3/4)) + 1/2 log((1/2)/(1/4)) = 1/2 log(4/3) = 0.143841;
    # d/dlogits of sum q (log q - log p) = p - q = (1/4, -1/4), over a rollout of one step.
    logits = torch.tensor([[math.log(3.0), 0.0]], dtype=torch.float64, requires_grad=True)
    kl = anchor_kl(logits, torch.zeros(1, 2, dtype=torch.float64))
    assert float(kl.detach()) == pytest.approx(0.5 * math.log(4 / 3), rel=1e-12)
    kl.backward()
    assert logits.grad[0].tolist() == pytest.approx([0.25, -0.25], rel=1e-12)


def test_the_pull_is_strong_when_a_deterministic_anchor_is_left():
    """The KL's direction: from an anchor sure of action 0, a uniform policy costs about -log(1/2) = log 2
    nats, and the gradient on the logits is p - q = (1/2 - 1, 1/2): still full size, where the policy gradient
    of a policy that is sure of an action, proportional to 1 - p(a), vanishes."""
    anchor = torch.tensor([[30.0, 0.0]], dtype=torch.float64)  # q(0) = 1 - 9.4e-14
    logits = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    kl = anchor_kl(logits, anchor)
    assert float(kl.detach()) == pytest.approx(math.log(2), rel=1e-9)
    kl.backward()
    assert logits.grad[0].tolist() == pytest.approx([-0.5, 0.5], rel=1e-9)
    # and it is 0, with a zero gradient, where the policy is the anchor
    same = torch.tensor([[1.0, -2.0]], dtype=torch.float64, requires_grad=True)
    kl = anchor_kl(same, same.detach().clone())
    kl.backward()
    assert float(kl.detach()) == pytest.approx(0.0, abs=1e-15)
    assert same.grad.abs().max() < 1e-15


def test_the_beta_policy_has_a_kl_from_its_anchor_too():
    # two Beta dimensions; the KL of a distribution from itself is 0, and from another one it is positive
    out = torch.tensor([[0.3, -0.2, 1.0, 0.5]])
    assert float(anchor_kl(out, out.detach(), "beta")) == pytest.approx(0.0, abs=1e-6)
    assert float(anchor_kl(out, out.detach() + 0.5, "beta")) > 0.01


def make_anchor(horizon=100.0):
    cfg = Config(hidden_size=8)
    return PolicyAnchor(cfg, (4, 84, 84), 4, horizon)


def test_the_anchor_averages_the_parameters_received_over_its_horizon_in_updates():
    anchor = make_anchor(horizon=100.0)
    n = num_parameters(anchor.model)
    first, second = np.full(n, 1.0, np.float32), np.full(n, 2.0, np.float32)
    anchor.follow(first, version=10)  # the first parameters are taken as they are
    assert np.array_equal(anchor.weights, first)
    first[:] = 5.0  # the anchor holds its own copy, not a view of the receive buffer
    assert anchor.weights[0] == 1.0
    # 100 updates later, at a horizon of 100: a weight of 1 - e^-1 = 0.632121 on the new parameters
    anchor.follow(second, version=110)
    np.testing.assert_allclose(anchor.weights, 1.0 + (1 - math.exp(-1)), rtol=1e-6)
    # the same version again (no update in between) moves nothing
    anchor.follow(np.full(n, 9.0, np.float32), version=110)
    np.testing.assert_allclose(anchor.weights, 1.632121, rtol=1e-6)
    # the anchor's network reads the averaged weights
    assert float(next(anchor.model.parameters()).flatten()[0]) == pytest.approx(1.632121, rel=1e-6)


def test_the_anchor_network_follows_the_weights_it_is_given():
    anchor = make_anchor()
    obs = torch.randint(0, 255, (3, 4, 84, 84), dtype=torch.uint8)
    n = num_parameters(anchor.model)
    anchor.follow(np.zeros(n, np.float32), version=0)
    # all weights 0: every logit is 0, a uniform policy
    assert anchor.logits(obs).abs().max() == 0.0
    assert not any(p.requires_grad for p in anchor.model.parameters())


def test_a_worker_with_an_anchor_at_its_own_weights_sends_the_plain_gradient(monkeypatch):
    """Where the policy is the anchor, the KL and its gradient are 0: the gradient sent is the one without
    --anchor-coef. Once the anchor sits elsewhere, the KL is positive and the gradient changes."""
    from tests.test_returns import scripted_rollout

    plain = scripted_rollout(monkeypatch, length=100, ending="running")
    plain_actions = plain.collect()[0][0].actions  # the workers draw from torch's global stream, which a Rollout seeds
    anchored = scripted_rollout(monkeypatch, length=100, ending="running", anchor_coef=1.0)
    assert plain.anchor is None and anchored.anchor is not None
    assert np.array_equal(plain.params_msg.payload, anchored.params_msg.payload)  # same seed, same weights
    anchored.received(version=0)
    data = anchored.collect()[0]
    # building the anchor drew nothing from the worker's random stream: both sample the same actions
    assert np.array_equal(plain_actions, data[0].actions)
    plain_stats = plain.gradient(data)
    stats = anchored.gradient(data)
    assert plain_stats.anchor_kl == 0.0 and stats.anchor_kl == pytest.approx(0.0, abs=1e-7)  # the KL
    np.testing.assert_allclose(anchored.grad_msg.payload, plain.grad_msg.payload, rtol=1e-5, atol=1e-7)

    # the policy head starts near 0 (uniform), so move every weight, not just scale them
    noise = np.random.default_rng(0).normal(0.0, 0.1, anchored.params_msg.payload.shape).astype(np.float32)
    elsewhere = anchored.params_msg.payload + noise
    anchored.anchor.follow(elsewhere, version=10_000)  # 10,000 updates at a horizon of 100: all the way there
    np.testing.assert_allclose(anchored.anchor.weights, elsewhere, rtol=1e-6)
    stats = anchored.gradient(data)
    assert stats.anchor_kl > 0
    assert not np.allclose(anchored.grad_msg.payload, plain.grad_msg.payload, rtol=1e-5, atol=1e-7)


def test_the_anchor_weight_follows_the_advantages_scale(monkeypatch):
    """The KL's weight is coef x the advantages' running RMS (over --advantage-norm's divisor).

    The scripted rollout (gamma 0.5, one reward of 1 per agent step, V = 7 everywhere, bootstrap V = 7) has the
    returns 2.15625, 2.3125, 2.625, 3.25, 4.5, so advantages -4.84375, -4.6875, -4.375, -3.75, -2.5 and, after
    one rollout, an RMS of sqrt(84.8877 / 5) = 4.120381: with --anchor-coef 0.5 a weight of 2.060190. With
    --advantage-norm running the policy term is divided by that RMS too, and the weight is the coefficient."""
    from a3c.loss import anchor_weight
    from tests.test_returns import scripted_rollout

    assert anchor_weight(0.5, 4.0, 2.0) == 1.0
    for norm, expected in (("none", 0.5 * 4.120381), ("running", 0.5)):
        rollout = scripted_rollout(monkeypatch, length=100, ending="running", anchor_coef=0.5, advantage_norm=norm)
        rollout.received(version=0)
        stats = rollout.gradient(rollout.collect()[0])
        assert stats.advantage_rms == pytest.approx(4.120381, rel=1e-6)  # the rollout's own advantage RMS
        assert stats.anchor_weight == pytest.approx(expected, rel=1e-6)


def test_the_slack_lets_the_policy_move_freely_within_it():
    from a3c.loss import anchor_penalty

    inside = torch.tensor(0.05, requires_grad=True)
    penalty = anchor_penalty(inside, 0.1)
    penalty.backward()
    assert float(penalty.detach()) == 0.0 and float(inside.grad) == 0.0
    beyond = torch.tensor(0.3, requires_grad=True)
    penalty = anchor_penalty(beyond, 0.1)
    penalty.backward()
    assert float(penalty.detach()) == pytest.approx(0.2) and float(beyond.grad) == 1.0  # the excess, at full weight
    assert float(anchor_penalty(torch.tensor(0.3), 0.0)) == pytest.approx(0.3)  # no slack: the KL itself


def test_anchor_options_without_the_anchor_are_refused():
    from a3c.config import ConfigError

    for options in ({"anchor_slack": 0.05}, {"anchor_horizon": 50.0}):
        with pytest.raises(ConfigError, match="give --anchor-coef too"):
            Config(**options).validate()
    Config(anchor_coef=1.0, anchor_slack=0.05, anchor_horizon=50.0).validate()
