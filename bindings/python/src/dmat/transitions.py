"""Logging two-agent play from your own simulator, in the transitions
format ``dmat-train`` trains the dynamics model and the Robust Sarsa critic
on (docs/transitions.md):

    log = dmat.TransitionLog()
    for episode in range(n):
        o_a, o_v = sim.reset()
        done = False
        while not done:
            a_a, a_v = attacker(o_a), victim(o_v)
            n_a, n_v, r_v, done = sim.step(a_a, a_v)
            log.step(episode, o_a, o_v, a_a, a_v, n_a, n_v, r_v, done)
            o_a, o_v = n_a, n_v
    log.save("play.npz")

Every row is checked as it is added (sizes fixed by the first row, finite
values), and ``save`` checks what ``dmat-train`` will (episodes contiguous,
``done`` only on an episode's last row, within an episode ``next_obs`` the
next row's ``obs``), so a log that saves is a log that trains. Refusals are
:class:`ValueError` naming the array and the row.
"""

from __future__ import annotations

import os
from typing import Dict, List, Union

import numpy as np

ARRAYS = ("obs_att", "obs_vic", "act_att", "act_vic", "next_obs_att", "next_obs_vic",
          "reward_vic", "done", "episode")
_VECTORS = ARRAYS[:6]


class TransitionLog:
    """Rows of two-agent play, one per control step, saved as one ``.npz``."""

    def __init__(self) -> None:
        self._rows: Dict[str, List] = {name: [] for name in ARRAYS}
        self._sizes: Dict[str, int] = {}

    def __len__(self) -> int:
        return len(self._rows["episode"])

    def step(self, episode: int, obs_att, obs_vic, act_att, act_vic, next_obs_att,
             next_obs_vic, reward_vic: float, done: bool) -> None:
        """Adds one step of episode ``episode`` (an integer id >= 0)."""
        row = len(self)
        values = dict(zip(_VECTORS, (obs_att, obs_vic, act_att, act_vic, next_obs_att,
                                     next_obs_vic)))
        checked = {}
        # A value beyond float32's range becomes inf, which is refused below.
        with np.errstate(over="ignore"):
            self._check_and_add(row, values, checked, episode, reward_vic, done)

    def _check_and_add(self, row, values, checked, episode, reward_vic, done) -> None:
        for name, v in values.items():
            a = np.asarray(v, dtype=np.float64).reshape(-1)
            want = self._sizes.get(name, a.size)
            if name.startswith("next_"):
                want = checked[name[5:]].size
            if a.size == 0 or a.size != want:
                raise ValueError(f"{name}: row {row}: {a.size} values, expected {want}")
            bad = np.flatnonzero(~np.isfinite(a.astype(np.float32)))
            if bad.size:
                raise ValueError(f"{name}: row {row}, column {bad[0]}: {a[bad[0]]} is not a "
                                 "finite float32")
            checked[name] = a.astype(np.float32)
        r = float(reward_vic)
        if not np.isfinite(np.float32(r)):
            raise ValueError(f"reward_vic: row {row}: {r} is not a finite float32")
        if int(episode) != episode or episode < 0:
            raise ValueError(f"episode: row {row}: {episode!r}, expected an id >= 0")
        for name, a in checked.items():
            self._sizes.setdefault(name, a.size)
            self._rows[name].append(a)
        self._rows["reward_vic"].append(np.float32(r))
        self._rows["done"].append(bool(done))
        self._rows["episode"].append(int(episode))

    def arrays(self) -> Dict[str, np.ndarray]:
        """The log as the format's arrays (checked as ``save`` checks them)."""
        if not len(self):
            raise ValueError("obs_att: no rows: nothing was logged")
        out = {name: np.stack(self._rows[name]) for name in _VECTORS}
        out["reward_vic"] = np.asarray(self._rows["reward_vic"], dtype=np.float32)
        out["done"] = np.asarray(self._rows["done"], dtype=bool)
        out["episode"] = np.asarray(self._rows["episode"], dtype=np.int64)
        check(out)
        return out

    def save(self, path: Union[str, os.PathLike]) -> None:
        """Writes the log as one compressed ``.npz`` at ``path``."""
        arrays = self.arrays()
        with open(path, "wb") as f:
            np.savez_compressed(f, **arrays)


def check(arrays: Dict[str, np.ndarray]) -> None:
    """Raises ValueError unless the arrays' episodes are contiguous and in
    order of play: ``done`` only on an episode's last row, and within an
    episode each row's ``next_obs_*`` equal to the next row's ``obs_*``."""
    ep, done = arrays["episode"], arrays["done"]
    seen = set()
    start = 0
    for row in range(1, len(ep) + 1):
        if row < len(ep) and ep[row] == ep[start]:
            continue
        e = int(ep[start])
        if e in seen:
            raise ValueError(f"episode: row {start}: episode {e} starts again after other "
                             "episodes; each episode's rows must be contiguous")
        seen.add(e)
        for r in range(start, row - 1):
            if done[r]:
                raise ValueError(f"done: row {r}: done, but episode {e} goes on at row {r + 1}")
            for side in ("att", "vic"):
                nxt, now = arrays[f"next_obs_{side}"][r], arrays[f"obs_{side}"][r + 1]
                diff = np.flatnonzero(nxt != now)
                if diff.size:
                    raise ValueError(
                        f"next_obs_{side}: row {r}, column {diff[0]}: {nxt[diff[0]]} but row "
                        f"{r + 1} of obs_{side} is {now[diff[0]]}; within an episode next_obs "
                        "must be the next row's obs")
        start = row
