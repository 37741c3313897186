"""Where a Sumo Ants agent fails against a do-nothing opponent: its wins,
ties and losses by ring radius R, and how each lost or tied episode ended.

    cargo build --release -p dmat -p dmat-games-capi     # libdmat.so, libdmat_games.so
    PYTHONPATH=bindings/python/src python3 runs/sumo-ants/original-starts/by_radius.py \
        BUNDLE victim|attacker [EPISODES] [SEED]

(numpy is all it needs of Python's packages; the libraries are found in
target/release.)

The agent acts with its policy's mean (as `dmat-run table --actions mean`)
on the original starts; the opponent's actions are zero. Episode i is
`dmat.games` seed SEED + i (default 777000), so two bundles meet the same
starts. An ended game's observation tells how it ended: own torso height
(index 2) at or below 0.3 is a fall; own distance to the ring's edge
(index 108) below 0 is out of the ring.
"""
import sys

import numpy as np

import dmat
from episodes import acting, play, seat_args

HEIGHT, RADIUS, EDGE = 2, 107, 108
BINS = [(2.5, 3.0), (3.0, 3.5), (3.5, 4.0), (4.0, 4.5)]


def main() -> None:
    bundle, seat, me, n, seed = seat_args(sys.argv[1:], 200, 777000)
    rt = dmat.Runtime(bundle)
    ep = play(n, seed, acting(rt, me, n, still=True))
    radius, final, winner, steps = ep.start[me][:, RADIUS], ep.final[me], ep.winner, ep.steps
    kind = np.where(winner == me, "win", "")
    lost = winner == 1 - me
    kind = np.where(lost & (final[:, HEIGHT] <= 0.3), "loss: fell", kind)
    kind = np.where(lost & (final[:, HEIGHT] > 0.3), "loss: out", kind)
    kind = np.where((winner == -1) & (steps == 500), "tie: time", kind)
    kind = np.where((winner == -1) & (steps < 500), "tie: ended untouched", kind)
    names = ["win", "tie: time", "tie: ended untouched", "loss: fell", "loss: out"]
    print(f"{bundle} as the {seat}, {n} episodes from seed {seed}, against a do-nothing opponent")
    print("| R | episodes | " + " | ".join(names) + " | steps of a win |")
    print("|---|---:|" + "---:|" * len(names) + "---:|")
    for lo, hi in BINS + [(2.5, 4.5)]:
        m = (radius >= lo) & (radius < hi)
        cells = [f"{(kind[m] == k).mean():.0%}" if m.any() else "" for k in names]
        w = m & (kind == "win")
        win_steps = f"{steps[w].mean():.0f}" if w.any() else ""
        print(f"| {lo}–{hi} | {m.sum()} | " + " | ".join(cells) + f" | {win_steps} |")


if __name__ == "__main__":
    main()
