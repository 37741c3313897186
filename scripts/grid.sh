#!/usr/bin/env bash
# Runs a game's grid spec (docs/grid.md): setup, the release build of
# dmat-train and dmat-run, then dmat-grid. A stopped grid resumes where it
# was: every stage done before is skipped.
#
#   bash scripts/grid.sh SPEC [dmat-grid run options]   (default: --address local)
#   bash scripts/grid.sh onnx/sumo-ants/grid.toml --only 'rs-*'
#   bash scripts/grid.sh onnx/sumo-ants/grid.toml --address auto   (a running cluster)
#   bash scripts/grid.sh onnx/sumo-ants/grid.toml --sequential     (no Ray)
set -euo pipefail
{
cd "$(dirname "${BASH_SOURCE[0]}")/.."
[ $# -ge 1 ] || { echo "usage: bash scripts/grid.sh SPEC [dmat-grid run options]" >&2; exit 2; }
eval "$(bash scripts/setup.sh)"
cargo build --release -p dmat-trainer -p dmat-eval >&2
export PYTHONPATH="$PWD/grid/src:$DMAT_RAY_SITE${PYTHONPATH:+:$PYTHONPATH}"
export PATH="$DMAT_RAY_SITE/bin:$PATH"
spec=$1
shift
case " $* " in
  *" --address "*|*" --sequential "*) ;;
  *) set -- --address local "$@" ;;
esac
exec python3 -m dmat_grid run "$spec" "$@"
}
