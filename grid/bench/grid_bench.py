"""Wall time of the tiny grid (grid/tests/grids/tiny.toml) one stage at a
time, on a one-node Ray instance (`--address local`) and on a two-node
local cluster (one CPU each), and the grid's overhead per task: N stages
whose command does nothing but write its output, on each. Prints Markdown.

    eval "$(bash scripts/setup.sh)"; cargo build -p dmat-trainer -p dmat-eval
    PYTHONPATH=grid/src:grid/tests:$DMAT_RAY_SITE python3 grid/bench/grid_bench.py [--tasks 40]
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
import time
from pathlib import Path

from conftest import TINY, Cluster, bin_dir, grid

NOOP = """[grid]
name = "noop"
[lists]
i = [{items}]
[[stage]]
name = "noop-{{i}}"
matrix = {{ i = "i" }}
command = "touch out-{{i}}"
outputs = "out-{{i}}"
"""


def timed(*args: str, env=None) -> float:
    t0 = time.monotonic()
    p = grid(*args, env=env)
    secs = time.monotonic() - t0
    m = re.search(r"in ([0-9.]+) s$", p.stderr.strip().splitlines()[-1])
    return float(m.group(1)) if m else secs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", type=int, default=40)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="dmat-grid-bench-"))
    noop = work / "noop.toml"
    noop.write_text(NOOP.format(items=", ".join(f'"{i}"' for i in range(args.tasks))))
    b = f"bin={bin_dir()}"

    def fresh(name: str) -> Path:
        d = work / name
        d.mkdir()
        return d

    rows = []
    seq = timed("run", str(TINY), "--storage", str(fresh("tiny-seq")), "--set", b, "--sequential", "--quiet")
    seq_noop = timed("run", str(noop), "--storage", str(fresh("noop-seq")), "--sequential", "--quiet")
    rows.append(("sequential (no Ray)", seq, seq_noop))
    one = timed("run", str(TINY), "--storage", str(fresh("tiny-local")), "--set", b, "--address", "local", "--quiet")
    one_noop = timed("run", str(noop), "--storage", str(fresh("noop-local")), "--address", "local", "--quiet")
    rows.append((f"one-node Ray (`--address local`, {os.cpu_count()} CPUs)", one, one_noop))
    c = Cluster()
    try:
        two = timed("run", str(TINY), "--storage", str(fresh("tiny-two")), "--set", b, "--address", c.address,
                    "--quiet", env=c.env)
        two_noop = timed("run", str(noop), "--storage", str(fresh("noop-two")), "--address", c.address,
                         "--quiet", env=c.env)
        rows.append(("two-node local cluster (1 CPU each)", two, two_noop))
    finally:
        c.stop()
    print(f"| where | tiny grid (17 stages) | {args.tasks} no-op stages | per task |")
    print("|---|---:|---:|---:|")
    for name, tiny, nop in rows:
        print(f"| {name} | {tiny:.1f} s | {nop:.1f} s | {1000 * nop / args.tasks:.0f} ms |")
    print(f"\n(wall time of `dmat-grid run` after Ray is up; the two-node cluster took {c.start_seconds:.1f} s to start)")


if __name__ == "__main__":
    main()
