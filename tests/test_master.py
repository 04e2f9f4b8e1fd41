"""Rank 0's arithmetic without MPI traffic: the lr schedule, the sync-mode average, the 1/lag step, capacity.

The Master is built on a stand-in for a 3-rank world (2 workers) whose messages are written by hand into its
receive buffers; nothing is sent.
"""

import math
import time

import numpy as np
import pytest
import torch
from conftest import Counted
from mpi4py import MPI

from a3c import comm, fused
from a3c.bench.scaling import saturation_point
from a3c.config import Config
from a3c.master import Master
from a3c.model import build_model
from a3c.optim import learning_rate
from a3c.shutdown import StopRequest


class ThreeRanks:
    """Enough of an MPI communicator for Master.__init__: rank 0 of 3."""

    size, rank = 3, 0


def master(tmp_path, **options) -> Master:
    cfg = Config(run_dir=str(tmp_path), lr=1e-3, lr_schedule="constant", **options).validate()
    return Master(cfg, ThreeRanks(), tmp_path, StopRequest())


def gradient(m: Master, i: int, values, version=None) -> None:
    """Worker i's message: every element of its gradient one of `values`, in turn."""
    link = m.links[i]
    link.inbox.payload[:] = np.resize(np.asarray(values, np.float32), link.inbox.payload.size)
    link.inbox.ints[comm.G_VERSION] = m.counters.updates if version is None else version
    link.inbox.ints[comm.G_STATUS] = comm.STATUS_OK
    link.inbox.seal()  # as the worker does before it sends


class RecordingRanks(ThreeRanks):
    """ThreeRanks whose sends complete at once, each kept as (destination, the buffer as it was sent)."""

    def __init__(self):
        self.sent = []

    def Isend(self, buf, dest, tag):
        self.sent.append((dest, buf.copy()))
        return MPI.REQUEST_NULL

    def Irecv(self, buf, source, tag):
        return MPI.REQUEST_NULL


def test_the_linear_schedule_falls_to_zero_at_the_budget_and_stays_there():
    cfg = Config(lr=1e-3, total_frames=1000)
    assert [learning_rate(cfg, f) for f in (0, 250, 500, 1000, 1500)] == pytest.approx([1e-3, 7.5e-4, 5e-4, 0, 0])
    constant = Config(lr=1e-3, total_frames=1000, lr_schedule="constant")
    assert learning_rate(constant, 900) == 1e-3


def test_the_return_scale_shrinks_the_step_between_its_start_and_a_lap_and_stops_at_its_floor():
    """Starting at 500, halfway to 1000 (a best of 750) halves the lr, 900 leaves a fifth, and 980 would leave
    4% but the floor keeps 10%. It multiplies the linear schedule: at half the budget, 750 gives a quarter."""
    cfg = Config(lr=1e-3, total_frames=1000, lr_schedule="constant", lr_return_start=500)
    best = (-float("inf"), 200, 500, 750, 900, 980)
    assert [learning_rate(cfg, 0, b) for b in best] == pytest.approx([1e-3, 1e-3, 1e-3, 5e-4, 2e-4, 1e-4])
    assert learning_rate(Config(lr=1e-3, total_frames=1000, lr_return_start=500), 500, 750) == pytest.approx(2.5e-4)
    assert learning_rate(Config(lr=1e-3, lr_schedule="constant"), 0, 900) == 1e-3  # off by default


def test_the_logged_and_applied_lr_follow_the_best_moving_average(tmp_path):
    """rank 0 steps with the scaled lr once its guard has a best: at a best of 750 from 500, half of 1e-3."""
    m = master(tmp_path, lr_return_start=500)
    m.guard.best_return = 750.0
    gradient(m, 0, [1.0, -2.0])
    m.update(torch.from_numpy(m.links[0].inbox.payload))
    assert m.optimizer.param_groups[0]["lr"] == pytest.approx(5e-4)


