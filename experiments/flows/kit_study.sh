#!/usr/bin/env bash
# The flow kit on MoGlow: spline couplings and Student-t bases against the affine coupling and the Gaussian base.
#
#   experiments/flows/kit_study.sh          # one 1,500-step run per row into $RUNS (default ~/runs/kit), resumable
#   experiments/flows/kit_study.sh held_out # the same three flows trained without one style (HELD_OUT, elderly)
#
# Every row is the `base` row of the walking study as it was before the foot carry (ROW_PRESET, default demo: MoGlow's
# control and the contacts, foot_carry=false, seed 0) with one setting changed; that row itself is ~/runs/walking/demo-base (experiments/locomotion/walking_study.sh
# rows). Scored with experiments/locomotion/walking_eval.py on the validation split.
set -euo pipefail
cd "$(dirname "$0")/../.."
./scripts/setup >/dev/null
RUNS="${RUNS:-$HOME/runs/kit}"
DATA="${MOGLOW_DATA:-../shared/data/bandai-locomotion}"
P="${ROW_PRESET:-demo}"
mkdir -p "$RUNS"
train() {  # name, then --set arguments
  local name="$1"; shift
  local resume=(); [ -f "$RUNS/$name/config.json" ] && resume=(--resume)
  .venv/bin/moglow-jax train --quiet --preset "$P" --data "$DATA" --run "$RUNS/$name" --cpu-devices "${CPU_DEVICES:-auto}" \
      --set steps=1500 --set checkpoint_every=500 --set keep_checkpoints=100 --set foot_carry=false "$@" "${resume[@]}"
}
SPLINE=(--set transformer=spline --set spline_bins=8 --set spline_bound=4.0)
case "${1:-rows}" in
  rows)
    train "$P-spline" "${SPLINE[@]}"
    train "$P-student_t3" --set base=student_t --set base_df=3
    train "$P-student_t10" --set base=student_t --set base_df=10
    ;;
  held_out)  # scored by experiments/flows/held_out_style.py --style "$HELD_OUT"
    H=(--set held_out_styles="${HELD_OUT:-elderly}")
    train "$P-held_out-affine" "${H[@]}"
    train "$P-held_out-spline" "${H[@]}" "${SPLINE[@]}"
    train "$P-held_out-student_t3" "${H[@]}" --set base=student_t --set base_df=3
    ;;
  *) echo "usage: $0 [rows|held_out]" >&2; exit 2 ;;
esac
