#!/usr/bin/env bash
# The main job: installs the native libraries if needed, then runs the demo
# (release build). Extra arguments are passed to the demo.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

echo "==> setup: native libraries (scripts/setup.sh)"
eval "$(bash scripts/setup.sh)"

if [ -f examples/demo.rs ] || [ -f examples/demo/main.rs ]; then
  echo "==> cargo run --release --example demo"
  exec cargo run --release --example demo -- "$@"
else
  echo "examples/demo does not exist yet: nothing to run"
  exit 0
fi