def test_sync_mode_steps_once_on_the_mean_of_the_usable_gradients(tmp_path):
    """Gradients 1 and 3 average to 2. A non-finite one is left out of the mean, not counted as a zero."""
    m = master(tmp_path, mode="sync")
    gradient(m, 0, [1.0, -2.0])
    gradient(m, 1, [3.0, -4.0])
    m.apply_round([0, 1])
    assert m.counters.updates == 1 and m.mean_grad[:4].tolist() == [2.0, -3.0, 2.0, -3.0]
    gradient(m, 0, [np.nan, 1.0])
    gradient(m, 1, [5.0, 6.0])
    m.apply_round([0, 1])
    assert m.counters.updates == 2 and m.counters.rejected_gradients == 1
    assert m.mean_grad[:2].tolist() == [5.0, 6.0]
    m.monitor.close()


def test_a_gradient_its_sender_marked_non_finite_is_counted_and_never_applied(tmp_path):
    m = master(tmp_path)
    before = m.params.copy()
    gradient(m, 0, [np.nan, 1.0])
    m.apply(0, lag=0)
    assert np.array_equal(before, m.params) and (m.counters.updates, m.counters.rejected_gradients) == (0, 1)
    gradient(m, 0, [0.5, 1.0])
    m.apply(0, lag=0)
    assert m.counters.updates == 1 and np.isfinite(m.params).all()
    m.monitor.close()


def test_inverse_lag_scaling_takes_a_step_one_lag_th_the_size(tmp_path):
    """From RMSProp's TF-style start (square average 1), a gradient of 1 moves every weight by
    lr / (sqrt(0.99 + 0.01) + eps) = lr / (1 + 1e-5); at lag 4 with --lag-scaling inverse, a quarter of that."""
    m = master(tmp_path, lag_scaling="inverse")
    full = 1e-3 / (1 + 1e-5)
    for lag, expected in ((1, full), (4, full / 4)):
        before = m.params.copy()
        gradient(m, 0, [1.0])
        m.apply(0, lag)
        # each weight is stored in float32: its move is exact to within one unit in the last place of the
        # larger of its old and new values
        ulp = np.maximum(np.spacing(np.abs(before)), np.spacing(np.abs(m.params)))
        assert np.all(np.abs((before - m.params) - expected) <= ulp)
    assert m.counters.lag_scaled == 1 and m.counters.updates == 2
    m.monitor.close()


def test_gradients_from_before_a_rollback_are_dropped_and_counted(tmp_path):
    m = master(tmp_path)
    m.counters.updates = m.counters.rollback_version = 5
    before = m.params.copy()
    gradient(m, 0, [1.0], version=4)
    m.apply(0, lag=1)
    assert np.array_equal(before, m.params) and m.counters.stale_gradients_dropped == 1
    m.monitor.close()


@pytest.mark.parametrize("options", [{}, {"freeze": "conv"}, {"conv_lr_scale": 0.5}], ids=["plain", "freeze", "convlr"])
def test_each_worker_is_sent_the_current_weights_whether_the_step_wrote_them_or_the_reply_copied_them(
    tmp_path, options
):
    """The compiled step writes the new weights into the outbox of the worker it answers, and the reply then
    sends them without copying. Whatever the path, every message must carry exactly rank 0's weights: after
    steps answering worker 1, after steps answering worker 2 (whose outbox is several versions behind), and
    after a rollback, which replaces the weights outside any step. --conv-lr-scale changes the weights after
    the step, so there the step must not write them; --freeze leaves the torso out of the step, so the
    outbox's torso must come from the first full copy."""
    if "freeze" in options:  # --freeze needs weights to start from
        source = master(tmp_path / "source", seed=5)
        assert source.save("last.pt")
        source.monitor.close()
        options = {**options, "init_from": str(tmp_path / "source" / "checkpoints" / "last.pt")}
    world = RecordingRanks()
    cfg = Config(run_dir=str(tmp_path / "run"), lr=1e-3, lr_schedule="constant", **options).validate()
    m = Master(cfg, world, tmp_path / "run", StopRequest())
    fusing = fused.native() is not None and not options.get("conv_lr_scale")

    def reply_carries_the_weights(i):
        m.reply(i, comm.CMD_TRAIN)
        dest, buf = world.sent[-1]
        assert dest == i + 1 and np.array_equal(buf[comm.PARAMS_HEADER :], m.params)
        assert buf[: comm.PARAMS_HEADER].view(np.int32)[comm.P_VERSION] == m.counters.updates

    reply_carries_the_weights(0)
    reply_carries_the_weights(1)
    assert m.save("best.pt")
    best = m.params.copy()
    for i in (0, 0, 0, 1, 0):
        before = m.params.copy()
        gradient(m, i, [0.5, -1.0, 2.0])
        m.apply(i, m.lag(i))
        assert not np.array_equal(m.params, before)  # it stepped
        assert np.array_equal(m.links[i].outbox.payload, m.params) == fusing  # written by the step, or not yet
        assert (m.links[i].holds == m.counters.updates) == fusing  # so the reply need not copy them
        reply_carries_the_weights(i)
    m.roll_back(0.0)
    assert np.array_equal(m.params, best)
    reply_carries_the_weights(0)
    gradient(m, 1, [1.0])
    m.apply(1, m.lag(1))
    reply_carries_the_weights(1)
    m.monitor.close()


