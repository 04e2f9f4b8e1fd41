"""The network's shape, and the flat views that make MPI messages free of packing."""

import numpy as np
import pytest
import torch

from a3c.config import Config
from a3c.model import ActorCritic, flatten_parameters, num_parameters, sample_action, units_fired
from a3c.optim import RMSpropTF, flat_state, make_optimizer, set_lr


def test_a3c_network_shape():
    model = ActorCritic((4, 96, 96), 4, "a3c", 256)
    # 96 -(8, stride 4)-> 23 -(4, stride 2)-> 10, so the dense layer sees 32 * 10 * 10 inputs.
    assert model.dense[0].in_features == 32 * 10 * 10
    logits, value = model(torch.zeros(3, 4, 96, 96, dtype=torch.uint8))
    assert logits.shape == (3, 4) and value.shape == (3,)
    assert ActorCritic((4, 96, 96), 5, "nature", 512)(torch.zeros(1, 4, 96, 96))[0].shape == (1, 5)


def test_initial_policy_is_near_uniform():
    torch.manual_seed(0)
    logits, _ = ActorCritic((4, 96, 96), 4)(torch.randint(0, 256, (8, 4, 96, 96), dtype=torch.uint8))
    probs = torch.softmax(logits, -1)
    assert torch.allclose(probs, torch.full_like(probs, 0.25), atol=0.02)


def test_sampled_actions_follow_the_softmax():
    # logits log(0.1), log(0.2), log(0.7) (plus a shift the softmax ignores): those are the probabilities.
    logits = torch.log(torch.tensor([[0.1, 0.2, 0.7]])) + 3.0
    torch.manual_seed(0)
    draws = torch.cat([sample_action(logits) for _ in range(20000)])
    assert draws.shape == (20000,)
    freq = torch.bincount(draws, minlength=3).double() / len(draws)
    # binomial std at n = 20000 is at most 0.0036; 0.012 is over 3 of them
    assert torch.allclose(freq, torch.tensor([0.1, 0.2, 0.7], dtype=torch.float64), atol=0.012)


def test_sampled_actions_are_the_draws_torchs_categorical_makes():
    # Same generator state, same actions: runs seeded before the faster draw replay the same rollouts.
    logits = torch.randn(64, 5, generator=torch.Generator().manual_seed(1)) * 2
    torch.manual_seed(7)
    ours = torch.stack([sample_action(logits) for _ in range(50)])
    torch.manual_seed(7)
    theirs = torch.stack([torch.distributions.Categorical(logits=logits).sample() for _ in range(50)])
    assert torch.equal(ours, theirs)


def test_act_is_the_greedy_action_or_a_sample():
    torch.manual_seed(0)
    model = ActorCritic((4, 96, 96), 4)
    obs = torch.randint(0, 256, (6, 4, 96, 96), dtype=torch.uint8)
    assert torch.equal(model.act(obs, greedy=True), model(obs)[0].argmax(-1))
    torch.manual_seed(3)
    sampled = model.act(obs)
    torch.manual_seed(3)
    assert torch.equal(sampled, torch.distributions.Categorical(logits=model(obs)[0]).sample())


def test_channels_last_input_gives_the_same_bits():
    # forward() lays the frames out channels-last for speed: the outputs and gradients must not change beyond
    # float rounding (on the 2-core machine they are the same bits)
    torch.manual_seed(0)
    model = ActorCritic((4, 96, 96), 4)
    obs = torch.randint(0, 256, (21, 4, 96, 96), dtype=torch.uint8)

    def outputs_and_gradient(layout):
        model.zero_grad()
        x = layout(obs.float() / 255.0)
        h = model.dense(model.torso(x))
        logits, value = model.actor(h), model.critic(h).squeeze(-1)
        (torch.log_softmax(logits, -1)[:, 0].sum() + (value**2).sum()).backward()
        return logits.detach(), value.detach(), torch.cat([p.grad.flatten() for p in model.parameters()])

    plain = outputs_and_gradient(lambda x: x)
    channels_last = outputs_and_gradient(lambda x: x.contiguous(memory_format=torch.channels_last))
    for a, b in zip(plain, channels_last):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(model(obs)[0], plain[0])


