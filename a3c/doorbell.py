"""How workers on rank 0's host wake it: a doorbell, instead of rank 0 waking every --poll-interval to test.

Rank 0 spends nearly all of its time waiting for the next gradient, and under this Open MPI a blocking receive
spins a core, so it waits by testing and sleeping. Every wake-up costs CPU whether or not a message came, and
between two gradients there are tens of them. So each worker on rank 0's host writes one byte to a named pipe
just before it sends rank 0 a message, and rank 0 sleeps in select() on that pipe: it wakes when a message is
coming, when a signal arrives (signal.set_wakeup_fd), or at the caller's timeout.

The byte goes before the message, so rank 0 can never take a message whose byte it has not yet read: it
counts the bytes it has read against the messages it has taken, and while some announced message has not
been taken (it is still in transit) it polls as before. It also polls while any of its own sends is in
flight, because some transports (TCP, shared memory without single-copy) move a large message only while the
sender calls into MPI. A worker on another host cannot ring, so a job that spans hosts polls throughout.
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import tempfile
import time

# A byte read but no message taken for this long: its sender is gone (or rang for nothing); stop waiting on it.
STALE_AFTER = 2.0


class Poller:
    """Waiting without a doorbell: a plain sleep of --poll-interval between tests."""

    name = "poll"  # as --wake names it

    def __init__(self):
        self.wakeups = 0

    def taken(self) -> None:
        pass

    def sleep(self, limit: float, poll: float, sending=None) -> None:
        self.wakeups += 1
        time.sleep(poll)

    def close(self) -> None:
        pass


class Doorbell(Poller):
    """Rank 0's side: the read end of the pipe every local worker rings."""

    name = "doorbell"

    def __init__(self, read_fd: int, keep_fd: int):
        self.fd, self._keep = read_fd, keep_fd  # keep_fd: rank 0's own write end, so the pipe never reads EOF
        self.pending = 0  # messages announced by a byte and not yet taken
        self._since = 0.0
        self.wakeups = 0
        self._signal_r, signal_w = os.pipe()
        os.set_blocking(self._signal_r, False)
        os.set_blocking(signal_w, False)
        self._signal_w = signal_w
        self._old_wakeup = signal.set_wakeup_fd(signal_w)

    def _drain(self) -> None:
        while True:
            try:
                got = os.read(self.fd, 4096)
            except BlockingIOError:
                break
            if not got:
                break
            if not self.pending:
                self._since = time.monotonic()
            self.pending += len(got)
        try:
            os.read(self._signal_r, 4096)
        except BlockingIOError:
            pass
        if self.pending and time.monotonic() - self._since > STALE_AFTER:
            self.pending = 0

    def taken(self) -> None:
        """A message was taken from the workers."""
        self._drain()
        self.pending = max(self.pending - 1, 0)
        self._since = time.monotonic()

    def sleep(self, limit: float, poll: float, sending=None) -> None:
        """Wait for the next message: until a byte or a signal arrives or `limit` seconds pass, or a plain
        `poll` sleep while a message is in transit or `sending()` says one of rank 0's sends is in flight
        (asked only when no message is in transit)."""
        self._drain()
        self.wakeups += 1
        if self.pending or (sending is not None and sending()):
            time.sleep(poll)
        elif limit > 0:
            select.select([self.fd, self._signal_r], [], [], limit)

    def close(self) -> None:
        signal.set_wakeup_fd(self._old_wakeup)
        for fd in (self.fd, self._keep, self._signal_r, self._signal_w):
            os.close(fd)


class Ring:
    """A worker's side: the write end."""

    def __init__(self, fd: int):
        self.fd = fd

    def ring(self) -> None:
        try:
            os.write(self.fd, b"\x01")
        except OSError:  # full (rank 0 is behind and will find the messages anyway) or rank 0 gone
            pass

    def close(self) -> None:
        os.close(self.fd)


def connect(world, wanted: bool, hosts: list | None) -> Doorbell | Ring | None:
    """Collective: rank 0's Doorbell, a worker's Ring, or None on every rank (then everyone polls) unless every
    worker could open the pipe. `hosts` is rank 0's gather of (processor name, ...) per rank."""
    path = tmp = None
    fds: list[int] = []
    if world.rank == 0 and wanted and len({h[0] for h in hosts}) == 1:
        try:
            tmp = tempfile.mkdtemp(prefix="a3c-doorbell-")
            path = os.path.join(tmp, "bell")
            os.mkfifo(path, 0o600)
            fds.append(os.open(path, os.O_RDONLY | os.O_NONBLOCK))
            fds.append(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:
            path = None
    path = world.bcast(path, root=0)
    if path is None:
        for fd in fds:
            os.close(fd)
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
        return None
    if world.rank:
        try:
            fds.append(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:  # another host of the same name, where the pipe does not exist
            pass
    from mpi4py import MPI

    everyone = world.allreduce(int(bool(fds)), op=MPI.MIN)
    if world.rank == 0:
        shutil.rmtree(tmp, ignore_errors=True)  # the open ends keep the pipe; nothing is left behind on a kill
    if not everyone:
        for fd in fds:
            os.close(fd)
        return None
    return Doorbell(*fds) if world.rank == 0 else Ring(fds[0])
