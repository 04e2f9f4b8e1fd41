"""--kl-limit: the worker's prediction of rank 0's step, and the line search that bounds its KL."""

import math

import numpy as np
import pytest
import torch
from torch.distributions import Categorical, kl_divergence

from a3c.config import Config, ConfigError
from a3c.model import build_model, flatten_parameters, num_parameters
from a3c.optim import RMSpropTF
from a3c.trust import StepPredictor, mean_kl, rmsprop_step


def test_the_predicted_rmsprop_step_by_hand():
    # square average 1, alpha 0.99: after g it is 0.99 + 0.01 g^2 = (1.08, 0.99, 0.9901) for g = (3, 0, -0.1);
    # the step is -lr g / (sqrt(that) + eps) at lr 0.01, eps 1e-5: -0.03 / 1.0392404, 0, 0.001 / 0.9950377
    avg, grad = torch.ones(3, dtype=torch.float64), torch.tensor([3.0, 0.0, -0.1], dtype=torch.float64)
    avg_out, step = torch.empty(3, dtype=torch.float64), torch.empty(3, dtype=torch.float64)
    rmsprop_step(avg, grad, 0.01, 0.99, 1e-5, 0.0, avg_out, step)
    assert avg_out.tolist() == pytest.approx([1.08, 0.99, 0.9901], rel=1e-12)
    assert step.tolist() == pytest.approx([-0.03 / (math.sqrt(1.08) + 1e-5), 0.0, 0.001 / (math.sqrt(0.9901) + 1e-5)])
    assert avg.tolist() == [1.0, 1.0, 1.0]  # a prediction: the square average itself is untouched
    # --update-clip 2: 3 / 1.0392 = 2.89 lr is bounded to 2 lr; 0.1 / 0.995 lr is within it
    rmsprop_step(avg, grad, 0.01, 0.99, 1e-5, 2.0, avg_out, step)
    assert step.tolist() == pytest.approx([-0.02, 0.0, 0.001 / (math.sqrt(0.9901) + 1e-5)])


