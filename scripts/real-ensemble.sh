#!/usr/bin/env bash
# The real ensemble of issue 14, end to end: training data, ten members (seeds 0–9), the held-out split, and the
# paper's tables on it. Each stage skips what is already there, so a rerun continues.
#
#   scripts/real-ensemble.sh [WORK_DIR]        (default: out/real-ensemble)
#
# Stages: data (synth train_pbr + held-out test), train (two streams of five members, one thread each: on this
# 2-core machine that is 1.3× the throughput of one stream on two threads), eval (infer without refinement, with
# refinement, with depth refinement; a freshly initialised member as the baseline; paper-table; loss curves).
# Set STAGES="data train eval" to pick. The shipped members in assets/members are the train stage's output
# (member.safetensors of each run), copied by hand: `cp W/members/member_sK/member.safetensors
# assets/members/member_sK.safetensors`.
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-out/real-ensemble}
STAGES=${STAGES:-data train eval}
BIN=${POSEMBLE:-target/release/posemble}
MODELS=assets/models/tless_like
[ -x "$BIN" ] || cargo build --release --bin posemble
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp/posemble-xdg}
mkdir -p "$XDG_RUNTIME_DIR" "$W"

# Every member's settings (README "The shipped real ensemble" has the reasoning).
TRAIN_ARGS=(--width 0.125 --siren-hidden 64 --res 64 --batch 8 --steps 1200 --n-pos 256 --n-neg 256 --warmup 50
  --lr-cnn 1e-3 --lr-mlp 3e-4)
# Inference on the held-out split: GT crops at the training crop side, the quick estimator sizes.
INFER_ARGS=(--dataset "$W/heldout" --gt-crops --res 64 --quick --nets-backend auto)

stage() { [[ " $STAGES " == *" $1 "* ]]; }

if stage data; then
  [ -d "$W/train" ] || "$BIN" synth --split train_pbr --scenes 10 --images 100 --seed 1 --width 320 --height 240 \
    --out "$W/train" > "$W/synth-train.json"
  [ -d "$W/heldout" ] || "$BIN" synth --split test --scenes 2 --images 6 --seed 1001 --width 320 --height 240 \
    --out "$W/heldout" > "$W/synth-heldout.json"
fi

train_stream() {
  for s in "$@"; do
    local out="$W/members/member_s$s"
    [ -f "$out/member.safetensors" ] && continue
    rm -rf "$out"
    RAYON_NUM_THREADS=1 "$BIN" train --dataset "$W/train" --models "$MODELS" --out "$out" --seed "$s" "${TRAIN_ARGS[@]}" \
      > "$W/members/member_s$s.json"
  done
}

if stage train; then
  mkdir -p "$W/members"
  train_stream 0 2 4 6 8 &
  train_stream 1 3 5 7 9 &
  wait
fi

if stage eval; then
  E="$W/eval"
  mkdir -p "$E/weights"
  for s in 0 1 2 3 4 5 6 7 8 9; do
    cp "$W/members/member_s$s/member.safetensors" "$E/weights/member_s$s.safetensors"
  done
  "$BIN" loss-plot "$W"/members/member_s{0,1,2,3,4,5,6,7,8,9} --out "$E/members_loss.png" > "$E/loss-plot.json"
  # The baseline: member 0's starting point (the trainer's own initialisation), untrained.
  [ -f "$E/fresh/member_00.safetensors" ] || "$BIN" init-ensemble --members 1 --objects 3 --seed 0 --width 0.125 --siren-hidden 64 \
    --out "$E/fresh" > /dev/null
  for r in unrefined refined; do
    x=(); [ "$r" = unrefined ] && x=(--no-refine)
    "$BIN" infer "${INFER_ARGS[@]}" --weights "$E/fresh" "${x[@]}" --out "$E/run_fresh_$r" > "$E/run_fresh_$r.json"
  done
  # The queries do not depend on refinement: the query-model calibration runs once, with the unrefined run.
  "$BIN" infer "${INFER_ARGS[@]}" --weights "$E/weights" --no-refine --out "$E/run_unrefined" > "$E/run_unrefined.json"
  "$BIN" infer "${INFER_ARGS[@]}" --weights "$E/weights" --no-query-calibration --out "$E/run_refined" \
    > "$E/run_refined.json"
  "$BIN" infer "${INFER_ARGS[@]}" --weights "$E/weights" --no-query-calibration --depth --out "$E/run_depth" \
    > "$E/run_depth.json"
  for r in unrefined refined depth; do
    "$BIN" paper-table --dataset "$W/heldout" --members "$E/run_$r/members" --ensemble "$E/run_$r/ensemble_mean.csv" \
      --out "$E/paper_$r" > "$E/paper_$r.json"
  done
fi
