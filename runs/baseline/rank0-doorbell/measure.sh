#!/bin/bash
# Rank 0 waiting by polling (--wake poll, the way every run waited before) against the doorbell (--wake
# doorbell, the default), in real 2-worker training on the idle 2-core machine, alternating five times in one
# run of this script. Each line: the mode, then summary.json's fps, rank 0's CPU per gradient in all and in its
# phases, its wake-ups per gradient and its share of a core.
#   bash runs/baseline/rank0-doorbell/measure.sh > runs/baseline/rank0-doorbell/measure.txt   (from the repository root)
set -euo pipefail
frames=${FRAMES:-30000}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for round in 1 2 3 4 5; do
    for wake in poll doorbell; do
        ./mpirun.sh -n 3 --run-dir "$tmp/$round-$wake" --total-frames "$frames" --collapse-drop 0 --seed 5 \
            --wake "$wake" > "$tmp/$round-$wake.log" 2>&1
        .venv/bin/python - "$tmp/$round-$wake/summary.json" "$round" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
phases = {k: round(v, 3) for k, v in s["master_cpu_ms_per_gradient_by_phase"].items()}
print(json.dumps({
    "round": int(sys.argv[2]), "wake": s["wake"], "gradients": s["gradients"], "fps": round(s["fps"], 1),
    "cpu_ms_per_gradient_all": round(s["master_cpu_ms_per_gradient_all"], 3),
    "cpu_ms_per_gradient_handling": round(s["master_cpu_ms_per_gradient"], 3),
    "wakeups_per_gradient": round(s["master_wakeups_per_gradient"], 2),
    "cpu_share": round(s["master_cpu_share"], 4), "phases": phases,
}))
PY
    done
done
