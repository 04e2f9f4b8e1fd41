#!/bin/bash
# This checkout against an older one, on the idle machine: the env side by side in one process, envs.bench
# (stock and fast interleaved), one worker, a worker's limits per core, and 2-worker training.
# From the repository root: bash runs/baseline/throughput-2026-12-23b/measure.sh OLD_WORKTREE > OUT.txt
# OLD_WORKTREE is a worktree of the commit before the change; it runs with this checkout's .venv, and its worker
# is measured with this checkout's a3c/bench/worker.py (the default recipe, the same settings for both). The env's
# ratio is from one process (env_ab.py); the worker's and training's from runs of the two one after the other.
set -e
NEW=$(pwd); OLD=$(cd "$1" && pwd); PY=$NEW/.venv/bin/python
export SDL_VIDEODRIVER=dummy OMP_NUM_THREADS=1
echo "=== both envs in one process, alternating by episode: <old> $(git -C "$OLD" rev-parse --short HEAD), <repo> $(git rev-parse --short HEAD)"
$PY runs/baseline/throughput-2026-12-23/env_ab.py "$OLD" --rounds 8 2>&1 | grep -v pygame-ce
for round in 1 2; do
  for tree in "$OLD" "$NEW"; do
    name=$([ "$tree" = "$OLD" ] && echo old || echo repo)
    echo "=== envs.bench, round $round, <$name> $(git -C "$tree" rev-parse --short HEAD)"
    (cd "$tree" && PYTHONPATH=$tree $PY -m envs.bench --repeat 4 --frames 3000 --driver "$NEW/runs/baseline/reference-1h/model.pt" 2>&1 | grep -v pygame-ce | sed "s#$NEW#<repo>#g")
  done
done
for round in 1 2; do
  for tree in "$OLD" "$NEW"; do
    echo "=== one worker alone, the default recipe, round $round, $([ "$tree" = "$OLD" ] && echo '<old>' || echo '<repo>')"
    (cd "$tree" && PYTHONPATH=$tree $PY "$NEW/a3c/bench/worker.py" --seconds 20 --action-repeat 4 2>&1 | grep -v pygame-ce)
  done
done
echo "=== one worker, <repo>, 4 and 1 envs, and the limits per core"
$PY -m a3c.bench.worker --seconds 20 --action-repeat 4 --envs-per-worker 4 1 --limits 2>&1 | grep -v pygame-ce
SCRATCH=$(mktemp -d)
for tree in "$OLD" "$NEW"; do
  name=$([ "$tree" = "$OLD" ] && echo old || echo repo)
  echo "=== training, 2 workers, 60k frames, <$name>"
  (cd "$tree" && ./mpirun.sh -n 3 --total-frames 60000 --run-dir "$SCRATCH/$name" 2>&1 | grep "^done:" | sed "s#$SCRATCH#<scratch>#g")
  $PY -c "import json,sys; s=json.load(open(sys.argv[1])); print({k: round(s[k], 3) for k in ('fps', 'master_cpu_ms_per_gradient', 'master_cpu_ms_per_gradient_all', 'gradients')})" "$SCRATCH/$name/summary.json"
done
rm -rf "$SCRATCH"
