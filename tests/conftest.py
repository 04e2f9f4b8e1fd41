import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def mpi_env() -> dict:
    env = dict(os.environ)
    env.update(
        OMPI_ALLOW_RUN_AS_ROOT="1",
        OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
        OMPI_MCA_rmaps_base_oversubscribe="1",
        PRTE_MCA_rmaps_default_mapping_policy=":oversubscribe",
        OMP_NUM_THREADS="1",
        PYTHONPATH=str(ROOT),
    )
    return env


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
