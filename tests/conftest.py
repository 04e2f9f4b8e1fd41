import os
import subprocess
import sys
from pathlib import Path

import pytest

from a3c.mpienv import mpi_environment

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def mpi_env() -> dict:
    return mpi_environment(PYTHONPATH=str(ROOT))


def mpirun_cmd(n: int, *args: str) -> list[str]:
    mpirun = Path(sys.executable).parent / "mpirun"
    return [str(mpirun if mpirun.exists() else "mpirun"), "-n", str(n), sys.executable, "-m", "mpi4py", *args]


@pytest.fixture
def mpirun():
    """Run `python -m mpi4py ARGS` under a real mpirun with n ranks; returns the CompletedProcess."""

    def run(n: int, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run(
            mpirun_cmd(n, *args), check=False, cwd=ROOT, env=mpi_env(), capture_output=True, text=True, timeout=timeout
        )

    return run


# Modules whose tests start real training or benchmark processes under mpirun (the process tier).
PROCESS_MODULES = {
    "test_bench_sb3",
    "test_bench_scaling",
    "test_e2e",
    "test_modes",
    "test_pretrain",
    "test_reliability",
    "test_transport",
}


# Tests that play the stock env side by side with the fast one for whole episodes, or time a benchmark's parts:
# seconds to minutes each.
SLOW_TESTS = {
    "test_car_racing": "*",
    "test_bench_env": "*",
    "test_bench_worker": "*",
    "test_envs": {
        "test_wrapped_env_sums_raw_rewards_of_the_stock_env",
        "test_episode_statistics_are_raw_frames_and_reward",
        "test_fast_and_stock_evaluation_give_the_same_returns",
    },
}


def pytest_collection_modifyitems(items):
    """Mark the process tier (every test in PROCESS_MODULES, and every test that asks for the mpirun fixture)
    and the slow env comparisons. `./tests/run.sh --quick` runs the rest: the maths and unit tests."""
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        if module in PROCESS_MODULES or "mpirun" in item.fixturenames:
            item.add_marker(pytest.mark.process)
        slow = SLOW_TESTS.get(module, ())
        if slow == "*" or item.originalname in slow:
            item.add_marker(pytest.mark.slow)


class Counted:
    """An MPI.Status stand-in that reports a message of `floats` float32 elements."""

    def __init__(self, floats):
        self.floats = floats

    def Get_count(self, _datatype):
        return self.floats