def test_a_frozen_torso_never_sent_is_copied_before_the_step_writes_only_the_rest(tmp_path):
    """With --freeze the step writes only the weights after the torso into the outbox. An outbox that has never
    been filled (its torso still the NaN it starts as) must get the whole copy from the reply instead."""
    source = master(tmp_path / "source", seed=5)
    assert source.save("last.pt")
    source.monitor.close()
    world = RecordingRanks()
    init = str(tmp_path / "source" / "checkpoints" / "last.pt")
    cfg = Config(run_dir=str(tmp_path / "run"), lr=1e-3, freeze="conv", init_from=init).validate()
    m = Master(cfg, world, tmp_path / "run", StopRequest())
    gradient(m, 0, [0.5, -1.0])
    m.apply(0, 0)  # before any reply to worker 1
    m.reply(0, comm.CMD_TRAIN)
    assert np.array_equal(world.sent[-1][1][comm.PARAMS_HEADER :], m.params)
    m.monitor.close()


def test_rank0_saturates_where_the_workers_send_what_it_can_apply():
    """2 ms per gradient is 500 gradients/s; workers that send 12.5 each fill that at 40."""
    assert saturation_point(2.0, 12.5) == (500.0, 40.0)
    assert math.isclose(saturation_point(1.05, 12.4)[1], 1000 / 1.05 / 12.4)


def test_the_checkpoint_holds_every_counter(tmp_path):
    """Each counter of a3c/counters.py is saved and restored, the two once forgotten included."""
    m = master(tmp_path)
    m.counters.stale_gradients_dropped, m.counters.checkpoint_failures = 3, 2
    state = m.state()
    restored = master(tmp_path / "again", mode="async")
    restored.restore(state)
    assert restored.counters.stale_gradients_dropped == 3 and restored.counters.checkpoint_failures == 2
    assert torch.equal(torch.from_numpy(restored.params), torch.from_numpy(m.params))
    m.monitor.close()
    restored.monitor.close()


def test_delay_compensation_corrects_a_stale_gradient_by_hand(tmp_path):
    """DC-ASGD with lambda 0.5: a gradient of 2 computed on weights that have since moved by +0.1 becomes
    2 + 0.5 * 2 * 2 * 0.1 = 2.2; one computed on the current weights (lag 0) stays 2."""
    m = master(tmp_path, delay_compensation=0.5)
    link = m.links[0]
    link.outbox.payload[:] = m.params - np.float32(0.1)  # what was sent to worker 0, before others' updates
    gradient(m, 0, [2.0])
    m.compensate(0)
    assert np.allclose(link.inbox.payload, 2.2, rtol=1e-5)
    assert m.counters.delay_compensated == 1
    gradient(m, 1, [2.0])
    before = m.params.copy()
    m.apply(1, lag=0)  # fresh: applied as it came
    assert m.counters.delay_compensated == 1 and np.all(m.links[1].inbox.payload == 2.0)
    assert not np.array_equal(before, m.params)
    m.monitor.close()


