"""The MPI environment is defined once (a3c/mpi.env): mpirun.sh and the Python launchers must agree on it."""

import subprocess

from conftest import ROOT

from a3c.mpienv import mpi_environment, settings


def test_mpirun_sh_exports_exactly_what_the_python_side_reads():
    script = f'source "{ROOT}/mpirun.sh"; mpi_env; env -0'
    out = subprocess.run(["env", "-i", "bash", "-c", script], capture_output=True, text=True, check=True).stdout
    exported = dict(item.split("=", 1) for item in out.split("\0") if "=" in item)
    expected = settings()
    assert {name: exported.get(name) for name in expected} == expected
    # the two that make Open MPI run here at all, as the file must keep them
    assert expected["OMPI_ALLOW_RUN_AS_ROOT"] == "1" and expected["OMP_NUM_THREADS"] == "1"


def test_extra_settings_go_on_top_of_the_file_and_the_base():
    env = mpi_environment({"PATH": "/bin", "OMP_NUM_THREADS": "8"}, PYTHONPATH="/x")
    assert env["PATH"] == "/bin" and env["PYTHONPATH"] == "/x"
    assert env["OMP_NUM_THREADS"] == "1"  # the file beats the caller's environment
