"""The A3C loss and its gradient on a case small enough to do by hand."""

import math

import numpy as np
import pytest
import torch

from a3c.loss import a3c_loss


def test_loss_value_and_gradient_by_hand():
    logits = torch.tensor([[0.0, 0.0], [1.0, -1.0]], dtype=torch.float64, requires_grad=True)
    values = torch.tensor([0.5, -0.5], dtype=torch.float64, requires_grad=True)
    actions = torch.tensor([0, 1])
    returns = torch.tensor([1.5, 0.5], dtype=torch.float64)
    value_coef, entropy_coef = 0.5, 0.01
    loss, policy_loss, value_loss, entropy = a3c_loss(logits, values, actions, returns, value_coef, entropy_coef)
    loss.backward()

    # By hand: both advantages are R - V = 1. Row 0 is uniform, so log p(a=0) = -log 2 and its entropy is
    # log 2. Row 1 has p = (e, 1/e) / (e + 1/e), so p(a=1) = 1 / (1 + e^2), and its entropy is
    # log(e + 1/e) - tanh(1) (the logits' mean under p is tanh 1).
    log_p1 = -math.log1p(math.e**2)
    policy = (math.log(2) - log_p1) / 2  # -mean(A log p)
    ent = (math.log(2) + math.log(math.e + 1 / math.e) - math.tanh(1.0)) / 2
    assert float(policy_loss) == pytest.approx(policy, rel=1e-12)  # (0.693147 + 2.126928) / 2 = 1.410038
    assert float(value_loss) == pytest.approx(1.0, rel=1e-12)
    assert float(entropy) == pytest.approx(ent, rel=1e-12)  # (0.693147 + 0.365334) / 2 = 0.529241
    assert float(loss.detach()) == pytest.approx(policy + 0.5 * 1.0 - 0.01 * ent, rel=1e-12)

    p = torch.softmax(logits.detach(), -1)
    adv = returns - values.detach()
    ent = -(p * p.log()).sum(-1)

    # d/dV of value_coef * mean((R - V)^2) = -2 * value_coef * (R - V) / T; the policy term adds nothing,
    # because the advantage is held constant.
    assert torch.allclose(values.grad, -2 * value_coef * adv / 2)

    # d/dlogits of -A * log p_a / T = -A (onehot - p) / T;  of -c * H / T = c * p * (log p + H) / T
    onehot = torch.nn.functional.one_hot(actions, 2).double()
    expected = -adv[:, None] * (onehot - p) / 2 + entropy_coef * p * (p.log() + ent[:, None]) / 2
    assert torch.allclose(logits.grad, expected)


def test_loss_passes_gradcheck_in_the_logits():
    # Only in the logits: the advantage is detached on purpose, so finite differences in the values would
    # (rightly) disagree with autograd there.
    torch.manual_seed(0)
    actions = torch.tensor([2, 0, 1])
    returns = torch.randn(3, dtype=torch.float64)
    values = torch.randn(3, dtype=torch.float64)

    def f(logits):
        return a3c_loss(logits, values, actions, returns, 0.5, 0.01)[0]

    assert torch.autograd.gradcheck(f, (torch.randn(3, 3, dtype=torch.float64, requires_grad=True),))


