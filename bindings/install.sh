#!/usr/bin/env bash
# Installs dmat for C and C++ users into a prefix:
#   PREFIX/include/dmat.h, dmat.hpp
#   PREFIX/lib/libdmat.so (and libdmat.a when built)
#   PREFIX/lib/cmake/dmat/dmatConfig.cmake, dmatConfigVersion.cmake  (find_package(dmat))
#   PREFIX/lib/pkgconfig/dmat.pc                                     (pkg-config dmat)
#
# Usage: bash bindings/install.sh PREFIX [LIBDIR]
#   LIBDIR: the folder holding libdmat.so (default target/release if built, else target/debug)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ $# -ge 1 ] && [ $# -le 2 ] || { echo "usage: $0 PREFIX [LIBDIR]" >&2; exit 2; }
mkdir -p "$1"
PREFIX="$(cd "$1" && pwd)"
LIBDIR="${2:-}"
if [ -z "$LIBDIR" ]; then
  if [ -f "$ROOT/target/release/libdmat.so" ]; then LIBDIR="$ROOT/target/release"; else LIBDIR="$ROOT/target/debug"; fi
fi
[ -f "$LIBDIR/libdmat.so" ] || { echo "install.sh: no libdmat.so in $LIBDIR (cargo build --release)" >&2; exit 1; }
ver() { sed -n "s/^#define DMAT_VERSION_$1 \([0-9]*\)$/\1/p" "$ROOT/include/dmat.h"; }
VERSION="$(ver MAJOR).$(ver MINOR).$(ver PATCH)"

mkdir -p "$PREFIX/include" "$PREFIX/lib/cmake/dmat" "$PREFIX/lib/pkgconfig"
install -m 644 "$ROOT/include/dmat.h" "$ROOT/bindings/cpp/include/dmat.hpp" "$PREFIX/include/"
install -m 755 "$LIBDIR/libdmat.so" "$PREFIX/lib/"
if [ -f "$LIBDIR/libdmat.a" ]; then install -m 644 "$LIBDIR/libdmat.a" "$PREFIX/lib/"; fi
install -m 644 "$ROOT/bindings/cpp/cmake/dmatConfig.cmake" \
  "$ROOT/bindings/cpp/cmake/dmatConfigVersion.cmake" "$PREFIX/lib/cmake/dmat/"
sed -e "s|@PREFIX@|$PREFIX|g" -e "s|@VERSION@|$VERSION|g" "$ROOT/bindings/cpp/dmat.pc.in" \
  > "$PREFIX/lib/pkgconfig/dmat.pc"
echo "installed dmat $VERSION into $PREFIX (libdmat from $LIBDIR)"
