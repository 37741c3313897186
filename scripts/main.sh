#!/usr/bin/env bash
# The main job: installs the native libraries if needed, runs the runtime
# demo, then `dmat-run table` (release builds) for GAME (default sumo-ants).
# Extra arguments go to dmat-run.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
GAME="${GAME:-sumo-ants}"
case "$GAME" in
  sumo-ants|sumo-humans|you-shall-not-pass|kick-and-defend) ;;
  *) echo "main.sh: GAME must be sumo-ants, sumo-humans, you-shall-not-pass or kick-and-defend, not \`$GAME'" >&2; exit 2 ;;
esac

echo "==> setup: native libraries (scripts/setup.sh)"
eval "$(bash scripts/setup.sh)"

echo "==> cargo run --release --example demo"
cargo run --release --example demo

# A game's shipped bundles (onnx/$GAME/, default sumo-ants; RESULTS.md has
# the 500-episode numbers): Table 1's victims under every attack, with fewer
# episodes so it takes minutes. A game without shipped bundles runs on
# synthetic ones (random networks sized for the game): the pipeline only.
SHIPPED="onnx/$GAME"
if [ -f "$SHIPPED/ppo-s1/bundle.json" ]; then
  echo "==> dmat-run table on the shipped $GAME bundles (${EPISODES:-40} episodes; $SHIPPED/RESULTS.md has 500)"
  cargo run --release -p dmat-eval --bin dmat-run -- table --game "$GAME" \
    --victims "$SHIPPED/ppo-s1,$SHIPPED/sappo-s1,$SHIPPED/radial-s1,$SHIPPED/dmat-h1-s1" \
    --episodes "${EPISODES:-40}" --attacks clean,blind,random,mad,rs,rs+mad,vdiff,fla --horizon 1 \
    --seed 0 --actions mean --out "target/dmat-run/main-$GAME" "$@"
else
  echo "==> dmat-run table on synthetic $GAME bundles (no bundles are shipped for it yet)"
  cargo run --release -p dmat-eval --bin dmat-run -- table --game "$GAME" \
    --synthetic-bundles "target/dmat-run/bundles-$GAME" --episodes "${EPISODES:-40}" \
    --attacks clean,blind,random,mad,rs,rs+mad,vdiff,fla --seed 0 "$@"
fi