@pytest.mark.parametrize("clip", [0.0, 1.5])
def test_the_prediction_is_the_step_rank_0_takes(clip):
    """Two steps of rank 0's optimizer (its compiled pass) against the predictor's, with the predictor's square
    average folded as the worker folds it."""
    rng = np.random.default_rng(1)
    n = 1000
    weights = torch.from_numpy(rng.normal(size=n).astype(np.float32))
    flat = weights.clone()
    optimizer = RMSpropTF([flat], lr=3e-3, alpha=0.99, eps=1e-5, clip=clip)
    avg, avg_out, step = torch.ones(n), torch.empty(n), torch.empty(n)
    for _ in range(2):
        grad = torch.from_numpy((rng.normal(size=n) * rng.choice([0.01, 1.0, 30.0], size=n)).astype(np.float32))
        before = flat.clone()
        flat.grad = grad.clone()
        optimizer.step()
        predicted = rmsprop_step(avg, grad, 3e-3, 0.99, 1e-5, clip, avg_out, step)
        avg.copy_(avg_out)
        np.testing.assert_allclose((before + predicted).numpy(), flat.numpy(), rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(avg.numpy(), optimizer.state[flat]["square_avg"].numpy(), rtol=1e-6)


def test_the_kl_between_two_policies_by_hand():
    # old (1/2, 1/2), new logits (log 3, 0) = (3/4, 1/4): KL(old || new) = 1/2 log(2/3) + 1/2 log 2 = 1/2 log(4/3);
    # and a second state where nothing moved (KL 0): the mean is half of it
    old = torch.zeros(2, 2, dtype=torch.float64)
    new = torch.tensor([[math.log(3.0), 0.0], [0.0, 0.0]], dtype=torch.float64)
    assert mean_kl(old, new) == pytest.approx(0.25 * math.log(4 / 3), rel=1e-12)


def predictor(limit, **options):
    cfg = Config(hidden_size=16, kl_limit=limit, **options)
    torch.manual_seed(0)
    model = build_model(cfg, (4, 84, 84), 4)
    n = num_parameters(model)
    params, grads = np.empty(n, np.float32), np.zeros(n, np.float32)
    flatten_parameters(model, params, grads)
    obs = torch.randint(0, 255, (12, 4, 84, 84), dtype=torch.uint8)
    logits = model(obs)[0]
    # a gradient that changes the policy: ascend the log-probability of action 0 everywhere, norm 40
    (-torch.log_softmax(logits, -1)[:, 0].mean()).backward()
    grads *= 40.0 / np.linalg.norm(grads)
    return StepPredictor(cfg, (4, 84, 84), 4), model, cfg, torch.from_numpy(params), torch.from_numpy(grads), obs


def kl_of_rank_0s_step(model, cfg, params, grad, lr, obs, square_avg=None):
    """The KL that rank 0's optimizer really causes with `grad`, on a copy of the network."""
    flat = params.clone()
    optimizer = RMSpropTF([flat], lr=lr, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps, clip=cfg.update_clip)
    if square_avg is not None:
        optimizer.square_avg(flat).copy_(square_avg)
    flat.grad = grad.clone()
    optimizer.step()
    moved = build_model(cfg, (4, 84, 84), 4)
    weights = np.empty(len(flat), np.float32)
    flatten_parameters(moved, weights, np.zeros(len(flat), np.float32))
    weights[:] = flat.numpy()  # flatten_parameters filled the buffer with moved's own initial weights
    with torch.no_grad():
        return mean_kl(model(obs)[0], moved(obs)[0])


def test_the_line_search_keeps_rank_0s_real_step_within_the_limit():
    trust, model, cfg, params, grad, obs = predictor(1e-3)
    # a warmed-up square average, at the gradient's own mean square: each weight steps about lr
    warm = torch.full_like(grad, float((grad.double() ** 2).mean()))
    trust.square_avg.copy_(warm)
    original, lr = grad.clone(), 1e-2
    with torch.no_grad():
        logits = model(obs)[0]
    full = kl_of_rank_0s_step(model, cfg, params, original, lr, obs, warm)
    assert full > 0.1  # the unscaled step moves the policy a hundred times the limit
    first, scale = trust.bound(params, grad, lr, obs, logits)
    assert first == pytest.approx(full, rel=1e-4)  # what it predicted is what the full step does
    assert 0 < scale < 1
    np.testing.assert_allclose(grad.numpy(), (original * scale).numpy(), rtol=1e-6)  # scaled in place
    assert kl_of_rank_0s_step(model, cfg, params, grad, lr, obs, warm) <= 1e-3
    # the square average now holds the scaled gradient's square, as rank 0's will
    expected = 0.99 * warm.double() + 0.01 * grad.double() ** 2
    np.testing.assert_allclose(trust.square_avg.numpy(), expected.numpy(), rtol=1e-6)
    # the next prediction starts from that average: rank 0's second step with the same gradient agrees
    second, _ = trust.bound(params, grad.clone(), lr, obs, logits)
    assert second == pytest.approx(kl_of_rank_0s_step(model, cfg, params, grad, lr, obs, expected.float()), rel=1e-4)


def test_the_prediction_shortens_the_conv_torsos_step_as_rank_0_does():
    """--conv-lr-scale 0.1: the predicted step is the plain one with its conv torso's part (the leading 12,336
    weights) a tenth as long, which is what rank 0's --conv-lr-scale does to its optimizer's step."""
    plain = StepPredictor(Config(), (4, 84, 84), 4)
    scaled = StepPredictor(Config(conv_lr_scale=0.1), (4, 84, 84), 4)
    grad = torch.linspace(-3, 3, len(plain.square_avg))
    full, short = plain.predicted_step(grad, 1e-3).clone(), scaled.predicted_step(grad, 1e-3)
    conv = 16 * 4 * 8 * 8 + 16 + 32 * 16 * 4 * 4 + 32
    assert scaled.conv == conv
    torch.testing.assert_close(short[:conv], 0.1 * full[:conv])
    assert torch.equal(short[conv:], full[conv:])


def test_a_step_within_the_limit_is_sent_as_it_is():
    trust, model, _, params, grad, obs = predictor(10.0)
    original = grad.clone()
    with torch.no_grad():
        logits = model(obs)[0]
    first, scale = trust.bound(params, grad, 1e-3, obs, logits)
    assert 0 < first < 10.0 and scale == 1.0
    assert torch.equal(grad, original)


def test_a_non_finite_gradient_leaves_the_square_average_alone():
    trust, model, _, params, grad, obs = predictor(1e-3)
    grad[5] = float("nan")
    with torch.no_grad():
        logits = model(obs)[0]
    first, scale = trust.bound(params, grad, 1e-3, obs, logits)
    assert math.isnan(first) and scale == 1.0
    assert bool(torch.isfinite(trust.square_avg).all())


def test_a_worker_sends_the_scaled_gradient_and_reports_the_scale(monkeypatch):
    from a3c import comm
    from tests.test_returns import scripted_rollout

    plain = scripted_rollout(monkeypatch, length=100, ending="running")
    bounded = scripted_rollout(monkeypatch, length=100, ending="running", kl_limit=1e-9)
    assert np.array_equal(plain.params_msg.payload, bounded.params_msg.payload)  # same seed, same weights
    bounded.params_msg.header[comm.P_LR] = 1e-3  # as rank 0 tags its parameters
    bounded.received(version=0)
    assert bounded.lr == pytest.approx(1e-3)
    data = bounded.collect()[0]
    plain_stats, stats = plain.gradient(data), bounded.gradient(data)
    assert plain_stats.kl_predicted == 0.0 and plain_stats.kl_scale == 1.0
    assert stats.kl_predicted > 1e-9 and 0 < stats.kl_scale < 1
    np.testing.assert_allclose(bounded.grad_msg.payload, plain.grad_msg.payload * stats.kl_scale, rtol=1e-5, atol=1e-12)


def test_the_limit_needs_rmsprop():
    with pytest.raises(ConfigError, match="--kl-limit"):
        Config(kl_limit=0.01, optimizer="adam").validate()
    with pytest.raises(ConfigError, match="--kl-limit"):
        Config(kl_limit=-1.0).validate()


def test_the_lr_factor_follows_the_predicted_kl_by_hand():
    from a3c.trust import KLScale

    control = KLScale(target=0.01)
    # a KL 10x the target: log(0.01 / 0.1) = -2.302585, half of it times the rate 0.01 per gradient
    control.update(0.1)
    assert control.scale == pytest.approx(math.exp(-0.01 * 0.5 * math.log(10)), rel=1e-12)
    for _ in range(99):
        control.update(0.1)
    assert control.scale == pytest.approx(10**-0.5, rel=1e-9)  # 100 gradients: the step cut by sqrt(10)
    # below the target it climbs back, but never past the schedule's lr
    for _ in range(1000):
        control.update(1e-4)
    assert control.scale == 1.0
    control.update(float("nan"))
    control.update(0.0)  # a worker that predicted nothing (a non-finite gradient) changes nothing
    assert control.scale == 1.0
    for _ in range(100_000):
        control.update(100.0)
    assert control.scale == pytest.approx(KLScale.FLOOR)
    restored = KLScale(0.01)
    restored.restore(control.state())
    assert restored.scale == control.scale
    assert KLScale(0.01).scale == 1.0 and KLScale(0.0).scale == 1.0


def test_the_lr_factor_waits_for_the_best_moving_average_to_reach_the_start():
    from a3c.trust import KLScale

    control = KLScale(target=0.001, start=700.0)
    for best in (-float("inf"), 0.0, 699.9):
        control.update(1.0, best)
    assert control.scale == 1.0  # below the start: the schedule's lr, as without a target
    control.update(1.0, 700.0)  # a KL 1000x the target: log(1000) / 2 * 0.01 off the log factor
    assert control.scale == pytest.approx(math.exp(-0.005 * math.log(1000)), rel=1e-12)
    from_the_start = KLScale(0.001)  # no start: it acts before any episode has ended (best -inf)
    from_the_start.update(1.0, -float("inf"))
    assert from_the_start.scale == pytest.approx(math.exp(-0.005 * math.log(1000)), rel=1e-12)
    with pytest.raises(ConfigError, match="--kl-target-start"):
        Config(kl_target_start=700.0).validate()
    with pytest.raises(ConfigError, match="--kl-target-start"):
        Config(kl_target=0.001, kl_target_start=1000.0).validate()
    Config(kl_target=0.001, kl_target_start=700.0).validate()


def test_a_worker_with_only_a_target_predicts_and_sends_the_gradient_as_it_is(monkeypatch):
    from a3c import comm
    from tests.test_returns import scripted_rollout

    plain = scripted_rollout(monkeypatch, length=100, ending="running")
    target = scripted_rollout(monkeypatch, length=100, ending="running", kl_target=1e-9)
    target.params_msg.header[comm.P_LR] = 1e-3
    target.received(version=0)
    data = target.collect()[0]
    plain.gradient(data)
    stats = target.gradient(data)
    assert stats.kl_predicted > 0 and stats.kl_scale == 1.0
    assert np.array_equal(target.grad_msg.payload, plain.grad_msg.payload)


def test_the_kl_of_two_policies_a_rounding_apart_is_never_negative():
    # Summed in float32, KL(p || q) of two nearly equal policies can round below 0; a KL is at least 0.
    torch.manual_seed(0)
    logits = torch.randn(512, 5)
    nudged = logits + 1e-7 * torch.randn(512, 5)
    raw = [float(kl_divergence(Categorical(logits=a), Categorical(logits=b)).mean())
           for a, b in ((logits, nudged), (nudged, logits))]  # fmt: skip
    kls = [mean_kl(logits, nudged), mean_kl(nudged, logits), mean_kl(logits, logits)]
    assert min(raw) < 0  # the rounding this guards against happens here
    assert all(kl >= 0 for kl in kls) and kls[2] == 0.0, (raw, kls)
