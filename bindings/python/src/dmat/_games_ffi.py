"""The C ABI of libdmat_games as ctypes declarations, mirroring
``include/dmat_games.h`` (as :mod:`dmat._ffi` mirrors ``dmat.h``):
every function with its ``argtypes`` and ``restype`` (:data:`FUNCTIONS`),
every struct with the header's fields in the header's order.
``tests/test_games_header.py`` parses the header and checks this module
against it.

Nothing here is meant for users; :mod:`dmat.games` wraps it.
"""

from __future__ import annotations

import ctypes
import os
import sys
from ctypes import POINTER, c_char_p, c_double, c_float, c_int32, c_size_t, c_uint8, c_uint32, c_uint64
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

from ._loading import Loader

#: ``DMAT_GAMES_ABI_VERSION`` of the header this module mirrors.
ABI_VERSION = 1

#: ``DMAT_GAMES_SHAPING_PARTS``: ctrl, contact, task.
SHAPING_PARTS = 3

DmatGamesStatus = c_uint32
DmatGamesStarts = c_uint32

#: Every enum constant of the header, by C name.
CONSTANTS: Dict[str, int] = {
    "DMAT_GAMES_STATUS_OK": 0,
    "DMAT_GAMES_STATUS_NULL_POINTER": 100,
    "DMAT_GAMES_STATUS_LENGTH": 101,
    "DMAT_GAMES_STATUS_NON_FINITE": 102,
    "DMAT_GAMES_STATUS_INVALID_ARGUMENT": 103,
    "DMAT_GAMES_STATUS_UTF8": 104,
    "DMAT_GAMES_STATUS_MODEL": 200,
    "DMAT_GAMES_STATUS_EPISODE_OVER": 300,
    "DMAT_GAMES_STATUS_PANIC": 900,
    "DMAT_GAMES_STARTS_DEFAULT": 0,
    "DMAT_GAMES_STARTS_ORIGINAL": 1,
    "DMAT_GAMES_STARTS_FIXED": 2,
}


class DmatGames(ctypes.Structure):
    """Opaque handle; only ever used through a pointer."""

    _fields_: List[Tuple[str, type]] = []


class DmatGamesOptions(ctypes.Structure):
    _fields_ = [
        ("starts", DmatGamesStarts),
        ("threads", c_uint32),
        ("max_steps", c_uint32),
    ]


class DmatGamesInfo(ctypes.Structure):
    _fields_ = [
        ("games", c_size_t),
        ("obs_dim", c_size_t * 2),
        ("act_dim", c_size_t * 2),
        ("max_steps", c_size_t),
    ]


class DmatGamesStep(ctypes.Structure):
    _fields_ = [
        ("obs0", POINTER(c_float)),
        ("obs0_len", c_size_t),
        ("obs1", POINTER(c_float)),
        ("obs1_len", c_size_t),
        ("outcome_reward", POINTER(c_double)),
        ("outcome_reward_len", c_size_t),
        ("shaping_reward", POINTER(c_double)),
        ("shaping_reward_len", c_size_t),
        ("shaping_parts", POINTER(c_double)),
        ("shaping_parts_len", c_size_t),
        ("terminated", POINTER(c_uint8)),
        ("terminated_len", c_size_t),
        ("truncated", POINTER(c_uint8)),
        ("truncated_len", c_size_t),
        ("winner", POINTER(c_int32)),
        ("winner_len", c_size_t),
    ]


#: Every struct of the header, by C name.
STRUCTS: Dict[str, type] = {
    "DmatGamesOptions": DmatGamesOptions,
    "DmatGamesInfo": DmatGamesInfo,
    "DmatGamesStep": DmatGamesStep,
}

_g_p = POINTER(DmatGames)
_f32_p = POINTER(c_float)

#: name -> (restype, argtypes), in the header's order; None is void.
FUNCTIONS: Dict[str, Tuple[Optional[type], Sequence[type]]] = {
    "dmat_games_abi_version": (c_uint32, []),
    "dmat_games_last_error": (c_char_p, []),
    "dmat_games_status_name": (c_char_p, [DmatGamesStatus]),
    "dmat_games_game_name": (c_char_p, [c_size_t]),
    "dmat_games_default_options": (DmatGamesOptions, []),
    "dmat_games_open": (DmatGamesStatus, [c_char_p, c_size_t, POINTER(DmatGamesOptions), POINTER(_g_p)]),
    "dmat_games_free": (None, [_g_p]),
    "dmat_games_info": (DmatGamesStatus, [_g_p, POINTER(DmatGamesInfo)]),
    "dmat_games_action_bounds": (DmatGamesStatus, [_g_p, c_uint32, _f32_p, c_size_t, _f32_p, c_size_t]),
    "dmat_games_reset": (
        DmatGamesStatus,
        [_g_p, POINTER(c_uint64), c_size_t, POINTER(c_uint8), c_size_t, _f32_p, c_size_t, _f32_p, c_size_t],
    ),
    "dmat_games_step": (
        DmatGamesStatus,
        [_g_p, _f32_p, c_size_t, _f32_p, c_size_t, POINTER(DmatGamesStep)],
    ),
}

#: name -> the header's parameter names, in order.
PARAM_NAMES: Dict[str, Tuple[str, ...]] = {
    "dmat_games_abi_version": (),
    "dmat_games_last_error": (),
    "dmat_games_status_name": ("status",),
    "dmat_games_game_name": ("index",),
    "dmat_games_default_options": (),
    "dmat_games_open": ("game", "games", "options", "out"),
    "dmat_games_free": ("games",),
    "dmat_games_info": ("games", "out"),
    "dmat_games_action_bounds": ("games", "agent", "low", "low_len", "high", "high_len"),
    "dmat_games_reset": ("games", "seeds", "seeds_len", "mask", "mask_len", "obs0", "obs0_len",
                         "obs1", "obs1_len"),
    "dmat_games_step": ("games", "act0", "act0_len", "act1", "act1_len", "out"),
}

_LIB_NAMES = {
    "linux": "libdmat_games.so",
    "darwin": "libdmat_games.dylib",
    "win32": "dmat_games.dll",
}
LIB_NAME = _LIB_NAMES.get(sys.platform, "libdmat_games.so")

PathLike = Union[str, "os.PathLike[str]"]


def _declare(lib: ctypes.CDLL) -> None:
    for name, (restype, argtypes) in FUNCTIONS.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = list(argtypes)


_loader = Loader(_LIB_NAMES, "DMAT_GAMES_LIBRARY", _declare, "dmat_games_abi_version",
                 ABI_VERSION, "cargo build --release -p dmat-games-capi")


def candidate_paths() -> List[Path]:
    """Where :func:`load_library` looks when given no path, in order:
    ``$DMAT_GAMES_LIBRARY``, then as :func:`dmat._ffi.candidate_paths`."""
    return _loader.candidate_paths()


def load_library(path: Optional[PathLike] = None) -> ctypes.CDLL:
    """Loads libdmat_games once per process and returns it (``path`` wins,
    else the first existing file of :func:`candidate_paths`). Its ABI
    version must equal :data:`ABI_VERSION`."""
    return _loader.load(path)


def loaded_path() -> Optional[str]:
    """The file libdmat_games was loaded from, or None before it is loaded."""
    return _loader.loaded_path()
