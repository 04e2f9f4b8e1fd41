"""What an overnight run meets: stop signals, kill -9, failing envs, NaN gradients, collapse, a full disk.

Every test drives real processes: `mpirun` (or `mpirun.sh`) with real signals. Budgets are a few thousand
frames. With --n-steps 25 and the default repeat of 4 every rollout is 100 frames and a 1000-frame episode is
exactly 10 rollouts, so a run stops exactly at a budget that is a multiple of 100 whatever the timing; that
is what lets a resumed run be compared frame for frame with an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from conftest import ROOT, mpi_env, mpirun_cmd
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from a3c import checkpoint

FAST = ["--n-steps", "25", "--log-interval", "0.5", "--seed", "5"]


def default_signals() -> None:
    """A shell without job control starts background commands with SIGINT and SIGQUIT ignored, and a shell
    cannot trap a signal ignored on entry: under `pytest &` mpirun.sh would never see the Ctrl-C these tests
    send. The jobs start with the defaults a terminal would give them."""
    for signum in (signal.SIGINT, signal.SIGQUIT):
        signal.signal(signum, signal.SIG_DFL)


class Job:
    """A training job in the background in run_dir, its output collected line by line."""

    def __init__(self, cmd: list[str], run_dir, env: dict | None = None, **popen):
        self.run_dir, self.started = Path(run_dir), time.time()
        self.lines: list[str] = []
        popen.setdefault("preexec_fn", default_signals)
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, env=env or mpi_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen
        )
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def frames(self) -> int:
        """Frames trained, from the run's status.json as this job last wrote it (0 before it has)."""
        try:
            status = json.loads((self.run_dir / "status.json").read_text())
        except (OSError, ValueError):
            return 0
        return status["frames"] if status["time"] >= self.started else 0

    def wait_for_frames(self, n: int, timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while self.frames() < n:
            assert self.proc.poll() is None, f"ended early:\n{self.output[-3000:]}"
            assert time.monotonic() < deadline, f"no progress to {n} frames:\n{self.output[-3000:]}"
            time.sleep(0.1)

    def wait(self, timeout: float = 300) -> int:
        rc = self.proc.wait(timeout=timeout)
        self.reader.join(timeout=10)
        return rc


def launcher_env() -> dict:
    """mpirun.sh uses the python environment running these tests, so it installs nothing."""
    bin_dir = os.path.dirname(sys.executable)
    return dict(mpi_env(), VIRTUAL_ENV=os.path.dirname(bin_dir), PATH=f"{bin_dir}:{os.environ['PATH']}")


def train(run_dir, *args, env=None) -> Job:
    return Job(mpirun_cmd(3, "-m", "a3c.train", "--run-dir", str(run_dir), *FAST, *args), run_dir, env=env)


def ranks_of(run_dir) -> list[int]:
    """PIDs of the python ranks training in run_dir (mpirun's own command line matches too, so it is dropped)."""
    out = subprocess.run(["pgrep", "-f", f"a3c.train .*{run_dir}"], capture_output=True, text=True, check=False)
    ranks = []
    for pid in sorted(int(p) for p in out.stdout.split()):
        try:
            argv0 = Path(f"/proc/{pid}/cmdline").read_text().split("\0")[0]
        except OSError:
            continue
        if os.path.basename(argv0).startswith("python"):
            ranks.append(pid)
    return ranks


def leftovers(run_dir) -> list[str]:
    out = subprocess.run(["pgrep", "-af", str(run_dir)], capture_output=True, text=True, check=False)
    return [line for line in out.stdout.splitlines() if "pgrep" not in line]


def summary(run_dir) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def scalars(run_dir, tag) -> list[tuple[int, float]]:
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)]


