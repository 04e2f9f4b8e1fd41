"""--policy beta: a Beta distribution over CarRacing's continuous steer, gas and brake, checked by hand."""

import math

import numpy as np
import pytest
import torch

from a3c.loss import a3c_loss
from a3c.model import ActorCritic, greedy_action, policy_distribution


def head(*concentrations: float) -> torch.Tensor:
    """The policy head's output that gives these concentrations: softplus(x) + 1 = c, so x = log(e^(c-1) - 1).
    Given as (alpha_1, alpha_2, alpha_3, beta_1, beta_2, beta_3)."""
    return torch.tensor([[math.log(math.expm1(c - 1)) for c in concentrations]], dtype=torch.float64)


def test_log_prob_is_the_sum_of_three_beta_densities():
    """Beta(2, 2), Beta(2, 3) and Beta(3, 2) at 0.5: 6 * 0.5 * 0.5 = 1.5, 12 * 0.5 * 0.25 = 1.5 and
    12 * 0.25 * 0.5 = 1.5 (1 / B(2, 3) = 12), so the action's log-probability is 3 log 1.5."""
    dist = policy_distribution(head(2, 2, 3, 2, 3, 2), "beta")
    assert float(dist.log_prob(torch.full((1, 3), 0.5, dtype=torch.float64))) == pytest.approx(3 * math.log(1.5))


def test_entropy_by_hand():
    """H(Beta(2, 2)) = log B(2, 2) - 2 psi(2) + 2 psi(4) = -log 6 - 2 (1 - g) + 2 (11/6 - g) = 5/3 - log 6
    (g: Euler's constant, which cancels); three such dimensions have three times that, -0.375."""
    dist = policy_distribution(head(2, 2, 2, 2, 2, 2), "beta")
    assert float(dist.entropy()) == pytest.approx(3 * (5 / 3 - math.log(6)))


def test_the_greedy_action_is_the_mean_and_both_concentrations_stay_above_one():
    out = head(2, 2, 3, 2, 3, 2)
    assert greedy_action(out, "beta")[0].tolist() == pytest.approx([0.5, 0.4, 0.6])
    # a head output of -20 still gives concentrations of 1 + softplus(-20), just above 1
    base = policy_distribution(torch.full((1, 6), -20.0, dtype=torch.float64), "beta").base_dist
    assert torch.all(base.concentration1 > 1.0) and torch.all(base.concentration0 > 1.0)


def test_samples_stay_in_the_unit_box_and_map_onto_carracings_actions():
    import envs

    torch.manual_seed(0)
    samples = policy_distribution(torch.randn(1000, 6) * 3, "beta").sample()
    assert samples.shape == (1000, 3) and samples.min() >= 0 and samples.max() <= 1
    env = envs.make_env(envs.FAST_ID, policy="beta")()
    try:
        wrapper = env
        while not isinstance(wrapper, envs.UnitBoxActions):
            wrapper = wrapper.env
        assert wrapper.action(np.array([0.0, 0.25, 1.0])).tolist() == [-1.0, 0.25, 1.0]
        assert wrapper.action(np.array([1.0, 0.0, 0.5])).tolist() == [1.0, 0.0, 0.5]
        assert wrapper.action(np.array([1.5, -0.5, 0.5])).tolist() == [1.0, 0.0, 0.5]  # clipped into the box
        assert envs.action_count(env.action_space) == 3
    finally:
        env.close()


def test_the_a3c_loss_with_a_beta_policy_moves_the_mean_towards_a_rewarded_action():
    """One action at 0.9 with advantage +1: the policy gradient step raises every dimension's mean."""
    model = ActorCritic((4, 48, 48), 3, hidden_size=8, policy="beta")
    obs = torch.randint(0, 256, (1, 4, 48, 48), dtype=torch.uint8)
    out, value = model(obs)
    before = greedy_action(out, "beta").detach()
    returns = value.detach() + 1.0
    loss, *_ = a3c_loss(out, value, torch.full((1, 3), 0.9), returns, 0.5, 0.0, policy="beta")
    loss.backward()
    with torch.no_grad():
        for p in model.actor.parameters():
            p -= 0.5 * p.grad
        after = greedy_action(model(obs)[0], "beta")
    assert torch.all(after > before)
