#!/bin/bash
# Rank 0's cost per gradient before and after the compiled step started writing the reply's weights (commit
# f746d85; "before" is its parent fb41221), alternating five times in one run on the idle machine.
#   bash runs/baseline/rank0-reply/measure.sh OLD_WORKTREE > runs/baseline/rank0-reply/measure.txt   (from the repository root)
set -euo pipefail
old=$1 new=$PWD
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
for round in 1 2 3 4 5; do
    for tree in "$old" "$new"; do
        echo "# round $round: $([ "$tree" = "$old" ] && echo before || echo after)"
        (cd "$tree" && PYTHONPATH="$tree" "$new/.venv/bin/mpirun" -n 2 -x OMP_NUM_THREADS=1 -x PYTHONPATH \
            "$new/.venv/bin/python" -m mpi4py -m a3c.bench.master --gradients 3000 2>/dev/null | grep '^{')
    done
done
