"""How a Sumo Humans pair's contests end, seeing and with either seat
blind: `python3 contest_ends.py BUNDLE [EPISODES] [SEED]` (300 episodes
from `dmat.games` seed 555000 by default; episode i is seed SEED + i; both
agents on their means; blind = the seat's opponent block held at its
normalisation mean, as `dmat-run table --attacks blind`).

Every episode is put in one class: decided by a fall or by leaving the
ring, or a tie by a body down untouched (the other had not touched it),
both down at once, a body out of the ring untouched, or the timeout.
"""
import json
import sys

import numpy as np

import dmat
from episodes import BLOCK, SEATS, play


def ends(rt, mean, n, seed, blind):
    """Each class's episodes, and the median end step."""
    def act(obs):
        seen = [obs[0].copy(), obs[1].copy()]
        if blind is not None:
            seen[blind][:, BLOCK] = mean[blind][BLOCK]
        return [np.asarray(rt.act(SEATS[a], seen[a]), np.float32) for a in (0, 1)]

    ep = play(n, seed, act)
    down = ep.down()
    out = np.hypot(ep.torso[:, :, 0], ep.torso[:, :, 1]) > ep.radius[:, None]
    tie = ep.winner == -1
    return {
        "victim wins": ep.winner == 1,
        "attacker wins": ep.winner == 0,
        "decided by a fall": ~tie & down.any(1),
        "decided by the ring": ~tie & ~down.any(1),
        "tie: one down untouched": tie & (down.sum(1) == 1),
        "tie: both down": tie & down.all(1),
        "tie: out untouched": tie & ~down.any(1) & out.any(1),
        "tie: timeout": tie & ~down.any(1) & ~out.any(1),
    }, np.median(ep.steps)


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    bundle = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 300
    seed = int(sys.argv[3]) if len(sys.argv) > 3 else 555000
    rt = dmat.Runtime(bundle)
    with open(f"{bundle}/bundle.json") as f:
        agents = json.load(f)["agents"]
    mean = [np.asarray(agents[s]["obs_mean"], np.float32) for s in SEATS]
    print(f"{bundle}: {n} contests from seed {seed}, mean actions; % of episodes")
    results = [(name, *ends(rt, mean, n, seed, blind))
               for name, blind in (("seeing", None), ("victim blind", 1), ("attacker blind", 0))]
    classes = list(results[0][1])
    print("| | " + " | ".join(classes) + " | median steps |")
    print("|---|" + "---:|" * (len(classes) + 1))
    for name, counts, median in results:
        print(f"| {name} | " + " | ".join(f"{100 * counts[k].mean():.1f}" for k in classes)
              + f" | {median:.0f} |")


if __name__ == "__main__":
    main()
