#!/bin/bash
# The throughput before and after, on an idle machine: the commit before these changes (abb95ed) against
# a472bcf, alternating, twice, then the single-change comparisons. Run from the repository root at a472bcf,
# with a worktree of the old commit:
#   git worktree add /tmp/old abb95ed && bash runs/baseline/throughput-2026-12-15/measure.sh /tmp/old > out.txt
# The old envs get the new envs/bench.py (copied as bench_new.py) so that --driver exists for both.
# Output of the run behind runs/EXPERIMENTS.md: measure.txt, beside this file (<repo> and <old> for the paths).
set -u
NEW=$(pwd)
OLD=$(cd "$1" && pwd)
HERE=$NEW/runs/baseline/throughput-2026-12-15
PY=$NEW/.venv/bin/python
MPIRUN=$NEW/.venv/bin/mpirun
SCRATCH=$(mktemp -d)
cp "$NEW/envs/bench.py" "$SCRATCH/bench_new.py"
while IFS= read -r line; do case "$line" in ''|'#'*) continue;; esac; export "$line"; done < "$NEW/a3c/mpi.env"
for round in 1 2; do
  for tree in "$OLD" "$NEW"; do
    tag=$(git -C "$tree" log --oneline -1 | cut -c1-7)
    echo "=== round $round $tree $tag"
    cd "$tree"
    PYTHONPATH=$tree:$SCRATCH $PY -c "import bench_new,sys; sys.exit(bench_new.main(['--repeat','4','--frames','3000','--driver','$NEW/runs/baseline/reference-1h/model.pt']))"
    if [ "$tree" = "$NEW" ]; then extra=--limits; else extra=; fi
    PYTHONPATH=$tree $PY -m a3c.bench.worker --seconds 20 --action-repeat 4 $extra
  done
done
for tree in "$OLD" "$NEW"; do
  tag=$(git -C "$tree" log --oneline -1 | cut -c1-7)
  echo "=== training, 2 workers, 60k frames, $tree $tag"
  cd "$tree"
  PYTHONPATH=$tree $MPIRUN -n 3 $PY -m mpi4py -m a3c.train --run-dir "$SCRATCH/fps-$tag" --total-frames 60000 \
    --collapse-drop 0 --seed 5 > "$SCRATCH/fps-$tag.log" 2>&1
  tail -n 1 "$SCRATCH/fps-$tag.log"
  $PY -c "import json;s=json.load(open('$SCRATCH/fps-$tag/summary.json'));print({k:s.get(k) for k in ('fps','master_cpu_share','master_cpu_ms_per_gradient','gradients')}); print(s.get('master_cpu_ms_per_gradient_by_phase'))"
done
cd "$NEW"
PYTHONPATH=$NEW $PY -m envs.bench --repeat 4 --frames 3000 --profile | head -30
echo "=== one pass against flip + pygame smoothscale, new code, scripted actions"
PYTHONPATH=$NEW $PY "$HERE/onepass.py"
echo "=== drawing: spans found once (new) against three times (456e971), driving frames"
PYTHONPATH=$NEW $PY "$HERE/spans_micro.py"
echo "=== page faults per rollout and gradient, without and with keep_freed_memory"
for m in none mt none mt; do PYTHONPATH=$NEW $PY "$HERE/pf.py" $m; done
rm -rf "$SCRATCH"
