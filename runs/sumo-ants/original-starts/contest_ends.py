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
import json
import sys

import numpy as np

import dmat
from episodes import play

HEIGHT, EDGE = 2, 108
BLOCK = slice(83, 98)
MEET = 1.2


def ending(obs: np.ndarray) -> str:
    if obs[HEIGHT] <= 0.3:
        return "fell"
    return "out" if obs[EDGE] < 0 else "standing"


def contest(rt: dmat.Runtime, me: int, blind_at, n: int, seed: int):
    seats = ["attacker", "victim"]
    met = np.full(n, -1)

    def act(obs):
        seen = obs[me].copy()
        if blind_at is not None:
            seen[:, BLOCK] = blind_at
        acts = [None, None]
        acts[me] = np.asarray(rt.act(seats[me], seen), np.float32)
        acts[1 - me] = np.asarray(rt.act(seats[1 - me], obs[1 - me]), np.float32)
        return acts

    def watch(t, s, done):
        gap = np.hypot(s.obs1[:, 0] - s.obs1[:, 83], s.obs1[:, 1] - s.obs1[:, 84])
        met[(gap < MEET) & (met < 0) & ~done] = t + 1

    ep = play(n, seed, act, watch)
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
    bundle, seat = sys.argv[1], sys.argv[2]
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 300
    seed = int(sys.argv[4]) if len(sys.argv) > 4 else 555000
    if seat not in ("victim", "attacker"):
        sys.exit("seat: victim or attacker")
    me = 1 if seat == "victim" else 0
    with open(f"{bundle}/bundle.json") as f:
        mean = np.asarray(json.load(f)["agents"][seat]["obs_mean"], np.float32)[BLOCK]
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
