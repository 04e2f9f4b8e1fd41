#!/bin/bash
# Micro-benchmarks and the expert's tuning checks behind figures in runs/EXPERIMENTS.md (2026-12-15 entries on
# the car's vertices, several envs per worker, and a3c.expert) and the closing note on rank 0's polling.
# From the repository root: bash runs/baseline/micro-2026-12-15/run.sh > runs/baseline/micro-2026-12-15/run.txt
set -e
D=runs/baseline/micro-2026-12-15
PY=.venv/bin/python
export SDL_VIDEODRIVER=dummy PYTHONPATH=$(pwd) OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
echo "=== the car's drawing, one state, stock against envs/car.py (and pixel identity over 90 frames)"
$PY $D/car_draw.py 2>&1 | grep -v pygame-ce
echo "=== the network's forward pass on a batch of 1, 2, 4, 8 observations (ms per call, per observation)"
$PY $D/batched_act.py
echo "=== rank 0's polling: CPU per poll with no message coming, and its parts"
.venv/bin/mpirun -n 1 $PY $D/poll.py
echo "=== the expert without and with the way back to a skipped tile, seeds 2,000,000-2,000,039"
for a in "" "back_for=12 back_speed=8" "back_for=12 back_speed=5"; do
  echo "settings: ${a:-default}"; $PY $D/expert_harness.py 2000000 40 continuous $a 2>&1 | grep -v pygame-ce | head -1
done
echo "=== the discretised expert on the 20 tuning seeds (today's dithered mapping)"
for a in "" "lookahead=20 steer_gain=1.0"; do
  for rep in 4 1; do
    echo "settings: ${a:-default}, repeat $rep"; REP=$rep $PY $D/expert_harness.py 1000000 20 discrete $a 2>&1 | grep -v pygame-ce | head -1
  done
done
