import time

import numpy as np
from mpi4py import MPI

from a3c import comm

w = MPI.COMM_WORLD
bufs = [np.empty(10, np.float32) for _ in range(16)]
for n in (2, 16):
    reqs = [w.Irecv(bufs[i], source=0, tag=99) for i in range(n)]
    st = MPI.Status()
    for poll in (0.001, 0.0):
        c0, t0, k = time.process_time(), time.monotonic(), 0
        while time.monotonic() - t0 < 2:
            comm.wait_any(reqs, poll, timeout=0.0, status=st)
            k += 1
        c = time.process_time() - c0
        print(
            f"n={n} poll={poll}: {k / 2:.0f} polls/s, {1e6 * c / k:.1f} us CPU per poll, {100 * c / 2:.1f}% of a core"
        )
    # component costs
    c0 = time.process_time()
    for _ in range(20000):
        MPI.Request.Testany(reqs, st)
    print(f"  Testany alone {1e6 * (time.process_time() - c0) / 20000:.2f} us")
    c0 = time.process_time()
    for _ in range(20000):
        w.Iprobe(source=MPI.ANY_SOURCE, tag=98)
    print(f"  Iprobe alone {1e6 * (time.process_time() - c0) / 20000:.2f} us")
    c0 = time.process_time()
    for _ in range(2000):
        time.sleep(0.001)
    print(f"  sleep(1ms) alone {1e6 * (time.process_time() - c0) / 2000:.2f} us")
    for r in reqs:
        r.Cancel()
