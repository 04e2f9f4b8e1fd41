#!/bin/bash
# This checkout against an older one, on the idle machine: the env, its drawing, one worker and 2-worker training.
# From the repository root: bash runs/baseline/throughput-2026-12-23/measure.sh OLD_WORKTREE
# OLD_WORKTREE is a worktree of the commit before the change; it runs with this checkout's .venv, and its worker
# is measured with this checkout's a3c/bench/worker.py (the default recipe, the same settings for both). Output:
# measure.txt beside this script. Every ratio is from one process, or from runs of the two one after the other.
set -e
NEW=$(pwd); OLD=$(cd "$1" && pwd); PY=$NEW/.venv/bin/python
export SDL_VIDEODRIVER=dummy OMP_NUM_THREADS=1
for round in 1 2; do
  echo "=== envs.bench, round $round, <old> $(git -C "$OLD" rev-parse --short HEAD)"
  (cd "$OLD" && PYTHONPATH=$OLD $PY -m envs.bench --repeat 4 --frames 3000 --driver "$NEW/runs/baseline/reference-1h/model.pt" 2>&1 | grep -v pygame-ce | sed "s#$NEW#<repo>#g")
  echo "=== envs.bench, round $round, <repo> $(git rev-parse --short HEAD)"
  $PY -m envs.bench --repeat 4 --frames 3000 --driver runs/baseline/reference-1h/model.pt 2>&1 | grep -v pygame-ce
done
echo "=== the drawing alone, the two gfx.c builds frame by frame"
$PY runs/baseline/throughput-2026-12-23/draw_ab.py "$OLD/envs/gfx.c" --frames 3000 2>&1 | grep -v pygame-ce
for round in 1 2; do
  for tree in "$OLD" "$NEW"; do
    echo "=== one worker alone, the default recipe, round $round, $([ "$tree" = "$OLD" ] && echo '<old>' || echo '<repo>')"
    (cd "$tree" && PYTHONPATH=$tree $PY "$NEW/a3c/bench/worker.py" --seconds 20 --action-repeat 4 2>&1 | grep -v pygame-ce)
  done
done
echo "=== one worker, <repo>, 1 and 4 envs, and the limits per core"
$PY -m a3c.bench.worker --seconds 20 --action-repeat 4 --envs-per-worker 1 4 --limits 2>&1 | grep -v pygame-ce
SCRATCH=$(mktemp -d)
for tree in "$OLD" "$NEW"; do
  name=$([ "$tree" = "$OLD" ] && echo old || echo repo)
  echo "=== training, 2 workers, 60k frames, <$name>"
  (cd "$tree" && ./mpirun.sh -n 3 --total-frames 60000 --run-dir "$SCRATCH/$name" 2>&1 | grep "^done:" | sed "s#$SCRATCH#<scratch>#g")
  $PY -c "import json,sys; s=json.load(open(sys.argv[1])); print({k: round(s[k], 3) for k in ('fps', 'master_cpu_ms_per_gradient', 'master_cpu_ms_per_gradient_all', 'gradients')})" "$SCRATCH/$name/summary.json"
done
rm -rf "$SCRATCH"
