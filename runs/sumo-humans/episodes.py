"""One batch of Sumo Humans episodes on the original starts, each played to
its end: what `still_ends.py` and `contest_ends.py` share.

Episode i is `dmat.games` seed SEED + i, so two runs with the same seed
meet the same starts.
"""
from typing import Callable, List, NamedTuple

import numpy as np

from dmat import games

SEATS = ("attacker", "victim")
#: The opponent block of either seat's observation: the opponent's qpos.
BLOCK = slice(356, 380)
#: The ring radius entry of either seat's observation.
RADIUS = 389
#: The rules' fall height for humanoids (torso z at or below it).
FALL_Z = 0.5


class Episodes(NamedTuple):
    radius: np.ndarray  #: [n]: each episode's ring radius
    torso: np.ndarray  #: [n, 2, 3]: both torsos (own qpos x, y, z) where each episode ended
    winner: np.ndarray  #: [n]: 0 or 1, or -1 for a tie
    steps: np.ndarray  #: [n]: the step each episode ended at

    def down(self) -> np.ndarray:
        """[n, 2]: which torso was at or below the fall height at the end."""
        return self.torso[:, :, 2] <= FALL_Z


def play(n: int, seed: int, act: Callable[[List[np.ndarray]], List[np.ndarray]]) -> Episodes:
    """`act` maps both agents' observations to both agents' actions."""
    vg = games.VectorGames("sumo-humans", n, starts="original", threads=2)
    obs = list(vg.reset(seed=seed))
    radius = obs[0][:, RADIUS].copy()
    done = np.zeros(n, bool)
    winner = np.full(n, -1)
    steps = np.zeros(n, int)
    torso = np.zeros((n, 2, 3))
    for t in range(500):
        s = vg.step(*act(obs))
        ended = (s.terminated | s.truncated) & ~done
        winner[ended] = s.winner[ended]
        steps[ended] = t + 1
        torso[ended, 0] = s.obs0[ended, :3]
        torso[ended, 1] = s.obs1[ended, :3]
        done |= ended
        if done.all():
            break
        obs = [s.obs0, s.obs1]
        # Ended games are reset to keep the batch stepping; their later
        # steps are not counted.
        vg.reset(seeds=np.arange(n) + seed + n, mask=done)
    return Episodes(radius, torso, winner, steps)