def test_resume_continues_where_the_signal_stopped_it(tmp_path):
    whole, split = tmp_path / "whole", tmp_path / "split"
    uninterrupted = train(whole, "--total-frames", "4000")
    assert uninterrupted.wait() == 0, uninterrupted.output[-3000:]

    first = train(split, "--total-frames", "4000")
    first.wait_for_frames(1000)
    # one more log point, so that the first part has logged a point below the frame it will stop at however
    # fast the machine (on a fast one its first point can already be past 1000)
    first.wait_for_frames(first.frames() + 1)
    os.kill(first.proc.pid, signal.SIGUSR1)  # what mpirun.sh sends on Ctrl-C; mpirun forwards it
    assert first.wait(timeout=30) == 128 + signal.SIGUSR1, first.output[-3000:]
    stopped = checkpoint.load(split / "checkpoints" / "last.pt")
    cfg, model, _ = checkpoint.load_model(split / "checkpoints" / "last.pt")
    step = stopped["frames"]
    assert 1000 <= step < 4000 and step % 100 == 0

    second = Job(mpirun_cmd(3, "-m", "a3c.train", "--resume", str(split), "--log-interval", "0.5"), split)
    assert second.wait() == 0, second.output[-3000:]
    resumed = summary(split)
    # frames carries on from the checkpoint, the first parameters sent are the saved ones ...
    assert resumed["start_frame"] == step and f"resuming {split} at frame {step:,}" in second.output
    assert resumed["start_params_sha256"] == checkpoint.model_digest(model)
    assert resumed["updates"] > stopped["updates"]
    # ... and the run ends where the uninterrupted one did, with the same config in force.
    assert resumed["frames"] == summary(whole)["frames"] == 4000
    saved = json.loads((split / "config.json").read_text())
    assert saved["config"]["total_frames"] == 4000 and saved["resumes"][0]["frames"] == step
    # The linear lr picks up at the checkpoint's frame, not at the start: at every logged frame f of both
    # parts it is lr * (1 - f / 4000), as in one uninterrupted run. lr is the default at 2 workers, with
    # self-imitation on: 1e-3 / sqrt(3).
    logged = scalars(split, "charts/learning_rate")
    assert any(f > step for f, _ in logged)
    lr = 1e-3 / 3**0.5
    assert cfg.lr == pytest.approx(lr) and all(
        value == pytest.approx(lr * (1 - f / 4000), rel=1e-6) for f, value in logged
    )

    # Tensorboard sees one curve: the points the first part logged past its checkpoint are purged.
    fps = scalars(split, "charts/fps")
    steps = [s for s, _ in fps]
    assert steps == sorted(set(steps)), steps
    assert any(s < step for s in steps) and any(s > step for s in steps)


def test_self_imitation_memories_survive_an_orderly_stop_and_are_used_once(tmp_path):
    """Each worker's first episode ends at its 1,000th frame. Stopped after that, the resumed workers imitate
    from their first gradient on, though no new episode of theirs ends until 1,000 frames each after the
    resume: the memories came back. The budget's end keeps none."""
    run_dir = tmp_path / "run"
    sil = ["--sil-coef", "1", "--sil-capacity", "1004"]
    first = train(run_dir, "--total-frames", "6000", *sil)
    first.wait_for_frames(2600)
    os.kill(first.proc.pid, signal.SIGUSR1)
    assert first.wait(timeout=60) == 128 + signal.SIGUSR1, first.output[-3000:]
    step = checkpoint.load(run_dir / "checkpoints" / "last.pt")["frames"]
    for rank in (1, 2):
        assert (
            f"rank {rank}: self-imitation memory kept for --resume in {run_dir}/checkpoints/sil-rank{rank}.npz"
            in first.output
        )
    assert step <= 4000  # the resumed part's own episodes end about 2,000 frames after it, within the budget ...

    # A point at every gradient: with 0.5 s points, a fast machine fits 1,800 frames into one or two of them.
    second = Job(mpirun_cmd(3, "-m", "a3c.train", "--resume", str(run_dir), "--log-interval", "0.001"), run_dir)
    assert second.wait() == 0, second.output[-3000:]
    for rank in (1, 2):
        assert f"rank {rank}: self-imitation memory restored from the stop at frame" in second.output
    # ... so only the restored memories can give the frames before then a self-imitation term. Without them,
    # every point before then would be exactly 0. With them, a point can still be 0: a batch in which the
    # critic values every drawn step above its return imitates nothing, so not every point is above 0.
    resumed = [v for f, v in scalars(run_dir, "losses/sil_loss") if step < f < step + 1800]
    assert sum(v > 0 for v in resumed) >= 2, resumed
    assert not list((run_dir / "checkpoints").glob("*sil-rank*"))


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_mpirun_sh_stops_in_order_on_ctrl_c_and_term(tmp_path, sig, code):
    run_dir = tmp_path / "run"
    job = Job(
        [str(ROOT / "mpirun.sh"), "--run-dir", str(run_dir), "--total-frames", "200000", *FAST],
        run_dir,
        env=launcher_env(),
    )
    job.wait_for_frames(1000)
    sent = time.monotonic()
    job.proc.send_signal(sig)
    assert job.wait(timeout=30) == code, job.output[-3000:]
    assert time.monotonic() - sent < 10
    state = checkpoint.load(run_dir / "checkpoints" / "last.pt")
    assert state["frames"] >= 1000 and "last.pt written at frame" in job.output
    assert leftovers(run_dir) == []


