"""The Python vector form's speed against the Rust games', in one run on one
machine: N games of one kind stepped together on every core, each reset
with the next seed when it ends, for the same wall time; first the Rust
games (``games/examples/vector_steps.rs``), then ``dmat.games.VectorGames``
with autoreset, then the Rust games again (so a machine that slows down
during the run shows as two different Rust figures).

    python3 bindings/python/bench/games_bench.py [--game sumo-ants] [--games 64] [--seconds 10]

Prints one line per measurement and the ratio Python / Rust (the mean of
the two Rust figures).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(REPO / "bindings" / "python" / "src"))

from dmat import games  # noqa: E402


def rust(exe: Path, game: str, n: int, seconds: float) -> float:
    out = subprocess.run([str(exe), game, str(n), str(seconds)], check=True,
                         capture_output=True, text=True).stdout
    r = json.loads(out)
    print(f"rust   {game} x {n}: {r['steps_per_second']:10.0f} env steps/s ({r['steps']} steps)")
    return float(r["steps_per_second"])


def python(game: str, n: int, seconds: float) -> float:
    vec = games.VectorGames(game, n, autoreset=True)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    table = [(rng.uniform(-1, 1, (n, vec.act_dims[0])).astype(np.float32),
              rng.uniform(-1, 1, (n, vec.act_dims[1])).astype(np.float32)) for _ in range(64)]
    steps, t = 0, 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        a0, a1 = table[t % len(table)]
        vec.step(a0, a1)
        steps += n
        t += 1
    rate = steps / (time.perf_counter() - start)
    print(f"python {game} x {n}: {rate:10.0f} env steps/s ({steps} steps)")
    vec.close()
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--game", default="sumo-ants")
    ap.add_argument("--games", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rust-exe", type=Path, default=REPO / "target" / "release" / "examples" / "vector_steps")
    a = ap.parse_args()
    if not a.rust_exe.is_file():
        sys.exit(f"{a.rust_exe} is missing: cargo build --release -p dmat-games --example vector_steps")
    r1 = rust(a.rust_exe, a.game, a.games, a.seconds)
    p = python(a.game, a.games, a.seconds)
    r2 = rust(a.rust_exe, a.game, a.games, a.seconds)
    print(f"python / rust: {p / ((r1 + r2) / 2):.3f} (library {games.loaded_path()})")


if __name__ == "__main__":
    main()
