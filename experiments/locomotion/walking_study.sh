#!/usr/bin/env bash
# The walking study's training runs (each resumable: rerun the script to continue where it stopped).
#
#   experiments/locomotion/walking_study.sh main    # the `cpu` recipe with the carry weighted by the previous contact, to STEPS (default 15,000)
#   experiments/locomotion/walking_study.sh main-no-carry    # the same without the foot carry (the recipe before it)
#   experiments/locomotion/walking_study.sh main-either    # the `cpu` recipe with the contact read clipped (before `level`), to STEPS (default 4,500)
#   experiments/locomotion/walking_study.sh main-level    # the `cpu` recipe with whole windows (the contact read against its level), to STEPS (default 4,500)
#   experiments/locomotion/walking_study.sh main-pad    # the same, trained on the clips shorter than a window too (min_window_frames=30)
#   experiments/locomotion/walking_study.sh main-pad-ends    # and the 12 frames at each end of every clip left out of the loss: the `cpu` preset
#                                                            # as it is now, to STEPS (default 4,500; the preset keeps its 1,500-step checkpoint)
#   experiments/locomotion/walking_study.sh main-pad-ends-reflect    # the same with the root's tracks extended at a clip's ends by point
#                                                                    # reflection about their trend (root_ends=reflect), to STEPS (default 1,500)
#   experiments/locomotion/walking_study.sh rows    # one 1,500-step run per setting of the study table
#   experiments/locomotion/walking_study.sh rows base lookahead    # only the rows named
#
# The rows use ROW_PRESET (default demo: K 4, H 64, about 3x cheaper than cpu, so that a row fits beside the main
# run on a 2-core machine); every row differs from the first (`base`: MoGlow's control and the contacts) in one
# setting. The rows measured before the presets had the foot carry were trained without it (what `no_carry` sets),
# and those measured before the `demo` preset weighted it by either frame's contact with the previous frame's.
# A run resumed with a larger STEPS trains on from where it stopped (the same as a run started that long).
# Runs go to $RUNS (default ~/runs/walking). The rows are then scored by experiments/locomotion/walking_eval.py.
set -euo pipefail
cd "$(dirname "$0")/../.."
./scripts/setup >/dev/null
RUNS="${RUNS:-$HOME/runs/walking}"
DATA="${MOGLOW_DATA:-../shared/data/bandai-locomotion}"
mkdir -p "$RUNS"
train() {  # preset, name, then --set arguments
  local preset="$1" name="$2"; shift 2
  local resume=(); [ -f "$RUNS/$name/config.json" ] && resume=(--resume)
  .venv/bin/moglow-jax train --quiet --preset "$preset" --data "$DATA" --run "$RUNS/$name" --cpu-devices "${CPU_DEVICES:-auto}" \
      --set checkpoint_every=500 --set keep_checkpoints=100 "$@" "${resume[@]}"
}
case "${1:-rows}" in
  main) train cpu main-carry_acceleration --set steps="${STEPS:-15000}" --set foot_carry_weight=previous --set min_window_frames=0 --set clip_end_frames=0 ;;
  main-no-carry) train cpu main --set steps="${STEPS:-15000}" --set foot_carry=false --set min_window_frames=0 --set clip_end_frames=0 ;;
  main-either) train cpu main-carry_either --set steps="${STEPS:-4500}" --set foot_carry_weight=either --set foot_carry_contact=clipped --set min_window_frames=0 --set clip_end_frames=0 ;;
  main-level) train cpu main-carry_level --set steps="${STEPS:-4500}" --set foot_carry_weight=either --set foot_carry_contact=level --set min_window_frames=0 --set clip_end_frames=0 ;;
  main-pad) train cpu main-pad --set steps="${STEPS:-4500}" --set min_window_frames=30 --set clip_end_frames=0 ;;
  main-pad-ends) train cpu main-pad_ends --set steps="${STEPS:-4500}" --set min_window_frames=30 --set clip_end_frames=12 ;;
  main-pad-ends-reflect) train cpu main-pad_ends_reflect --set steps="${STEPS:-1500}" --set min_window_frames=30 --set clip_end_frames=12 --set root_ends=reflect ;;
  rows)
    P="${ROW_PRESET:-demo}"
    shift
    declare -A ROW=(
      [base]=""
      [dropout]="--set dropout=0.7"
      [lstm]="--set network=lstm --set num_layers=2"
      [no_contacts]="--set foot_contacts=false"
      [previous_control]="--set foot_contacts=false --set root_sigma_s=0 --set heading_sigma_s=0.125"
      [lookahead]="--set lookahead=5"
      [smoother_control]="--set root_sigma_s=0.5 --set heading_sigma_s=0.5"
      [no_carry]="--set foot_carry=false"
      [carry_acceleration]="--set foot_carry_swing=acceleration"
      [carry_current]="--set foot_carry_weight=current"
      [carry_either]="--set foot_carry_weight=either"
      [carry_both]="--set foot_carry_weight=both"
      [pad]="--set min_window_frames=30"
      [pad_ends]="--set min_window_frames=30 --set clip_end_frames=12"
      [ends]="--set clip_end_frames=12"
      [planted_half]="--set foot_carry_planted_factor=0.5"
      [planted_double]="--set foot_carry_planted_factor=2"
      [contact_level]="--set foot_carry_contact=level"
      [reflect]="--set root_ends=reflect"
      [pad_reflect]="--set min_window_frames=30 --set root_ends=reflect"
      [pad_ends_reflect]="--set min_window_frames=30 --set clip_end_frames=12 --set root_ends=reflect"
      [pad_ends_counted_normaliser]="--set min_window_frames=30 --set clip_end_frames=12 --set normaliser_frames=counted"
    )
    names=("$@"); [ ${#names[@]} -eq 0 ] && names=(base no_carry dropout lstm no_contacts previous_control lookahead smoother_control)
    for name in "${names[@]}"; do
      [ -n "${ROW[$name]+x}" ] || { echo "unknown row '$name' (rows: ${!ROW[*]})" >&2; exit 2; }
      # shellcheck disable=SC2086  # the row's settings are words
      train "$P" "$P-$name" --set steps=1500 ${ROW[$name]}
    done
    ;;
  *) echo "usage: $0 main|main-no-carry|main-either|main-level|main-pad|main-pad-ends|main-pad-ends-reflect|rows" >&2; exit 2 ;;
esac
