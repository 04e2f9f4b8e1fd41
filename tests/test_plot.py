"""The collapse finder behind `a3c.tools.plot --dips` and the table behind comparing runs, on made-up curves."""

import numpy as np
import pytest

from a3c.tools.plot import dips


def test_dips_finds_each_fall_its_bottom_and_its_recovery():
    # 10-episode window: 100 for 50 episodes, a fall to 0 for 30, back to 100, then a fall that never recovers
    returns = np.array([100.0] * 50 + [0.0] * 30 + [100.0] * 40 + [-50.0] * 30)
    frames = np.arange(len(returns)) * 1000
    found = dips(frames, returns, window=10, depth=50)
    assert len(found) == 2
    (fell, bottom, back, deep), last = found
    assert fell == 55_000  # the 6th bad episode puts the mean of 10 at 40, 60 below the best
    assert bottom == 59_000 and deep == 100  # a window of only zeros
    assert back == 88_000  # the mean is back within 50 / 4 of 100 at nine good episodes out of ten
    assert last[2] is None and last[3] == 150
    assert dips(frames, np.full(len(returns), 7.0), window=10, depth=1) == []


def test_compare_table_reads_each_run_at_the_same_frames():
    """Runs are compared where they all are: the moving average as it stood at a frame count, and the mean
    of every return up to the frames the shortest run reached."""
    from a3c.tools.plot import compare_table

    frames = np.arange(1, 11) * 1000.0  # an episode every 1,000 frames
    curves = {
        "rising": (frames, np.arange(10) * 10.0),  # 0, 10, ..., 90
        "short": (frames[:6], np.full(6, 5.0)),  # stops at 6,000 frames
    }
    rising, short = compare_table(curves, window=4, at=[4500, 9000], above=20)
    assert rising["ma@4500"] == (0 + 10 + 20 + 30) / 4  # four episodes ended by 4,500 frames
    assert rising["ma@9000"] == (50 + 60 + 70 + 80) / 4
    assert short["ma@4500"] == 5.0 and short["ma@9000"] is None  # never got there
    assert rising["common_frames"] == short["common_frames"] == 6000
    assert rising["mean_to_common"] == (0 + 10 + 20 + 30 + 40 + 50) / 6
    assert rising["best_ma"] == rising["final_ma"] == (60 + 70 + 80 + 90) / 4
    assert rising["first_above"] == 5000 and short["first_above"] is None  # (10+20+30+40)/4 = 25 at 5,000


def test_trace_lists_each_log_point_with_the_episodes_since_the_previous_one(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    from a3c.tools.plot import trace

    writer = SummaryWriter(log_dir=str(tmp_path))
    for step, entropy in ((1000, 1.2), (2000, 0.5), (3000, 0.06)):
        writer.add_scalar("losses/entropy", entropy, step)
    for step, ret in ((1500, 800.0), (2500, 10.0), (2600, -93.0), (3500, -90.0)):
        writer.add_scalar("charts/episodic_return", ret, step)
    writer.close()
    lines = trace(tmp_path, 1500, 3000).splitlines()
    assert lines[0].split() == ["frames", "entropy", "returns"]  # only the tags the run logged
    # the point at 1,000 is before the span; 2,000 collects the episode at 1,500, 3,000 those at 2,500 and 2,600
    assert lines[1:] == ["      2,000    0.50  [800]", "      3,000    0.06  [10, -93]"]


def test_dips_prints_a_fall_that_never_came_back(tmp_path, capsys):
    from torch.utils.tensorboard import SummaryWriter

    from a3c.tools.plot import main

    writer = SummaryWriter(log_dir=str(tmp_path))
    for i, ret in enumerate([100.0] * 5 + [0.0] * 5):
        writer.add_scalar("charts/episodic_return", ret, 1000 * (i + 1))
    writer.close()
    assert main([str(tmp_path), "--dips", "50", "--window", "2"]) == 0
    # the mean of 2 is 50 at frame 6,000 (not past the depth), 0 from 7,000 on, and still there at the end
    assert capsys.readouterr().out.splitlines()[1].split() == ["7,000", "7,000", "-", "100.0"]


@pytest.mark.parametrize("tool", ["plot", "efficiency"])
def test_a_picture_name_matplotlib_cannot_write_is_refused_before_any_work(tool, tmp_path, capsys):
    from a3c.tools import efficiency, plot

    main = {"plot": plot.main, "efficiency": efficiency.main}[tool]
    with pytest.raises(SystemExit) as e:
        main([str(tmp_path / "no-such-run"), "--out", str(tmp_path / "table.txt")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--out" in err and "table.txt" in err and "Traceback" not in err
    assert not (tmp_path / "table.txt").exists()
