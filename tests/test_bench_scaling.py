"""The scaling benchmark end to end on a tiny budget: alone runs, trainer runs, rank 0 alone, the table."""

import json
import subprocess
import sys

from conftest import ROOT, mpi_env


def test_scaling_benchmark_runs_and_reports(tmp_path):
    out = tmp_path / "scaling"
    cmd = [sys.executable, "-m", "a3c.bench.scaling", "--workers", "1", "2", "--seconds", "4", "--gradients", "200"]
    result = subprocess.run(
        [*cmd, "--out", str(out)], cwd=ROOT, env=mpi_env(), capture_output=True, text=True, timeout=600, check=False
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    data = json.loads((out / "results.json").read_text())
    one, two = data["rows"]
    assert (one["workers"], two["workers"]) == (1, 2)
    for row in data["rows"]:
        assert row["alone_fps"] > 50 and row["trainer_fps"] > 50 and 0 < row["efficiency"] < 3
        # the trainer ran for the frames the alone run did in the same time
        assert row["frames"] >= int(row["alone_fps"] * 4)
    assert one["lag_max"] == 0  # one worker: nobody else updates while it rolls out
    assert two["lag_mean"] > 0
    rank0 = data["rank0_alone"]
    assert rank0["gradients"] >= 200 and 0 < rank0["ms_per_gradient"] < 100
    assert f"saturates at about {data['saturation_workers']:,.0f} workers" in result.stdout
    assert "efficiency" in result.stdout