def test_flat_views_follow_backward_and_optimizer_step():
    torch.manual_seed(0)
    model = ActorCritic((4, 96, 96), 4)
    before = torch.nn.utils.parameters_to_vector(model.parameters()).detach().clone()
    n = num_parameters(model)
    params, grads = np.empty(n, np.float32), np.full(n, np.nan, np.float32)
    flatten_parameters(model, params, grads)
    assert np.array_equal(params, before.numpy())  # values kept, now living in the buffer
    assert not np.isnan(grads).any()

    out = model(torch.randint(0, 256, (2, 4, 96, 96), dtype=torch.uint8))
    (out[0].sum() + out[1].sum()).backward()
    expected = torch.nn.utils.parameters_to_vector([p.grad for p in model.parameters()])
    assert np.array_equal(grads, expected.numpy()) and np.abs(grads).sum() > 0

    optimizer = make_optimizer(Config(lr=1e-3), model.parameters())
    optimizer.step()
    after = torch.nn.utils.parameters_to_vector(model.parameters()).detach()
    assert np.array_equal(params, after.numpy()) and not torch.equal(after, before)


def test_flatten_rejects_wrong_size():
    model = ActorCritic((4, 96, 96), 4)
    with pytest.raises(ValueError, match="floats"):
        flatten_parameters(model, np.empty(3, np.float32), np.empty(3, np.float32))


@pytest.mark.parametrize("name", ["rmsprop", "adam"])
def test_one_flat_optimizer_tensor_steps_like_one_per_parameter(name):
    """Rank 0's optimizer sees the flat parameter buffer as one tensor. Both optimizers are elementwise, so
    that is the same update; and a per-tensor state from an older checkpoint converts to the flat one."""
    cfg = Config(optimizer=name, lr=1e-3)
    torch.manual_seed(0)
    per_tensor = ActorCritic((4, 48, 48), 4, hidden_size=32)
    flat_model = ActorCritic((4, 48, 48), 4, hidden_size=32)
    flat_model.load_state_dict(per_tensor.state_dict())
    n = num_parameters(flat_model)
    params, grads = np.empty(n, np.float32), np.zeros(n, np.float32)
    flatten_parameters(flat_model, params, grads)
    flat = torch.from_numpy(params)
    per_opt, flat_opt = make_optimizer(cfg, per_tensor.parameters()), make_optimizer(cfg, [flat])

    def step_both(optimizers, seed):
        g = torch.randn(n, generator=torch.Generator().manual_seed(seed))
        torch.nn.utils.vector_to_parameters(g, [p.grad for p in per_tensor.parameters()])
        flat.grad = g.clone()
        for opt in optimizers:
            opt.step()

    for per in per_tensor.parameters():
        per.grad = torch.zeros_like(per)
    for seed in range(3):
        step_both([per_opt, flat_opt], seed)
    vector = torch.nn.utils.parameters_to_vector(per_tensor.parameters()).detach()
    assert torch.allclose(flat, vector, rtol=0, atol=1e-7)

    converted = flat_state(per_opt.state_dict())
    assert len(converted["param_groups"][0]["params"]) == 1
    reloaded = make_optimizer(cfg, [flat])
    reloaded.load_state_dict(per_opt.state_dict())  # converts by itself
    step_both([per_opt, reloaded], 99)
    vector = torch.nn.utils.parameters_to_vector(per_tensor.parameters()).detach()
    assert torch.allclose(flat, vector, rtol=0, atol=1e-7)
    state = reloaded.state_dict()
    assert flat_state(state) is state  # a flat state passes through untouched


@pytest.mark.parametrize("compiled", [True, False])
def test_a_loaded_optimizer_state_keeps_the_options_given_now(compiled):
    """An --optim-eps given with --resume must be the eps that steps. Saved: eps 1e-5 and a square average of
    4. Loaded into eps 0.1, a gradient of 2 gives s = 0.99 * 4 + 0.01 * 4 = 4 and a step of
    lr * 2 / (sqrt(4) + 0.1) = 0.952381 lr, where the saved eps would give 0.999995 lr."""
    saved_param = torch.zeros(2)
    saved = RMSpropTF([saved_param], lr=1e-3, alpha=0.99, eps=1e-5)
    saved.square_avg(saved_param).fill_(4.0)
    param = torch.zeros(2)
    optimizer = RMSpropTF([param], lr=1.0, alpha=0.99, eps=0.1, compiled=compiled)
    optimizer.load_state_dict(saved.state_dict())
    assert optimizer.param_groups[0]["eps"] == 0.1 and optimizer.param_groups[0]["lr"] == 1.0
    param.grad = torch.tensor([2.0, -2.0])
    optimizer.step()
    assert param.tolist() == pytest.approx([-2 / 2.1, 2 / 2.1], rel=1e-6)


