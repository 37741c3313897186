#!/usr/bin/env bash
# Trains the You Shall Not Pass bundles of onnx/you-shall-not-pass/, in
# stages, as humanoids need: the runner (agent 0) learns to walk to the line
# against a do-nothing blocker, then the blocker (agent 1) learns to stand
# and block against that runner, then both play each other. Every stage
# resumes from its checkpoint, so the script can be stopped and run again;
# runs live in $RUNS (default runs/you-shall-not-pass, committed without the
# per-iteration rollout bundles, so a fresh machine resumes them).
#
#   bash scripts/train_you_shall_not_pass.sh [STAGE...]   (default: all)
#   STAGE: walk all
#
# The commands and seeds here are the record of how the shipped bundles
# were made; each bundle's provenance.json repeats its own settings.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
eval "$(bash scripts/setup.sh)"
cargo build --release -p dmat-trainer >&2
T=target/release/dmat-train
RUNS="${RUNS:-runs/you-shall-not-pass}"
STAGES=("${@:-all}")
WALK_ITERATIONS="${WALK_ITERATIONS:-3000}"

run() {
  local s
  for s in "${STAGES[@]}"; do [ "$s" = all ] || [ "$s" = "$1" ] && return 0; done
  return 1
}

if run walk; then
  # The runner alone (--learners attacker) against a do-nothing blocker
  # (--still-opponents 1), on MuJoCo Humanoid's locomotion reward: 1.25 ×
  # the torso's forward velocity + 5 per step standing − the game's control
  # and contact costs, with the game's own task term off (--task-weight 0:
  # its −distance to the line, ≈ −5 per step at the start, pays a runner
  # that cannot walk yet to fall at once). A torso below 0.9 (of 1.32 at
  # the start) ends the episode as a loss (--fall-z 0.9); crossing the line
  # pays 100 and the standing bonus of the steps left (--survive-win), so
  # crossing early never costs. Dense weight 1 throughout; σ ≈ 0.14 at the
  # start (--init-log-std -2); 32 episodes per iteration. Seed 1.
  $T selfplay --game you-shall-not-pass --out "$RUNS/walk" --iterations "$WALK_ITERATIONS" \
    --episodes 32 --epochs 10 --minibatch 512 --learners attacker --still-opponents 1 \
    --task-weight 0 --forward 1.25 --survive-bonus 5 --survive-win --fall-z 0.9 \
    --init-log-std -2 --anneal-iterations 1000000000 --sparse-scale 0.1 --snapshot-every 100 \
    --seed 1
fi