def test_a_phase_inside_another_is_charged_to_itself_alone():
    from a3c.counters import PhaseClock

    now = [0.0]
    clock = PhaseClock(clock=lambda: now[0])
    with clock("account"):
        now[0] += 2.0
        with clock("checkpoint best.pt"):
            now[0] += 5.0
        now[0] += 1.0
    with clock("step"):
        now[0] += 0.5
    now[0] += 9.0  # outside every phase: nobody's
    with clock("account"):
        now[0] += 0.25
    assert dict(clock.seconds) == {"account": 3.25, "checkpoint best.pt": 5.0, "step": 0.5}


def test_rank0s_cpu_per_gradient_is_broken_down_into_parts_that_add_up(tmp_path):
    m = master(tmp_path)
    for k in range(3):
        gradient(m, 0, [0.1, -0.2])
        m.links[0].inbox.write_header(m.counters.updates, 20, 80, 0.1, 0.2, 1.3, 5.0, episodes=[(10.0 * k, 1000)])
        m.apply(0, lag=0)
        m.account(m.links[0].inbox, lag=0)
    m.save("last.pt")
    parts = m.phase_breakdown(gradients=3)
    assert {"step", "account", "checkpoint last.pt", "wait"} <= set(parts)
    assert all(v >= 0 for v in parts.values())
    total = 1000 * (time.process_time() - m.cpu_start) / 3
    assert sum(parts.values()) == pytest.approx(total, rel=0.05)
    m.monitor.close()


def test_init_from_starts_from_the_weights_and_freeze_leaves_the_torso_alone(tmp_path):
    """A new run from another's weights: frames and optimizer start afresh. With --freeze conv, rank 0's
    optimizer holds only the layers after the torso, and a step moves those and leaves the torso's bits."""
    source = master(tmp_path / "source", seed=5)
    source.counters.frames = 12_345
    gradient(source, 0, [0.3, -0.1])
    source.update(torch.from_numpy(source.links[0].inbox.payload))
    assert source.save("last.pt")
    path = tmp_path / "source" / "checkpoints" / "last.pt"

    m = master(tmp_path / "new", seed=9, init_from=str(path), freeze="conv")
    assert np.array_equal(m.params, source.params) and m.counters.frames == 0
    torso = sum(p.numel() for p in m.model.torso.parameters())
    assert m.frozen == torso and m.trainable.numel() == m.params.size - torso
    assert m.optimizer.param_groups[0]["params"][0] is m.trainable  # nothing of the torso in the optimizer
    before = m.params.copy()
    gradient(m, 0, [1.0, -2.0])
    m.update(torch.from_numpy(m.links[0].inbox.payload))
    assert np.array_equal(m.params[:torso], before[:torso])
    assert not np.any(m.params[torso:] == before[torso:])  # every weight after the torso moved

    plain = master(tmp_path / "plain", seed=9, init_from=str(path))
    assert plain.frozen == 0 and plain.trainable.numel() == plain.params.size


def test_the_conv_lr_scale_shortens_only_the_conv_torsos_step(tmp_path):
    """--conv-lr-scale 0.25 from a fresh square average of 1, every gradient element 1: the average becomes
    0.99 + 0.01 = 1, so a full step is -lr / (1 + eps) = -1e-3 / 1.00001 for every weight. The conv torso's
    weights (the first conv's 4,112 and the second's 8,224) move by a quarter of that, all others by all of it,
    and the square average is the optimizer's own, for all weights alike."""
    m = master(tmp_path, conv_lr_scale=0.25)
    conv = sum(p.numel() for p in m.model.torso.parameters())
    assert conv == 16 * 4 * 8 * 8 + 16 + 32 * 16 * 4 * 4 + 32
    before = m.params.copy()
    gradient(m, 0, [1.0])
    m.update(torch.from_numpy(m.links[0].inbox.payload))
    moved = (m.params - before).astype(np.float64)
    np.testing.assert_allclose(moved[:conv], -0.25e-3 / 1.00001, rtol=1e-3)
    np.testing.assert_allclose(moved[conv:], -1e-3 / 1.00001, rtol=1e-3)
    np.testing.assert_allclose(m.optimizer.state[m.trainable]["square_avg"].numpy(), 1.0, rtol=1e-6)


