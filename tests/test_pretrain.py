"""a3c.pretrain for real: the launcher's refusals, and an mpirun pretraining whose checkpoint a3c.evaluate scores
and A3C starts from."""

import json
import subprocess

from tests.conftest import ROOT


def test_the_launcher_runs_pretraining_and_refuses_its_bad_input_in_one_line(tmp_path):
    def launch(*args):
        return subprocess.run(["bash", "mpirun.sh", "--pretrain", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=120, check=False)  # fmt: skip

    result = launch("--rounds", "0")
    assert result.returncode == 2 and result.stderr.strip() == "a3c.pretrain: error: --rounds must be at least 1, got 0"
    result = launch("--max-restarts", "1")
    assert result.returncode == 2 and "--pretrain does not resume" in result.stderr
    (tmp_path / "config.json").write_text("{}")
    result = launch("--run-dir", str(tmp_path))
    assert result.returncode == 2 and "pretraining does not resume" in result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    result = launch("--help")
    assert result.returncode == 0 and "DAgger rounds" in result.stdout


def test_pretraining_under_mpirun_writes_a_checkpoint_that_evaluate_and_a3c_take(mpirun, tmp_path):
    run_dir = tmp_path / "pre"
    args = f"--run-dir {run_dir} --rounds 2 --episodes-per-round 3 --epochs 1 --seed 5".split()
    result = mpirun(3, "-m", "a3c.pretrain", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    first, second = summary["rounds"]
    assert first["beta"] == 1.0 and first["expert_share"] == 1.0 and first["episodes"] == 3
    assert second["beta"] == 0.5 and 0.2 < second["expert_share"] < 0.8
    assert second["states"] == second["states_added"] > first["states"] > 0
    assert first["mean_return"] > 500  # the discretised expert drove round 0
    out = tmp_path / "eval.json"
    evaluated = mpirun(2, "-m", "a3c.evaluate", str(run_dir / "checkpoints" / "last.pt"), "--episodes", "1",
                       "--fast", "--json", str(out), timeout=600)  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stdout[-3000:] + evaluated.stderr[-3000:]
    assert json.loads(out.read_text())["episodes"] == 1
    rl = tmp_path / "rl"
    started = mpirun(2, "-m", "a3c.train", "--init-from", str(run_dir / "checkpoints" / "last.pt"), "--run-dir",
                     str(rl), "--total-frames", "400", timeout=600)  # fmt: skip
    assert started.returncode == 0, started.stdout[-3000:] + started.stderr[-3000:]
    # what the starting network cost is on record, for a3c.tools.efficiency to charge
    init = json.loads((rl / "config.json").read_text())["init_from"]
    assert init["pretrained"] and init["frames"] == summary["frames"] > 0
    assert 0 < init["trained_seconds"] <= summary["wall_seconds"]
    # a refusal before any rank drives: an existing run folder
    again = mpirun(2, "-m", "a3c.pretrain", *args, timeout=600)
    assert again.returncode == 2 and "already holds a run" in again.stderr
