"""What moving one gradient in and one reply out costs rank 0's CPU, with nothing else: rank 1 sends a
gradient-sized float32 buffer and waits for one back; rank 0 takes it and answers as a3c.master does (a
nonblocking receive and send, tested with sleeps of 0.5 ms between tests).

    mpirun -n 2 python runs/baseline/throughput-2026-12-23/rank0_copy.py [ROUNDS]

Run under `OMPI_MCA_smsc=^cma` to see the copy without Open MPI's single-copy path.
"""

import sys
import time

import numpy as np
from mpi4py import MPI

from a3c.config import Config
from a3c.worker import Rollout

world = MPI.COMM_WORLD
n = sum(p.numel() for p in Rollout(Config(sil_coef=0.0), rank=1).model.parameters()) if world.rank == 0 else 0
n = world.bcast(n, root=0)
rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 300
buf, reply = np.zeros(n, np.float32), np.ones(n, np.float32)
world.Barrier()
if world.rank == 0:
    cpu, wall, tests = time.process_time(), time.perf_counter(), 0
    for _ in range(rounds):
        for request in (world.Irecv(buf, source=1, tag=1), None):
            request = request or world.Isend(reply, dest=1, tag=2)
            while not request.Test():
                tests += 1
                time.sleep(0.0005)
    cpu, wall = (time.process_time() - cpu) / rounds, (time.perf_counter() - wall) / rounds
    print(
        f"{n:,} floats each way: rank 0 {cpu * 1e3:.3f} ms of CPU per gradient and reply, {wall * 1e3:.2f} ms "
        f"of wall clock, {tests / rounds:.1f} sleeps"
    )
else:
    for _ in range(rounds):
        world.Send(buf, dest=0, tag=1)
        world.Recv(reply, source=0, tag=2)