def test_the_pixel_center_shifts_the_input_and_nothing_else():
    """--pixel-center 0.5: a network whose first bias takes up 0.5 times the sum of that unit's weights gives
    the same outputs on centred pixels as the plain one on raw pixels (no padding, so every position sums the
    same 256 weights)."""
    obs = torch.randint(0, 256, (3, 4, 84, 84), dtype=torch.uint8)
    plain = build_model(Config(), (4, 84, 84), 4)
    centred = build_model(Config(pixel_center=0.5), (4, 84, 84), 4)
    centred.load_state_dict(plain.state_dict())
    conv = centred.torso[0]
    with torch.no_grad():
        conv.bias += 0.5 * conv.weight.sum((1, 2, 3))
        for a, b in zip(plain(obs), centred(obs)):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
        # and without the bias's correction the centred network sees other inputs
        centred.load_state_dict(plain.state_dict())
        assert not torch.allclose(plain(obs)[1], centred(obs)[1], atol=1e-3)


@pytest.mark.parametrize("mode", ["async", "sync"])
def test_a_message_without_a_gradient_counts_its_frames_and_episodes_and_steps_nothing(tmp_path, mode):
    """A --algo ddqn worker whose memory is still filling: its payload was never written (NaN), its status
    says so, and rank 0 neither steps, nor rejects, nor moves the version."""
    m = master(tmp_path, algo="ddqn", mode=mode)
    before = m.params.copy()
    for i in (0, 1):
        m.links[i].inbox.write_header(0, 4, 16, *[0.0] * 4, episodes=[(-30.0, 960)], status=comm.STATUS_NO_GRADIENT)
        assert np.isnan(m.links[i].inbox.payload).all()
    if mode == "async":
        for i in (0, 1):
            m.apply(i, lag=0)
            m.account(m.links[i].inbox, lag=0)
    else:
        assert m.apply_round([0, 1]) == 0
        for i in (0, 1):
            m.account(m.links[i].inbox, lag=0)
    c = m.counters
    assert (c.updates, c.rejected_gradients, c.frames, c.episodes) == (0, 0, 32, 2)
    assert np.array_equal(m.params, before) and not m.monitor.updates  # no statistics to log either
    m.monitor.close()


def test_a_request_for_parameters_is_answered_with_the_current_ones_and_counts_nothing_else(tmp_path):
    """--gradient-at latest: worker 1 asks after its rollout, while worker 2's gradient moves the weights on.
    The answer carries the weights as they are then, and their version, so the gradient computed at them
    arrives with lag 0; the request steps nothing and adds no frames, gradients or lag to the statistics."""
    world = RecordingRanks()
    cfg = Config(run_dir=str(tmp_path), lr=1e-3, lr_schedule="constant", gradient_at="latest").validate()
    m = Master(cfg, world, tmp_path, StopRequest())
    receiving = [MPI.REQUEST_NULL] * 2

    def rollout_gradient(i, version):
        m.links[i].inbox.write_header(version, 20, 80, 0.0, 0.0, 0.0, 1.0)
        gradient(m, i, [0.5, -1.0], version)

    rollout_gradient(1, 0)
    m.on_async(1, Counted(len(m.links[1].inbox.buf)), receiving)  # worker 2's gradient: version 1
    asked = m.links[0].inbox
    asked.buf[: comm.GRAD_HEADER] = comm.GradientMessage(0).request()[0]
    before = m.params.copy()
    m.on_async(0, Counted(comm.GRAD_HEADER), receiving)
    dest, buf = world.sent[-1]
    assert dest == 1 and np.array_equal(buf[comm.PARAMS_HEADER :], m.params) and np.array_equal(m.params, before)
    assert buf[: comm.PARAMS_HEADER].view(np.int32)[comm.P_VERSION] == 1
    c = m.counters
    assert (c.updates, c.frames, c.parameter_requests, m.gradients) == (1, 80, 1, 1)
    rollout_gradient(0, 1)  # computed at what the answer carried
    m.on_async(0, Counted(len(m.links[0].inbox.buf)), receiving)
    assert (c.updates, c.frames, m.gradients, m.lag_max) == (2, 160, 2, 0)
    m.monitor.close()
