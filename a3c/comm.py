"""The MPI protocol between rank 0 and the workers, in one place.

Two messages, both one flat float32 buffer sent with the buffer (uppercase) calls:

  worker -> rank 0, tag GRAD:    [gradient header | gradient of every parameter]
  rank 0 -> worker, tag PARAMS:  [params header   | every parameter]

Integer header fields are stored as int32 bit patterns in the float32 buffer (`.view(np.int32)`), so the
parameter version stays exact past float32's 2**24. Buffers start filled with NaN, so a payload nobody wrote
is non-finite and is never applied. The sender checks the bytes it is about to send and marks a non-finite
gradient in the header, so rank 0, the one serial part, counts and drops it without reading the payload a
second time (the check is a pass over every parameter). Rank 0 checks every message's length, so a stale
payload cannot be reapplied either.

Waiting uses Test plus a short sleep. A blocking Recv under this Open MPI spins a whole core while it waits,
which on a machine with one worker per core steals time from the workers. Rank 0, which waits most, sleeps
on a doorbell its workers ring instead, where they share its host (a3c/doorbell.py).
"""

from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI

from a3c.config import MAX_ENVS_PER_WORKER

TAG_GRAD = 11
TAG_PARAMS = 12

# each env of a worker stops its part of a rollout at an episode end, so at most one episode each
MAX_EPISODES = MAX_ENVS_PER_WORKER

# Gradient header: int32 slots, then float32 slots.
G_VERSION, G_STEPS, G_FRAMES, G_EPISODES, G_STATUS, G_ENV_RESTARTS = 0, 1, 2, 3, 4, 5
G_EP_LEN = 6  # MAX_EPISODES slots
G_INTS = G_EP_LEN + MAX_EPISODES
G_POLICY_LOSS, G_VALUE_LOSS, G_ENTROPY, G_GRAD_NORM = G_INTS, G_INTS + 1, G_INTS + 2, G_INTS + 3
# the rollout's advantage RMS (returns' units) and what its loss terms were divided by (1 without --advantage-norm)
G_ADV_RMS, G_LOSS_SCALE = G_INTS + 4, G_INTS + 5
G_DORMANT = G_INTS + 6  # the worker's fraction of hidden units that have stopped firing (worker.DormantUnits)
G_ENTROPY_COEF = G_INTS + 7  # the entropy weight the rollout's loss used (adapted with --entropy-target)
G_ANCHOR_KL = G_INTS + 8  # KL(anchor || policy) on the rollout's states (0 without --anchor-coef)
G_ANCHOR_WEIGHT = G_INTS + 9  # the weight the KL had in the rollout's loss (loss.anchor_weight)
# --kl-limit: the KL that rank 0's step with the clipped gradient was predicted to cause, and the factor the
# gradient was then scaled by (0 and 1 without it)
G_KL_PREDICTED, G_KL_SCALE = G_INTS + 10, G_INTS + 11
G_SIL_LOSS, G_SIL_SHARE = G_INTS + 12, G_INTS + 13  # --sil-coef's loss, and its share of steps imitated
G_IMPORTANCE = G_INTS + 14  # --gradient-at latest: the rollout's mean truncated importance ratio (1 without)
G_STATS = slice(G_POLICY_LOSS, G_IMPORTANCE + 1)  # the rollout's statistics, in monitor.UPDATE_TAGS' order
G_EP_RETURN = G_INTS + 15
GRAD_HEADER = G_EP_RETURN + MAX_EPISODES

# Params header: int32 slots (the last one the run's frame count, which --critic-warmup reads), then the lr
# rank 0 steps with now (float32; --kl-limit predicts the step with it).
P_VERSION, P_COMMAND, P_FRAMES, P_LR = 0, 1, 2, 3
PARAMS_HEADER = 4
CMD_TRAIN, CMD_STOP = 0, 1
# G_STATUS: a gradient; a worker whose env keeps failing (no gradient; it waits to be told to stop); frames
# and episodes with no gradient yet (a --algo ddqn worker whose replay memory is still filling); or a gradient
# its sender found non-finite (counted and dropped by rank 0)
STATUS_OK, STATUS_FAILED, STATUS_NO_GRADIENT, STATUS_NON_FINITE = 0, 1, 2, 3
# --gradient-at latest: a header with no payload, asking for the current parameters before the gradient is
# computed (rank 0 answers it as it answers a gradient, and counts nothing)
STATUS_REQUEST = 4

