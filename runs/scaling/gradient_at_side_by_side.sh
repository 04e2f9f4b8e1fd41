#!/bin/bash
# --gradient-at acting against latest side by side: real training with the policy frozen (--lr 1e-12, so both
# drive the same policy and draw the same kind of frames), the two alternating ROUNDS times in one run of this
# script on the idle machine. Each line: the option, then summary.json's frames/s, mean lag, rank 0's CPU per
# gradient (requests included) and its share of a core.
#   bash runs/scaling/gradient_at_side_by_side.sh RANKS [ROUNDS] > OUT.txt   (from the repository root)
set -euo pipefail
ranks=$1; rounds=${2:-3}; frames=${FRAMES:-30000}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for round in $(seq "$rounds"); do
    for at in acting latest; do
        ./mpirun.sh -n "$ranks" --run-dir "$tmp/$round-$at" --total-frames "$frames" --collapse-drop 0 --seed 5 \
            --lr 1e-12 --lr-schedule constant --gradient-at "$at" > "$tmp/$round-$at.log" 2>&1
        .venv/bin/python - "$tmp/$round-$at/summary.json" "$round" "$at" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(json.dumps({
    "round": int(sys.argv[2]), "gradient_at": sys.argv[3], "gradients": s["gradients"], "fps": round(s["fps"], 1),
    "lag_mean": round(s["lag_mean"], 2), "cpu_ms_per_gradient_handling": round(s["master_cpu_ms_per_gradient"], 3),
    "cpu_ms_per_gradient_all": round(s["master_cpu_ms_per_gradient_all"], 3),
    "cpu_share": round(s["master_cpu_share"], 4),
}))
PY
    done
done
