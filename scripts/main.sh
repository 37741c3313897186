#!/usr/bin/env bash
# The main job: installs the native libraries if needed, runs the runtime
# demo, then `dmat-run table` (release builds). Extra arguments go to dmat-run.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

echo "==> setup: native libraries (scripts/setup.sh)"
eval "$(bash scripts/setup.sh)"

echo "==> cargo run --release --example demo"
cargo run --release --example demo

# The shipped Sumo Ants bundles (onnx/sumo-ants/, RESULTS.md has the
# 500-episode numbers): Table 1's victims under every attack, with fewer
# episodes so it takes minutes. Before bundles ship, synthetic ones (random
# networks sized for the game) show the pipeline.
SHIPPED=onnx/sumo-ants
if [ -f "$SHIPPED/ppo-s1/bundle.json" ]; then
  echo "==> dmat-run table on the shipped sumo-ants bundles (${EPISODES:-40} episodes; $SHIPPED/RESULTS.md has 500)"
  cargo run --release -p dmat-eval --bin dmat-run -- table --game sumo-ants \
    --victims "$SHIPPED/ppo-s1,$SHIPPED/sappo-s1,$SHIPPED/radial-s1,$SHIPPED/dmat-h1-s1" \
    --episodes "${EPISODES:-40}" --attacks clean,random,mad,rs,rs+mad,vdiff,fla --horizon 1 \
    --seed 0 --out target/dmat-run/main "$@"
else
  echo "==> dmat-run table on synthetic sumo-ants bundles"
  cargo run --release -p dmat-eval --bin dmat-run -- table --game sumo-ants \
    --synthetic-bundles target/dmat-run/bundles --episodes 40 \
    --attacks clean,random,mad,rs,rs+mad,vdiff,fla --seed 0 "$@"
fi
