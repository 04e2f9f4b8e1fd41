"""Several hosts, simulated on one: the trainer and a resume with every message between ranks over TCP.

Open MPI picks shared memory between ranks on one host, so a cluster's path (TCP between hosts) is never
exercised by the other tests. `mpirun.sh --transport tcp` forbids shared memory. That TCP really carried the
messages is shown twice, independently: Open MPI's own log names the TCP layer for every pair of ranks, and
the kernel's counters show the gradients' and parameters' bytes on the ranks' loopback TCP sockets, where a
run with the default transport puts next to nothing.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time

import pytest
from conftest import ROOT
from test_reliability import FAST, Job, launcher_env, ranks_of, summary

from a3c import checkpoint, comm

pytestmark = pytest.mark.skipif(shutil.which("ss") is None, reason="needs iproute2's ss to read socket counters")

# Open MPI's point-to-point layer says which transport it uses for each peer at this verbosity.
VERBOSE = {"OMPI_MCA_btl_base_verbose": "30"}


def socket_bytes(pids: set[int]) -> dict[tuple[str, str], int]:
    """Bytes received so far on each established TCP socket that one of `pids` holds: {(local, peer): bytes}."""
    out = subprocess.run(["ss", "-tinpH", "state", "established"], capture_output=True, text=True, check=True).stdout
    found, owner = {}, None
    for line in out.splitlines():
        if not line.startswith(("\t", " ")):
            fields = line.split()
            pid = re.search(r"pid=(\d+)", line)
            owner = (fields[-3], fields[-2]) if pid and int(pid.group(1)) in pids else None
        elif owner is not None:
            received = re.search(r"bytes_received:(\d+)", line)
            found[owner] = int(received.group(1)) if received else 0
    return found


def train_watching_sockets(run_dir, *args) -> tuple[Job, int]:
    """Run mpirun.sh to its end, sampling the ranks' TCP sockets; (the job, bytes the ranks received over TCP)."""
    job = Job(
        [str(ROOT / "mpirun.sh"), "-n", "3", "--run-dir", str(run_dir), *FAST, *args],
        run_dir,
        env=launcher_env() | VERBOSE,
    )
    seen: dict[tuple[str, str], int] = {}
    while job.proc.poll() is None:
        ranks = set(ranks_of(run_dir))
        if ranks:
            for key, received in socket_bytes(ranks).items():
                seen[key] = max(seen.get(key, 0), received)
        time.sleep(0.05)
    job.wait()
    return job, sum(seen.values())


def message_bytes(gradients: int, n_params: int) -> int:
    """What the gradients of a run put on the wire: each one goes to rank 0 and its reply comes back."""
    return gradients * 4 * (comm.GRAD_HEADER + comm.PARAMS_HEADER + 2 * n_params)


def test_a_run_and_its_resume_travel_over_tcp_only(tmp_path):
    run_dir = tmp_path / "tcp"
    first, received = train_watching_sockets(run_dir, "--transport", "tcp", "--total-frames", "2000")
    assert first.proc.returncode == 0, first.output[-3000:]
    n_params = sum(t.numel() for t in checkpoint.load(run_dir / "checkpoints" / "last.pt")["model"].values())
    done = summary(run_dir)
    _, saved, _ = checkpoint.load_model(run_dir / "checkpoints" / "last.pt")
    # Open MPI's word: every rank reaches every other over TCP, none over shared memory.
    pairs = set(re.findall(r"Using tcp btl for send to \[\[\d+,\d+\],(\d+)\]", first.output))
    assert pairs == {"0", "1", "2"}, first.output[-3000:]
    assert "Using sm btl" not in first.output
    assert done["wake"] == "doorbell"  # rank 0 slept between messages, and its sends still went out over TCP
    # The kernel's: the ranks' TCP sockets carried the messages. The last sample misses at most the final
    # round, so most of them, not all, must have been seen.
    assert received > 0.7 * message_bytes(done["gradients"], n_params), (received, done["gradients"])

    second, received = train_watching_sockets(
        run_dir, "--transport", "tcp", "--resume", str(run_dir), "--total-frames", "3000"
    )
    assert second.proc.returncode == 0, second.output[-3000:]
    resumed = summary(run_dir)
    assert resumed["start_frame"] == done["frames"] and resumed["frames"] == 3000
    assert resumed["start_params_sha256"] == checkpoint.model_digest(saved)  # it went on from the saved weights
    assert resumed["updates"] > done["updates"]
    assert received > 0.7 * message_bytes(resumed["gradients"], n_params)


def test_the_default_transport_puts_the_messages_elsewhere(tmp_path):
    """The control: the same measurement on a default run finds only Open MPI's own small control traffic,
    so the byte count above cannot come from something other than the messages."""
    run_dir = tmp_path / "default"
    job, received = train_watching_sockets(run_dir, "--total-frames", "2000")
    assert job.proc.returncode == 0, job.output[-3000:]
    n_params = sum(t.numel() for t in checkpoint.load(run_dir / "checkpoints" / "last.pt")["model"].values())
    assert received < 0.05 * message_bytes(summary(run_dir)["gradients"], n_params)
    assert "Using sm btl for send to" in job.output


def test_a_transport_that_does_not_exist_is_refused_before_any_rank_starts(tmp_path):
    out = subprocess.run(
        [str(ROOT / "mpirun.sh"), "--transport", "infiniband", "--run-dir", str(tmp_path / "x")],
        env=launcher_env(), capture_output=True, text=True, check=False, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.strip() == "mpirun.sh: error: --transport must be auto or tcp, got 'infiniband'"
    assert not (tmp_path / "x").exists()
