#!/bin/bash
# The expert's scores (runs/EXPERIMENTS.md, "a3c.expert"), from the repository root: bash runs/baseline/expert/evaluate.sh [--fast]
# --fast scores on FastCarRacing-v0, whose returns equal stock CarRacing-v3's for the same seeds and actions.
set -e
py=${PYTHON:-.venv/bin/python}
$py -m a3c.evaluate --expert continuous --episodes 100 --json runs/baseline/expert/continuous-test.json "$@"
$py -m a3c.evaluate --expert continuous --episodes 100 --seed 2000000 --json runs/baseline/expert/continuous-2000000.json "$@"
$py -m a3c.evaluate --expert discrete --episodes 100 --json runs/baseline/expert/discrete-test.json "$@"
