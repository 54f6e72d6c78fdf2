#!/usr/bin/env bash
# The paper's table, automated: the naturalness judge (and the motion metrics) on the test split for real motion
# (the judge's sanity rows), MoGlow (`cpu`, `demo`), the fixed-length model, the LSTM baselines and "Bad" (the
# `cpu` run's 500-step checkpoint), at the default temperature (0.3) and at 1.0.
#
#   RUNS=~/runs experiments/naturalness/table.sh        # runs trained as experiments/naturalness/README.md says
set -euo pipefail
cd "$(dirname "$0")/../.."
RUNS="${RUNS:-$HOME/runs}"
OUT="${OUT:-$RUNS/naturalness/test}"
SPLIT="${SPLIT:-test}"
for t in 0.3 1.0; do
  .venv/bin/moglow-jax evaluate --runs "$RUNS/cpu" "$RUNS/demo" "$RUNS/fixed" "$RUNS/lstm_gauss" "$RUNS/lstm_mse" \
      "$RUNS/cpu@500" --split "$SPLIT" --samples 3 --temperature "$t" --naturalness --out "$OUT/T$t"
done