def torch_rmsprop_from_one(param: torch.Tensor, cfg: Config) -> torch.optim.RMSprop:
    """torch's own RMSprop with its square average started at 1 (it fills only an empty state)."""
    optimizer = torch.optim.RMSprop([param], lr=cfg.lr, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps)
    optimizer.state[param] = {"step": torch.tensor(0.0), "square_avg": torch.ones_like(param)}
    return optimizer


def test_rank0_rmsprop_without_the_compiled_step_is_torch_rmsprop_bit_for_bit():
    """Where a3c/fused.c cannot be built, rank 0 steps with torch's operations and one reused buffer for the
    square root; the result must be torch's RMSprop.step from the TF-style start, exactly."""
    cfg = Config(lr=1e-3)
    g = torch.Generator().manual_seed(1)
    mine = torch.randn(5000, generator=g)
    theirs = mine.clone()
    mine_opt = RMSpropTF([mine], lr=cfg.lr, alpha=cfg.rmsprop_alpha, eps=cfg.optim_eps, compiled=False)
    theirs_opt = torch_rmsprop_from_one(theirs, cfg)
    for lr in (1e-3, 5e-4, 1e-4):
        grad = torch.randn(5000, generator=g) * 10
        mine.grad, theirs.grad = grad, grad.clone()
        set_lr(mine_opt, lr)
        set_lr(theirs_opt, lr)
        theirs_opt.step()
        mine_opt.step()
        assert torch.equal(mine, theirs)
    assert torch.equal(mine_opt.state[mine]["square_avg"], theirs_opt.state[theirs]["square_avg"])
    assert float(mine_opt.state[mine]["step"]) == float(theirs_opt.state[theirs]["step"]) == 3
    assert not torch.equal(mine, torch.randn(5000, generator=torch.Generator().manual_seed(1)))  # it moved


def test_compiled_rmsprop_step_is_the_float32_formula_exactly_and_torch_to_one_ulp():
    """a3c/fused.c in one pass: s <- alpha s + (1 - alpha) g^2, then w <- w - lr g / (sqrt(s) + eps), each
    operation rounded to float32 in that order, with a correctly rounded square root. numpy's float32 does the
    same operations the same way, so the bits must agree; torch's vectorised sqrt may be one ulp off."""
    from a3c import fused

    if fused.native() is None:
        pytest.skip("no C compiler")
    cfg = Config(lr=1e-3)
    g = torch.Generator().manual_seed(2)
    n = 100_003  # not a multiple of any vector width, so the loop's tail runs too
    mine = torch.randn(n, generator=g)
    torch_ref = mine.clone()
    w = mine.numpy().copy()
    s = np.ones(n, np.float32)
    mine_opt, torch_opt = make_optimizer(cfg, [mine]), torch_rmsprop_from_one(torch_ref, cfg)
    alpha, one_minus, eps = np.float32(cfg.rmsprop_alpha), np.float32(1 - cfg.rmsprop_alpha), np.float32(cfg.optim_eps)
    for lr in (1e-3, 5e-4, 1e-4):
        grad = torch.randn(n, generator=g) * 10
        grad[::7] *= 1e-4  # small and large squares both
        mine.grad = grad
        set_lr(mine_opt, lr)
        mine_opt.step()
        gn = grad.numpy()
        s = s * alpha + one_minus * gn * gn
        w = w + np.float32(-lr) * gn / (np.sqrt(s) + eps)
        torch_ref.grad = grad.clone()
        set_lr(torch_opt, lr)
        torch_opt.step()
        assert np.array_equal(mine.numpy(), w)
        assert np.array_equal(mine_opt.state[mine]["square_avg"].numpy(), s)
        assert torch.allclose(mine, torch_ref, rtol=1e-6, atol=1e-9)
    assert float(mine_opt.state[mine]["step"]) == 3


