"""Rank 0's doorbell (a3c/doorbell.py) on a real named pipe, without MPI: it sleeps until a byte, a signal or
the limit; it polls while an announced message is in transit or a send is in flight; it never loses a ring.

The time bounds here are one-sided and far from what is expected (a 30 s limit that must not be reached, or a
sleep that must last at least its limit), so a loaded machine cannot make them fail."""

import os
import signal
import threading
import time

import pytest

from a3c import doorbell
from a3c.doorbell import Doorbell, Ring

LONG = 30.0  # a limit no wake-up here comes near


@pytest.fixture
def pipe(tmp_path):
    path = tmp_path / "bell"
    os.mkfifo(path)
    read_fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    bell = Doorbell(read_fd, os.open(path, os.O_WRONLY | os.O_NONBLOCK))
    ring = Ring(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
    yield bell, ring
    ring.close()
    bell.close()


def later(seconds, fn):
    t = threading.Timer(seconds, fn)
    t.start()
    return t


def test_with_nobody_ringing_it_sleeps_to_the_limit_in_one_wakeup(pipe):
    bell, _ = pipe
    t0 = time.monotonic()
    bell.sleep(0.3, poll=0.001)
    assert time.monotonic() - t0 >= 0.29
    assert bell.wakeups == 1 and bell.pending == 0


def test_a_ring_cuts_the_sleep_short_and_counts_one_message_in_transit(pipe):
    bell, ring = pipe
    later(0.1, ring.ring)
    t0 = time.monotonic()
    bell.sleep(LONG, poll=0.001)
    assert time.monotonic() - t0 < LONG / 2
    bell.sleep(LONG, poll=0.001)  # the byte is read: a message is on its way, so this is a poll, not a select
    assert bell.pending == 1 and time.monotonic() - t0 < LONG / 2
    bell.taken()
    assert bell.pending == 0


def test_a_ring_read_only_when_its_message_is_taken_is_not_left_over(pipe):
    # The worker rings before it sends: rank 0 may take the message before it has read the byte.
    bell, ring = pipe
    ring.ring()
    bell.taken()
    assert bell.pending == 0
    later(0.1, ring.ring)
    t0 = time.monotonic()
    bell.sleep(LONG, poll=0.001)  # selects again (nothing left over), and the next ring wakes it
    assert time.monotonic() - t0 < LONG / 2


def test_three_rings_keep_it_polling_until_three_messages_are_taken(pipe):
    bell, ring = pipe
    for _ in range(3):
        ring.ring()
    t0 = time.monotonic()
    for taken in range(3):
        bell.sleep(LONG, poll=0.001)
        assert bell.pending == 3 - taken
        bell.taken()
    assert bell.pending == 0 and time.monotonic() - t0 < LONG / 2


def test_a_send_in_flight_makes_it_poll(pipe):
    bell, _ = pipe
    t0 = time.monotonic()
    bell.sleep(LONG, poll=0.001, sending=lambda: True)
    assert time.monotonic() - t0 < LONG / 2 and bell.pending == 0


def test_a_signal_wakes_it(pipe):
    bell, _ = pipe
    seen = []
    old = signal.signal(signal.SIGUSR1, lambda signum, frame: seen.append(signum))
    try:
        later(0.1, lambda: os.kill(os.getpid(), signal.SIGUSR1))
        t0 = time.monotonic()
        bell.sleep(LONG, poll=0.001)
        assert time.monotonic() - t0 < LONG / 2 and seen == [signal.SIGUSR1]
    finally:
        signal.signal(signal.SIGUSR1, old)


def test_a_ring_whose_message_never_comes_stops_being_waited_for(pipe, monkeypatch):
    monkeypatch.setattr(doorbell, "STALE_AFTER", 0.05)
    bell, ring = pipe
    ring.ring()
    bell.sleep(LONG, poll=0.001)
    assert bell.pending == 1
    time.sleep(0.1)
    later(0.1, ring.ring)
    t0 = time.monotonic()
    bell.sleep(LONG, poll=0.001)  # the stale byte dropped: a select again, woken by the new ring
    assert time.monotonic() - t0 < LONG / 2


def test_ringing_a_full_pipe_or_a_closed_one_does_not_raise(tmp_path):
    path = tmp_path / "bell"
    os.mkfifo(path)
    read_fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    ring = Ring(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
    for _ in range(70_000):  # more than a pipe holds
        ring.ring()
    os.close(read_fd)
    ring.ring()  # EPIPE: rank 0 has gone
    ring.close()


def test_closing_gives_the_signal_wakeup_back(tmp_path):
    path = tmp_path / "bell"
    os.mkfifo(path)
    before = signal.set_wakeup_fd(-1)
    try:
        read_fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        bell = Doorbell(read_fd, os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        assert signal.set_wakeup_fd(bell._signal_w) == bell._signal_w  # a signal now writes to the bell
        bell.close()
        assert signal.set_wakeup_fd(-1) == -1
    finally:
        signal.set_wakeup_fd(before)


class OneRank:
    """The MPI calls connect() makes, for a world seen from one rank: bcast hands back `told` on a worker."""

    def __init__(self, rank, told=None, others_opened=True):
        self.rank, self.told, self.others_opened = rank, told, others_opened

    def bcast(self, value, root):
        return value if self.rank == root else self.told

    def allreduce(self, value, op):
        return min(value, int(self.others_opened))


def test_rank_0_rings_its_own_bell_only_when_every_rank_is_on_its_host():
    assert doorbell.connect(OneRank(0), True, [("hostA", 1), ("hostB", 1)]) is None
    assert doorbell.connect(OneRank(0), False, [("hostA", 1), ("hostA", 1)]) is None
    bell = doorbell.connect(OneRank(0), True, [("hostA", 1), ("hostA", 1)])
    try:
        assert isinstance(bell, Doorbell)
    finally:
        bell.close()


def test_one_worker_that_cannot_open_the_pipe_makes_everyone_poll(tmp_path):
    assert doorbell.connect(OneRank(0, others_opened=False), True, [("h", 1), ("h", 1)]) is None
    # a worker on another host of the same name: the path does not exist there
    assert doorbell.connect(OneRank(1, told=str(tmp_path / "absent")), True, None) is None


def test_the_pipe_leaves_nothing_in_the_temp_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(doorbell.tempfile, "tempdir", str(tmp_path))
    bell = doorbell.connect(OneRank(0), True, [("h", 1)])
    try:
        assert list(tmp_path.iterdir()) == []  # unlinked once every rank has opened it; the open ends keep it
        ring = Ring(os.dup(bell._keep))
        ring.ring()
        ring.close()
        bell.sleep(LONG, poll=0.001)
        assert bell.pending == 1
    finally:
        bell.close()
