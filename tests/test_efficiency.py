"""Frames to a target, the collapse measure, and E(W), on curves small enough to check by hand."""

import json

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from a3c.tools import efficiency as efficiency_tool
from a3c.tools.efficiency import drop_after, efficiency, first_reached, main, run_row, score


def test_a_target_is_reached_only_by_a_full_window():
    returns = np.array([900.0, 0.0, 300.0, 600.0, 0.0])
    # windows of 2 end at episodes 1..4: means 450, 150, 450, 300; the lone 900 is not a window
    assert first_reached(returns, 2, 400) == 1
    assert first_reached(returns, 2, 451) is None
    rising = np.array([0.0, 0.0, 300.0, 600.0, 900.0])  # windows of 3 end at 2, 3, 4: means 100, 300, 600
    assert first_reached(rising, 3, 300) == 3
    assert first_reached(rising, 3, 301) == 4


def test_drop_is_measured_from_the_first_time_the_level_is_reached():
    # window 1, so the moving average is the return itself
    returns = np.array([0.0, 500.0, 100.0, 800.0, 700.0, 820.0, 600.0])
    assert drop_after(returns, 1, 700) == pytest.approx(220.0)  # best 820, then 600; the fall to 100 came before
    assert drop_after(returns, 1, 400) == pytest.approx(400.0)  # from 500 on: 500 -> 100 is the deepest
    assert drop_after(returns, 1, 900) is None


def test_efficiency_compares_mean_frames_with_two_workers():
    def row(w, seed, to300):
        return {"variant": "v", "workers": w, "seed": seed, "to": {"300": to300}}

    rows = [row(2, 1, 1.0e6), row(2, 2, 1.2e6), row(16, 1, 1.1e6), row(16, 2, 1.65e6), row(8, 1, None)]
    rows.append(row(4, 1, 0.55e6))
    rows.append(row(4, 2, None))  # stopped before it got there
    table = efficiency(rows, [300])["v"]["300"]
    # 2 workers: 1.1 M on average; 16 workers: 1.375 M; E(16) = 1.1 / 1.375 = 0.8. W=8 never got there.
    assert table[16] == (pytest.approx(0.8), 2, 2) and table[2] == (1.0, 2, 2) and 8 not in table
    assert table[4] == (pytest.approx(2.0), 1, 2)  # from the one seed that reached it, and says so


def test_the_score_is_the_final_evaluation_or_else_the_latest_one_with_its_frames(tmp_path):
    """eval.json is the run's final score; without it the evaluation at the most frames (eval-<X>M.json, X
    compared as a number, so 10.5 M comes after 6.00 M and 2.87 M) stands in, and says where it was taken."""

    def evaluation(name, mean, std):
        (tmp_path / name).write_text(json.dumps({"mean": mean, "std": std}))

    assert score(tmp_path) is None
    evaluation("eval-2.87M.json", 841.94, 99.31)
    evaluation("eval-10.5M.json", 880.44, 81.68)
    evaluation("eval-6.00M.json", 700.0, 1.0)
    evaluation("eval-notes.json", 1.0, 1.0)  # not an evaluation at a frame count
    assert score(tmp_path) == "880.4 ± 81.7 at 10.5 M"
    evaluation("eval.json", 861.84, 89.26)
    assert score(tmp_path) == "861.8 ± 89.3"


