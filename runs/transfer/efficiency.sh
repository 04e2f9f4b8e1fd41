#!/bin/bash
# Issue 16's comparison: frames and wall-clock minutes to each moving-average target for A3C with
# runs/reference/'s options from scratch (its two seeds) and from pretrained networks, the pretraining's frames
# and seconds charged to the runs that start from it (config.json's init_from). Run from the repository root.
# The seed-3 pretrained run was stopped at 30 minutes and the frozen stock-colour one at 24, for their frames to
# 800: their scores are at their stops.
.venv/bin/python -m a3c.tools.efficiency \
  --run w2-scratch-seed2=runs/reference \
  --run w2-scratch-seed3=runs/scaling/w2-1h-lstm-skip3-seed3 \
  --run w2-initrandomfreeze-seed2=runs/transfer/w2-1h-lstm-skip3-initrandom-freeze-seed2 \
  --run w2-initsoft-seed2=runs/transfer/w2-1h-lstm-skip3-initsoft-seed2 \
  --run w2-initsoft-seed3=runs/transfer/w2-lstm-skip3-initsoft-seed3 \
  --run w2-initsoftfreeze-seed2=runs/transfer/w2-lstm-skip3-initsoft-freeze-seed2 \
  --targets 100 300 600 800 900 --drop-after 700 --minutes \
  --json runs/transfer/efficiency.json "$@" > runs/transfer/efficiency.txt
cat runs/transfer/efficiency.txt
