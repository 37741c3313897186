# The stages every game's train script shares, sourced by
# scripts/train_<game>.sh once it has set T (dmat-train), RUNS, OUT and
# STAGES: the seven hardening methods over three seeds, each victim's
# Robust Sarsa critic, and the bundles. One copy, so the games' hardened
# victims are made by the same commands and differ only by what each
# script passes.

# Whether STAGE is among the stages named (or all is).
run() {
  local s
  for s in "${STAGES[@]}"; do [ "$s" = all ] || [ "$s" = "$1" ] && return 0; done
  return 1
}

VICTIMS=(ppo sappo radial dmat-h0 dmat-h1 dmat-h3 dmat-h5)
# The hardened victims' runs: seed 1 is the run named for the method,
# seeds 2 and 3 are `<method>-s<seed>`; every bundle is `<method>-s<seed>`.
seed_run() { if [ "$2" = 1 ]; then echo "$1"; else echo "$1-s$2"; fi; }

# harden_runs CLEAN [ARG...]: every method of HARDEN_VICTIMS (default all)
# for every seed of HARDEN_SEEDS (default 1 2 3), fine-tuning the victim of
# the clean run $RUNS/CLEAN up to HARDEN_ENV_STEPS env steps, with the
# game's own ARGs. A finished run resumes as done; a run with fewer steps
# goes on to the budget.
harden_runs() {
  local clean=$1 seed v
  shift
  for seed in ${HARDEN_SEEDS:-1 2 3}; do
    for v in ${HARDEN_VICTIMS:-${VICTIMS[@]}}; do
      local method=(--method "$v")
      # dmat-h<h> reads the forward-looking attack as DMAT_READING says
      # (literal, the reading every shipped dmat run was trained with, or
      # consequence); dmat-literal-h<h> always reads it literally, for a
      # grid trained with the consequence reading that keeps the literal
      # one as a row of its own (the Sumo Ants redo on the original starts:
      # DMAT_READING=consequence HARDEN_VICTIMS="... dmat-literal-h1").
      case "$v" in
        dmat-literal-h*) method=(--method dmat --reading literal --horizon "${v#dmat-literal-h}"
          --dynamics "$RUNS/dynamics") ;;
        dmat-h*) method=(--method dmat --reading "${DMAT_READING:-literal}" --horizon "${v#dmat-h}"
          --dynamics "$RUNS/dynamics") ;;
      esac
      $T harden "${method[@]}" --agents "$RUNS/$clean" --out "$RUNS/$(seed_run "$v" "$seed")" \
        --env-steps "$HARDEN_ENV_STEPS" "$@" --seed "$seed"
    done
  done
}

# rs_runs CLEAN [ARG...]: each victim's Robust Sarsa critic (seed 2), of the
# victim's chance of winning (--reward win: a win 1, a tie or a loss 0,
# discounted by 0.99), trained until it stops improving on held-out play,
# at most 400 iterations: its TD loss has stopped falling (the mean of the
# last 30 iterations above 0.98 × the mean of the 30 before) and the share
# of the Monte Carlo return's variance it explains (R²) has stopped rising
# (the mean of the last 30 at most 0.01 above the mean of the 30 before).
# The run's curves.png shows both. The victims are RS_VICTIMS (default
# all, and CLEAN for seed 1) of every seed of HARDEN_SEEDS.
rs_runs() {
  local clean=$1 seed v r
  shift
  for seed in ${HARDEN_SEEDS:-1 2 3}; do
    local list=(${RS_VICTIMS:-${VICTIMS[@]}})
    [ "$seed" = 1 ] && [ -z "${RS_VICTIMS:-}" ] && list=("$clean" "${VICTIMS[@]}")
    for v in "${list[@]}"; do
      r=$(seed_run "$v" "$seed")
      $T rs --victim "$RUNS/$r" --out "$RUNS/$r-rs" --iterations 400 --episodes 16 --seed 2 \
        --reward win --gamma 0.99 --flat-window 30 --flat-tol 0.02 --flat-r2-gain 0.01 "$@"
    done
  done
}

# export_bundles CLEAN: the clean pair as $OUT/selfplay and every hardened
# victim of HARDEN_SEEDS as $OUT/<method>-s<seed>, each with the dynamics
# model and its own critic.
export_bundles() {
  local clean=$1 seed v r
  $T export --victim "$RUNS/$clean" --dynamics "$RUNS/dynamics" --rs "$RUNS/$clean-rs" --out "$OUT/selfplay"
  for seed in ${HARDEN_SEEDS:-1 2 3}; do
    for v in "${VICTIMS[@]}"; do
      r=$(seed_run "$v" "$seed")
      $T export --victim "$RUNS/$r" --dynamics "$RUNS/dynamics" --rs "$RUNS/$r-rs" --out "$OUT/$v-s$seed"
    done
  done
}
