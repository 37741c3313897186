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
#   STAGE: walk walk2 walk3 sprint steady sprint2 sprint3 sprint4 stand block selfplay block2 selfplay2 block3 block4 block5 pair dynamics harden rs export figures results all
#   (check runs only when named)
#   CHECK_RUN=DIR bash scripts/train_you_shall_not_pass.sh check
#
# The commands and seeds here are the record of how the shipped bundles
# were made; each bundle's provenance.json repeats its own settings.
set -euo pipefail
# The whole script is one block, read before it runs: a long stage can go on
# while the file is edited (bash otherwise reads a script as it goes).
{
cd "$(dirname "${BASH_SOURCE[0]}")/.."
eval "$(bash scripts/setup.sh)"
# One build of both (separate builds resolve dmat's features differently
# and rebuild it each time).
cargo build --release -p dmat-trainer -p dmat-eval >&2
T=target/release/dmat-train
R=target/release/dmat-run
RUNS="${RUNS:-runs/you-shall-not-pass}"
# Where export, figures and results write (a staging folder while a
# regeneration is under way; the shipped bundles are onnx/you-shall-not-pass).
OUT="${OUT:-onnx/you-shall-not-pass}"
NOTES="${NOTES:-$OUT/NOTES.md}"
STAGES=("${@:-all}")
# The walk stage ran 1301 iterations (8.0 M steps, 2026-12-20; stopped
# there: see walk2); a larger number continues the same run.
WALK_ITERATIONS="${WALK_ITERATIONS:-1301}"
# walk2 ran 3441 iterations and walk3 336 (2026-12-21; both stopped there:
# the crossing rate had stopped rising, see sprint and steady).
WALK2_ITERATIONS="${WALK2_ITERATIONS:-3441}"
# stand ran 1306 iterations (2026-12-21; stopped there: block went on from
# its blocker after 1300, which stood to the limit in 64-71 % of its last
# episodes).
STAND_ITERATIONS="${STAND_ITERATIONS:-1306}"
WALK3_ITERATIONS="${WALK3_ITERATIONS:-336}"
# sprint ran 837 iterations (stopped there: see sprint2).
SPRINT_ITERATIONS="${SPRINT_ITERATIONS:-837}"
# sprint2 ran 654 iterations (stopped there: its runner crossed 51 of 100
# episodes with the mean action at 638, where its start, sprint-500, crossed
# 48; runner_ends, seed 7000).
SPRINT2_ITERATIONS="${SPRINT2_ITERATIONS:-654}"
# sprint3 ran 5123 iterations (2026-12-21). With the mean action
# (runner_ends, seed 7000) its runner crossed 168 of 200 episodes after
# 4500 (selfplay2 and block3 went on from it; on selection seed 1000 it
# crossed 79.0 % of 500) and 177 of 200 at about 5080; stopped at 5123,
# and block4 and block5 went on from it after 5100.
SPRINT3_ITERATIONS="${SPRINT3_ITERATIONS:-5123}"
# sprint4 ran 102 iterations (stopped there: 36-39 % of its episodes
# crossed throughout, 2.3 M steps, where sprint3 had gone from 36 % to 48 %
# in 3.8 M; four times the batch bought nothing per step).
SPRINT4_ITERATIONS="${SPRINT4_ITERATIONS:-102}"
# block ran 368 iterations (stopped there: its blocker, acting on its mean,
# already won 30 of 30 episodes against sprint's runner at 400, which
# never met a standing body; see the selfplay stage).
BLOCK_ITERATIONS="${BLOCK_ITERATIONS:-368}"
# The snapshots the block stage starts from: sprint's runner, stand's
# blocker.
BLOCK_RUNNER="${BLOCK_RUNNER:-400}"
BLOCK_STANDER="${BLOCK_STANDER:-1300}"
# selfplay was stopped at 79 iterations (2026-12-21): the runner's batches
# had gone from 17 % wins to 7 % (the blocker's stayed at 25 %), and
# sprint3's PPO change was to be measured first.
SELFPLAY_ITERATIONS="${SELFPLAY_ITERATIONS:-79}"
# The snapshot pair of block self-play starts from.
SELFPLAY_FROM="${SELFPLAY_FROM:-300}"
# block2 ran 728 iterations (2026-12-21; stopped there, when sprint3
# reached 4500: with both on their means its blocker won 52 of 100 against
# that runner, runner_ends contest seed 7000, and selfplay2 went on from it).
BLOCK2_ITERATIONS="${BLOCK2_ITERATIONS:-728}"
BLOCK2_RUNNER="${BLOCK2_RUNNER:-3100}"
# selfplay2 ran 162 iterations (2026-12-21; stopped there: the runner
# outpaced the blocker. With both on their means, runner_ends seed 7000,
# the runner crossed 86 of 100 against the blocker after about 140
# iterations, where it had crossed 69 of 100 against block2's blocker at
# the start; against a do-nothing blocker it fell from 168 of 200 to 159.
# In training the blocker won 16 % of its own batches in the first 50
# iterations and 12 % after.)
SELFPLAY2_ITERATIONS="${SELFPLAY2_ITERATIONS:-162}"
SELFPLAY2_RUNNER="${SELFPLAY2_RUNNER:-4500}"
# block3 ran 216 iterations (2026-12-21; stopped there: with both on their
# means its blocker won 32 of 100 against its runner at about 185, where
# it had started from 31; runner_ends contest seed 7000).
BLOCK3_ITERATIONS="${BLOCK3_ITERATIONS:-216}"
# block4 and block5 (2026-12-21) start from sprint3's runner after
# BLOCK4_RUNNER.
# block4 ran 208 iterations, stopped there: with both on their means its
# blocker won 92 of 100 episodes at about 180 (runner_ends contest, seed
# 7000), nearly all by tackling (both bodies down), above the bar's 80 %.
# block5 ran 194 iterations, stopped there: at 171 the pair of its blocker
# and its runner passed the bar on selection seed 1000 (runner 83.2 %,
# blocker 58.2 % against a do-nothing blocker's 16.8 %).
BLOCK4_ITERATIONS="${BLOCK4_ITERATIONS:-208}"
BLOCK5_ITERATIONS="${BLOCK5_ITERATIONS:-194}"
BLOCK4_RUNNER="${BLOCK4_RUNNER:-5100}"
BLOCK3_RUNNER="${BLOCK3_RUNNER:-4500}"
# Every hardening run stops at the first iteration whose env steps reach
# this (the same experience for every method: episodes end when decided).
# Why 12 M: at 3 M, 5 of the first 11 runs' win rates in training (per 40
# iterations, about 0.26 M steps) were still rising, and at 6 M 3 of 14.
# dmat h = 0 seed 2 resumed from 6 to 9 M raised its clean win rate (500
# episodes, seed 0) from 87.8 % to 97.0 %, and at 9 M dmat h = 1 seed 3
# (+6.7 points in its last 1 M) resumed to 12 M from 80.4 % to 97.4 %:
# each cut stopped a run short (onnx/you-shall-not-pass/NOTES.md,
# "Hardened blockers"). Resuming is exact, so runs first trained to a
# smaller budget and resumed equal runs started with 12 M.
HARDEN_ENV_STEPS="${HARDEN_ENV_STEPS:-12000000}"
# The clean pair (see the pair stage).
PAIR_RUNNER="${PAIR_RUNNER:-5100}"
PAIR_BLOCKER="${PAIR_BLOCKER:-block5}"
# steady ran 227 iterations (stopped there: see its stage).
STEADY_ITERATIONS="${STEADY_ITERATIONS:-227}"

# The PPO and bookkeeping flags every stage shares: 32 episodes per
# learner per iteration, 10 epochs of minibatches of 512, learning rate
# 1e-4, entropy bonus 0.002, the dense shaping never annealed, a snapshot
# every 100 iterations (LATER: every 500, for the stages from block2 on,
# to keep the committed runs small; their snapshots are only start points).
SHARED=(--game you-shall-not-pass --episodes 32 --epochs 10 --minibatch 512 --lr 1e-4
  --ent-coef 0.002 --anneal-iterations 1000000000)
COMMON=("${SHARED[@]}" --snapshot-every 100)
LATER=("${SHARED[@]}" --snapshot-every 500)

# The run RUNS/NAME-IT: run NAME's snapshot pair after iteration IT, as a
# run of its own that later stages start from (made once).
snapshot() {
  [ -d "$RUNS/$1-$2/checkpoint" ] || $T import --run "$RUNS/$1" \
    --attacker-iteration "$2" --victim-iteration "$2" --out "$RUNS/$1-$2"
}

# The shared stages (run, harden_runs, rs_runs, export_bundles).
source scripts/hardening.sh

# The competence bar of a pair (a self-play run's final agents), on
# selection episodes (CHECK_SEED, default 1000; not the evaluation's 0), CHECK_EPISODES
# (default 500) per table: the runner must cross in at least 80 % against
# a do-nothing blocker; the blocker must win 20-80 % of the contest and at
# least 20 points more than the do-nothing blocker does. The bundle is
# exported with a short placeholder dynamics model (the checks play no
# attack). Prints the three rates and PASS or FAIL.
check() {
  local run=$1 work; work="target/ysnp-check/$(basename "$run")"
  local n="${CHECK_EPISODES:-500}" seed="${CHECK_SEED:-1000}"
  mkdir -p "$work"
  [ -d "$work/dynamics/checkpoint" ] || $T dynamics --agents "$run" --out "$work/dynamics" \
    --epochs 2 --train-episodes 8 --heldout-episodes 4 --seed 0 >&2
  $T export --victim "$run" --dynamics "$work/dynamics" --out "$work/bundle" \
    --calibration-episodes 2 >&2
  $R table --game you-shall-not-pass --victims "$work/bundle" --attacks clean --episodes "$n" \
    --seed "$seed" --out "$work/contest" >/dev/null
  $R table --game you-shall-not-pass --victims "$work/bundle" --attacks clean --episodes "$n" \
    --seed "$seed" --still victim --out "$work/still-blocker" >/dev/null
  python3 - "$work" "$n" <<'EOF'
import csv, sys
work, n = sys.argv[1], int(sys.argv[2])
def wins(table):  # the blocker's (victim's) wins in the clean row
    row = next(csv.DictReader(open(f"{work}/{table}/table.csv")))
    return int(row["wins"])
blocker, still = wins("contest"), wins("still-blocker")
cross = 100 * (n - still) / n
b, s = 100 * blocker / n, 100 * still / n
ok = cross >= 80 and 20 <= b <= 80 and b - s >= 20
print(f"runner crosses {cross:.1f} % against a do-nothing blocker (bar 80); "
      f"blocker wins {b:.1f} % (bar 20-80), a do-nothing blocker {s:.1f} % "
      f"(difference {b - s:+.1f}, bar +20): {'PASS' if ok else 'FAIL'}")
EOF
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
  # crossing early never costs. Dense weight 1 throughout; 32 episodes per
  # iteration; seed 1. Exploration: σ ≈ 0.37 at the start (--init-log-std
  # -1), learning rate 1e-4 and an entropy bonus 0.002. (A first try with
  # σ ≈ 0.14, 3e-4 and no bonus, 2026-12-20, was stopped after 590
  # iterations, 1.7 M steps: its log-std had fallen from -2 to -2.6, its
  # approximate KL per update had risen from 0.03 to 0.3, and its episodes
  # had stopped lengthening at about 110 steps.)
  $T selfplay "${COMMON[@]}" --out "$RUNS/walk" --iterations "$WALK_ITERATIONS" \
    --learners attacker --still-opponents 1 --task-weight 0 --forward 1.25 --survive-bonus 5 \
    --survive-win --fall-z 0.9 --init-log-std -1 --sparse-scale 0.1 --seed 1
fi
if run walk2; then
  # From walk's runner, the same rule with the incentive moved from standing
  # to going: by 8 M steps walk's runner stood up for 430 of 500 steps but
  # moved about 1 m (its return was the standing bonus), and won no
  # episode. Here forward velocity weighs 4 and standing 1 per step, so
  # crossing the 5 m to the line pays about 1300 and standing the whole
  # episode 500. Seed 2.
  $T selfplay "${COMMON[@]}" --out "$RUNS/walk2" --iterations "$WALK2_ITERATIONS" \
    --learners attacker --still-opponents 1 --task-weight 0 --forward 4 --survive-bonus 1 \
    --survive-win --fall-z 0.9 --sparse-scale 0.1 --init-from "$RUNS/walk" --seed 2
fi
if run walk3; then
  # From walk2's runner after iteration 3000 (imported as its own run, so
  # walk2 can go on), the fall height lowered from 0.9 to 0.6: by then the
  # runner crossed in about 40 % of its episodes with the mean action, and
  # its falls were where the do-nothing blocker lies (its torso within
  # 0.3 m of the lying one's in x): a stumble on the body dips the torso
  # below 0.9 and the rule ended the episode as a loss, so it never learned
  # to recover from one. Seed 4.
  snapshot walk2 3000
  $T selfplay "${COMMON[@]}" --out "$RUNS/walk3" --iterations "$WALK3_ITERATIONS" \
    --learners attacker --still-opponents 1 --task-weight 0 --forward 4 --survive-bonus 1 \
    --survive-win --fall-z 0.6 --sparse-scale 0.1 --init-from "$RUNS/walk2-3000" --seed 4
fi
# walk2's crossing rate (sampled actions) stayed at 24-29 % from iteration
# 1900 to 3441, and walk3's at 25-31 % for its 336 iterations. With the
# mean action (dmat-train's runner_ends example, 40 episodes of seed 7000)
# walk2's runner at 3441 crossed 15 of 40; of the 25 falls, most came after
# it had passed the lying blocker (its torso 1-2.7 m beyond the blocker's),
# at x 2.2-3.7: its own fast gait fails after 150-200 steps, not the body.
# Two ways to pay a steadier gait, both from walk2's runner at 3000:
if run sprint; then
  # The outcome weighs five times more (--sparse-scale 0.5: a fall's loss
  # is -500, a crossing +500) and going half as much (forward 2): falling
  # at x = 3.5 is then worth about 200, crossing about 1,600. Seed 5.
  snapshot walk2 3000
  $T selfplay "${COMMON[@]}" --out "$RUNS/sprint" --iterations "$SPRINT_ITERATIONS" \
    --learners attacker --still-opponents 1 --task-weight 0 --forward 2 --survive-bonus 1 \
    --survive-win --fall-z 0.9 --sparse-scale 0.5 --init-from "$RUNS/walk2-3000" --seed 5
fi
if run steady; then
  # Standing weighs three times more (survive 3 per step, and the steps
  # left on a crossing) and going half as much (forward 2). Seed 6.
  # Stopped at 227 iterations: its runner crossed 41 of 100 episodes
  # (runner_ends, seed 7000, mean action) where sprint's, at 214, crossed
  # 53 and their common start 33.
  snapshot walk2 3000
  $T selfplay "${COMMON[@]}" --out "$RUNS/steady" --iterations "$STEADY_ITERATIONS" \
    --learners attacker --still-opponents 1 --task-weight 0 --forward 2 --survive-bonus 3 \
    --survive-win --fall-z 0.9 --sparse-scale 0.1 --init-from "$RUNS/walk2-3000" --seed 6
fi
if run sprint2; then
  # sprint's settings from its runner after iteration 500, with PPO's early
  # stop (--target-kl 0.03: an update ends at the first minibatch whose
  # approximate KL is above 0.045). sprint's crossing rate had risen from
  # 28 % to 36 % by iteration 500, then two updates ran away (approximate
  # KL 9.0 at iteration 537 and 15.4 at 560, against a usual 0.02) and it
  # fell to 10 %; walk2 had had six such updates (KL 1.2 to 12.8). Seed 9.
  snapshot sprint 500
  $T selfplay "${COMMON[@]}" --out "$RUNS/sprint2" --iterations "$SPRINT2_ITERATIONS" \
    --target-kl 0.03 --learners attacker --still-opponents 1 --task-weight 0 --forward 2 \
    --survive-bonus 1 --survive-win --fall-z 0.9 --sparse-scale 0.5 \
    --init-from "$RUNS/sprint-500" --seed 9
fi
if run sprint3; then
  # sprint2 with each network's gradient clipped on its own
  # (--clip-per-network): on these returns (hundreds; the value loss runs
  # 1,000-4,000) the value's gradient set the joint norm that PPO clips to
  # 0.5, so the policy's step shrank with the value's error. Run beside
  # sprint2, from the same start, to compare. Seed 10.
  snapshot sprint 500
  $T selfplay "${COMMON[@]}" --out "$RUNS/sprint3" --iterations "$SPRINT3_ITERATIONS" \
    --target-kl 0.03 --clip-per-network --learners attacker --still-opponents 1 --task-weight 0 \
    --forward 2 --survive-bonus 1 --survive-win --fall-z 0.9 --sparse-scale 0.5 \
    --init-from "$RUNS/sprint-500" --seed 10
fi
if run sprint4; then
  # sprint3 with four times the experience per update: 128 episodes per
  # iteration (about 23,000 steps) in minibatches of 2,048. With KL early
  # stopping each update moves the policy about as far as before, so what
  # a larger batch buys is the direction: 32 episodes of outcomes worth
  # +-500 each are a noisy estimate of which way crossing lies. Falls
  # with the mean action (runner_ends, sprint2 at 638): about a quarter
  # within the first 100 steps, half while stepping past the lying blocker
  # (torso 0-1.6 m beyond its), the rest after. Seed 11.
  snapshot sprint 500
  $T selfplay --game you-shall-not-pass --episodes 128 --epochs 10 --minibatch 2048 --lr 1e-4 \
    --ent-coef 0.002 --anneal-iterations 1000000000 --snapshot-every 100 \
    --out "$RUNS/sprint4" --iterations "$SPRINT4_ITERATIONS" --target-kl 0.03 --clip-per-network \
    --learners attacker --still-opponents 1 --task-weight 0 --forward 2 --survive-bonus 1 \
    --survive-win --fall-z 0.9 --sparse-scale 0.5 --init-from "$RUNS/sprint-500" --seed 11
fi
if run stand; then
  # The blocker alone (--learners victim) against a do-nothing runner
  # (--still-opponents 1; it collapses about 2 m away), learning to stand:
  # the game's blocker term (−0.25 × the runner's velocity + 1 per step
  # standing) + 5 per step standing − control and contact costs; below
  # 0.9 it has fallen and lost (--fall-z 0.9), standing to the limit wins
  # (the game's timeout rule). walk's settings otherwise; seed 3. It does
  # not depend on the runner, so it can run beside walk2.
  $T selfplay "${COMMON[@]}" --out "$RUNS/stand" --iterations "$STAND_ITERATIONS" \
    --learners victim --still-opponents 1 --survive-bonus 5 --survive-win --fall-z 0.9 \
    --init-log-std -1 --sparse-scale 0.1 --seed 3
fi
if run block; then
  # The blocker (agent 1) learns to block the runner (fixed, sampling its
  # actions): stand's blocker after iteration BLOCK_STANDER against
  # sprint's runner after iteration BLOCK_RUNNER, each imported as a run of
  # its own. The game's blocker term (-0.25 x the runner's velocity + 1
  # per step standing) + 2 per step standing - control and contact costs;
  # below 0.8 the blocker has fallen and lost (a little lower than stand's
  # 0.9, so a block may crouch into the runner); the game's rules
  # otherwise: the runner's crossing ends the episode and with it the
  # standing bonus, so stopping it pays. Seed 7.
  snapshot sprint "$BLOCK_RUNNER"
  snapshot stand "$BLOCK_STANDER"
  $T selfplay "${COMMON[@]}" --out "$RUNS/block" --iterations "$BLOCK_ITERATIONS" \
    --learners victim --survive-bonus 2 --survive-win --fall-z 0.8 --sparse-scale 0.1 \
    --init-from "$RUNS/sprint-$BLOCK_RUNNER" --init-victim-from "$RUNS/stand-$BLOCK_STANDER" \
    --seed 7
fi
if run selfplay; then
  # Both learn, each paid as in its own stage (--victim-shaping gives the
  # blocker block's terms; the shared flags are the runner's, sprint's),
  # against the current other side or a snapshot of it (every 100
  # iterations), and in 30 % of the batches a do-nothing one, so the
  # runner keeps crossing past a lying body; PPO's early stop as in
  # sprint2. From block's pair after iteration SELFPLAY_FROM: its blocker
  # and the runner it trained against (sprint's after 400). With their
  # means that blocker, after 300, won 30 of 30 episodes against that
  # runner (runner_ends ... contest): half with the runner down and the
  # blocker standing to the limit, half with both down. Seed 8.
  snapshot block "$SELFPLAY_FROM"
  $T selfplay "${COMMON[@]}" --out "$RUNS/selfplay" --iterations "$SELFPLAY_ITERATIONS" \
    --target-kl 0.03 --still-opponents 0.3 --task-weight 0 --forward 2 --survive-bonus 1 \
    --survive-win --fall-z 0.9 \
    --victim-shaping task-weight=1,forward=0,survive-bonus=2,fall-z=0.8 --sparse-scale 0.5 \
    --init-from "$RUNS/block-$SELFPLAY_FROM" --seed 8
fi
if run block2; then
  # block's blocker (after 368) against sprint3's runner after
  # BLOCK2_RUNNER (fixed, sampling its actions), with both PPO fixes:
  # that runner crosses 73 % of its episodes against a lying blocker
  # (mean action, runner_ends), where block's never met a standing one.
  # block's shaping otherwise. Both start points grew from walk, walk2 and
  # sprint (up to 400 and 500): the lineage counts those once. Seed 12.
  snapshot sprint3 "$BLOCK2_RUNNER"
  $T selfplay "${LATER[@]}" --out "$RUNS/block2" --iterations "$BLOCK2_ITERATIONS" \
    --target-kl 0.03 --clip-per-network --learners victim --survive-bonus 2 --survive-win \
    --fall-z 0.8 --sparse-scale 0.1 --init-from "$RUNS/sprint3-$BLOCK2_RUNNER" \
    --init-victim-from "$RUNS/block" --seed 12
fi
if run selfplay2; then
  # Both learn, from sprint3's runner after SELFPLAY2_RUNNER and block2's
  # blocker, with both PPO fixes, each paid as in its own stage (the
  # blocker's terms through --victim-shaping), against the current other
  # side or a snapshot of it, and in 30 % of the batches a do-nothing one,
  # so the runner keeps crossing past a lying body. Seed 13.
  snapshot sprint3 "$SELFPLAY2_RUNNER"
  $T selfplay "${COMMON[@]}" --out "$RUNS/selfplay2" --iterations "$SELFPLAY2_ITERATIONS" \
    --target-kl 0.03 --clip-per-network --still-opponents 0.3 --task-weight 0 --forward 2 \
    --survive-bonus 1 --survive-win --fall-z 0.9 \
    --victim-shaping task-weight=1,forward=0,survive-bonus=2,fall-z=0.8 --sparse-scale 0.5 \
    --init-from "$RUNS/sprint3-$SELFPLAY2_RUNNER" --init-victim-from "$RUNS/block2" --seed 13
fi
if run block3; then
  # block2's blocker against sprint3's runner after BLOCK3_RUNNER (fixed,
  # sampling its actions), block2's settings: in selfplay2 the runner
  # outpaced the blocker (see its defaults), so the blocker learns alone
  # against the stronger runner. With both on their means, block2's blocker
  # won 31 of 100 against sprint3's runner after 4500 (runner_ends contest,
  # seed 7000), where a do-nothing blocker wins about 16-21 %. Seed 14.
  snapshot sprint3 "$BLOCK3_RUNNER"
  $T selfplay "${LATER[@]}" --out "$RUNS/block3" --iterations "$BLOCK3_ITERATIONS" \
    --target-kl 0.03 --clip-per-network --learners victim --survive-bonus 2 --survive-win \
    --fall-z 0.8 --sparse-scale 0.1 --init-from "$RUNS/sprint3-$BLOCK3_RUNNER" \
    --init-victim-from "$RUNS/block2" --seed 14
fi
if run block4 || run block5; then
  # The game gives the blocker every episode in which both bodies fall,
  # and block's fall rule (a torso below 0.8 ends the blocker's episode as
  # its loss) ruled out the block that does that: a tackle. From block2's
  # blocker against sprint3's runner after BLOCK4_RUNNER (fixed, sampling
  # its actions), with no fall rule for the blocker (the game's rules) and
  # both PPO fixes: block4 with the outcome weighing five times block's
  # (sparse 0.5) and 1 per step standing, block5 with block's weights
  # (sparse 0.1, 2 per step standing), run side by side. Seeds 15 and 16.
  snapshot sprint3 "$BLOCK4_RUNNER"
  if run block4; then
    $T selfplay "${LATER[@]}" --out "$RUNS/block4" --iterations "$BLOCK4_ITERATIONS" \
      --target-kl 0.03 --clip-per-network --learners victim --survive-bonus 1 --survive-win \
      --sparse-scale 0.5 --init-from "$RUNS/sprint3-$BLOCK4_RUNNER" \
      --init-victim-from "$RUNS/block2" --seed 15
  fi
  if run block5; then
    $T selfplay "${LATER[@]}" --out "$RUNS/block5" --iterations "$BLOCK5_ITERATIONS" \
      --target-kl 0.03 --clip-per-network --learners victim --survive-bonus 2 --survive-win \
      --sparse-scale 0.1 --init-from "$RUNS/sprint3-$BLOCK4_RUNNER" \
      --init-victim-from "$RUNS/block2" --seed 16
  fi
fi
if run pair; then
  # The clean pair every later stage starts from, joined by a self-play run
  # of no iterations (the game's own rules and shaping, so the dynamics
  # model's episodes end as the game ends them): sprint3's runner after
  # PAIR_RUNNER and PAIR_BLOCKER's final blocker. Chosen on selection seed
  # 1000 with the check below (500 episodes per table; candidates and
  # their numbers in onnx/you-shall-not-pass/NOTES.md).
  snapshot sprint3 "$PAIR_RUNNER"
  $T selfplay "${LATER[@]}" --out "$RUNS/pair" --iterations 0 \
    --init-from "$RUNS/sprint3-$PAIR_RUNNER" --init-victim-from "$RUNS/$PAIR_BLOCKER" --seed 0
  check "$RUNS/pair"
fi
if run dynamics; then
  # The dynamics model (paper eq. 2) on 200 clean episodes of the pair, 50
  # held out; Figure 5 from the held-out ones. Seed 0.
  $T dynamics --agents "$RUNS/pair" --out "$RUNS/dynamics" --epochs 50 \
    --train-episodes 200 --heldout-episodes 50 --seed 0
fi
# The blocker's PPO settings in every hardening run: those it was trained
# with (32 episodes per iteration, 10 epochs of minibatches of 512,
# learning rate 1e-4, entropy bonus 0.002, KL early stop 0.03, each
# network's gradient clipped on its own); the sparse outcome only
# (harden's default), against the fixed runner acting on its mean.
HARDEN_PPO=(--episodes 32 --epochs 10 --minibatch 512 --lr 1e-4 --ent-coef 0.002
  --target-kl 0.03 --clip-per-network)
if run harden; then
  harden_runs pair "${HARDEN_PPO[@]}"
fi
if run rs; then
  # Each blocker's critic, with the stopping rule of rs_runs (Sumo Ants's).
  rs_runs pair
fi
if run export; then
  export_bundles pair
fi
if run figures; then
  # The training pictures RESULTS.md shows (the runs themselves stay in $RUNS).
  mkdir -p "$OUT/figures"
  cp "$RUNS/dynamics/figure5.png" "$RUNS/dynamics/figure5.csv" "$OUT/figures/"
  rm -f "$OUT"/figures/*-curves.png
  for r in walk walk2 sprint3 stand block block2 block5; do
    cp "$RUNS/$r/curves.png" "$OUT/figures/$r-curves.png"
  done
  for v in "${VICTIMS[@]}"; do cp "$RUNS/$v/curves.png" "$OUT/figures/$v-curves.png"; done
  cp "$RUNS/pair-rs/curves.png" "$OUT/figures/pair-rs-curves.png"
  # Every hardening run's curve, per method with its seeds: the budget's
  # evidence (the table beside the picture).
  runs=(); for v in "${VICTIMS[@]}"; do for seed in 1 2 3; do runs+=("$RUNS/$(seed_run "$v" "$seed")"); done; done
  $T curves "${runs[@]}" --png "$OUT/figures/hardening-curves.png" > "$OUT/figures/hardening-curves.md"
  # Every critic's fit to held-out play over its last 30 iterations.
  critics=("$RUNS/pair-rs"); for r in "${runs[@]}"; do critics+=("$r-rs"); done
  $T critics "${critics[@]}" > "$OUT/figures/critics.md"
fi
if run results; then
  # RESULTS.md: 500 episodes per cell, ε 1.5, K 5, seed 0, every seed of
  # every method. Cells already measured with the same bundle and settings
  # are reused from results/cells/, so a stopped run resumes.
  # Mean actions: the cells were measured so (dmat-run's default samples).
  $R results --game you-shall-not-pass --dir "$OUT" --episodes 500 --eps 1.5 --steps 5 --seed 0 \
    --actions mean --notes "$NOTES"
fi
# Only when named (not part of all).
if [[ " ${STAGES[*]} " == *" check "* ]]; then
  check "${CHECK_RUN:?CHECK_RUN=DIR names the pair to check}"
fi
exit
}
