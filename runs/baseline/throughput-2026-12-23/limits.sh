#!/bin/bash
# One worker with 1 and 4 envs against the limits per core, and rank 0's cost of moving one gradient and one
# reply, with and without Open MPI's single-copy path. From the repository root, on the idle machine:
# bash runs/baseline/throughput-2026-12-23/limits.sh > runs/baseline/throughput-2026-12-23/limits.txt
set -e
PY=$(pwd)/.venv/bin/python
export SDL_VIDEODRIVER=dummy OMP_NUM_THREADS=1 PATH=$(pwd)/.venv/bin:$PATH
set -a; . a3c/mpi.env; set +a
echo "=== one worker, $(git rev-parse --short HEAD), 1 and 4 envs, and the limits per core"
$PY -m a3c.bench.worker --seconds 20 --action-repeat 4 --envs-per-worker 4 1 --limits 2>&1 | grep -v pygame-ce
for smsc in cma ^cma; do
  echo "=== rank 0 moving one gradient in and one reply out, OMPI_MCA_smsc=$smsc"
  OMPI_MCA_smsc=$smsc mpirun -n 2 $PY runs/baseline/throughput-2026-12-23/rank0_copy.py 300 2>&1 | grep -v pygame-ce
done