# After a stop, how long rank 0 waits for the workers to report in before it leaves them. A worker waits
# STOP_GRACE + WORKER_EXTRA for rank 0's word, so that an answer sent at the end of rank 0's grace still lands.
STOP_GRACE = 8.0
WORKER_EXTRA = 2.0


class Message:
    """A header plus payload in one float32 buffer, with the header's int32 view."""

    def __init__(self, header: int, n_params: int):
        self.buf = np.full(header + n_params, np.nan, dtype=np.float32)
        self.ints = self.buf[:header].view(np.int32)
        self.header = self.buf[:header]
        self.payload = self.buf[header:]


class GradientMessage(Message):
    def __init__(self, n_params: int):
        super().__init__(GRAD_HEADER, n_params)

    def write_header(
        self,
        version,
        steps,
        frames,
        policy_loss,
        value_loss,
        entropy,
        grad_norm,
        adv_rms=0.0,
        loss_scale=1.0,
        dormant=0.0,
        entropy_coef=0.0,
        anchor_kl=0.0,
        anchor_weight=0.0,
        kl_predicted=0.0,
        kl_scale=1.0,
        sil_loss=0.0,
        sil_share=0.0,
        importance=1.0,
        episodes=(),
        env_restarts=0,
        status=STATUS_OK,
    ):
        """The statistics' names are A3C's; --algo ddqn fills the same slots with its own (monitor.DDQN_TAGS)."""
        if len(episodes) > MAX_EPISODES:
            raise ValueError(f"at most {MAX_EPISODES} episodes fit in one message, got {len(episodes)}")
        self.ints[[G_VERSION, G_STEPS, G_FRAMES, G_EPISODES]] = version, steps, frames, len(episodes)
        self.ints[[G_STATUS, G_ENV_RESTARTS]] = status, env_restarts
        stats = (
            policy_loss, value_loss, entropy, grad_norm, adv_rms, loss_scale, dormant, entropy_coef, anchor_kl,
            anchor_weight, kl_predicted, kl_scale, sil_loss, sil_share, importance,
        )  # fmt: skip
        self.header[G_STATS] = stats
        for i, (ret, length) in enumerate(episodes):
            self.header[G_EP_RETURN + i] = ret
            self.ints[G_EP_LEN + i] = length

    def has_gradient(self) -> bool:
        """The message holds a gradient, finite or not (see WorkerLink.finite)."""
        return int(self.ints[G_STATUS]) in (STATUS_OK, STATUS_NON_FINITE)

    def request(self) -> list:
        """This buffer's header as a request for the current parameters (STATUS_REQUEST), ready to send: no
        payload, so asking costs rank 0 no copy of a gradient."""
        self.ints[G_STATUS] = STATUS_REQUEST
        return [self.header, MPI.FLOAT]

    def seal(self) -> None:
        """Mark a gradient with any non-finite element STATUS_NON_FINITE, just before it is sent."""
        # Workers clip to max_grad_norm, so the squared norm cannot overflow unless something is non-finite.
        if int(self.ints[G_STATUS]) == STATUS_OK and not np.isfinite(np.dot(self.payload, self.payload)):
            self.ints[G_STATUS] = STATUS_NON_FINITE

    def episodes(self) -> list[tuple[float, int]]:
        n = int(self.ints[G_EPISODES])
        return [(float(self.header[G_EP_RETURN + i]), int(self.ints[G_EP_LEN + i])) for i in range(n)]


class ParamsMessage(Message):
    def __init__(self, n_params: int):
        super().__init__(PARAMS_HEADER, n_params)


