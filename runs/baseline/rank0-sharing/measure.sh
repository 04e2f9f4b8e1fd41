#!/bin/bash
# Rank 0's cost per gradient alone and beside two real workers, alternating, in one run: how much of training's
# figure (summary.json's master_cpu_ms_per_gradient) the sharing of the cores explains.
#   bash runs/baseline/rank0-sharing/measure.sh > runs/baseline/rank0-sharing/measure.txt   (from the repository root, idle machine)
# The load is two `a3c.bench.worker` processes (a worker's rollout and gradient, no MPI), one per core, as the two
# workers of `./mpirun.sh` on 2 cores are; the benchmark's own synthetic worker answers at once, as before.
set -euo pipefail
py=.venv/bin/python
mpirun=(.venv/bin/mpirun -n 2 -x OMP_NUM_THREADS=1 -x PYTHONPATH)
export PYTHONPATH="$PWD" OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
bench() { "${mpirun[@]}" "$py" -m mpi4py -m a3c.bench.master --gradients 3000 2>/dev/null | grep '^{'; }
for round in 1 2; do
    echo "# round $round: alone"
    bench
    echo "# round $round: beside two workers (a3c.bench.worker --action-repeat 4)"
    pids=()
    for _ in 1 2; do
        "$py" -m a3c.bench.worker --seconds 300 --action-repeat 4 > /dev/null 2>&1 &
        pids+=($!)
    done
    sleep 20  # past their start-up
    bench
    kill "${pids[@]}"; wait "${pids[@]}" 2>/dev/null || true
done
