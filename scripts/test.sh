#!/usr/bin/env bash
# Runs every check the project has, as CI does (.ci/run execs this):
#   setup (native libraries, idempotent) -> rustfmt check -> clippy over the
#   whole workspace (warnings are errors) -> Rust tests of the workspace (unit,
#   integration, examples, benches in test mode, doc tests; the C header drift
#   check is one of them; the games' rule tests) -> the mutation tests, with
#   their counts shown -> the C ABI test
#   program compiled against include/dmat.h and target/debug/libdmat.so,
#   run once per executor (DmatOpenOptions.backend native, then ort) -> the
#   games' C ABI test program against include/dmat_games.h and
#   libdmat_games.so -> the bindings -> the grid runner on a real two-node
#   Ray cluster.
# Exits non-zero on the first failure.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
ROOT="$PWD"
TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
case "$TARGET_DIR" in /*) ;; *) TARGET_DIR="$ROOT/$TARGET_DIR" ;; esac

step() { printf '\n==> %s\n' "$*"; }

step "setup: native libraries (scripts/setup.sh)"
eval "$(bash scripts/setup.sh)"
echo "ORT_DYLIB_PATH=$ORT_DYLIB_PATH"
echo "MUJOCO_DYNAMIC_LINK_DIR=$MUJOCO_DYNAMIC_LINK_DIR"

step "format: cargo fmt --all --check"
cargo fmt --all --check

step "lint: cargo clippy --workspace --all-targets (without and with --all-features) -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
cargo clippy --workspace --all-targets --all-features -- -D warnings

step "test: cargo test --workspace --all-targets --all-features"
cargo test --workspace --all-targets --all-features

step "test: mutation tests of bundle.json, ONNX and transitions inputs (counts and wall time shown)"
cargo test --all-features --test mutation -- --ignored --nocapture
cargo test -p dmat-trainer --test mutation -- --ignored --nocapture

step "test: cargo test --workspace --doc --all-features"
cargo test --workspace --doc --all-features

step "C ABI: tests/c/test_abi.c against include/dmat.h and libdmat.so (native and ort backends)"
cargo build --lib
LIB_DIR="$TARGET_DIR/debug"
[ -f "$LIB_DIR/libdmat.so" ] || { echo "$LIB_DIR/libdmat.so was not built" >&2; exit 1; }
BUNDLES="$TARGET_DIR/test_bundles"
rm -rf "$BUNDLES"
mkdir -p "$BUNDLES"
cargo run --quiet --example make_test_bundles -- "$BUNDLES"
CFLAGS=(-std=c11 -Wall -Wextra -Wpedantic -Werror -Iinclude)
cc "${CFLAGS[@]}" tests/c/test_abi.c -L"$LIB_DIR" -ldmat -Wl,-rpath,"$LIB_DIR" -o "$TARGET_DIR/test_abi"
# One process per backend: ONNX Runtime loads once per process, and the
# program checks a bad library path before its first successful open.
for backend in native ort; do
  "$TARGET_DIR/test_abi" "$BUNDLES/" "$backend"
done

step "C ABI: ONNX Runtime found beside libdmat.so (ORT_DYLIB_PATH unset)"
BESIDE="$TARGET_DIR/ort_beside"
rm -rf "$BESIDE"
mkdir -p "$BESIDE"
cp "$LIB_DIR/libdmat.so" "$ORT_DYLIB_PATH" "$BESIDE/"
cc "${CFLAGS[@]}" tests/c/test_abi.c -L"$BESIDE" -ldmat -Wl,-rpath,"$BESIDE" -o "$BESIDE/test_abi"
env -u ORT_DYLIB_PATH "$BESIDE/test_abi" "$BUNDLES/"

step "games C ABI: tests/c/test_games_abi.c against include/dmat_games.h and libdmat_games.so"
cargo build -p dmat-games-capi
[ -f "$LIB_DIR/libdmat_games.so" ] || { echo "$LIB_DIR/libdmat_games.so was not built" >&2; exit 1; }
cc "${CFLAGS[@]}" tests/c/test_games_abi.c -L"$LIB_DIR" -ldmat_games -Wl,-rpath,"$LIB_DIR" -lm \
  -o "$TARGET_DIR/test_games_abi"
"$TARGET_DIR/test_games_abi"

step "bindings: Python, C and C++ (scripts/test_bindings.sh)"
bash scripts/test_bindings.sh

step "grid: dmat-grid on a real two-node Ray cluster (pytest grid/tests)"
# The debug dmat-train and dmat-run the workspace tests built; Ray from
# setup's cache, on the path of these tests only.
DMAT_BIN="$TARGET_DIR/debug" PYTHONPATH="$ROOT/grid/src:$DMAT_RAY_SITE" \
  python3 -m pytest -q -p no:cacheprovider -s grid/tests

step "all checks passed"