@pytest.mark.parametrize("offset", [0, 1, 2, 3])
def test_the_compiled_step_into_an_outbox_is_the_step_and_then_a_copy_bit_for_bit(offset):
    """fused.rmsprop(out=...) writes each new weight to `out` as well, in the same pass: the weights, the square
    average and `out` must be exactly what the plain compiled step and a copy give, and what numpy's float32
    gives for the formula, wherever `out` starts (a vectorised loop may treat an unaligned start apart). A
    bounded step (clip > 0) is not offered it, and leaves `out` alone."""
    from a3c import fused

    if fused.native() is None:
        pytest.skip("no C compiler")
    g = torch.Generator().manual_seed(3)
    n = 10_007
    w, grad = torch.randn(n, generator=g), torch.randn(n, generator=g) * 3
    start = w.clone()
    w_plain, s_plain, s_into = w.clone(), torch.full((n,), 0.5), torch.full((n,), 0.5)
    out = torch.full((n + 4,), float("nan"))[offset : offset + n]
    assert fused.rmsprop(w_plain, s_plain, grad, 1e-3, 0.99, 1e-5) == 0
    assert fused.rmsprop(w, s_into, grad, 1e-3, 0.99, 1e-5, out=out) == 0
    assert torch.equal(w, w_plain) and torch.equal(out, w_plain) and torch.equal(s_into, s_plain)
    gn, f32 = grad.numpy(), np.float32
    s_np = f32(0.5) * f32(0.99) + f32(1 - 0.99) * gn * gn
    assert np.array_equal(out.numpy(), start.numpy() + f32(-1e-3) * gn / (np.sqrt(s_np) + f32(1e-5)))
    assert (w != start).float().mean() > 0.99  # the step moved (nearly) every weight
    untouched = torch.full((n,), float("nan"))
    assert fused.rmsprop(w, s_into, grad, 1e-3, 0.99, 1e-5, clip=0.1, out=untouched) is None
    assert torch.isnan(untouched).all() and torch.equal(w, w_plain)  # nothing was done
    with pytest.raises(ValueError, match="sizes differ"):
        fused.rmsprop(w, s_into, grad, 1e-3, 0.99, 1e-5, out=out[:-1])


def test_leaky_relu_passes_a_gradient_where_relu_passes_none():
    """A unit below 0 for every input: ReLU gives its weights no gradient (it cannot come back), LeakyReLU
    gives them 0.01 of the gradient a positive unit would get."""
    grads = {}
    for activation in ("relu", "leaky_relu"):
        torch.manual_seed(0)
        model = ActorCritic((4, 48, 48), 4, hidden_size=8, activation=activation)
        with torch.no_grad():
            model.dense[0].bias[0] = -1e6  # unit 0 of the dense layer: negative for any observation
        logits, value = model(torch.randint(0, 256, (5, 4, 48, 48), dtype=torch.uint8))
        (logits.sum() + value.sum()).backward()
        grads[activation] = model.dense[0].bias.grad[0].item()
        out_weight = model.actor.weight[:, 0].sum().item() + model.critic.weight[0, 0].item()
    assert grads["relu"] == 0.0
    # d(sum of outputs)/d(bias of unit 0) = 5 observations * slope 0.01 * (its weights into the heads)
    assert grads["leaky_relu"] == pytest.approx(5 * 0.01 * out_weight, rel=1e-4)


def test_configs_saved_before_the_activation_option_were_relu():
    saved = Config(lr=1e-3).to_dict()
    del saved["activation"], saved["norm"], saved["torso"]
    loaded = Config.from_dict(saved)
    assert (loaded.activation, loaded.norm, loaded.torso) == ("relu", "none", "shared")


def test_layer_norm_keeps_half_the_dense_units_firing_when_every_pre_activation_is_negative():
    """Dense weights 0 and biases -1000 + 0, 1, ..., 255: every pre-activation is negative for every
    observation, so no plain ReLU unit fires. LayerNorm (gain 1, shift 0 at the start) subtracts their mean
    -1000 + 127.5, which leaves units 128..255 positive: exactly 128 fire."""
    fired = {}
    for norm in ("none", "layer"):
        model = ActorCritic((4, 48, 48), 4, hidden_size=256, norm=norm)
        with torch.no_grad():
            model.dense[0].weight.zero_()
            model.dense[0].bias.copy_(torch.arange(256.0) - 1000.0)
        h = model.dense(model.torso(torch.randint(0, 256, (3, 4, 48, 48), dtype=torch.uint8).float() / 255))
        fired[norm] = (h > 0).sum(1).tolist()
    assert fired == {"none": [0, 0, 0], "layer": [128, 128, 128]}
    assert torch.equal(units_fired(h), torch.arange(256) >= 128)


