#!/usr/bin/env bash
# Idempotent: installs the native libraries dmat needs from the package
# registries into a per-machine cache outside the checkout, then prints the
# environment the build needs (eval "$(scripts/setup.sh)").
#
# Only the PyPI wheel of ONNX Runtime is used: its capi/ folder ships the
# versioned shared library, nothing else is downloaded.
set -euo pipefail

ORT_VERSION="${DMAT_ORT_VERSION:-1.31.1}"
CACHE="${DMAT_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/dmat}"
ORT_DIR="$CACHE/onnxruntime-$ORT_VERSION"

log() { echo "setup: $*" >&2; }

find_ort() { ls "$ORT_DIR"/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n 1; }

if [ -z "$(find_ort)" ]; then
  log "installing onnxruntime==$ORT_VERSION into $ORT_DIR"
  tmp="$ORT_DIR.tmp.$$"
  rm -rf "$tmp"
  python3 -m pip install --quiet --no-deps --no-compile --target "$tmp" "onnxruntime==$ORT_VERSION" >&2
  rm -rf "$ORT_DIR"
  mv "$tmp" "$ORT_DIR"
fi
ORT_LIB="$(find_ort)"
[ -n "$ORT_LIB" ] || { log "no libonnxruntime.so.* under $ORT_DIR"; exit 1; }

# The Python test side needs numpy (and pytest); installed once per machine.
if ! python3 -c "import numpy, pytest" 2>/dev/null; then
  log "installing numpy and pytest"
  python3 -m pip install --quiet numpy pytest >&2
fi

echo "export ORT_DYLIB_PATH='$ORT_LIB'"
echo "export DMAT_CACHE='$CACHE'"