def test_a_baseline_puts_every_variant_against_its_2_worker_runs(tmp_path, capsys, monkeypatch):
    def row(variant, w, seed, to800):
        return {"variant": variant, "workers": w, "seed": seed, "to": {"800": to800}}

    rows = [row("old", 2, 1, 2.6e6), row("old", 2, 2, 2.8e6), row("old", 16, 1, None)]
    rows += [row("new", 2, 1, 3.5e6), row("new", 2, 2, None), row("new", 16, 1, 3.6e6), row("new", 16, 2, 3.2e6)]
    own = efficiency(rows, [800])["new"]["800"]
    assert own[16] == (pytest.approx(3.5 / 3.4), 2, 2)  # against its own one 2-worker seed that got there
    table = efficiency(rows, [800], baseline="old")
    # the old recipe's 2 workers: 2.7 M on average; the new one's 16: 3.4 M; E(16) = 2.7 / 3.4
    assert table["new"]["800"][16] == (pytest.approx(2.7 / 3.4), 2, 2)
    assert table["new"]["800"][2] == (1.0, 2, 2)  # the baseline's two seeds, not the variant's
    # a baseline with no 2-worker run is refused in one line
    run = tmp_path / "w2-new-seed1"
    writer = SummaryWriter(log_dir=str(run))
    writer.add_scalar("charts/episodic_return", 100.0, 1000)
    writer.close()
    assert main([str(tmp_path), "--targets", "50", "--window", "1", "--baseline", "default"]) == 2
    assert "--baseline default: no 2-worker run of that variant" in capsys.readouterr().err
    assert main([str(tmp_path), "--targets", "50", "--window", "1", "--baseline", "new"]) == 0
    png = tmp_path / "plot.png"
    assert main([str(tmp_path), "--targets", "50", "--out", str(png), "--plot-variants", "old"]) == 2
    assert "--plot-variants old: no such variant" in capsys.readouterr().err and not png.exists()
    assert main([str(tmp_path), "--targets", "50", "--out", str(png), "--plot-targets", "60"]) == 2
    assert "--plot-targets 60: not in --targets" in capsys.readouterr().err and not png.exists()
    assert main([str(tmp_path), "--targets", "50", "--window", "1", "--out", str(png), "--plot-variants", "new"]) == 0
    assert png.stat().st_size > 0
    # a variant may be shown under a legend text of its own; the name before "=" must still be a variant
    assert main([str(tmp_path), "--targets", "50", "--out", str(png), "--plot-variants", "old=the old one"]) == 2
    assert "--plot-variants old: no such variant" in capsys.readouterr().err
    legends = []
    real = efficiency_tool.plot
    monkeypatch.setattr(efficiency_tool, "plot", lambda *a: legends.append(real(*a)))
    writer = SummaryWriter(log_dir=str(tmp_path / "w2-plain-seed1"))
    writer.add_scalar("charts/episodic_return", 60.0, 1000)
    writer.close()
    shown = ["new=today's recipe", "plain"]
    assert main([str(tmp_path), "--targets", "50", "--window", "1", "--out", str(png), "--plot-variants", *shown]) == 0
    assert legends == [["today's recipe", "plain", "stopped before it"]]


def test_a_run_from_a_pretrained_network_is_charged_its_frames_and_seconds(tmp_path):
    """Episodes of 100, 400 and 700 at frames 1,000, 2,000 and 3,000, a minute apart; with windows of 1, 400
    comes at frame 2,000 and 1 minute from scratch, and at 2,000 + 50,000 frames and 1 + 5 minutes when
    config.json says the starting network took 50,000 frames and 300 s."""
    start = 1_800_000_000.0
    pretrained = {"frames": 50_000, "trained_seconds": 300.0, "pretrained": True}
    for name, init in (("w2-scratch-seed1", None), ("w2-init-seed1", pretrained)):
        run = tmp_path / name
        writer = SummaryWriter(log_dir=str(run))
        for i, (frame, value) in enumerate(((1000, 100.0), (2000, 400.0), (3000, 700.0))):
            writer.add_scalar("charts/episodic_return", value, frame, walltime=start + 60 * i)
        writer.close()
        if init:
            (run / "config.json").write_text(json.dumps({"config": {}, "init_from": init}))
        row = run_row(run, [400, 800], window=1, level=700)
        offset = init["frames"] if init else 0
        assert row["to"]["400"] == 2000 + offset and row["init_frames"] == offset
        assert row["frames"] == 3000 + offset
        assert row["minutes_to"]["400"] == pytest.approx(6.0 if init else 1.0)
        assert row["minutes_to"]["800"] is None
    table = efficiency_tool.format_rows([row], [400, 800], 700, minutes=True).splitlines()
    assert table[0].split()[6:12] == ["min", "to", "400", "min", "to", "800"]
    assert table[1].split()[4:6] == ["6.0", "-"]
