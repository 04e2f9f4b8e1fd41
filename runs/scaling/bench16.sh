#!/bin/bash
# The 16-core scaling benchmark, prepared to run once, in under 10 minutes, where 16 cores are at hand: the real
# trainer with the default config (which chooses its settings from the worker count) against the same workers
# rolling out with no master, at 1, 2, 4, 8 and 15 workers, then rank 0 alone and the worker count where it
# saturates (a3c/bench/scaling.py). On fewer cores it measures oversubscription, not scaling.
# Run from the repository root: bash runs/scaling/bench16.sh [OUT], OUT a new folder (runs/scaling/16core);
# the console goes to OUT.txt beside it. WORKERS="1 2" SECONDS_EACH=5 make a smoke test of it.
set -euo pipefail
out=${1:-runs/scaling/16core}
py=${A3C_PYTHON:-.venv/bin/python}
read -r -a workers <<< "${WORKERS:-1 2 4 8 15}"
{
    echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | xargs)"  # a3c.bench.scaling prints the core count
    echo "commit: $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
    timeout 570 "$py" -m a3c.bench.scaling --workers "${workers[@]}" --seconds "${SECONDS_EACH:-30}" --gradients 2000 --out "$out"
} 2>&1 | tee "$out.txt"