class WorkerLink:
    """Rank 0's side of one worker: its rank, the buffer its gradients land in, the buffer its parameters go
    out from, and the send still in flight from that buffer."""

    def __init__(self, world: MPI.Comm, rank: int, n_params: int):
        self.world, self.rank = world, rank
        self.inbox, self.outbox = GradientMessage(n_params), ParamsMessage(n_params)
        self.sending = MPI.REQUEST_NULL
        # the version of the parameters the outbox's payload holds (None: never filled): rank 0's step may have
        # written them there already, and then the reply sends them without copying them again
        self.holds: int | None = None

    def listen(self) -> MPI.Request:
        return self.world.Irecv(self.inbox.buf, source=self.rank, tag=TAG_GRAD)

    def reply(
        self, version: int, command: int, params: np.ndarray, poll: float, give_up=None, lr=0.0, frames=0, held=None
    ):
        """Send `params`, tagged with their version, the run's frames and the current lr, once the previous send
        is done with the buffer. `held` is their version: if the outbox already holds it, they are not copied
        again."""
        wait(self.sending, poll, give_up=give_up)
        self.outbox.ints[[P_VERSION, P_COMMAND, P_FRAMES]] = version, command, frames
        self.outbox.header[P_LR] = lr
        if held is None or self.holds != held:
            self.outbox.payload[:] = params
        self.holds = held
        self.sending = self.world.Isend(self.outbox.buf, dest=self.rank, tag=TAG_PARAMS)

    def version(self) -> int:
        """The parameter version the waiting gradient was computed on."""
        return int(self.inbox.ints[G_VERSION])

    def check(self, status: MPI.Status) -> None:
        if self.requested() and received_floats(status) == GRAD_HEADER:
            return
        if received_floats(status) != len(self.inbox.buf):
            raise RuntimeError(f"rank {self.rank} sent {received_floats(status)} floats, not {len(self.inbox.buf)}")

    def requested(self) -> bool:
        """The worker asks for the current parameters (--gradient-at latest); the inbox's payload is old."""
        return int(self.inbox.ints[G_STATUS]) == STATUS_REQUEST

    def failed(self) -> bool:
        """The worker's env kept failing: its message carries no gradient."""
        return int(self.inbox.ints[G_STATUS]) == STATUS_FAILED

    def carries_gradient(self) -> bool:
        return self.inbox.has_gradient()

    def finite(self) -> bool:
        """Its sender found every element of the gradient finite (GradientMessage.seal)."""
        return int(self.inbox.ints[G_STATUS]) != STATUS_NON_FINITE


def wait(request: MPI.Request, poll: float, status: MPI.Status | None = None, give_up=None) -> bool:
    """Poll until the request completes (True), or until give_up() says to stop waiting (False)."""
    while not request.Test(status):
        if give_up is not None and give_up():
            return False
        time.sleep(poll)
    return True


def wait_any(
    requests: list[MPI.Request], poll: float, timeout: float, status: MPI.Status, give_up=None, waiter=None, sends=()
) -> int | None:
    """Index of a completed request, or None after `timeout` seconds, when all requests are null, or as soon
    as give_up() is true. `waiter` (a3c/doorbell.py) sleeps between tests, knowing whether any of `sends` is
    still in flight; without one, a plain sleep of `poll`."""
    deadline = time.monotonic() + timeout
    while True:
        index, done = MPI.Request.Testany(requests, status)
        if done:
            return None if index == MPI.UNDEFINED else index
        now = time.monotonic()
        if now >= deadline or (give_up is not None and give_up()):
            return None
        if waiter is None:
            time.sleep(poll)
        else:
            waiter.sleep(deadline - now, poll, lambda: bool(sends) and not MPI.Request.Testall(list(sends)))


def completed(requests: list[MPI.Request]) -> list[tuple[int, MPI.Status]]:
    """(index, status) of every request that has completed by now, without waiting."""
    statuses = [MPI.Status() for _ in requests]
    indices = MPI.Request.Testsome(requests, statuses)
    return list(zip(indices, statuses)) if indices else []


def received_floats(status: MPI.Status) -> int:
    return status.Get_count(MPI.FLOAT)