def test_plain_mpirun_term_still_leaves_a_fresh_checkpoint(tmp_path):
    """mpirun kills every rank within ~0.5 s of its own SIGTERM; rank 0 writes last.pt before that."""
    run_dir = tmp_path / "run"
    job = train(run_dir, "--total-frames", "200000")
    job.wait_for_frames(1500)
    sent = time.monotonic()
    job.proc.send_signal(signal.SIGTERM)
    assert job.wait(timeout=30) != 0
    assert time.monotonic() - sent < 10
    assert checkpoint.load(run_dir / "checkpoints" / "last.pt")["frames"] >= 1500
    assert leftovers(run_dir) == []


def test_kill_9_of_any_rank_at_any_moment_leaves_a_loadable_checkpoint(tmp_path):
    """Three kills of a random rank at a random moment, with checkpoints written every 0.2 s so that kills
    land mid-write too; after each the job is gone within 15 s and last.pt loads. Then the run resumes to the end."""
    run_dir, rng = tmp_path / "run", random.Random(11)
    job, step = train(run_dir, "--total-frames", "12000", "--checkpoint-interval", "0.2"), 0
    for _ in range(3):
        job.wait_for_frames(step + 300)
        time.sleep(rng.uniform(0, 0.5))
        ranks = ranks_of(run_dir)
        assert len(ranks) == 3, ranks
        os.kill(rng.choice(ranks), signal.SIGKILL)
        killed = time.monotonic()
        assert job.wait(timeout=30) != 0
        assert time.monotonic() - killed < 15
        assert leftovers(run_dir) == []
        step = checkpoint.load(run_dir / "checkpoints" / "last.pt")["frames"]
        job = Job(mpirun_cmd(3, "-m", "a3c.train", "--resume", str(run_dir), "--checkpoint-interval", "0.2"), run_dir)
    assert job.wait() == 0, job.output[-3000:]
    assert summary(run_dir)["frames"] == 12000
    assert not list((run_dir / "checkpoints").glob(".*.tmp*"))  # a killed writer's temp file is cleaned up


def test_max_restarts_rides_through_a_crash(tmp_path):
    run_dir = tmp_path / "run"
    cmd = [str(ROOT / "mpirun.sh"), "--max-restarts", "1", "--run-dir", str(run_dir), "--total-frames", "4000", *FAST]
    job = Job(cmd, run_dir, env=launcher_env())
    job.wait_for_frames(1000)
    os.kill(ranks_of(run_dir)[-1], signal.SIGKILL)
    assert job.wait() == 0, job.output[-3000:]
    assert "restart 1 of 1: --resume" in job.output
    assert summary(run_dir)["frames"] == 4000
    assert len(json.loads((run_dir / "config.json").read_text())["resumes"]) == 1


