"""The Stable-Baselines3 side-by-side, end to end on a tiny budget: both methods train, are scored, tabled."""

import json
import subprocess
import sys

from conftest import ROOT, mpi_env


def test_side_by_side_trains_and_scores_both(tmp_path):
    out = tmp_path / "bench"
    cmd = [sys.executable, "-m", "a3c.bench.sb3", "--minutes", "0.5", "--episodes", "1", "--cores", "2"]
    result = subprocess.run(
        [*cmd, "--out", str(out)], cwd=ROOT, env=mpi_env(), capture_output=True, text=True, timeout=600, check=False
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    for name in ("A3C (this project)", "SB3 A2C"):
        row = results[name]
        assert row["frames"] > 1000 and 15 < row["seconds"] < 120 and len(row["returns"]) == 1
        assert -150 < row["score_mean"] < 1000 and name in result.stdout
    assert (out / "a3c" / "checkpoints" / "last.pt").exists() and (out / "sb3_a2c.zip").exists()
    again = subprocess.run([*cmd, "--out", str(out)], cwd=ROOT, capture_output=True, text=True, check=False)
    assert again.returncode == 2 and "is not empty" in again.stderr


def test_double_dqn_can_take_a3cs_place_in_the_side_by_side(tmp_path):
    """--methods ddqn: `./mpirun.sh --algo ddqn` under the same clock, scored greedy on Q; no SB3 is needed."""
    out = tmp_path / "bench"
    cmd = [sys.executable, "-m", "a3c.bench.sb3", "--minutes", "0.4", "--episodes", "1", "--cores", "2"]
    result = subprocess.run(
        [*cmd, "--methods", "ddqn", "--out", str(out)],
        cwd=ROOT, env=mpi_env(), capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert list(results) == ["cores", "minutes", "DDQN (this project)"]
    row = results["DDQN (this project)"]
    assert row["frames"] > 1000 and len(row["returns"]) == 1 and -150 < row["score_mean"] < 1000
    config = json.loads((out / "ddqn" / "config.json").read_text())["config"]
    assert config["algo"] == "ddqn" and (out / "ddqn" / "checkpoints" / "last.pt").exists()
