"""How a run stops before its budget: signals, a vanished launcher, and the exit codes that say why.

mpirun answers SIGINT and SIGTERM by sending SIGTERM to every rank and SIGKILL about 0.25 s later (measured on
this Open MPI 5), too soon for an orderly stop. It forwards other signals, SIGUSR1 among them, and leaves the
job running. So mpirun.sh turns Ctrl-C and a scheduler's SIGTERM into SIGUSR1 for an orderly stop, and a rank
that gets SIGTERM directly still has rank 0 write last.pt at once, within that quarter second.
"""

from __future__ import annotations

import os
import signal

EXIT_BAD_INPUT = 2  # a user mistake, reported in one line; nothing was started or overwritten
EXIT_WORKER_FAILED = 3  # a worker's env kept failing; last.pt holds everything up to then
EXIT_CHECKPOINT_FAILED = 4  # the final last.pt could not be written; the previous one is intact
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGUSR1)


class StopRequest:
    """Notes the first stop signal instead of dying of it, and notices when the launcher has gone.

    A rank whose parent process changes was orphaned (mpirun killed with -9): it stops as if signalled
    rather than training on with nobody to report to.
    """

    def __init__(self):
        self.signum: int | None = None
        self.orphaned = False
        self._parent = os.getppid()
        for signum in STOP_SIGNALS:
            signal.signal(signum, self._note)

    def _note(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum

    def requested(self) -> bool:
        if self.signum is None and os.getppid() != self._parent:
            self.orphaned = True
            self.signum = signal.SIGHUP
        return self.signum is not None

    def name(self) -> str:
        if self.orphaned:
            return "launcher gone"
        return signal.Signals(self.signum).name if self.signum else ""

    def exit_code(self) -> int:
        """128 + the signal, as a shell reports a process killed by it."""
        return 128 + int(self.signum) if self.signum else 0
