"""The MPI protocol: exact round trips over a real mpirun, and the header layout."""

import numpy as np
import pytest
from conftest import Counted
from mpi4py import MPI

from a3c import comm


def test_gradient_and_parameters_round_trip_bit_exact(mpirun):
    result = mpirun(2, "tests/mpi_roundtrip.py", timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "ROUNDTRIP OK" in result.stdout


def test_header_fields_do_not_overlap():
    msg = comm.GradientMessage(3)
    floats = {"adv_rms": 2.5, "loss_scale": 1.5, "dormant": 0.25, "entropy_coef": 0.02}
    msg.write_header(5, 20, 80, -1.0, 2.0, 1.3, 40.0, **floats, episodes=[(1.5, 10), (-2.5, 20)])
    assert list(msg.ints[[comm.G_VERSION, comm.G_STEPS, comm.G_FRAMES]]) == [5, 20, 80]
    assert msg.episodes() == [(1.5, 10), (-2.5, 20)]
    assert msg.header[comm.G_ENTROPY] == np.float32(1.3)
    slots = [comm.G_ADV_RMS, comm.G_LOSS_SCALE, comm.G_DORMANT, comm.G_ENTROPY_COEF]
    assert list(msg.header[slots]) == [np.float32(v) for v in floats.values()]
    # An untouched payload is NaN, so rank 0 would reject a gradient nobody wrote.
    assert np.isnan(msg.payload).all()


def test_too_many_episodes_refused():
    with pytest.raises(ValueError, match="at most"):
        comm.GradientMessage(1).write_header(0, 1, 1, 0, 0, 0, 0, episodes=[(0.0, 1)] * (comm.MAX_EPISODES + 1))


def test_the_header_statistics_are_the_monitors_tags_in_order():
    from a3c.monitor import UPDATE_TAGS

    msg = comm.GradientMessage(1)
    msg.write_header(
        1, 1, 4, 0.5, 2.0, 1.3, 40.0, adv_rms=2.5, loss_scale=1.5, dormant=0.25, entropy_coef=0.02, importance=0.5
    )
    stats = dict(zip(UPDATE_TAGS, msg.header[comm.G_STATS].tolist(), strict=True))
    assert stats["losses/value_loss"] == 2.0 and stats["losses/grad_norm"] == 40.0
    assert stats["policy/importance_ratio"] == 0.5
    assert stats["model/dormant_units"] == 0.25 and stats["losses/entropy_coef"] == np.float32(0.02)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_the_sender_marks_a_gradient_with_one_non_finite_element_and_only_that(bad):
    """rank 0 drops what the sender marked, without reading the payload: one bad element among 10 must be
    enough to mark it, a finite one (however large under the clip) must not be, and a message that carries no
    gradient keeps its own status."""
    msg = comm.GradientMessage(10)
    msg.payload[:] = 40.0
    msg.write_header(0, 20, 80, 0.0, 0.0, 0.0, 40.0)
    msg.seal()
    assert int(msg.ints[comm.G_STATUS]) == comm.STATUS_OK
    msg.payload[7] = bad
    msg.seal()
    assert int(msg.ints[comm.G_STATUS]) == comm.STATUS_NON_FINITE and msg.has_gradient()
    filling = comm.GradientMessage(10)  # payload never written: NaN, as every buffer starts
    filling.write_header(0, 20, 80, 0.0, 0.0, 0.0, 0.0, status=comm.STATUS_NO_GRADIENT)
    filling.seal()
    assert int(filling.ints[comm.G_STATUS]) == comm.STATUS_NO_GRADIENT and not filling.has_gradient()


def test_a_payload_nobody_wrote_is_marked():
    msg = comm.GradientMessage(10)
    msg.write_header(0, 20, 80, 0.0, 0.0, 0.0, 0.0)
    msg.seal()
    assert int(msg.ints[comm.G_STATUS]) == comm.STATUS_NON_FINITE


def test_a_request_for_parameters_is_the_header_alone_and_only_a_request_may_be_that_short():
    """--gradient-at latest asks with the header only, so rank 0 copies no payload for it; the same length
    with any other status, or a request of any other length, is a malformed message."""
    msg = comm.GradientMessage(10)
    buf, datatype = msg.request()
    assert datatype == MPI.FLOAT and len(buf) == comm.GRAD_HEADER and np.shares_memory(buf, msg.buf)
    assert int(msg.ints[comm.G_STATUS]) == comm.STATUS_REQUEST and not msg.has_gradient()
    link = comm.WorkerLink(None, 1, 10)
    link.inbox.buf[: comm.GRAD_HEADER] = buf
    assert link.requested()
    link.check(Counted(comm.GRAD_HEADER))
    with pytest.raises(RuntimeError, match="sent 3 floats"):
        link.check(Counted(3))
    link.inbox.ints[comm.G_STATUS] = comm.STATUS_OK
    with pytest.raises(RuntimeError, match=f"sent {comm.GRAD_HEADER} floats"):
        link.check(Counted(comm.GRAD_HEADER))
    link.check(Counted(comm.GRAD_HEADER + 10))
