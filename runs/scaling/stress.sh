#!/bin/bash
# The quick collapse screen: start a 2-worker run from the shipped reference network with a fresh optimizer
# (--init-from), guard off, constant lr 6e-4 (the linear schedule's value about 2.4 M frames into a default
# run), and watch whether the policy that scored 885 keeps driving. Run from the repository root:
#   bash runs/scaling/stress.sh NAME FRAMES [options]     e.g. bash runs/scaling/stress.sh e4-seed2 200000 --seed 2 --envs-per-worker 4
# The run lives in runs/scaling/stress/NAME (its checkpoints are not evidence: delete them before committing).
name=$1; frames=$2; shift 2
dir=runs/scaling/stress/$name
[ -e "$dir" ] && { echo "stress.sh: $dir already exists" >&2; exit 2; }
mkdir -p runs/scaling/stress
setsid nohup ./mpirun.sh -n 3 --run-dir "$dir" --init-from runs/baseline/reference-1h/model.pt --collapse-drop 0 \
  --lr-schedule constant --lr 6e-4 --log-interval 5 --total-frames "$frames" "$@" > "$dir.log" 2>&1 &
