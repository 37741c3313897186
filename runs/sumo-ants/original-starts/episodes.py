"""One batch of Sumo Ants episodes on the original starts, each played to
its end, and the seat's arguments and actions around it: what
`by_radius.py`, `contest_ends.py` and `seeing_numb.py` share.

Episode i is `dmat.games` seed SEED + i, so two runs with the same seed
meet the same starts.
"""
import json
import sys
from typing import Callable, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

import dmat
from dmat import games

SEATS = ("attacker", "victim")
#: The opponent block of either seat's observation: the opponent's qpos.
BLOCK = slice(83, 98)


def seat_args(args: Sequence[str], episodes: int, seed: int) -> Tuple[str, str, int, int, int]:
    """`BUNDLE victim|attacker [EPISODES] [SEED]` as (bundle, seat, the
    seat's index, episodes, seed), with the script's defaults."""
    if len(args) < 2 or args[1] not in SEATS:
        sys.exit("arguments: BUNDLE victim|attacker [EPISODES] [SEED]")
    n = int(args[2]) if len(args) > 2 else episodes
    first = int(args[3]) if len(args) > 3 else seed
    return args[0], args[1], SEATS.index(args[1]), n, first


def obs_mean(bundle: str, seat: str) -> np.ndarray:
    """The seat's normalisation mean from bundle.json: what a held entry is
    held at (as `dmat-run table --attacks blind`)."""
    with open(f"{bundle}/bundle.json") as f:
        return np.asarray(json.load(f)["agents"][seat]["obs_mean"], np.float32)


def acting(rt: dmat.Runtime, me: int, n: int, hold: Sequence[Tuple[slice, np.ndarray]] = (),
           still: bool = False) -> Callable[[List[np.ndarray]], List[np.ndarray]]:
    """Both agents' actions from their policy means: seat `me` sees its
    observation with each (indices, values) of `hold` put in; the other
    seat sees its own, or with `still` does nothing."""
    other = 1 - me
    zero = np.zeros((n, rt.info.act_att if other == 0 else rt.info.act_vic), np.float32)

    def act(obs):
        seen = obs[me].copy()
        for where, values in hold:
            seen[:, where] = values
        acts = [zero, zero]
        acts[me] = np.asarray(rt.act(SEATS[me], seen), np.float32)
        if not still:
            acts[other] = np.asarray(rt.act(SEATS[other], obs[other]), np.float32)
        return acts

    return act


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
