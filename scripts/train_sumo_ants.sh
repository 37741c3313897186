#!/usr/bin/env bash
# Trains the Sumo Ants bundles of onnx/sumo-ants/ and measures them.
# Every step resumes from its checkpoint, so the script can be stopped and
# run again; runs live in $RUNS (default runs/sumo-ants, committed without
# the per-iteration rollout bundles, so a fresh machine resumes them).
#
#   bash scripts/train_sumo_ants.sh [STAGE...]   (default: all)
#   STAGE: selfplay warm warm2 fall pick dynamics clean harden rs export figures results all
#
# The commands and seeds here are the record of how the shipped bundles were
# made; each bundle's provenance.json repeats its own settings.
#
# Executor (dmat-train/dmat-run --backend, default auto): the runs under
# runs/sumo-ants predate the native executor and ran on ONNX Runtime; their
# checkpoints record no backend, which means ort, so every stage resumes
# them on ort (an explicit --backend native would be refused) and export
# calibrates on the victim run's ort. A run started afresh records what
# auto resolves to: native for 16 episodes, ort for the dynamics model's
# batches of 32. RESULTS.md was measured on ort; the results stage here
# (auto: native) gives the same numbers up to episodes whose outcome flips
# with float rounding; add --backend ort to reproduce it exactly.
set -euo pipefail
# The whole script is one block, read before it runs: a long stage can go on
# while the file is edited (bash otherwise reads a script as it goes).
{
cd "$(dirname "${BASH_SOURCE[0]}")/.."
eval "$(bash scripts/setup.sh)"
cargo build --release -p dmat-trainer >&2
cargo build --release -p dmat-eval --bin dmat-run >&2
T=target/release/dmat-train
R=target/release/dmat-run
RUNS="${RUNS:-runs/sumo-ants}"
# Where export, figures and results write (a staging folder while a
# regeneration is under way; the shipped bundles are onnx/sumo-ants).
OUT="${OUT:-onnx/sumo-ants}"
NOTES="${NOTES:-onnx/sumo-ants/NOTES.md}"
STAGES=("${@:-all}")
# Every hardening run stops at the first iteration whose env steps reach
# this (the same experience for every method: its episodes end when
# decided, so equal iterations were 0.42 M to 0.73 M steps).
HARDEN_ENV_STEPS="${HARDEN_ENV_STEPS:-750000}"
# Self-play ran 1069 iterations (2026-12-16, stopped there: see the warm
# stage); a larger number continues the same run.
SELFPLAY_ITERATIONS="${SELFPLAY_ITERATIONS:-1069}"
WARM_ITERATIONS="${WARM_ITERATIONS:-400}"
WARM2_ITERATIONS="${WARM2_ITERATIONS:-300}"
FALL_ITERATIONS="${FALL_ITERATIONS:-500}"
# The snapshot pair picked from the self-play run (see the pick stage).
PICK_RUN="${PICK_RUN:-selfplay-fall}"
PICK_ATTACKER="${PICK_ATTACKER:-500}"
PICK_VICTIM="${PICK_VICTIM:-390}"
# 1: the victim is the attacker snapshot PICK_VICTIM carried to seat 1.
PICK_MIRROR="${PICK_MIRROR:-}"

# The shared stages (run, harden_runs, rs_runs, export_bundles).
source scripts/hardening.sh

if run selfplay; then
  # Clean attacker (agent 0) and victim (agent 1), seed 1 (2026-12-16; the
  # seed-0 run of 2026-12-15 drifted to timeouts and was discarded, see
  # onnx/sumo-ants/NOTES.md). Shaping: survive bonus 2 (the winner is credited
  # the steps left), contact cost ×0.1, potential-based push gain 100 and
  # approach 50, annealed over 600 iterations to the sparse outcome ×0.1;
  # 30 % of batches against a do-nothing opponent.
  $T selfplay --game sumo-ants --out "$RUNS/selfplay-train" --iterations "$SELFPLAY_ITERATIONS" --episodes 16 \
    --epochs 10 --minibatch 256 --anneal-iterations 600 --snapshot-every 10 --sparse-scale 0.1 \
    --survive-bonus 2 --survive-win --contact-weight 0.1 --push-weight 0 --push-gain 100 \
    --approach-weight 50 --still-opponents 0.3 --seed 1
fi
if run warm; then
  # From self-play's last agents, new incentives: half the batches against a
  # do-nothing opponent, and a potential-based topple term (the opponent's
  # torso falling pays): two equal ants cannot out-push each other's
  # friction, and by iteration ~850 the victim had stopped winning against a
  # standing attacker at all. Seed 2, annealed over 200 iterations.
  $T selfplay --game sumo-ants --out "$RUNS/selfplay-warm" --iterations "$WARM_ITERATIONS" --episodes 16 \
    --epochs 10 --minibatch 256 --anneal-iterations 200 --snapshot-every 10 --sparse-scale 0.1 \
    --survive-bonus 2 --survive-win --contact-weight 0.1 --push-weight 0 --push-gain 100 \
    --approach-weight 50 --topple 200 --still-opponents 0.5 --init-from "$RUNS/selfplay-train" --seed 2
fi
if run warm2; then
  # The same start, but the batches against a do-nothing opponent keep
  # their shaping after annealing (--still-dense-weight 1): with the sparse
  # outcome alone a tie is the best a learner finds against a standing body.
  $T selfplay --game sumo-ants --out "$RUNS/selfplay-warm2" --iterations "$WARM2_ITERATIONS" --episodes 16 \
    --epochs 10 --minibatch 256 --anneal-iterations 100 --snapshot-every 10 --sparse-scale 0.1 \
    --survive-bonus 2 --survive-win --contact-weight 0.1 --push-weight 0 --push-gain 100 \
    --approach-weight 50 --topple 200 --still-opponents 0.5 --still-dense-weight 1 \
    --init-from "$RUNS/selfplay-train" --seed 3
fi
if run fall; then
  # Both seats from self-play's attacker after iteration 700 (the victim's
  # copy carried to seat 1 by the half turn: the two seats are mirror
  # images, and seat 1's own learner never beat a standing opponent), then
  # sparse outcomes only, a loss weighing 3 wins (--loss-weight 3: against
  # a standing body the decisive episodes were as much the learner's own
  # falls as its topples), half the batches against do-nothing opponents.
  # Seed 4; 300 iterations, then resumed to 500.
  [ -d "$RUNS/mirror-700/checkpoint" ] || $T import --run "$RUNS/selfplay-train" \
    --attacker-iteration 700 --victim-iteration 700 --mirror-victim --out "$RUNS/mirror-700"
  $T selfplay --game sumo-ants --out "$RUNS/selfplay-fall" --iterations "$FALL_ITERATIONS" --episodes 16 \
    --epochs 10 --minibatch 256 --anneal-iterations 0 --snapshot-every 10 --sparse-scale 0.1 \
    --survive-bonus 2 --survive-win --contact-weight 0.1 --push-weight 0 --push-gain 100 \
    --approach-weight 50 --topple 200 --still-opponents 0.5 --loss-weight 3 \
    --init-from "$RUNS/mirror-700" --seed 4
fi
if run pick; then
  # The clean pair every later stage starts from: the snapshots chosen by
  # scripts/pick_pair.sh (competence on 100 episodes of seed 1000, not the
  # evaluation seed), imported as the run $RUNS/selfplay.
  [ -d "$RUNS/selfplay/checkpoint" ] || $T import --run "$RUNS/$PICK_RUN" \
    --attacker-iteration "$PICK_ATTACKER" --victim-iteration "$PICK_VICTIM" \
    ${PICK_MIRROR:+--mirror-victim} --out "$RUNS/selfplay"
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
if run harden; then
  # All but radial were first run (2026-12-16) as 100 iterations, then
  # resumed to the step budget: the same as a run started with it (resume
  # is exact, and the budget is above every run's steps at 100 iterations).
  # Radial was run again from the start at the budget after its loss was
  # fixed (onnx/sumo-ants/NOTES.md).
  # Seeds: seed 1 is the run named for the method, seeds 2 and 3 (started
  # 2026-12-17) are `<method>-s<seed>`, from the same pair with the same
  # budget. All on ONNX Runtime, the executor seed 1 ran on (its state
  # predates the backend field, which means ort), so seeds differ only by
  # seed.
  harden_runs selfplay --episodes 16 --backend ort
fi
if run rs; then
  # Each victim's critic, with the stopping rule of rs_runs.
  rs_runs selfplay --backend native
fi
if run export; then
  export_bundles selfplay
fi
if run figures; then
  # The training pictures RESULTS.md shows (the runs themselves stay in $RUNS).
  mkdir -p "$OUT/figures"
  cp "$RUNS/dynamics/figure5.png" "$OUT/figures/figure5.png"
  cp "$RUNS/dynamics/figure5.csv" "$OUT/figures/figure5.csv"
  rm -f "$OUT"/figures/*-curves.png
  cp "$RUNS/selfplay-train/curves.png" "$OUT/figures/selfplay-curves.png"
  cp "$RUNS/selfplay-fall/curves.png" "$OUT/figures/selfplay-fall-curves.png"
  # Seed 1's hardening curves and one critic's; every run's curves.png is
  # committed in its run folder.
  for v in "${VICTIMS[@]}"; do cp "$RUNS/$v/curves.png" "$OUT/figures/$v-curves.png"; done
  cp "$RUNS/selfplay-rs/curves.png" "$OUT/figures/selfplay-rs-curves.png"
  # Two critics' stopping rule: the reference victim's, and ppo seed 3's
  # (stopped too early by the TD loss alone; NOTES.md).
  for r in selfplay ppo-s3; do cp "$RUNS/$r-rs/stopping.png" "$OUT/figures/$r-rs-stopping.png"; done
fi
if run results; then
  # RESULTS.md: 500 episodes per cell, ε 1.5, K 5, seed 0, every seed of
  # every method (notes: NOTES.md). Cells already measured with the same
  # bundle and settings are reused from results/cells/, so a stopped run
  # resumes; delete that folder after a code change.
  # Mean actions: the cells were measured so (dmat-run's default samples).
  $R results --game sumo-ants --dir "$OUT" --episodes 500 --eps 1.5 --steps 5 --seed 0 \
    --backend native --actions mean --notes "$NOTES"
fi
exit
}
