#!/bin/bash
# Rank 0 in two commits side by side: real 2-worker training on the idle 2-core machine, the two alternating
# five times in one run of this script, each in a temporary worktree of its commit. Each line: the commit, then
# summary.json's fps, rank 0's CPU per gradient in all and in its phases, and its share of a core.
#   bash runs/baseline/rank0_side_by_side.sh COMMIT_A COMMIT_B > OUT.txt   (from the repository root)
set -euo pipefail
frames=${FRAMES:-30000}
commits=("$1" "$2")
root=$(pwd)
tmp=$(mktemp -d)
trap 'for c in "${commits[@]}"; do git -C "$root" worktree remove --force "$tmp/$c" 2>/dev/null || true; done; rm -rf "$tmp"' EXIT
for commit in "${commits[@]}"; do
    git worktree add --detach --quiet "$tmp/$commit" "$commit"
    ln -s "$root/.venv" "$tmp/$commit/.venv"
done
for round in 1 2 3 4 5; do
    for commit in "${commits[@]}"; do
        (cd "$tmp/$commit" && PYTHONPATH="$tmp/$commit" ./mpirun.sh -n 3 --run-dir "$tmp/runs/$round-$commit" \
            --total-frames "$frames" --collapse-drop 0 --seed 5 > "$tmp/$round-$commit.log" 2>&1)
        "$root/.venv/bin/python" - "$tmp/runs/$round-$commit/summary.json" "$round" "$commit" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
phases = {k: round(v, 3) for k, v in s["master_cpu_ms_per_gradient_by_phase"].items()}
print(json.dumps({
    "round": int(sys.argv[2]), "commit": sys.argv[3], "gradients": s["gradients"], "fps": round(s["fps"], 1),
    "rejected": s["rejected_gradients"],
    "cpu_ms_per_gradient_all": round(s["master_cpu_ms_per_gradient_all"], 3),
    "cpu_ms_per_gradient_handling": round(s["master_cpu_ms_per_gradient"], 3),
    "cpu_share": round(s["master_cpu_share"], 4), "phases": phases,
}))
PY
    done
done
