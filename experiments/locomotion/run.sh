#!/usr/bin/env bash
# The locomotion experiment: train MoGlow, the fixed-length Glow and both LSTM baselines on the same data,
# choose MoGlow's sampling temperature on the validation split, then evaluate every model (and the real data)
# on the test split at that temperature and at 1.0.
#
#   experiments/locomotion/run.sh                         # the recipe: MoGlow `cpu`, baselines `small`
#   PRESET=paper BASELINE_PRESET=paper experiments/locomotion/run.sh   # the paper's sizes, for a GPU
#   STEPS=1200 experiments/locomotion/run.sh              # a shorter run (the README says which was used)
set -euo pipefail
cd "$(dirname "$0")/../.."
./scripts/setup >/dev/null
PRESET="${PRESET:-cpu}"
BASELINE_PRESET="${BASELINE_PRESET:-small}"
OUT="${OUT:-outputs/locomotion-$PRESET}"
DATA="${MOGLOW_DATA:-../shared/data/bandai-locomotion}"
EXTRA=()
[ -n "${STEPS:-}" ] && EXTRA+=(--set "steps=$STEPS")
mkdir -p "$OUT"
# The commit that produced the results (a dirty tree is marked, so the README can say so).
{ git rev-parse HEAD; git diff --quiet HEAD -- src experiments || echo "uncommitted changes"; } > "$OUT/commit.txt"
for model in moglow lstm_gauss lstm_mse fixed; do
  preset="$BASELINE_PRESET"; [ "$model" = moglow ] && preset="$PRESET"
  frames=70; [ "$model" = fixed ] && frames=64
  if [ -f "$OUT/$model/config.json" ]; then resume=(--resume); else resume=(); fi
  .venv/bin/moglow-jax train --quiet --preset "$preset" --model-type "$model" --data "$DATA" --run "$OUT/$model" \
      --set window_frames=$frames "${EXTRA[@]}" "${resume[@]}"
done
# Temperature on the validation split (all 95 clips), for MoGlow and the fixed-length model.
.venv/bin/python experiments/locomotion/study.py --runs "$OUT/moglow" "$OUT/fixed" --data "$DATA" \
    --temperatures 0 0.25 0.5 0.75 1.0 --out "$OUT/temperature_val"
T="${TEMPERATURE:-$(.venv/bin/python - "$OUT/temperature_val/study.json" <<'EOF'
import json, sys
rows = [r for r in json.load(open(sys.argv[1]))["rows"] if r["run"] == "moglow" and r["temperature"] > 0]
# The lowest Frechet kinetic distance among positive temperatures (diversity must stay above zero).
print(min(rows, key=lambda r: r["frechet_kinetic"])["temperature"])
EOF
)}"
echo "temperature chosen on validation: $T"
for t in "$T" 1.0; do
  .venv/bin/moglow-jax evaluate --runs "$OUT/moglow" "$OUT/fixed" "$OUT/lstm_gauss" "$OUT/lstm_mse" --data "$DATA" \
      --split test --samples 3 --max-clips "${EVAL_CLIPS:-40}" --temperature "$t" --out "$OUT/eval_T$t"
done
for path in figure-eight stop-and-go; do
  .venv/bin/moglow-jax sample --run "$OUT/moglow" --out "$OUT/sample_$path" --path "$path" --frames 400 --temperature "$T" --bvh
done
echo "results: $OUT/eval_T$T/report.md, $OUT/eval_T1.0/report.md; samples: $OUT/sample_*/sample.gif"
