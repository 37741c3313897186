#!/usr/bin/env bash
# The main job: installs the native libraries if needed, runs the runtime
# demo, then `dmat-run table` (release builds). Extra arguments go to dmat-run.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

echo "==> setup: native libraries (scripts/setup.sh)"
eval "$(bash scripts/setup.sh)"

echo "==> cargo run --release --example demo"
cargo run --release --example demo

# Until trained bundles ship under onnx/, dmat-run plays synthetic bundles
# (random networks sized for the game) so the table's pipeline is visible.
echo "==> dmat-run table on synthetic sumo-ants bundles"
cargo run --release --features games --bin dmat-run -- table --game sumo-ants \
  --synthetic-bundles target/dmat-run/bundles --episodes 40 \
  --attacks clean,random,mad,rs,rs+mad,vdiff,fla --seed 0 "$@"
