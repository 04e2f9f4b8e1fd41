"""A3C over MPI for gymnasium's CarRacing."""


def exit_with(code: int):
    """sys.exit(code), finalizing MPI first if it runs, so mpi4py's runner does not turn a refusal into MPI_Abort."""
    import sys

    if code and "mpi4py.MPI" in sys.modules:
        from mpi4py import MPI

        if MPI.Is_initialized() and not MPI.Is_finalized():
            MPI.Finalize()
    sys.exit(code)
