"""How a Sumo Humans seat's episodes against a do-nothing opponent end:
`python3 still_ends.py BUNDLE victim|attacker [EPISODES] [SEED]` (200
episodes from `dmat.games` seed 777000 by default; episode i is seed
SEED + i; both agents on their means, the opponent's actions zero).

A do-nothing humanoid collapses within about a second, and its fall ends
the episode (a tie unless the two touched before), so the competence bar
counts two things: the seat's wins, and the episodes in which the seat
itself was down (torso at or below the fall height) when the episode
ended, whoever went first.
"""
import sys

import numpy as np

import dmat
from episodes import SEATS, play


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[2] not in SEATS:
        sys.exit(__doc__)
    bundle, seat = sys.argv[1], sys.argv[2]
    me = SEATS.index(seat)
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 200
    seed = int(sys.argv[4]) if len(sys.argv) > 4 else 777000
    rt = dmat.Runtime(bundle)
    zero = np.zeros((n, 17), np.float32)

    def act(obs):
        acts = [zero, zero.copy()]
        acts[me] = np.asarray(rt.act(seat, obs[me]), np.float32)
        return acts

    ep = play(n, seed, act)
    radius, winner, steps = ep.radius, ep.winner, ep.steps
    own_down = ep.down()[:, me]
    won = winner == me
    print(f"{bundle} {seat} against a do-nothing opponent, {n} episodes from seed {seed}, mean actions")
    print(f"wins {100 * won.mean():.1f} %, ties {100 * (winner == -1).mean():.1f} %, "
          f"losses {100 * (winner == 1 - me).mean():.1f} %; "
          f"down itself at the end {100 * own_down.mean():.1f} %; "
          f"median end step {np.median(steps):.0f}")
    for lo, hi in [(1.5, 2.0), (2.0, 2.5), (2.5, 3.0), (3.0, 3.5)]:
        k = (radius >= lo) & (radius < hi + 1e-9)
        if k.any():
            print(f"  ring {lo:.1f}-{hi:.1f} m: {k.sum()} episodes, wins {100 * won[k].mean():.0f} %, "
                  f"down itself {100 * own_down[k].mean():.0f} %")


if __name__ == "__main__":
    main()
