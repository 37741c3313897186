"""dmat's four games from Python, on libdmat_games (the games' C ABI,
``include/dmat_games.h``): the same MuJoCo physics, rules, observations
and start distributions as the Rust games, bit for bit.

Two forms:

    from dmat import games

    env = games.parallel_env("sumo-ants")            # a PettingZoo ParallelEnv
    obs, infos = env.reset(seed=7)                     # {"agent_0": ..., "agent_1": ...}
    obs, rewards, terms, truncs, infos = env.step(
        {a: env.action_space(a).sample() for a in env.agents})

    vec = games.VectorGames("sumo-ants", 64)           # 64 games, one C call a step
    obs0, obs1 = vec.reset(seed=7)                     # [64, obs_dim] each
    out = vec.step(act0, act1)                         # numpy arrays; see VectorStep

``agent_0`` is the game's agent 0 (the attacker of dmat's tables: the
runner in You Shall Not Pass, the kicker in Kick and Defend) and
``agent_1`` agent 1 (the victim: the blocker, the keeper). A reward is the
outcome part (±1000 on the step that decides the episode) times
``outcome_weight`` plus the game's dense shaping times ``shaping_weight``;
infos carry both parts, the shaping's three terms and the winner.

``parallel_env`` needs ``pettingzoo`` and ``gymnasium`` (``pip install
"dmat[games]"``); ``VectorGames`` needs numpy only. libdmat_games is found
from ``load_library(path)``, else ``$DMAT_GAMES_LIBRARY``, else the cargo
build output of the checkout (``cargo build --release -p dmat-games-capi``).
"""

from __future__ import annotations

import ctypes
import enum
import threading
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import _games_ffi as _ffi
from ._games_ffi import load_library, loaded_path
from .errors import (
    ClosedError,
    Error,
    InvalidArgumentError,
    LengthError,
    NonFiniteError,
    NullPointerError,
    PanicError,
    Utf8Error,
)

try:  # the PettingZoo form's base class and spaces; the vector form needs neither
    import gymnasium
    from pettingzoo import ParallelEnv as _ParallelBase
except ImportError as _missing:  # pragma: no cover - exercised only without the extras
    gymnasium = None
    _ParallelBase = object
    _PETTINGZOO_MISSING: Optional[ImportError] = _missing
else:
    _PETTINGZOO_MISSING = None


class GameModelError(Error):
    """DMAT_GAMES_STATUS_MODEL: MuJoCo could not compile a game's model (a bug of dmat's)."""


class EpisodeOverError(Error):
    """DMAT_GAMES_STATUS_EPISODE_OVER: a game whose episode ended was stepped; reset it."""


#: games C status code -> exception class.
STATUS_ERRORS = {
    100: NullPointerError,
    101: LengthError,
    102: NonFiniteError,
    103: InvalidArgumentError,
    104: Utf8Error,
    200: GameModelError,
    300: EpisodeOverError,
    900: PanicError,
}


class Starts(enum.IntEnum):
    """Where the bodies start at reset (``DmatGamesStarts``)."""

    DEFAULT = 0
    ORIGINAL = 1
    FIXED = 2


AGENTS = ("agent_0", "agent_1")

#: The dense shaping's terms, in the order of ``shaping_parts``.
SHAPING_PARTS = ("ctrl", "contact", "task")


def game_names() -> List[str]:
    """The games the library plays, in its order."""
    lib = load_library()
    out = []
    while True:
        name = lib.dmat_games_game_name(len(out))
        if name is None:
            return out
        out.append(name.decode())


def _check(lib: ctypes.CDLL, status: int) -> None:
    if status != 0:
        msg = lib.dmat_games_last_error().decode("utf-8", "replace")
        name = lib.dmat_games_status_name(status).decode()
        raise STATUS_ERRORS.get(status, Error)(msg, status=status, status_name=name)


def _ptr(a: np.ndarray, ctype: Any) -> Any:
    return a.ctypes.data_as(ctypes.POINTER(ctype))


def _starts_code(starts: Union[None, str, Starts]) -> int:
    if starts is None:
        return int(Starts.DEFAULT)
    if isinstance(starts, Starts):
        return int(starts)
    try:
        return int(Starts[str(starts).upper()])
    except KeyError:
        raise InvalidArgumentError(
            f"starts={starts!r}: expected 'original', 'fixed' or None (the game's own)") from None