def test_nan_gradient_is_rejected_and_the_worker_carries_on(tmp_path):
    run_dir = tmp_path / "run"
    job = train(run_dir, "--total-frames", "3000", env=dict(mpi_env(), A3C_FAULT="nan_gradient:1:3"))
    assert job.wait() == 0, job.output[-3000:]
    result = summary(run_dir)
    assert result["rejected_gradients"] == 1 and result["frames"] == 3000
    assert scalars(run_dir, "health/rejected_gradients")[-1][1] == 1
    _, model, _ = checkpoint.load_model(run_dir / "checkpoints" / "last.pt")
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_env_exception_rebuilds_the_env_once_then_carries_on(tmp_path):
    run_dir = tmp_path / "run"
    job = train(run_dir, "--total-frames", "3000", env=dict(mpi_env(), A3C_FAULT="env_error:2:4"))
    assert job.wait() == 0, job.output[-3000:]
    assert "injected env failure" in job.output and "Traceback" in job.output  # the worker shows what broke
    assert summary(run_dir)["env_restarts"] == 1 and summary(run_dir)["frames"] == 3000


def test_env_that_keeps_failing_ends_the_job_cleanly_with_a_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    job = train(run_dir, "--total-frames", "200000", env=dict(mpi_env(), A3C_FAULT="env_error:1:0"))
    assert job.wait(timeout=120) == 3, job.output[-3000:]
    assert "env failed 3 times in a row" in job.output
    checkpoint.load(run_dir / "checkpoints" / "last.pt")
    assert summary(run_dir)["worker_failed"] and "last.pt written at frame" in job.output
    assert leftovers(run_dir) == []


def test_collapse_guard_rolls_back_to_best_and_gives_up_after_max_rollbacks(tmp_path):
    """A random policy's returns wander by a few points: with a 0.5 drop over a 2-episode window the guard
    fires, reloads best.pt, and after one return to the same best.pt leaves it be, so the run ends."""
    run_dir = tmp_path / "run"
    job = train(
        run_dir,
        *("--total-frames", "12000", "--return-window", "2", "--collapse-drop", "0.5", "--max-rollbacks", "1"),
    )
    assert job.wait() == 0, job.output[-3000:]
    rollbacks = summary(run_dir)["rollbacks"]
    assert rollbacks >= 1 and "reward collapse at frame" in job.output
    assert "reloaded best.pt (rollback 1 of at most 1" in job.output and "rollback 2 of" not in job.output
    assert scalars(run_dir, "health/rollbacks")[-1][1] == rollbacks


def test_rank0_writes_best_pt_and_rolls_back_on_the_guards_word(tmp_path):
    """Rank 0's bookkeeping alone (no workers), fed made-up episodes: the guard's verdicts become a best.pt
    on disk, and a rollback that reloads it, empties the window and moves the parameter version on."""
    from mpi4py import MPI

    from a3c.comm import GradientMessage
    from a3c.config import Config
    from a3c.master import Master
    from a3c.shutdown import StopRequest

    cfg = Config(run_dir=str(tmp_path), return_window=20, collapse_drop=50.0, lr=1e-3).validate()
    master = Master(cfg, MPI.COMM_SELF, tmp_path, StopRequest())
    msg = GradientMessage(master.params.size)

    def episodes(ret: float, count: int) -> None:
        for _ in range(count):
            msg.write_header(master.counters.updates, 25, 100, 0.0, 0.0, 1.0, 1.0, episodes=[(ret, 1000)])
            master.account(msg, lag=0)

    episodes(100.0, 10)
    best = checkpoint.load(tmp_path / "checkpoints" / "best.pt")
    assert best["best_return"] == 100.0 and best["episodes"] == 10
    master.params[:] = 0.0  # what the collapse did to the weights
    episodes(0.0, 10)  # the full window's mean is now 50: exactly the drop, not more
    assert master.guard.rollbacks == 0
    episodes(0.0, 1)
    assert master.guard.rollbacks == 1 and len(master.monitor.returns) == 0
    assert torch.equal(
        torch.from_numpy(master.params.copy()), torch.cat([v.reshape(-1) for v in best["model"].values()])
    )
    assert master.counters.rollback_version == master.counters.updates == 1
    episodes(400.0, 20)
    assert master.guard.best_return == 400.0
    master.monitor.close()


