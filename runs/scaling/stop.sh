#!/bin/bash
# Stop a run started by launch.sh, replay.sh or stress.sh in order: SIGTERM to its ./mpirun.sh only, which asks
# every rank to write last.pt and summary.json and leave. (A pattern that also matches mpirun's own process
# sends it the TERM that it answers by killing every rank at once: no summary.json.)
#   bash runs/scaling/stop.sh RUN_DIR          e.g. bash runs/scaling/stop.sh runs/scaling/w2-envs4-seed2
pkill -TERM -f "mpirun.sh -n [0-9]+ (--run-dir|--resume) $1( |$)" || { echo "stop.sh: no run in $1" >&2; exit 1; }