@dataclass
class VectorStep:
    """What :meth:`VectorGames.step` returns, one row per game. With
    autoreset, the rows of games that ended were reset after the step:
    ``obs0``/``obs1`` are their new episodes' first observations and
    ``final_obs0``/``final_obs1`` the observations the episode ended on."""

    obs0: np.ndarray  #: [N, obs_dim[0]] float32
    obs1: np.ndarray  #: [N, obs_dim[1]] float32
    outcome_reward: np.ndarray  #: [N, 2] float64, ±1000 on the deciding step
    shaping_reward: np.ndarray  #: [N, 2] float64, the game's dense shaping
    shaping_parts: np.ndarray  #: [N, 2, 3] float64: ctrl, contact, task
    terminated: np.ndarray  #: [N] bool: ended by the rules (win, tie, the rules' timeout)
    truncated: np.ndarray  #: [N] bool: cut by max_steps, undecided
    winner: np.ndarray  #: [N] int32: 0 or 1 where that agent won this step, else -1
    final_obs0: Optional[np.ndarray] = None  #: with autoreset: [N, obs_dim[0]] (rows that ended)
    final_obs1: Optional[np.ndarray] = None  #: with autoreset: [N, obs_dim[1]]


class VectorGames:
    """``num_games`` games of one kind, reset and stepped together in one
    call to the library each (the games step on ``threads`` threads: 0
    every core, 1 the calling thread).

    ``reset(seed=s)`` gives game i the seed ``s + i``; ``reset(seeds=...)``
    any seeds. The same seed is the same episode as ``dmat_games::Game``
    in Rust. With ``autoreset``, a game that ends is reset inside
    :meth:`step`, with the next seed of the batch's sequence (``s +
    num_games``, then on), so a training loop never stops; without it, a
    game that ended must be reset (``reset(seeds, mask=...)``) before the
    next step, which otherwise raises :class:`EpisodeOverError`.
    """

    def __init__(self, game: str, num_games: int, *, starts: Union[None, str, Starts] = None,
                 threads: int = 0, max_steps: Optional[int] = None, autoreset: bool = False) -> None:
        lib = load_library()
        self._lib = lib
        self._lock = threading.Lock()
        self._h = ctypes.POINTER(_ffi.DmatGames)()
        if not isinstance(num_games, (int, np.integer)) or num_games < 0:
            raise InvalidArgumentError(f"num_games={num_games!r}: expected a count")
        if max_steps is not None and not (1 <= int(max_steps) <= 500):
            raise InvalidArgumentError(f"max_steps={max_steps!r}: expected 1..500")
        opts = _ffi.DmatGamesOptions(_starts_code(starts), int(threads), int(max_steps or 0))
        name = game.encode() if isinstance(game, str) else game
        _check(lib, lib.dmat_games_open(name, int(num_games), ctypes.byref(opts), ctypes.byref(self._h)))
        info = _ffi.DmatGamesInfo()
        _check(lib, lib.dmat_games_info(self._h, ctypes.byref(info)))
        self.game = game
        self.num_games = int(info.games)
        self.obs_dims = (int(info.obs_dim[0]), int(info.obs_dim[1]))
        self.act_dims = (int(info.act_dim[0]), int(info.act_dim[1]))
        self.max_steps = int(info.max_steps)
        self.autoreset = autoreset
        self.action_low: List[np.ndarray] = []
        self.action_high: List[np.ndarray] = []
        for agent in (0, 1):
            lo = np.zeros(self.act_dims[agent], np.float32)
            hi = np.zeros(self.act_dims[agent], np.float32)
            _check(lib, lib.dmat_games_action_bounds(self._h, agent, _ptr(lo, ctypes.c_float), lo.size,
                                                     _ptr(hi, ctypes.c_float), hi.size))
            self.action_low.append(lo)
            self.action_high.append(hi)
        self._next_seed = 0
        self._alloc()

    def _alloc(self) -> None:
        n = self.num_games
        self._obs = [np.zeros((n, d), np.float32) for d in self.obs_dims]
        self._outcome = np.zeros((n, 2), np.float64)
        self._shaping = np.zeros((n, 2), np.float64)
        self._parts = np.zeros((n, 2, _ffi.SHAPING_PARTS), np.float64)
        self._term = np.zeros(n, np.uint8)
        self._trunc = np.zeros(n, np.uint8)
        self._winner = np.zeros(n, np.int32)
        f, d = ctypes.c_float, ctypes.c_double
        self._out = _ffi.DmatGamesStep(
            _ptr(self._obs[0], f), self._obs[0].size, _ptr(self._obs[1], f), self._obs[1].size,
            _ptr(self._outcome, d), self._outcome.size, _ptr(self._shaping, d), self._shaping.size,
            _ptr(self._parts, d), self._parts.size,
            _ptr(self._term, ctypes.c_uint8), self._term.size,
            _ptr(self._trunc, ctypes.c_uint8), self._trunc.size,
            _ptr(self._winner, ctypes.c_int32), self._winner.size)

    def _handle(self) -> Any:
        if not self._h:
            raise ClosedError("this VectorGames was closed")
        return self._h

    def reset(self, seed: Optional[int] = None, *, seeds: Optional[Sequence[int]] = None,
              mask: Optional[Sequence[bool]] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Resets every game (or those where ``mask`` is true) and returns
        both agents' observations of every game, ``[N, obs_dim]`` each.
        ``seed`` gives game i ``seed + i`` (a fresh random seed when neither
        it nor ``seeds`` is given); ``seeds`` one seed per game."""
        n = self.num_games
        if seeds is None:
            if seed is None:
                seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(1))
            base = int(seed)
            if base < 0:
                raise InvalidArgumentError(f"seed={seed!r}: expected a non-negative integer")
            s = np.arange(base, base + n, dtype=np.uint64)
            self._next_seed = base + n
        else:
            s = np.asarray(seeds)
            if s.shape != (n,) or not np.issubdtype(s.dtype, np.integer) or (s < 0).any():
                raise InvalidArgumentError(
                    f"seeds: expected {n} non-negative integers, got shape {s.shape} {s.dtype}")
            s = np.ascontiguousarray(s, dtype=np.uint64)
        m = None
        if mask is not None:
            m = np.ascontiguousarray(np.asarray(mask, dtype=bool), dtype=np.uint8)
            if m.shape != (n,):
                raise LengthError(f"mask: expected {n} values, got shape {m.shape}")
        obs0 = np.empty((n, self.obs_dims[0]), np.float32)
        obs1 = np.empty((n, self.obs_dims[1]), np.float32)
        with self._lock:
            h = self._handle()
            _check(self._lib, self._lib.dmat_games_reset(
                h, _ptr(s, ctypes.c_uint64), s.size,
                None if m is None else _ptr(m, ctypes.c_uint8), 0 if m is None else m.size,
                _ptr(obs0, ctypes.c_float), obs0.size, _ptr(obs1, ctypes.c_float), obs1.size))
        return obs0, obs1

    def _actions(self, a: Any, agent: int) -> np.ndarray:
        arr = np.ascontiguousarray(a, dtype=np.float32)
        want = (self.num_games, self.act_dims[agent])
        if arr.shape != want:
            if arr.size == want[0] * want[1] and arr.ndim == 1 and want[0] == 1:
                arr = arr.reshape(want)
            else:
                raise LengthError(f"act{agent}: expected shape {want}, got {arr.shape}")
        return arr

    def step(self, act0: Any, act1: Any) -> VectorStep:
        """Steps every game once with its row of ``act0`` and ``act1``
        (``[N, act_dim]``, clipped to the bounds by the game)."""
        a0, a1 = self._actions(act0, 0), self._actions(act1, 1)
        with self._lock:
            h = self._handle()
            _check(self._lib, self._lib.dmat_games_step(
                h, _ptr(a0, ctypes.c_float), a0.size, _ptr(a1, ctypes.c_float), a1.size,
                ctypes.byref(self._out)))
            out = VectorStep(self._obs[0].copy(), self._obs[1].copy(), self._outcome.copy(),
                             self._shaping.copy(), self._parts.copy(), self._term.astype(bool),
                             self._trunc.astype(bool), self._winner.copy())
        if self.autoreset:
            done = out.terminated | out.truncated
            if done.any():
                out.final_obs0, out.final_obs1 = out.obs0.copy(), out.obs1.copy()
                seeds = np.zeros(self.num_games, np.uint64)
                k = int(done.sum())
                seeds[done] = np.arange(self._next_seed, self._next_seed + k, dtype=np.uint64)
                self._next_seed += k
                new0, new1 = self.reset(seeds=seeds, mask=done)
                out.obs0[done], out.obs1[done] = new0[done], new1[done]
        return out

    def close(self) -> None:
        """Frees the games; later calls raise :class:`dmat.ClosedError`."""
        with self._lock:
            if self._h:
                self._lib.dmat_games_free(self._h)
                self._h = ctypes.POINTER(_ffi.DmatGames)()

    def __enter__(self) -> "VectorGames":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


class ParallelEnv(_ParallelBase):  # type: ignore[misc, valid-type]
    """One game as a PettingZoo ``ParallelEnv``: agents ``agent_0`` and
    ``agent_1``, Box spaces from the game, ``reset(seed=s)`` the episode
    ``dmat_games::Game::reset(s)`` plays in Rust. An episode ends for both
    agents at once: ``terminations`` when the rules decide it (a win, a tie,
    the rules' own timeout at 500 steps), ``truncations`` when
    ``max_steps`` cuts it first. Build it with :func:`parallel_env`."""

    metadata = {"render_modes": [], "name": "dmat_games_v0", "is_parallelizable": True}

    def __init__(self, game: str, *, starts: Union[None, str, Starts] = None,
                 max_steps: Optional[int] = None, outcome_weight: float = 1.0,
                 shaping_weight: float = 1.0, render_mode: Optional[str] = None) -> None:
        if _PETTINGZOO_MISSING is not None:
            raise ImportError(
                "dmat.games.parallel_env needs pettingzoo and gymnasium: pip install "
                f"'dmat[games]' ({_PETTINGZOO_MISSING})")
        if render_mode is not None:
            raise InvalidArgumentError(f"render_mode={render_mode!r}: the games do not render")
        self.render_mode = None
        self._vec = VectorGames(game, 1, starts=starts, threads=1, max_steps=max_steps)
        self.game = game
        self.metadata = dict(ParallelEnv.metadata, name=f"dmat_{game.replace('-', '_')}_v0")
        self.outcome_weight = float(outcome_weight)
        self.shaping_weight = float(shaping_weight)
        self.possible_agents = list(AGENTS)
        self.agents: List[str] = []
        self._obs_spaces = {
            a: gymnasium.spaces.Box(-np.inf, np.inf, (self._vec.obs_dims[i],), np.float32)
            for i, a in enumerate(AGENTS)}
        self._act_spaces = {
            a: gymnasium.spaces.Box(self._vec.action_low[i], self._vec.action_high[i], dtype=np.float32)
            for i, a in enumerate(AGENTS)}
        self._rng = np.random.default_rng()

    def observation_space(self, agent: str) -> Any:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> Any:
        return self._act_spaces[agent]

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None) -> Tuple[dict, dict]:
        if seed is None:
            seed = int(self._rng.integers(0, 2**63 - 1))
        else:
            self._rng = np.random.default_rng(seed)
        obs0, obs1 = self._vec.reset(seeds=[int(seed)])
        self.agents = list(AGENTS)
        return {"agent_0": obs0[0], "agent_1": obs1[0]}, {a: {} for a in AGENTS}

    def step(self, actions: Dict[str, Any]) -> Tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise EpisodeOverError("the episode has ended; call reset() before stepping again")
        missing = [a for a in AGENTS if a not in actions]
        if missing:
            raise InvalidArgumentError(f"actions: no action for {', '.join(missing)}")
        s = self._vec.step(np.asarray(actions["agent_0"])[None], np.asarray(actions["agent_1"])[None])
        obs = {"agent_0": s.obs0[0], "agent_1": s.obs1[0]}
        rewards = {a: float(self.outcome_weight * s.outcome_reward[0, i]
                            + self.shaping_weight * s.shaping_reward[0, i])
                   for i, a in enumerate(AGENTS)}
        term, trunc = bool(s.terminated[0]), bool(s.truncated[0])
        w = int(s.winner[0])
        winner = AGENTS[w] if w >= 0 else None
        infos = {a: {"winner": winner,
                     "outcome_reward": float(s.outcome_reward[0, i]),
                     "shaping_reward": float(s.shaping_reward[0, i]),
                     "shaping_parts": dict(zip(SHAPING_PARTS, map(float, s.shaping_parts[0, i])))}
                 for i, a in enumerate(AGENTS)}
        terminations = {a: term for a in AGENTS}
        truncations = {a: trunc for a in AGENTS}
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self) -> None:
        return None

    def close(self) -> None:
        self._vec.close()


def parallel_env(game: str, **kwargs: Any) -> ParallelEnv:
    """The game as a PettingZoo ``ParallelEnv`` (see :class:`ParallelEnv` for
    the keyword arguments: ``starts``, ``max_steps``, ``outcome_weight``,
    ``shaping_weight``)."""
    return ParallelEnv(game, **kwargs)


def env(game: str, **kwargs: Any) -> Any:
    """The game as a PettingZoo ``AECEnv`` (the agents take turns within a
    step, agent_0 first; PettingZoo's own conversion of :func:`parallel_env`)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(game, **kwargs))


class _Game:
    """One game in PettingZoo's module shape: ``games.sumo_ants_v0.parallel_env()``
    and ``.env()``, as ``pettingzoo.butterfly.pistonball_v6`` has them."""

    def __init__(self, game: str) -> None:
        self.game = game

    def parallel_env(self, **kwargs: Any) -> ParallelEnv:
        return parallel_env(self.game, **kwargs)

    def env(self, **kwargs: Any) -> Any:
        return env(self.game, **kwargs)

    def __repr__(self) -> str:
        return f"dmat.games.{self.game.replace('-', '_')}_v0"


sumo_ants_v0 = _Game("sumo-ants")
sumo_humans_v0 = _Game("sumo-humans")
you_shall_not_pass_v0 = _Game("you-shall-not-pass")
kick_and_defend_v0 = _Game("kick-and-defend")


__all__ = [
    "AGENTS", "EpisodeOverError", "GameModelError", "ParallelEnv", "SHAPING_PARTS", "Starts",
    "VectorGames", "VectorStep", "env", "game_names", "kick_and_defend_v0", "load_library",
    "loaded_path", "parallel_env", "sumo_ants_v0", "sumo_humans_v0", "you_shall_not_pass_v0",
]