def fake_checkpoint(path) -> None:
    torch.save({"format": 1, **{key: 0 for key in checkpoint.REQUIRED}, "model": {"w": torch.zeros(1000)}}, path)


def truncated(path) -> None:
    fake_checkpoint(path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda path: None, "holds no checkpoints/last.pt"),
        (truncated, "truncated or corrupt"),
        (lambda path: torch.save({"weights": torch.zeros(3)}, path), "not an a3c checkpoint"),
        (lambda path: path.write_text("not a checkpoint at all"), "checkpoint"),
    ],
)
def test_resume_refuses_a_bad_checkpoint_in_one_line(mpirun, tmp_path, make, message):
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps({"config": {}}))
    make(run_dir / "checkpoints" / "last.pt")
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    result = mpirun(2, "-m", "a3c.train", "--resume", str(run_dir), timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("a3c.train: error:")]
    assert len(errors) == 1 and message in errors[0], result.stderr
    assert "Traceback" not in result.stderr + result.stdout
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before


def test_resume_refuses_another_network(tmp_path):
    run_dir = tmp_path / "run"
    assert train(run_dir, "--total-frames", "200", "--hidden-size", "64").wait() == 0
    for argv, message in [
        (["--resume", str(run_dir), "--hidden-size", "128"], "--hidden-size cannot change on --resume"),
        (["--resume", str(run_dir), "--action-set", "stock5"], "--action-set cannot change on --resume"),
        (["--resume", str(tmp_path / "nowhere")], "no such run folder"),
        (["--resume", str(run_dir), "--run-dir", str(tmp_path)], "name different folders"),
    ]:
        result = subprocess.run(
            [sys.executable, "-m", "a3c.rundir", *argv], cwd=ROOT, capture_output=True, text=True, check=False
        )
        assert result.returncode == 2 and message in result.stderr, (argv, result.stderr)
    # A last.pt from another network, copied into this run, is caught before training starts.
    other = tmp_path / "other"
    assert train(other, "--total-frames", "200").wait() == 0
    (run_dir / "checkpoints" / "last.pt").write_bytes((other / "checkpoints" / "last.pt").read_bytes())
    job = Job(mpirun_cmd(2, "-m", "a3c.train", "--resume", str(run_dir)), run_dir)
    assert job.wait() == 2 and "holds a network with --hidden-size 256" in job.output, job.output


def test_full_disk_keeps_the_previous_checkpoint(tmp_path):
    """RLIMIT_FSIZE makes every write past 1 MB fail as a full disk would; the 3 MB checkpoint cannot be written."""
    import resource

    run_dir = tmp_path / "run"
    assert train(run_dir, "--total-frames", "200").wait() == 0
    before = (run_dir / "checkpoints" / "last.pt").read_bytes()

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))

    cmd = mpirun_cmd(3, "-m", "a3c.train", "--resume", str(run_dir), "--total-frames", "600")
    job = Job(cmd, run_dir, preexec_fn=small_disk)
    assert job.wait() == 4, job.output[-3000:]
    assert "could not write last.pt" in job.output and "the previous one is intact" in job.output
    assert "Traceback" not in job.output
    assert (run_dir / "checkpoints" / "last.pt").read_bytes() == before
    assert not list((run_dir / "checkpoints").glob(".*tmp*"))
