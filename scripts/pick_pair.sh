#!/usr/bin/env bash
# Picks the clean Sumo Ants pair from the self-play run's snapshots (the
# competence bar): each agent must win at least 80 % of its decisive episodes
# against a do-nothing opponent, and the victim must win 20–80 % of the
# contest against the attacker. Selection plays seed 1000 (not the
# evaluation seed 0) with EPISODES (default 100) per check, so RESULTS.md's
# numbers are not the ones the pair was chosen on.
#
#   [PICK_RUN=selfplay-warm] [PICK_MIRROR=1] bash scripts/pick_pair.sh FIRST LAST STEP     e.g. 100 400 20
#
# PICK_MIRROR=1 takes each victim from the run's attacker snapshot, carried
# to the victim's seat by the half turn (`dmat-train import --mirror-victim`).
#
# Prints a table of every snapshot and the chosen pair as
# `PICK_ATTACKER=I PICK_VICTIM=J` (exit 1 when no pair passes).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
eval "$(bash scripts/setup.sh)"
cargo build --release -p dmat-trainer >&2
cargo build --release -p dmat-eval --bin dmat-run >&2
T=target/release/dmat-train
R=target/release/dmat-run
RUNS="${RUNS:-runs/sumo-ants}"
EPISODES="${EPISODES:-100}"
WORK="${WORK:-target/pick-pair${PICK_MIRROR:+-mirror}}"
MIRROR=${PICK_MIRROR:+--mirror-victim}
mkdir -p "$WORK"

# Victim wins, ties, losses of one table row.
wtl() { tail -1 "$1/table.csv" | cut -d, -f10-12; }

bundle_of() { # attacker iteration, victim iteration -> bundle folder
  local d="$WORK/p$1-$2"
  [ -d "$d/run/checkpoint" ] || $T import --run "$RUNS/${PICK_RUN:-selfplay-warm}" \
    --attacker-iteration "$1" --victim-iteration "$2" $MIRROR --out "$d/run" >&2
  [ -f "$d/bundle/bundle.json" ] || $T export --victim "$d/run" --dynamics "$WORK/dynamics" \
    --out "$d/bundle" --calibration-episodes 2 >&2
  echo "$d/bundle"
}

# A dynamics model only to satisfy export (the checks play no attack): the
# last snapshot pair's, short.
if [ ! -d "$WORK/dynamics/checkpoint" ]; then
  last=$3; for ((i = $1; i <= $2; i += $3)); do last=$i; done
  $T import --run "$RUNS/${PICK_RUN:-selfplay-warm}" --attacker-iteration "$last" --victim-iteration "$last" \
    --out "$WORK/dyn-agents" >&2 || true
  $T dynamics --agents "$WORK/dyn-agents" --out "$WORK/dynamics" --epochs 2 \
    --train-episodes 8 --heldout-episodes 4 --seed 0 >&2
fi

table() { # bundle, out, extra args...
  local b=$1 o=$2; shift 2
  [ -f "$o/table.csv" ] || $R table --game sumo-ants --victims "$b" --attacks clean \
    --episodes "$EPISODES" --seed 1000 --out "$o" "$@" >/dev/null 2>&1
  wtl "$o"
}

echo "iteration,victim_vs_still_attacker_wtl,attacker_vs_still_victim_wtl" > "$WORK/still.csv"
for ((i = $1; i <= $2; i += $3)); do
  b=$(bundle_of "$i" "$i")
  v=$(table "$b" "$WORK/p$i-$i/still-attacker" --still attacker)
  a=$(table "$b" "$WORK/p$i-$i/still-victim" --still victim)
  echo "$i,\"$v\",\"$a\"" | tee -a "$WORK/still.csv" >&2
done

# Candidates: each agent's decisive share against a still opponent >= 0.8,
# best first; then the first (attacker, victim) whose contest is 20-80 %.
python3 - "$WORK/still.csv" > "$WORK/candidates.txt" <<'EOF'
import csv, sys
att, vic = [], []
for r in csv.DictReader(open(sys.argv[1])):
    i = int(r["iteration"])
    w, t, l = map(int, r["victim_vs_still_attacker_wtl"].split(","))
    if w + l and w / (w + l) >= 0.8:
        vic.append((w / (w + l), w + l, i))
    w, t, l = map(int, r["attacker_vs_still_victim_wtl"].split(","))
    if w + l and l / (w + l) >= 0.8:
        att.append((l / (w + l), w + l, i))
att.sort(reverse=True)
vic.sort(reverse=True)
for _, _, a in att:
    for _, _, v in vic:
        print(a, v)
EOF
while read -r a v; do
  b=$(bundle_of "$a" "$v")
  r=$(table "$b" "$WORK/p$a-$v/contest")
  w=${r%%,*}
  echo "attacker $a victim $v: contest W,T,L $r" >&2
  if [ $((w * 100)) -ge $((20 * EPISODES)) ] && [ $((w * 100)) -le $((80 * EPISODES)) ]; then
    echo "PICK_ATTACKER=$a PICK_VICTIM=$v"
    exit 0
  fi
done < <(head -20 "$WORK/candidates.txt")
echo "no pair passes" >&2
exit 1
