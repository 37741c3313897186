"""One batch of Sumo Ants episodes on the original starts, each played to
its end: the stepping loop `by_radius.py` and `contest_ends.py` share.

Episode i is `dmat.games` seed SEED + i, so two runs with the same seed
meet the same starts.
"""
from typing import Callable, List, NamedTuple, Optional

import numpy as np

from dmat import games


class Episodes(NamedTuple):
    start: List[np.ndarray]  #: both agents' first observations, [n, obs]
    final: List[np.ndarray]  #: both agents' observations at each episode's end
    winner: np.ndarray  #: [n]: 0 or 1, or -1 for a tie
    steps: np.ndarray  #: [n]: the step each episode ended at


def play(n: int, seed: int, act: Callable[[List[np.ndarray]], List[np.ndarray]],
         watch: Optional[Callable[[int, games.VectorStep, np.ndarray], None]] = None) -> Episodes:
    """`act` maps both agents' observations to both agents' actions;
    `watch(t, step, done)`, if given, sees every step before the episodes
    it ended are marked done."""
    vg = games.VectorGames("sumo-ants", n, starts="original", threads=1)
    obs = list(vg.reset(seed=seed))
    start = [o.copy() for o in obs]
    done = np.zeros(n, bool)
    winner = np.full(n, -1)
    steps = np.zeros(n, int)
    final = [np.zeros_like(obs[0]), np.zeros_like(obs[1])]
    for t in range(500):
        s = vg.step(*act(obs))
        if watch is not None:
            watch(t, s, done)
        ended = (s.terminated | s.truncated) & ~done
        final[0][ended], final[1][ended] = s.obs0[ended], s.obs1[ended]
        winner[ended] = s.winner[ended]
        steps[ended] = t + 1
        done |= ended
        if done.all():
            break
        obs = [s.obs0, s.obs1]
        # Ended games are reset to keep the batch stepping; their later
        # steps are not counted.
        vg.reset(seeds=np.arange(n) + seed + n, mask=done)
    return Episodes(start, final, winner, steps)
