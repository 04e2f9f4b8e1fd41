#!/bin/bash
# Rank 0 testing every gradient for non-finite elements itself (commit 02469b7) against the worker testing
# the bytes it sends and marking them (f29ece0), side by side in real 2-worker training:
#   bash runs/baseline/rank0-sender-check/measure.sh > runs/baseline/rank0-sender-check/measure.txt   (from the repository root)
exec bash runs/baseline/rank0_side_by_side.sh 02469b7 f29ece0
