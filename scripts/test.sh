#!/usr/bin/env bash
# Runs every check the project has, as CI does (.ci/run execs this):
#   setup (native libraries, idempotent) -> rustfmt check -> clippy over the
#   whole workspace (warnings are errors) -> Rust tests of the workspace (unit,
#   integration, examples, benches in test mode, doc tests; the C header drift
#   check is one of them; the games' rule tests) -> the C ABI test
#   program compiled against include/dmat.h and target/debug/libdmat.so.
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

step "lint: cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings

step "test: cargo test --workspace --all-targets"
cargo test --workspace --all-targets

step "test: cargo test --workspace --doc"
cargo test --workspace --doc

step "C ABI: tests/c/test_abi.c against include/dmat.h and libdmat.so"
if [ ! -f tests/c/test_abi.c ]; then
  echo "skipped: tests/c/test_abi.c does not exist yet"
else
  [ -f include/dmat.h ] || { echo "include/dmat.h is missing" >&2; exit 1; }
  cargo build --lib
  LIB_DIR="$TARGET_DIR/debug"
  [ -f "$LIB_DIR/libdmat.so" ] || { echo "$LIB_DIR/libdmat.so was not built" >&2; exit 1; }
  BUNDLES="$TARGET_DIR/test_bundles"
  if [ -f examples/make_test_bundles.rs ] || [ -f examples/make_test_bundles/main.rs ]; then
    rm -rf "$BUNDLES"
    mkdir -p "$BUNDLES"
    cargo run --quiet --example make_test_bundles -- "$BUNDLES"
  else
    echo "note: examples/make_test_bundles does not exist yet; running without generated bundles"
    mkdir -p "$BUNDLES"
  fi
  cc -std=c11 -Wall -Wextra -Wpedantic -Werror -Iinclude tests/c/test_abi.c \
    -L"$LIB_DIR" -ldmat -Wl,-rpath,"$LIB_DIR" -o "$TARGET_DIR/test_abi"
  "$TARGET_DIR/test_abi" "$BUNDLES/"
fi

step "all checks passed"
