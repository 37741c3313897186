#!/usr/bin/env bash
# Idempotent: installs the native libraries dmat needs from the package
# registries into a per-machine cache outside the checkout, then prints the
# environment the build needs (eval "$(scripts/setup.sh)").
#
# Only the PyPI wheels of ONNX Runtime and MuJoCo are used: they ship the
# versioned shared libraries, nothing else is downloaded.
set -euo pipefail

ORT_VERSION="${DMAT_ORT_VERSION:-1.31.1}"
CACHE="${DMAT_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/dmat}"
ORT_DIR="$CACHE/onnxruntime-$ORT_VERSION"
MUJOCO_VERSION="3.17.0"
MUJOCO_DIR="$CACHE/mujoco-$MUJOCO_VERSION"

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

# MuJoCo (games crate): only the PyPI wheel mujoco==$MUJOCO_VERSION is used, for
# its mujoco/libmujoco.so.<version>. mujoco-rs links against `libmujoco.so` in
# MUJOCO_DYNAMIC_LINK_DIR, so a folder with that link is made beside it.
find_mujoco() { ls "$MUJOCO_DIR"/mujoco/libmujoco.so."$MUJOCO_VERSION" 2>/dev/null | head -n 1; }

if [ -z "$(find_mujoco)" ]; then
  log "installing mujoco==$MUJOCO_VERSION into $MUJOCO_DIR"
  tmp="$MUJOCO_DIR.tmp.$$"
  rm -rf "$tmp"
  python3 -m pip install --quiet --no-deps --no-compile --target "$tmp" "mujoco==$MUJOCO_VERSION" >&2
  rm -rf "$MUJOCO_DIR"
  mv "$tmp" "$MUJOCO_DIR"
fi
MUJOCO_LIB="$(find_mujoco)"
[ -n "$MUJOCO_LIB" ] || { log "no libmujoco.so.$MUJOCO_VERSION under $MUJOCO_DIR"; exit 1; }
MUJOCO_LINK_DIR="$MUJOCO_DIR/link"
mkdir -p "$MUJOCO_LINK_DIR"
ln -sfn "$MUJOCO_LIB" "$MUJOCO_LINK_DIR/libmujoco.so"
ln -sfn "$MUJOCO_LIB" "$MUJOCO_LINK_DIR/libmujoco.so.$MUJOCO_VERSION"

# libtorch (trainer crate, through tch 0.26 which expects PyTorch 2.13.0):
# the PyPI torch wheel without its dependencies, plus the two CUDA runtime
# wheels its libraries are linked against (CPU use needs nothing more). The
# build reads LIBTORCH; trainer/build.rs puts its lib folder on the rpath.
TORCH_VERSION="2.13.0"
TORCH_DIR="$CACHE/torch-$TORCH_VERSION"
find_torch() { ls "$TORCH_DIR"/torch/lib/libtorch_cpu.so 2>/dev/null | head -n 1; }

if [ -z "$(find_torch)" ]; then
  log "installing torch==$TORCH_VERSION (no dependencies, CUDA runtime wheels) into $TORCH_DIR"
  tmp="$TORCH_DIR.tmp.$$"
  rm -rf "$tmp"
  python3 -m pip install --quiet --no-deps --no-compile --target "$tmp" \
    "torch==$TORCH_VERSION" "nvidia-cuda-runtime==13.0.96" "nvidia-cuda-cupti==13.0.85" >&2
  rm -rf "$TORCH_DIR"
  mv "$tmp" "$TORCH_DIR"
fi
[ -n "$(find_torch)" ] || { log "no libtorch_cpu.so under $TORCH_DIR/torch/lib"; exit 1; }

# The Python test side needs numpy (and pytest); installed once per machine.
if ! python3 -c "import numpy, pytest" 2>/dev/null; then
  log "installing numpy and pytest"
  python3 -m pip install --quiet numpy pytest >&2
fi

# Ray (and tqdm) for dmat-grid, the grid runner (grid/): the PyPI wheels
# with their dependencies, into their own folder of the cache, put on
# PYTHONPATH only by what runs the grid (scripts/grid.sh, the grid tests),
# so nothing else sees Ray's dependencies.
RAY_VERSION="2.61.0"
RAY_DIR="$CACHE/ray-$RAY_VERSION"
if [ ! -f "$RAY_DIR/ray/__init__.py" ] || [ ! -f "$RAY_DIR/tqdm/__init__.py" ]; then
  log "installing ray==$RAY_VERSION and tqdm (with their dependencies) into $RAY_DIR"
  tmp="$RAY_DIR.tmp.$$"
  rm -rf "$tmp"
  python3 -m pip install --quiet --disable-pip-version-check --no-compile --target "$tmp" \
    "ray==$RAY_VERSION" "tqdm>=4.60" >&2
  rm -rf "$RAY_DIR"
  mv "$tmp" "$RAY_DIR"
fi

# PettingZoo (with Gymnasium) for dmat.games' ParallelEnv, and onnx for the
# Python training example's export: pinned PyPI wheels without their
# dependencies (numpy is the machine's), into their own folder of the cache,
# put on PYTHONPATH by the bindings' tests.
GAMES_PY_DIR="$CACHE/python-games-pettingzoo-1.27.0"
if [ ! -f "$GAMES_PY_DIR/pettingzoo/__init__.py" ] || [ ! -f "$GAMES_PY_DIR/onnx/__init__.py" ]; then
  log "installing pettingzoo, gymnasium and onnx into $GAMES_PY_DIR"
  tmp="$GAMES_PY_DIR.tmp.$$"
  rm -rf "$tmp"
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore --no-deps \
    --no-compile --target "$tmp" "pettingzoo==1.27.0" "gymnasium==1.4.0" "cloudpickle==3.1.3" "farama-notifications==0.0.6" \
    "typing_extensions==4.16.0" "onnx==1.23.2" "protobuf==7.37.1" "ml_dtypes==0.7.0" >&2
  rm -rf "$GAMES_PY_DIR"
  mv "$tmp" "$GAMES_PY_DIR"
fi

echo "export ORT_DYLIB_PATH='$ORT_LIB'"
echo "export MUJOCO_DYNAMIC_LINK_DIR='$MUJOCO_LINK_DIR'"
echo "export LIBTORCH='$TORCH_DIR/torch'"
echo "export LIBTORCH_CXX11_ABI=1"
echo "export DMAT_CACHE='$CACHE'"
echo "export DMAT_RAY_SITE='$RAY_DIR'"
echo "export DMAT_GAMES_PY_SITE='$GAMES_PY_DIR'"
