"""How a Sumo Ants pair's clean contests end, with one seat seeing and
with it blind, on the same starts: the paired episodes behind its seeing
worth.

    cargo build --release -p dmat -p dmat-games-capi     # libdmat.so, libdmat_games.so
    PYTHONPATH=bindings/python/src python3 runs/sumo-ants/original-starts/contest_ends.py \
        BUNDLE victim|attacker [EPISODES] [SEED]

(numpy is all it needs of Python's packages; the libraries are found in
target/release.)

Both agents act with their policies' means (as `dmat-run table --actions
mean`) on the original starts. Blind, the seat's opponent block (indices
83–97, the opponent's qpos) is held at the bundle's `obs_mean` for that
seat, which is what zeroing the block's first-layer columns does in
normalised units (`dmat-run table --attacks blind`). Episode i is
`dmat.games` seed SEED + i (default 555000) in both modes, so each
episode is paired. An ended game's observations tell how it ended: a
torso at or below 0.3 is a fall, a distance to the ring's edge (index
108) below 0 is out of the ring. "Met" is the first step the torsos are
closer than 1.2 m (about an ant's reach), a stand-in for first contact.
"""
import sys

import numpy as np

import dmat
from episodes import BLOCK, acting, obs_mean, play, seat_args

HEIGHT, EDGE = 2, 108
MEET = 1.2


def ending(obs: np.ndarray) -> str:
    if obs[HEIGHT] <= 0.3:
        return "fell"
    return "out" if obs[EDGE] < 0 else "standing"


def contest(rt: dmat.Runtime, me: int, blind_at, n: int, seed: int):
    met = np.full(n, -1)
    hold = [] if blind_at is None else [(BLOCK, blind_at)]

    def watch(t, s, done):
        gap = np.hypot(s.obs1[:, 0] - s.obs1[:, 83], s.obs1[:, 1] - s.obs1[:, 84])
        met[(gap < MEET) & (met < 0) & ~done] = t + 1

    ep = play(n, seed, acting(rt, me, n, hold), watch)
    final, winner, steps = ep.final, ep.winner, ep.steps
    kinds = []
    for i in range(n):
        own, opp = ending(final[me][i]), ending(final[1 - me][i])
        if winner[i] == me:
            kinds.append(f"win: opponent {opp}")
        elif winner[i] == 1 - me:
            kinds.append(f"loss: {own}")
        elif steps[i] == 500:
            kinds.append("tie: time")
        else:
            kinds.append("tie: ended untouched")
    return winner, np.array(kinds), met


def main() -> None:
    bundle, seat, me, n, seed = seat_args(sys.argv[1:], 300, 555000)
    mean = obs_mean(bundle, seat)[BLOCK]
    rt = dmat.Runtime(bundle)
    runs = {"seeing": contest(rt, me, None, n, seed), "blind": contest(rt, me, mean, n, seed)}
    names = ["win: opponent fell", "win: opponent out", "tie: time", "tie: ended untouched",
             "loss: fell", "loss: out"]
    print(f"{bundle}: the {seat}'s clean contests, {n} episodes from seed {seed}")
    print("| the " + seat + " | wins | " + " | ".join(names) + " | met | step met (median) |")
    print("|---|---:|" + "---:|" * len(names) + "---:|---:|")
    for mode, (winner, kinds, met) in runs.items():
        cells = [f"{(kinds == k).mean():.1%}" for k in names]
        m = met[met > 0]
        print(f"| {mode} | {(winner == me).mean():.1%} | " + " | ".join(cells)
              + f" | {(met > 0).mean():.0%} | {np.median(m) if m.size else float('nan'):.0f} |")
    a, b = runs["seeing"][0] == me, runs["blind"][0] == me
    print(f"paired: won only seeing {np.sum(a & ~b)}, won only blind {np.sum(~a & b)}, of {n}")


if __name__ == "__main__":
    main()
