"""a3c.bench.worker --limits: each part of a worker's step timed alone, and the frames/s they would allow."""

import re

import pytest

from a3c.bench import worker


def test_the_parts_of_a_step_bound_the_worker(capsys):
    parts = worker.parts(4, seconds=0.8)
    assert all(parts[name] > 0 for name in ("physics", "draw", "act", "learn"))
    # drawing a 1000x800 canvas and downscaling it costs more than one Box2D step of the car
    assert parts["draw"] > parts["physics"]
    step = 4 * parts["physics"] + parts["draw"] + parts["act"] + parts["learn"]
    assert parts["limit"] == pytest.approx(4 / step)
    assert worker.main(["--seconds", "0.8", "--action-repeat", "4", "--limits"]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert re.search(r"at most \d+ frames/s; the worker ran at \d+% of it", line), line


def test_self_imitation_is_measured_once_its_memory_can_be_drawn_from():
    r = worker.measure(4, seconds=0.5, sil_coef=1.0)
    assert r["sil_coef"] == 1.0 and r["frames_per_s"] > 0
    with pytest.raises(SystemExit) as refused:
        worker.main(["--algo", "ddqn", "--sil-coef", "1"])
    assert refused.value.code == 2
