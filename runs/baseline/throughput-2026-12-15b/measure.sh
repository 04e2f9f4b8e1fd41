#!/bin/bash
# The car's vertices in numpy and --envs-per-worker, against the commit before them, on the idle machine.
# From the repository root: bash runs/baseline/throughput-2026-12-15b/measure.sh OLD_WORKTREE
# OLD_WORKTREE is a worktree of commit 5aca691 (before both); it runs with this checkout's .venv. Output:
# measure.txt beside this script. Every ratio is from one process, or from two runs one after the other.
set -e
NEW=$(pwd); OLD=$(cd "$1" && pwd); PY=$NEW/.venv/bin/python
export SDL_VIDEODRIVER=dummy
for round in 1 2; do
  echo "=== round $round <old> $(git -C "$OLD" rev-parse --short HEAD)"
  (cd "$OLD" && PYTHONPATH=$OLD $PY -m envs.bench --repeat 4 --frames 2000 --driver "$NEW/runs/baseline/reference-1h/model.pt" 2>&1 | grep -v pygame-ce | sed "s#$NEW#<repo>#g")
  echo "=== round $round <repo> $(git rev-parse --short HEAD)"
  $PY -m envs.bench --repeat 4 --frames 2000 --driver runs/baseline/reference-1h/model.pt 2>&1 | grep -v pygame-ce
done
echo "=== one worker alone, 1, 2, 4 and 8 envs (a3c.bench.worker)"
$PY -m a3c.bench.worker --seconds 15 --action-repeat 4 --envs-per-worker 1 2 4 8 1 4 2>&1 | grep -v pygame-ce
SCRATCH=$(mktemp -d)
for envs in 1 4; do
  echo "=== training, 2 workers, 60k frames, --envs-per-worker $envs"
  ./mpirun.sh -n 3 --total-frames 60000 --envs-per-worker "$envs" --run-dir "$SCRATCH/e$envs" 2>&1 | grep "^done:" | sed "s#$SCRATCH#<scratch>#g"
  $PY -c "import json,sys; s=json.load(open(sys.argv[1])); print({k: s[k] for k in ('fps', 'master_cpu_share', 'master_cpu_ms_per_gradient', 'gradients')})" "$SCRATCH/e$envs/summary.json"
done
rm -rf "$SCRATCH"
