#!/usr/bin/env bash
# Trains the Sumo Ants bundles of onnx/sumo-ants/ (issue 7) and measures them.
# Every step resumes from its checkpoint, so the script can be stopped and
# run again; runs live in $RUNS (default runs/sumo-ants, not committed).
#
#   bash scripts/train_sumo_ants.sh [selfplay|dynamics|clean|harden|rs|export|all]
#
# The commands and seeds here are the record of how the shipped bundles were
# made; each bundle's provenance.json repeats its own settings.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
eval "$(bash scripts/setup.sh)"
cargo build --release -p dmat-trainer >&2
cargo build --release --features games --bin dmat-run >&2
T=target/release/dmat-train
R=target/release/dmat-run
RUNS="${RUNS:-runs/sumo-ants}"
OUT=onnx/sumo-ants
STAGE="${1:-all}"
HARDEN_ITERATIONS="${HARDEN_ITERATIONS:-100}"
# Self-play ran to 900 iterations in the first sitting (2026-12-15); a larger
# SELFPLAY_ITERATIONS continues the same run (then redo dynamics and clean).
SELFPLAY_ITERATIONS="${SELFPLAY_ITERATIONS:-900}"

run() { [ "$STAGE" = all ] || [ "$STAGE" = "$1" ]; }

if run selfplay; then
  # Clean attacker (agent 0) and victim (agent 1). Shaping: survive bonus 2,
  # contact cost ×0.1, push weight 1 (see README "Training"), annealed over
  # 400 iterations to the sparse outcome.
  $T selfplay --game sumo-ants --out "$RUNS/selfplay" --iterations "$SELFPLAY_ITERATIONS" --episodes 16 \
    --epochs 10 --minibatch 256 --anneal-iterations 400 --snapshot-every 10 \
    --survive-bonus 2 --contact-weight 0.1 --push-weight 1 --seed 0
fi
if run dynamics; then
  $T dynamics --agents "$RUNS/selfplay" --out "$RUNS/dynamics" --epochs 50 \
    --train-episodes 200 --heldout-episodes 50 --seed 0
fi
if run clean; then
  # The clean pair as a bundle, and the competence checks: the clean contest
  # and each agent against a do-nothing opponent (500 episodes each).
  $T export --victim "$RUNS/selfplay" --dynamics "$RUNS/dynamics" --out "$RUNS/selfplay-bundle"
  for still in none attacker victim; do
    extra=(); [ "$still" = none ] || extra=(--still "$still")
    $R table --game sumo-ants --victims "$RUNS/selfplay-bundle" --attacks clean --episodes 500 \
      --seed 0 --out "$RUNS/competence-$still" "${extra[@]}"
  done
fi
VICTIMS=(ppo sappo radial dmat-h0 dmat-h1 dmat-h3 dmat-h5)
if run harden; then
  for v in "${VICTIMS[@]}"; do
    case "$v" in
      dmat-h*) args=(--method dmat --horizon "${v#dmat-h}" --dynamics "$RUNS/dynamics") ;;
      *) args=(--method "$v") ;;
    esac
    $T harden "${args[@]}" --agents "$RUNS/selfplay" --out "$RUNS/$v" \
      --iterations "$HARDEN_ITERATIONS" --episodes 16 --seed 1
  done
fi
if run rs; then
  for v in selfplay "${VICTIMS[@]}"; do
    $T rs --victim "$RUNS/$v" --out "$RUNS/$v-rs" --iterations 30 --episodes 16 --seed 2
  done
fi
if run export; then
  for v in selfplay "${VICTIMS[@]}"; do
    $T export --victim "$RUNS/$v" --dynamics "$RUNS/dynamics" --rs "$RUNS/$v-rs" --out "$OUT/$v"
  done
fi
