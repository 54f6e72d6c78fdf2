#!/usr/bin/env bash
# The locomotion experiment: train MoGlow, the fixed-length Glow and both LSTM baselines on the same data,
# then evaluate all of them (and the real data) on the test split.
#
#   experiments/locomotion/run.sh                 # the recipe: preset small (4,500 steps; MoGlow about an hour on 2 CPU cores)
#   PRESET=paper experiments/locomotion/run.sh    # the paper's sizes, for a GPU
#   STEPS=1200 experiments/locomotion/run.sh      # a shorter run (the README says which was used)
set -euo pipefail
cd "$(dirname "$0")/../.."
./scripts/setup >/dev/null
PRESET="${PRESET:-small}"
OUT="${OUT:-outputs/locomotion-$PRESET}"
DATA="${MOGLOW_DATA:-../shared/data/bandai-locomotion}"
EXTRA=()
[ -n "${STEPS:-}" ] && EXTRA+=(--set "steps=$STEPS")
mkdir -p "$OUT"
# The commit that produced the results (a dirty tree is marked, so the README can say so).
{ git rev-parse HEAD; git diff --quiet HEAD -- src experiments || echo "uncommitted changes"; } > "$OUT/commit.txt"
for model in moglow lstm_gauss lstm_mse fixed; do
  frames=70; [ "$model" = fixed ] && frames=64
  if [ -f "$OUT/$model/config.json" ]; then resume=(--resume); else resume=(); fi
  .venv/bin/moglow-jax train --quiet --preset "$PRESET" --model-type "$model" --data "$DATA" --run "$OUT/$model" \
      --set window_frames=$frames "${EXTRA[@]}" "${resume[@]}"
done
.venv/bin/moglow-jax evaluate --runs "$OUT/moglow" "$OUT/fixed" "$OUT/lstm_gauss" "$OUT/lstm_mse" --data "$DATA" \
    --split test --samples 3 --max-clips "${EVAL_CLIPS:-40}" --out "$OUT/eval"
.venv/bin/moglow-jax sample --run "$OUT/moglow" --out "$OUT/sample" --path figure-eight --frames 400 --temperature 0.8
echo "results: $OUT/eval/report.md, sample: $OUT/sample/sample.gif"
