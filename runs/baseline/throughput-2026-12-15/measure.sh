#!/bin/bash
# Run from anywhere on the development machine: /tmp/wt-old is `git worktree add /tmp/wt-old abb95ed`, /tmp/benchmod
# holds a copy of the new envs/bench.py as bench_new.py (so the old envs get the --driver workload), and the
# helper scripts beside this file were in /tmp. Output: measure.txt.
# Old (abb95ed, this session's start) against new (main), alternating, on the idle machine.
PY=/work/main/.venv/bin/python
MPIRUN=/work/main/.venv/bin/mpirun
while IFS= read -r line; do case "$line" in ''|'#'*) continue;; esac; export "$line"; done < /work/main/a3c/mpi.env
for round in 1 2; do
  for tree in /tmp/wt-old /work/main; do
    tag=$(git -C $tree log --oneline -1 | cut -c1-7)
    echo "=== round $round $tree $tag"
    cd $tree
    PYTHONPATH=$tree:/tmp/benchmod $PY -c "import bench_new,sys; sys.exit(bench_new.main(['--repeat','4','--frames','3000','--driver','/work/main/runs/reference/model.pt']))"
    if [ $tree = /work/main ]; then extra=--limits; else extra=; fi
    PYTHONPATH=$tree $PY -m a3c.bench.worker --seconds 20 --action-repeat 4 $extra
  done
done
for tree in /tmp/wt-old /work/main; do
  tag=$(git -C $tree log --oneline -1 | cut -c1-7)
  echo "=== training, 2 workers, 60k frames, $tree $tag"
  cd $tree; rm -rf /tmp/fps-$tag
  PYTHONPATH=$tree $MPIRUN -n 3 $PY -m mpi4py -m a3c.train --run-dir /tmp/fps-$tag --total-frames 60000 --collapse-drop 0 --seed 5 > /tmp/fps-$tag.log 2>&1
  tail -n 1 /tmp/fps-$tag.log
  $PY -c "import json;s=json.load(open('/tmp/fps-$tag/summary.json'));print({k:s.get(k) for k in ('fps','master_cpu_share','master_cpu_ms_per_gradient','gradients')}); print(s.get('master_cpu_ms_per_gradient_by_phase'))"
done
cd /work/main && PYTHONPATH=/work/main $PY -m envs.bench --repeat 4 --frames 3000 --profile | head -30
echo "=== one pass against flip + pygame smoothscale, new code, scripted actions"
cd /work/main && PYTHONPATH=/work/main $PY /tmp/onepass.py
echo "=== drawing: spans found once (new) against three times (456e971), driving frames"
cd /work/main && PYTHONPATH=/work/main $PY /tmp/spans_micro.py
echo "=== page faults per rollout and gradient, without and with keep_freed_memory"
cd /work/main && for m in none mt none mt; do PYTHONPATH=/work/main $PY /tmp/pf.py $m; done
