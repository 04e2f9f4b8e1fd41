#!/bin/bash
# Replay the moments before a collapse: continue one saved state (weights and optimizer state, guard off) for a
# fixed number of frames, with other worker seeds and options. Run from the repository root:
#   bash runs/scaling/replay.sh BASE_RUN CHECKPOINT NAME FRAMES RANKS [options]
# e.g. bash runs/scaling/replay.sh runs/scaling/w2-advnorm-seed1 best.pt relu-seed2 100000 3 --seed 2 \
#        --lr-schedule constant --lr 8.3e-4
# The replay lives in runs/scaling/replay/NAME, resumed from a copy of BASE_RUN/checkpoints/CHECKPOINT. Use a
# constant lr at the value the base run had there: the linear schedule would anneal to 0 at the replay's end.
set -e
base=$1; ckpt=$2; name=$3; frames=$4; n=$5; shift 5
dir=runs/scaling/replay/$name
[ -e "$dir" ] && { echo "replay.sh: $dir already exists" >&2; exit 2; }
mkdir -p "$dir/checkpoints"
cp "$base/checkpoints/$ckpt" "$dir/checkpoints/last.pt"
.venv/bin/python - "$base/config.json" "$dir" <<'PY'
import json, sys
saved = json.load(open(sys.argv[1]))
saved["config"]["run_dir"], saved["resumes"] = sys.argv[2], []
json.dump(saved, open(sys.argv[2] + "/config.json", "w"), indent=2)
PY
start=$(.venv/bin/python -c "import sys; from a3c.checkpoint import load; print(load(sys.argv[1])['frames'])" "$dir/checkpoints/last.pt")
setsid nohup ./mpirun.sh -n "$n" --resume "$dir" --collapse-drop 0 --total-frames $((start + frames)) "$@" \
  > "runs/scaling/replay/$name.log" 2>&1 &
