"""Run under `mpirun -n 2`: a gradient and a parameter vector cross MPI with every bit intact.

Rank 1 computes a real A3C gradient into its model's .grad (a view of the send buffer) and sends it the way a
worker does. Rank 0 receives it the way the master does. Both also send the same tensors pickled (lowercase
calls) as the reference, and compare bit for bit.
"""

import numpy as np
import torch
from mpi4py import MPI

from a3c import comm
from a3c.config import Config
from a3c.loss import a3c_loss
from a3c.model import build_model, flatten_parameters, num_parameters

world = MPI.COMM_WORLD
cfg = Config()
torch.manual_seed(world.rank)
model = build_model(cfg, (4, 96, 96), 4)
n = num_parameters(model)
grad_msg, params_msg = comm.GradientMessage(n), comm.ParamsMessage(n)
flatten_parameters(model, params_msg.payload, grad_msg.payload)

if world.rank == 1:
    obs = torch.randint(0, 256, (5, 4, 96, 96), dtype=torch.uint8)
    logits, values = model(obs)
    loss, *_ = a3c_loss(logits, values, torch.tensor([0, 1, 2, 3, 0]), torch.randn(5), 0.5, 0.01)
    grad_msg.payload[:] = 0
    loss.backward()
    grad_msg.write_header(2**24 + 3, 5, 20, 0.1, 0.2, 0.3, 4.5, episodes=[(812.25, 1000)])
    comm.wait(world.Isend(grad_msg.buf, dest=0, tag=comm.TAG_GRAD), 0.001)
    world.send([p.grad.clone() for p in model.parameters()], dest=0)
    comm.wait(world.Irecv(params_msg.buf, source=0, tag=comm.TAG_PARAMS), 0.001)
    reference = world.recv(source=0)
    sent = [p.detach() for p in model.parameters()]
    assert params_msg.ints[comm.P_VERSION] == 77 and params_msg.ints[comm.P_COMMAND] == comm.CMD_STOP
    assert all(torch.equal(a, b) for a, b in zip(sent, reference)), "parameters changed in transit"
else:
    inbox = comm.GradientMessage(n)
    status = MPI.Status()
    comm.wait(world.Irecv(inbox.buf, source=1, tag=comm.TAG_GRAD), 0.001, status)
    reference = world.recv(source=1)
    assert comm.received_floats(status) == comm.GRAD_HEADER + n
    received = torch.from_numpy(inbox.payload)
    offset = 0
    for ref in reference:
        got = received[offset : offset + ref.numel()].view_as(ref)
        assert torch.equal(got, ref), "gradient changed in transit"
        offset += ref.numel()
    assert offset == n
    assert inbox.ints[comm.G_VERSION] == 2**24 + 3  # past float32's exact integers: stored as int32 bits
    assert inbox.episodes() == [(812.25, 1000)]
    assert inbox.header[comm.G_GRAD_NORM] == np.float32(4.5)
    params_msg.ints[comm.P_VERSION], params_msg.ints[comm.P_COMMAND] = 77, comm.CMD_STOP
    comm.wait(world.Isend(params_msg.buf, dest=1, tag=comm.TAG_PARAMS), 0.001)
    world.send([p.detach().clone() for p in model.parameters()], dest=1)
world.Barrier()
if world.rank == 0:
    print("ROUNDTRIP OK", flush=True)
