#!/usr/bin/env bash
# The bindings' tests (Python, C, C++), run from the repository root after
#   eval "$(bash scripts/setup.sh)"; cargo build --lib
#   cargo run --example make_test_bundles -- target/test_bundles
# (builds libdmat and the bundles itself when they are missing):
#   C: bindings/c built by its Makefile and by CMake (find_package(dmat));
#      the simulator example, the thread test and the 1000-cycle leak test
#      (under LeakSanitizer, with a resident-memory bound, after a negative
#      control that a runtime never freed is reported); all of them once
#      under AddressSanitizer + UndefinedBehaviorSanitizer; the C simulator and
#      the C++ example once under valgrind memcheck, and the cycle program
#      under valgrind memcheck, DMAT_VALGRIND_CYCLES cycles (3 by default,
#      1000 in CI; errors and definite or indirect leaks fail;
#      bindings/c/valgrind.supp explains the three suppressions, all outside
#      dmat).
#   C++: bindings/cpp/example.cpp and test_wrapper.cpp as C++17 and C++20, through pkg-config
#      (dmat.pc) and CMake (find_package(dmat)) from an installed prefix,
#      and under ASan + UBSan.
#   Rust: bindings/rust/parity.rs (the Rust API) prints the same numbers as
#      bindings/c/parity (the C ABI), text for text; pytest then shows that
#      Python gives the C numbers bit for bit.
#   Python: pip install ./bindings/python into a temporary folder, then
#      pytest bindings/python/tests against that copy (dmat.games on
#      libdmat_games with the pinned pettingzoo of scripts/setup.sh: the
#      PettingZoo API and seed tests of the four games, episodes bit for bit
#      against the Rust games, the Python training example end to end).
# Idempotent; exits non-zero on the first failure. Outputs go to
# $TARGET/bindings (TARGET: $CARGO_TARGET_DIR or target).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
ROOT="$PWD"
TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
case "$TARGET_DIR" in /*) ;; *) TARGET_DIR="$ROOT/$TARGET_DIR" ;; esac
OUT="$TARGET_DIR/bindings"
CACHE="${DMAT_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/dmat}"
CYCLES="${DMAT_LEAK_CYCLES:-1000}"
VALGRIND_CYCLES="${DMAT_VALGRIND_CYCLES:-3}"
CMAKE_VERSION="${DMAT_CMAKE_VERSION:-4.5.1}"
T0=$SECONDS

step() { printf '\n==> [%3ds] %s\n' "$((SECONDS - T0))" "$*"; }
# Runs a test program, printing its last line, or all of its output if it fails.
quiet() {
  local log="$OUT/quiet.log"
  if "$@" >"$log" 2>&1; then tail -n 1 "$log"; else cat "$log"; echo "failed: $*" >&2; return 1; fi
}

step "bindings: prerequisites (ONNX Runtime, libdmat, test bundles)"
if [ -z "${ORT_DYLIB_PATH:-}" ] || [ -z "${DMAT_GAMES_PY_SITE:-}" ]; then
  eval "$(bash scripts/setup.sh)"
fi
echo "ORT_DYLIB_PATH=$ORT_DYLIB_PATH"
LIB_DIR="$TARGET_DIR/debug"
if [ ! -f "$LIB_DIR/libdmat.so" ]; then
  cargo build --lib
fi
[ -f "$LIB_DIR/libdmat.so" ] || { echo "$LIB_DIR/libdmat.so was not built" >&2; exit 1; }
BUNDLES="$TARGET_DIR/test_bundles"
for b in good no_rs_q chained latched corrupt_onnx sha_mismatch unsupported_op; do
  if [ ! -f "$BUNDLES/$b/bundle.json" ]; then
    mkdir -p "$BUNDLES"
    cargo run --quiet --example make_test_bundles -- "$BUNDLES"
    break
  fi
done
rm -rf "$OUT"
mkdir -p "$OUT"
# A private copy: a concurrent scripts/test.sh rewrites target/test_bundles.
cp -r "$BUNDLES" "$OUT/bundles"
BUNDLES="$OUT/bundles"
GOOD="$BUNDLES/good"

step "bindings: cmake $CMAKE_VERSION from PyPI (cached in $CACHE)"
CMAKE_DIR="$CACHE/cmake-$CMAKE_VERSION"
CMAKE="$CMAKE_DIR/cmake/data/bin/cmake"
if [ ! -x "$CMAKE" ]; then
  tmp="$CMAKE_DIR.tmp.$$"
  rm -rf "$tmp"
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore --no-deps --no-compile \
    --target "$tmp" "cmake==$CMAKE_VERSION"
  rm -rf "$CMAKE_DIR"
  mv "$tmp" "$CMAKE_DIR"
fi
"$CMAKE" --version | head -n 1

# The 1000-cycle leak tests take most of the time; they run in the background
# (LeakSanitizer only: no shadow memory, close to native speed) while the
# other steps run, and are waited for at the end.
step "C: leak test, $CYCLES open/act/perturb/free cycles (check every 10th) under LeakSanitizer and natively with a memory bound (background)"
LSAN_CC=(cc -std=c11 -O1 -g -fsanitize=leak -Wall -Wextra -Wpedantic -Werror -Iinclude
  bindings/c/cycles.c -L"$LIB_DIR" -ldmat -Wl,-rpath,"$LIB_DIR")
"${LSAN_CC[@]}" -o "$OUT/cycles_lsan"
"${LSAN_CC[@]}" -DCYCLES_LEAK_ON_PURPOSE -o "$OUT/cycles_lsan_leaky"
# Negative control: a runtime deliberately not freed must be reported.
if LSAN_OPTIONS="exitcode=23" "$OUT/cycles_lsan_leaky" "$GOOD" 2 >"$OUT/leaky.log" 2>&1; then
  cat "$OUT/leaky.log"
  echo "LeakSanitizer did not report a runtime that was never freed" >&2
  exit 1
fi
grep -m1 "SUMMARY: LeakSanitizer" "$OUT/leaky.log" | sed 's/^/negative control (expected): /'
# Unreachable blocks fail (LeakSanitizer); memory that stays referenced is
# bounded by the resident-set growth from cycle N/10 to N (MAX_GROWTH_KIB),
# measured without the sanitizer (whose allocator and stack depot grow).
cc -std=c11 -O1 -g -Wall -Wextra -Wpedantic -Werror -Iinclude bindings/c/cycles.c \
  -L"$LIB_DIR" -ldmat -Wl,-rpath,"$LIB_DIR" -o "$OUT/cycles_native"
LSAN_OPTIONS="exitcode=23" "$OUT/cycles_lsan" "$GOOD" "$CYCLES" >"$OUT/cycles_lsan.log" 2>&1 &
LSAN_PID=$!
"$OUT/cycles_native" "$GOOD" "$CYCLES" "${DMAT_LEAK_MAX_GROWTH_KIB:-4096}" \
  >"$OUT/cycles_native.log" 2>&1 &
NATIVE_PID=$!
trap 'kill "$LSAN_PID" "$NATIVE_PID" 2>/dev/null || true' EXIT

step "C: make -C bindings/c (-Wall -Wextra -Wpedantic -Werror)"
make -s -C bindings/c BUILD="$OUT/c" LIBDIR="$LIB_DIR"

# valgrind memcheck of the cycle program. About 1.7 s a cycle here (ONNX
# Runtime's session set-up under memcheck): a long run (CI sets
# DMAT_VALGRIND_CYCLES=1000) goes to the background like the leak tests above
# and is waited for at the end; a short one runs here.
VG=(valgrind --quiet --leak-check=full --show-leak-kinds=definite,indirect
  --errors-for-leak-kinds=definite,indirect --error-exitcode=1
  --suppressions="$ROOT/bindings/c/valgrind.supp")
if [ "$VALGRIND_CYCLES" -ge 100 ]; then
  step "C: valgrind memcheck, $VALGRIND_CYCLES open/act/perturb/free cycles (check every 10th) (background)"
  "${VG[@]}" "$OUT/c/cycles" "$GOOD" "$VALGRIND_CYCLES" >"$OUT/cycles_valgrind.log" 2>&1 &
  VG_PID=$!
  trap 'kill "$LSAN_PID" "$NATIVE_PID" "$VG_PID" 2>/dev/null || true' EXIT
fi

step "C: simulator example"
"$OUT/c/simulator" "$GOOD" 20

step "C: threads, each with its own runtime and sharing one, against single-threaded results"
"$OUT/c/threads" "$GOOD" 4

step "C and Rust give the same numbers: bindings/c/parity vs bindings/rust/parity.rs (Rust API)"
# parity.rs is the root crate's example `parity`.
"$OUT/c/parity" "$GOOD" 3 >"$OUT/parity_c.txt"
cargo build --quiet --example parity
RUST_PARITY="$TARGET_DIR/debug/examples/parity"
"$RUST_PARITY" "$GOOD" "$OUT/parity_c.txt" >"$OUT/parity_rust.txt"
grep -v '^layout \|^version ' "$OUT/parity_c.txt" >"$OUT/parity_c_values.txt"
diff "$OUT/parity_c_values.txt" "$OUT/parity_rust.txt" >/dev/null \
  || { diff "$OUT/parity_c_values.txt" "$OUT/parity_rust.txt" | cut -c1-200 | head -20; echo "C and Rust differ" >&2; exit 1; }
echo "identical: $(grep -c '^perturb ' "$OUT/parity_rust.txt") perturbations (every attack), act, value and check, $(wc -w <"$OUT/parity_rust.txt") words"

step "C and C++: install into a prefix (bindings/install.sh), dmat.pc and dmatConfig.cmake"
PREFIX="$OUT/prefix"
bash bindings/install.sh "$PREFIX" "$LIB_DIR"
export PKG_CONFIG_PATH="$PREFIX/lib/pkgconfig${PKG_CONFIG_PATH:+:$PKG_CONFIG_PATH}"
pkg-config --modversion dmat
[ "$(pkg-config --modversion dmat)" = "$(sed -n 's/^#define DMAT_VERSION_\(MAJOR\|MINOR\|PATCH\) \([0-9]*\)$/\2/p' include/dmat.h | paste -sd.)" ]

step "C: CMake build of bindings/c (find_package(dmat) from the checkout in place)"
"$CMAKE" -S bindings/c -B "$OUT/c-cmake" -Ddmat_DIR="$ROOT/bindings/cpp/cmake" \
  -DDMAT_LIBRARY="$LIB_DIR/libdmat.so" -DCMAKE_BUILD_TYPE=Debug >"$OUT/c-cmake.log" \
  || { cat "$OUT/c-cmake.log"; exit 1; }
"$CMAKE" --build "$OUT/c-cmake" -j 2 -- -s >/dev/null
"$OUT/c-cmake/simulator" "$GOOD" 5

step "C++: example.cpp and test_wrapper.cpp as C++17 and C++20 through pkg-config"
for std in c++17 c++20; do
  for prog in example test_wrapper; do
    # shellcheck disable=SC2046
    g++ -std=$std -O1 -g -Wall -Wextra -Wpedantic -Werror "bindings/cpp/$prog.cpp" \
      $(pkg-config --cflags --libs dmat) -Wl,-rpath,"$(pkg-config --variable=libdir dmat)" \
      -o "$OUT/cpp_${prog}_$std"
  done
  "$OUT/cpp_example_$std" "$GOOD" 5
  quiet "$OUT/cpp_test_wrapper_$std" "$BUNDLES"
done

step "C++: CMake build of bindings/cpp (find_package(dmat) from the installed prefix)"
"$CMAKE" -S bindings/cpp -B "$OUT/cpp-cmake" -DCMAKE_PREFIX_PATH="$PREFIX" \
  -DCMAKE_BUILD_TYPE=Debug >"$OUT/cpp-cmake.log" || { cat "$OUT/cpp-cmake.log"; exit 1; }
"$CMAKE" --build "$OUT/cpp-cmake" -j 2 -- -s >/dev/null
quiet "$OUT/cpp-cmake/dmat_cpp_example" "$GOOD" 3
quiet "$OUT/cpp-cmake/dmat_cpp_test_wrapper" "$BUNDLES"

step "C and C++ under AddressSanitizer + UndefinedBehaviorSanitizer"
make -s -C bindings/c BUILD="$OUT/c-asan" LIBDIR="$LIB_DIR" SANITIZE=address,undefined
for prog in example test_wrapper; do
  g++ -std=c++20 -O1 -g -fsanitize=address,undefined -fno-omit-frame-pointer \
    -fno-sanitize-recover=all -Wall -Wextra -Wpedantic -Werror -Iinclude -Ibindings/cpp/include \
    "bindings/cpp/$prog.cpp" -L"$LIB_DIR" -ldmat -Wl,-rpath,"$LIB_DIR" -o "$OUT/cpp_${prog}_asan"
done
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:exitcode=23"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
"$OUT/c-asan/simulator" "$GOOD" 10
"$OUT/c-asan/threads" "$GOOD" 3
"$OUT/c-asan/cycles" "$GOOD" 10
"$OUT/c-asan/parity" "$GOOD" 2 >/dev/null && echo "ok: parity under ASan + UBSan"
"$OUT/cpp_example_asan" "$GOOD" 3
quiet "$OUT/cpp_test_wrapper_asan" "$BUNDLES"
unset ASAN_OPTIONS UBSAN_OPTIONS

step "C and C++ examples under valgrind memcheck"
"${VG[@]}" "$OUT/c/simulator" "$GOOD" 3
"${VG[@]}" "$OUT/cpp_example_c++17" "$GOOD" 3
if [ -z "${VG_PID:-}" ]; then
  step "C: valgrind memcheck ($VALGRIND_CYCLES open/act/perturb/free cycles (check every 10th))"
  "${VG[@]}" "$OUT/c/cycles" "$GOOD" "$VALGRIND_CYCLES"
fi

step "Python: pip install ./bindings/python into a temporary folder"
# The build backend (setuptools, wheel) comes from PyPI once, into the cache,
# so later runs need no network: pip builds without isolation, with them on
# PYTHONPATH.
PY_BUILD="$CACHE/python-build-setuptools-84.2.1"
if [ ! -d "$PY_BUILD/setuptools" ] || [ ! -d "$PY_BUILD/wheel" ]; then
  tmp="$PY_BUILD.tmp.$$"
  rm -rf "$tmp"
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore --no-deps \
    --no-compile --target "$tmp" "setuptools==84.2.1" "wheel==0.48.0" "packaging==26.4"
  rm -rf "$PY_BUILD"
  mv "$tmp" "$PY_BUILD"
fi
export DMAT_PIP_BUILD_PATH="$PY_BUILD"
PY_SITE="$OUT/python-site"
PY_SRC="$OUT/python-src"
cp -r bindings/python "$PY_SRC"   # build from a copy: nothing is written into the checkout
rm -rf "$PY_SRC/build" "$PY_SRC"/src/*.egg-info
PYTHONPATH="$PY_BUILD" python3 -m pip install --quiet --disable-pip-version-check \
  --root-user-action=ignore --no-deps --no-build-isolation --target "$PY_SITE" "$PY_SRC"
PYTHONPATH="$PY_SITE" python3 -c "import dmat, sys; assert dmat.__file__.startswith(sys.argv[1]), dmat.__file__; print('installed', dmat.__file__)" "$PY_SITE"

step "Python: libdmat_games, the Rust games' episode printer, dmat-train and dmat-run (debug)"
cargo build --quiet -p dmat-games-capi -p dmat-trainer --bin dmat-train -p dmat-eval --bin dmat-run
cargo build --quiet -p dmat-games --example episode
[ -f "$LIB_DIR/libdmat_games.so" ] || { echo "$LIB_DIR/libdmat_games.so was not built" >&2; exit 1; }

step "Python: pytest bindings/python/tests (the installed copy; dmat.games with pettingzoo from $DMAT_GAMES_PY_SITE)"
PYTHONPATH="$PY_SITE:$DMAT_GAMES_PY_SITE" DMAT_LIBRARY="$LIB_DIR/libdmat.so" DMAT_TEST_BUNDLES="$BUNDLES" \
  DMAT_GAMES_LIBRARY="$LIB_DIR/libdmat_games.so" DMAT_GAMES_EPISODE_EXE="$LIB_DIR/examples/episode" \
  DMAT_PARITY_EXE="$OUT/c/parity" PYTHONDONTWRITEBYTECODE=1 \
  python3 -m pytest -q -p no:cacheprovider --junitxml="$OUT/pytest.xml" bindings/python/tests
python3 - "$OUT/pytest.xml" <<'PY'
import sys, xml.etree.ElementTree as ET
root = ET.parse(sys.argv[1]).getroot()
s = root if root.tag == "testsuite" else root.find("testsuite")
tests, bad = int(s.get("tests")), int(s.get("failures")) + int(s.get("errors"))
skipped = int(s.get("skipped"))
print(f"pytest: {tests} tests, {bad} failed or errored, {skipped} skipped")
sys.exit(0 if tests >= 50 and bad == 0 and skipped == 0 else 1)
PY

step "C: waiting for the $CYCLES-cycle leak tests"
if ! wait "$LSAN_PID"; then
  cat "$OUT/cycles_lsan.log"
  echo "the $CYCLES-cycle leak test under LeakSanitizer failed (report above)" >&2
  exit 1
fi
echo "LeakSanitizer: $(tail -n 1 "$OUT/cycles_lsan.log"), no leak reported"
if ! wait "$NATIVE_PID"; then
  cat "$OUT/cycles_native.log"
  echo "the $CYCLES-cycle memory-growth test failed (report above)" >&2
  exit 1
fi
cat "$OUT/cycles_native.log"
if [ -n "${VG_PID:-}" ]; then
  step "C: waiting for the $VALGRIND_CYCLES-cycle valgrind run"
  if ! wait "$VG_PID"; then
    cat "$OUT/cycles_valgrind.log"
    echo "the $VALGRIND_CYCLES-cycle run under valgrind failed or leaked (report above)" >&2
    exit 1
  fi
  echo "valgrind: $(tail -n 1 "$OUT/cycles_valgrind.log"), no error or leak reported"
fi
trap - EXIT

step "bindings: all passed"
