"""a3c.bench.worker --limits: each part of a worker's step timed alone, and the frames/s they would allow."""

import re

import pytest

from a3c.bench import worker


def test_the_networks_arithmetic_is_counted_from_its_layers():
    from a3c.config import Config
    from a3c.worker import Rollout

    model = Rollout(Config(sil_coef=0.0), rank=1).model
    forward, first = worker.network_flops(model, (4, 96, 96))
    # by hand, two FLOPs a multiply-add: conv 8x8/4 of 4 -> 16 channels gives 23x23 outputs of 4*64 products;
    # conv 4x4/2 of 16 -> 32 gives 10x10 of 16*16; then 3200 -> 256, and the heads 256 -> 4 and 256 -> 1
    conv1 = 2 * 16 * 23 * 23 * 4 * 64
    assert first == conv1
    assert forward == conv1 + 2 * 32 * 10 * 10 * 16 * 16 + 2 * 3200 * 256 + 2 * 256 * 4 + 2 * 256


def test_the_parts_of_a_step_bound_the_worker(capsys):
    parts = worker.parts(4, seconds=0.8, sil_coef=0.0)
    assert all(parts[name] > 0 for name in ("physics", "draw", "act", "learn"))
    # drawing a 1000x800 canvas and downscaling it costs more than one Box2D step of the car
    assert parts["draw"] > parts["physics"]
    step = 4 * parts["physics"] + parts["draw"] + parts["act"] + parts["learn"]
    assert parts["limit"] == pytest.approx(4 / step)
    # the floor spends nothing on the network but its arithmetic at the matrix-product rate, so it is higher
    assert parts["floor"] > parts["limit"] and parts["rate"] > 0
    assert worker.main(["--seconds", "0.8", "--action-repeat", "4", "--sil-coef", "0", "--limits"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert re.search(r"at most \d+ frames/s; the worker with one env ran at \d+% of it", lines[-2]), lines[-2]
    assert re.search(
        r"all three \d+; the worker with one env ran at \d+% of it; act and learn at \d+% of that rate", lines[-1]
    ), lines[-1]


def test_self_imitation_is_measured_once_its_memory_can_be_drawn_from():
    r = worker.measure(4, seconds=0.5, sil_coef=1.0)
    assert r["sil_coef"] == 1.0 and r["frames_per_s"] > 0
    with pytest.raises(SystemExit) as refused:
        worker.main(["--algo", "ddqn", "--sil-coef", "1"])
    assert refused.value.code == 2


def test_options_of_a3c_alone_are_refused_with_ddqn(capsys):
    with pytest.raises(SystemExit) as exit_info:
        worker.main(["--algo", "ddqn", "--recurrent", "lstm"])
    assert exit_info.value.code == 2 and "--recurrent are A3C's" in capsys.readouterr().err
