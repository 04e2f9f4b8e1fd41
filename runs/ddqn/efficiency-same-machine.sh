#!/bin/bash
# Issue 17's side by side: frames and wall-clock minutes to each moving-average target for one hour of
# `--algo ddqn` and one hour of the A3C default, run one after the other on one machine by
# `python -m a3c.bench.sb3 --minutes 60 --episodes 100 --methods a3c ddqn`, beside the Double DQN hour and the A3C
# default hour of earlier days (other 2-core machines) and runs/reference/'s recipe. Run from the repository root.
.venv/bin/python -m a3c.tools.efficiency \
  --run w2-ddqn-1225-seed1=runs/ddqn/bench-60min-same-machine/ddqn \
  --run w2-a3cdefault-1225-seed1=runs/ddqn/bench-60min-same-machine/a3c \
  --run w2-ddqn-1218-seed1=runs/ddqn/bench-60min/ddqn \
  --run w2-a3cdefault-1214-seed3=runs/baseline/reference-1h \
  --run w2-a3creference-seed2=runs/reference \
  --targets 300 500 700 800 --drop-after 700 --minutes \
  --json runs/ddqn/efficiency-same-machine.json "$@" > runs/ddqn/efficiency-same-machine.txt
cat runs/ddqn/efficiency-same-machine.txt