def test_a_loss_scale_divides_the_advantage_and_the_value_error():
    """scale s: policy term -A log p / s, value term c (R - V)^2 / s^2, entropy term unchanged; the losses
    reported stay in the returns' units."""
    logits = torch.tensor([[0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    values = torch.tensor([1.0], dtype=torch.float64, requires_grad=True)
    returns = torch.tensor([5.0], dtype=torch.float64)  # advantage 4
    loss, policy_loss, value_loss, entropy = a3c_loss(logits, values, torch.tensor([0]), returns, 0.5, 0.01, 2.0)
    assert float(entropy) == pytest.approx(math.log(2))  # reported as it is, never scaled
    loss.backward()
    # log p = log 0.5; policy term -4 log(0.5) / 2; value term 0.5 * 16 / 4 = 2; entropy log 2
    assert float(policy_loss) == pytest.approx(-4 * math.log(0.5))  # reported unscaled, like the value loss
    assert float(value_loss) == pytest.approx(16.0)
    assert float(loss.detach()) == pytest.approx(-2 * math.log(0.5) + 2.0 - 0.01 * math.log(2))
    # d/dV of 0.5 (R - V)^2 / 4 = -0.5 * 2 * 4 / 4 = -1
    assert float(values.grad[0]) == pytest.approx(-1.0)


def test_a_huber_value_loss_by_hand():
    """Threshold 1 with scale 2: scaled errors 0.25 (inside: 0.25^2) and 3 (beyond: 2 * 3 - 1 = 5); the value
    term is their mean times value_coef, and its slope beyond the threshold is capped at 2 per scaled unit."""
    logits = torch.zeros(2, 2, dtype=torch.float64, requires_grad=True)
    values = torch.tensor([1.0, -2.0], dtype=torch.float64, requires_grad=True)
    returns = torch.tensor([1.5, 4.0], dtype=torch.float64)  # errors 0.5 and 6, scaled by 2: 0.25 and 3
    actions = torch.tensor([0, 1])
    loss, _, value_loss, _ = a3c_loss(logits, values, actions, returns, 0.5, 0.0, 2.0, huber=1.0)
    loss.backward()
    policy_term = -math.log(0.5) * (0.5 + 6.0) / 2 / 2  # mean of -A log p, over the scale
    assert float(loss.detach()) == pytest.approx(policy_term + 0.5 * (0.25**2 + 5.0) / 2)
    assert float(value_loss) == pytest.approx((0.25 + 36.0) / 2)  # reported as the plain squared error
    # d/dV: 0.5 / 2 * d(e^2)/de * de/dV = 0.25 * 2 * 0.25 * (-1 / 2) inside; 0.25 * 2 * (-1 / 2) beyond
    assert values.grad.tolist() == pytest.approx([-0.0625, -0.25])
    # without the threshold the second error pulls 3 times as hard (slope 2 * 3 against 2)
    values.grad = None
    a3c_loss(logits, values, actions, returns, 0.5, 0.0, 2.0)[0].backward()
    assert values.grad.tolist() == pytest.approx([-0.0625, -0.75])


def test_clipped_advantages_by_hand():
    """Clip 1 with scale 2: scaled advantages 0.25 (kept) and 3 (clipped to 1) weight the log-probabilities;
    the policy loss reported stays the unclipped one."""
    logits = torch.zeros(2, 2, dtype=torch.float64, requires_grad=True)
    values = torch.tensor([1.0, -2.0], dtype=torch.float64)
    returns = torch.tensor([1.5, 4.0], dtype=torch.float64)  # advantages 0.5 and 6
    actions = torch.tensor([0, 1])
    loss, policy_loss, _, _ = a3c_loss(logits, values, actions, returns, 0.0, 0.0, 2.0, advantage_clip=1.0)
    loss.backward()
    assert float(loss.detach()) == pytest.approx(-math.log(0.5) * (0.25 + 1.0) / 2)
    assert float(policy_loss) == pytest.approx(-math.log(0.5) * (0.5 + 6.0) / 2)
    # d(-A log softmax)/dlogits = -A (onehot - 0.5) / 2 rows: row 1 (action 1, clipped A = 1): [0.25, -0.25]
    assert logits.grad.flatten().tolist() == pytest.approx([-0.0625, 0.0625, 0.25, -0.25])


def test_the_running_advantage_scale_by_hand():
    from a3c.loss import AdvantageScale

    scale = AdvantageScale()
    # small advantages never scale the loss up: the first rollout's RMS is 0.5, under the floor of 1
    assert scale.update(np.array([0.5, -0.5])) == 1.0
    # a bias-corrected average of the mean squares: (0.99 * 0.01 * 0.25 + 0.01 * 16) / (0.99 * 0.01 + 0.01)
    expected = math.sqrt((0.99 * 0.01 * 0.25 + 0.01 * 16.0) / (0.99 * 0.01 + 0.01))
    assert scale.update(np.array([4.0, -4.0, 4.0, -4.0])) == pytest.approx(expected)  # about 2.87


def test_dormant_units_counts_units_silent_for_a_whole_window():
    """Two ReLU units reading x: unit 0 is x, unit 1 is -x - 1 (negative for every x >= 0). A unit counts as
    dormant once it has been positive on none of the last WINDOW rollouts' inputs."""
    from a3c.worker import DormantUnits

    layer = torch.nn.Linear(1, 2)
    with torch.no_grad():
        layer.weight[:] = torch.tensor([[1.0], [-1.0]])
        layer.bias[:] = torch.tensor([0.0, -1.0])
    net = torch.nn.Sequential(layer, torch.nn.ReLU())
    units, window = DormantUnits(net), DormantUnits.WINDOW

    def rollout(x):
        units.recording = True
        net(torch.tensor([[x], [0.0]]))
        units.recording = False
        return units.fraction()

    # unit 1 has never fired: dormant once WINDOW rollouts have gone by, not before
    assert [rollout(1.0) for _ in range(window)] == [0.0] * (window - 1) + [0.5]
    # unit 0 stops firing (x = 0): dormant after WINDOW silent rollouts, and back as soon as it fires again
    assert [rollout(0.0) for _ in range(window)] == [0.5] * (window - 1) + [1.0]
    assert rollout(2.0) == 0.5
    net(torch.tensor([[-5.0]]))  # unit 1 fires, but outside a rollout's gradient pass: not counted
    assert rollout(2.0) == 0.5


def test_entropy_weight_follows_the_gap_to_its_target():
    """log(weight) moves by RATE (0.05) per nat of gap at each rollout: starting at 0.01 with a target of 0.3,
    a rollout at entropy 0.1 gives 0.01 * e^(0.05 * 0.2) = 0.010101; 100 of them give 0.01 * e = 0.027183.
    Above the target it shrinks the same way, never below its start, and never above 1."""
    from a3c.loss import EntropyWeight

    w = EntropyWeight(0.01, 0.3)
    assert w.weight == pytest.approx(0.01)
    w.update(0.1)
    assert w.weight == pytest.approx(0.0101005, rel=1e-5)
    for _ in range(99):
        w.update(0.1)
    assert w.weight == pytest.approx(0.0271828, rel=1e-5)
    w.update(0.3 + 20.0)  # far above: one step of e^-1
    assert w.weight == pytest.approx(0.01, rel=1e-5)
    w.update(0.3 + 20.0)  # a floor: a policy above the target keeps --entropy-coef's weight
    assert w.weight == pytest.approx(0.01, rel=1e-5)
    for _ in range(10_000):
        w.update(0.0)
    assert w.weight == 1.0


def test_importance_weights_scale_each_steps_policy_term_and_nothing_else():
    """--gradient-at latest: a step's policy term is multiplied by its weight; the value and entropy terms are
    untouched. Two steps, both with advantage R - V = 1: weights (0.5, 1) give the policy loss
    -(0.5 log p_0 + log p_1) / 2, and the logits' gradient of row 0 is half of the unweighted one (no entropy)."""
    logits = torch.tensor([[0.0, 0.0], [1.0, -1.0]], dtype=torch.float64, requires_grad=True)
    values = torch.tensor([0.5, -0.5], dtype=torch.float64, requires_grad=True)
    actions, returns = torch.tensor([0, 1]), torch.tensor([1.5, 0.5], dtype=torch.float64)
    weights = torch.tensor([0.5, 1.0], dtype=torch.float64)
    _, policy_loss, value_loss, _ = a3c_loss(logits, values, actions, returns, 0.5, 0.0, weights=weights)
    log_p1 = -math.log1p(math.e**2)
    assert float(policy_loss) == pytest.approx((0.5 * math.log(2) - log_p1) / 2, rel=1e-12)
    assert float(value_loss) == pytest.approx(1.0, rel=1e-12)

    def row_grads(w):
        x = logits.detach().clone().requires_grad_(True)
        v = values.detach().clone().requires_grad_(True)
        a3c_loss(x, v, actions, returns, 0.5, 0.0, weights=w)[0].backward()
        return x.grad, v.grad

    (weighted, weighted_v), (plain, plain_v) = row_grads(weights), row_grads(None)
    assert torch.allclose(weighted[0], 0.5 * plain[0]) and torch.allclose(weighted[1], plain[1])
    assert torch.equal(weighted_v, plain_v)  # the critic learns as before


def test_the_importance_ratio_is_the_newer_policys_probability_over_the_acting_one_truncated_at_one():
    """Acted with p(a) = 0.5 (uniform over two actions); the newer logits (log 3, 0) give p = (0.75, 0.25):
    action 0's ratio 1.5 is truncated to 1, action 1's is 0.25 / 0.5 = 0.5."""
    from types import SimpleNamespace

    from a3c.worker import Rollout

    worker = SimpleNamespace(cfg=SimpleNamespace(policy="categorical"))
    logits = torch.tensor([[math.log(3.0), 0.0], [math.log(3.0), 0.0]])
    acted = np.log(np.array([0.5, 0.5], np.float32))
    ratio = Rollout.importance_weights(worker, logits, np.array([0, 1]), acted)
    assert ratio.tolist() == pytest.approx([1.0, 0.5], rel=1e-6)
    assert float(ratio.mean()) == pytest.approx(0.75, rel=1e-6)  # what policy/importance_ratio logs
    assert not ratio.requires_grad


def test_the_acting_log_probability_is_the_distributions_without_building_it():
    """Logits (log 3, 0) give p = (0.75, 0.25): log 0.75 and log 0.25, as Categorical's log_prob; a Beta
    policy's is its distribution's own."""
    from a3c.model import action_log_prob, policy_distribution

    logits = torch.tensor([[math.log(3.0), 0.0], [math.log(3.0), 0.0]])
    got = action_log_prob(logits, torch.tensor([0, 1]))
    assert got.tolist() == pytest.approx([math.log(0.75), math.log(0.25)], rel=1e-6)
    out, action = torch.randn(2, 6), torch.full((2, 3), 0.3)
    assert torch.equal(action_log_prob(out, action, "beta"), policy_distribution(out, "beta").log_prob(action))
