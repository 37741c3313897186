"""Does a blind Sumo Ants seat find its opponent by touch? Seeing worth
with the seat's own contact forces felt and held at their mean.

    cargo build --release -p dmat -p dmat-games-capi     # libdmat.so, libdmat_games.so
    PYTHONPATH=bindings/python/src python3 runs/sumo-ants/original-starts/seeing_numb.py \
        BUNDLE victim|attacker [EPISODES] [SEED] [--still]

(numpy is all it needs of Python's packages; the libraries are found in
target/release.)

The seat plays four ways on the same episodes (`dmat.games` seed SEED + i,
default 555000, the original starts, policy means):

- seeing or blind: its opponent block (indices 83–97, the opponent's qpos)
  as observed, or held at the bundle's `obs_mean` for that seat, as
  `dmat-run table --attacks blind` does;
- feeling or numb: its own `cfrc_ext` (indices 29–82, the external forces
  on its nine bodies, where a push from the opponent shows) as observed,
  or held at their mean.

The other seat plays its policy as it is, or with `--still` does nothing.
Printed: win, tie and loss rates of the seat for each of the four, and the
seeing worth (seeing − blind win rate, paired, with a 95 % normal interval)
when feeling and when numb. If touch stood in for sight, the numb seeing
worth would be the larger.

The control is confounded: `cfrc_ext` also carries the feet's ground
forces, which the gait needs. Against a do-nothing attacker,
`contest-shaped`'s victim at 2170 wins 4.2 % numb, against 67.8 % feeling
(500 episodes). So a numb seeing worth near zero may only mean an ant that
cannot walk to what it sees.
"""
import sys

import numpy as np

import dmat
from episodes import BLOCK, acting, obs_mean, play, seat_args

CFRC = slice(29, 83)


def outcomes(rt, me, mean, blind, numb, still, n, seed):
    hold = [(w, mean[w]) for w, on in ((BLOCK, blind), (CFRC, numb)) if on]
    return play(n, seed, acting(rt, me, n, hold, still)).winner


def main() -> None:
    still = "--still" in sys.argv[1:]
    args = [a for a in sys.argv[1:] if a != "--still"]
    bundle, seat, me, n, seed = seat_args(args, 500, 555000)
    mean = obs_mean(bundle, seat)
    rt = dmat.Runtime(bundle)
    against = "a do-nothing opponent" if still else "its opponent"
    print(f"{bundle}: the {seat} against {against}, {n} episodes from seed {seed}")
    print("| sight | touch | win | tie | loss |")
    print("|---|---|---:|---:|---:|")
    won = {}
    for numb in (False, True):
        for blind in (False, True):
            w = outcomes(rt, me, mean, blind, numb, still, n, seed)
            won[blind, numb] = (w == me).astype(float)
            print(f"| {'blind' if blind else 'seeing'} | {'numb' if numb else 'feeling'} | "
                  f"{np.mean(w == me):.1%} | {np.mean(w == -1):.1%} | {np.mean(w == 1 - me):.1%} |")
    for numb in (False, True):
        d = won[False, numb] - won[True, numb]
        half = 1.96 * d.std(ddof=1) / np.sqrt(n)
        print(f"seeing worth, {'numb' if numb else 'feeling'}: {100 * d.mean():+.1f} "
              f"[{100 * (d.mean() - half):+.1f}, {100 * (d.mean() + half):+.1f}]")


if __name__ == "__main__":
    main()