@pytest.mark.parametrize("compiled", [True, False])
def test_update_clip_bounds_a_surprise_step_and_leaves_ordinary_ones(compiled):
    """From the TF-style start (square average 1, alpha 0.99): a gradient of 5 gives s = 0.99 + 0.01 * 25 =
    1.24 and a step of 5 / sqrt(1.24) = 4.49 lr, which a clip of 2 bounds to 2 lr; a gradient of 0.5 gives
    s = 0.9925 and 0.5 / sqrt(0.9925) = 0.5019 lr, which it leaves."""
    param = torch.zeros(3)
    optimizer = RMSpropTF([param], lr=0.01, alpha=0.99, eps=1e-5, clip=2.0, compiled=compiled)
    param.grad = torch.tensor([5.0, 0.5, -5.0])
    optimizer.step()
    assert optimizer.clipped == 2
    expected = [-0.02, -0.01 * 0.5 / (0.9925**0.5 + 1e-5), 0.02]
    assert param.tolist() == pytest.approx(expected, rel=1e-6)
    assert optimizer.state[param]["square_avg"].tolist() == pytest.approx([1.24, 0.9925, 1.24], rel=1e-6)


def test_a_separate_torso_keeps_the_value_error_out_of_the_policys_features():
    """With torso="separate", a loss on the value alone gives the policy's torso and dense layer no gradient,
    and a loss on the policy alone gives the value's none; shared, the value reaches the shared torso."""
    obs = torch.randint(0, 256, (3, 4, 48, 48), dtype=torch.uint8)
    for torso in ("shared", "separate"):
        torch.manual_seed(0)
        model = ActorCritic((4, 48, 48), 4, hidden_size=16, torso=torso)
        model(obs)[1].sum().backward()
        policy_side = [p.grad for p in [*model.torso.parameters(), *model.dense.parameters()]]
        reached = any(g is not None and g.abs().sum() > 0 for g in policy_side)
        assert reached is (torso == "shared")
        if torso == "separate":
            model.zero_grad()
            model(obs)[0].sum().backward()
            assert all(p.grad is None or not p.grad.any() for p in model.critic_features.parameters())
            assert num_parameters(model) == 2 * num_parameters(ActorCritic((4, 48, 48), 4, hidden_size=16)) - (
                16 * 4 + 4 + 16 + 1
            )  # two torsos and dense layers, one of each head


def test_critic_torso_scale_shrinks_only_the_value_errors_gradient_into_the_shared_features():
    """--critic-torso-scale 0.25: the outputs are the same bits; on the shared torso and dense layer the value
    loss's gradient is a quarter of the unscaled one (0.25 is a power of 2, so exactly), the policy loss's is
    unchanged, and the value head's own gradient is unchanged; at 0 the features learn from the policy alone."""
    from a3c.model import build_model

    obs = torch.randint(0, 256, (3, 4, 48, 48), dtype=torch.uint8)

    def grads(scale, head):
        torch.manual_seed(0)
        model = build_model(Config(hidden_size=16, critic_torso_scale=scale), (4, 48, 48), 4)
        out = model(obs)
        out[head].pow(2).sum().backward()
        shared = torch.cat([p.grad.flatten() for p in [*model.torso.parameters(), *model.dense.parameters()]])
        head_grad = torch.cat([p.grad.flatten() for p in model.critic.parameters()]) if head == 1 else None
        return out, shared, head_grad

    (logits1, value1), shared_value1, critic1 = grads(1.0, 1)
    (logits4, value4), shared_value4, critic4 = grads(0.25, 1)
    assert torch.equal(logits1, logits4) and torch.equal(value1, value4)
    assert shared_value1.abs().sum() > 0
    assert torch.equal(shared_value4, shared_value1 * 0.25)
    assert torch.equal(critic4, critic1)
    _, shared_policy1, _ = grads(1.0, 0)
    _, shared_policy4, _ = grads(0.25, 0)
    assert torch.equal(shared_policy4, shared_policy1)
    _, shared_value0, _ = grads(0.0, 1)
    assert not shared_value0.any()
