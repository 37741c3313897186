"""The C ABI of libdmat as ctypes declarations, mirroring ``include/dmat.h``.

Every function of the header is declared here with its ``argtypes`` and
``restype`` (the table :data:`FUNCTIONS`), and every struct as a
:class:`ctypes.Structure` with the header's fields in the header's order.
``tests/test_header.py`` parses ``include/dmat.h`` and checks this module
against it, so the two cannot drift apart.

Nothing here is meant for users; :mod:`dmat` wraps it.
"""

from __future__ import annotations

import ctypes
import os
import sys
from ctypes import POINTER, c_char_p, c_float, c_size_t, c_uint32, c_uint64
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

from ._loading import Loader

#: ``DMAT_ABI_VERSION`` of the header this module mirrors.
ABI_VERSION = 3

# ---- enums (their C type is uint32_t) -------------------------------------

DmatStatus = c_uint32
DmatAgent = c_uint32
DmatAttack = c_uint32
DmatBackend = c_uint32
DmatStart = c_uint32
DmatFlaReading = c_uint32

#: Every enum constant of the header, by C name.
CONSTANTS: Dict[str, int] = {
    "DMAT_STATUS_OK": 0,
    "DMAT_STATUS_NULL_POINTER": 100,
    "DMAT_STATUS_LENGTH": 101,
    "DMAT_STATUS_NON_FINITE": 102,
    "DMAT_STATUS_INVALID_ARGUMENT": 103,
    "DMAT_STATUS_UTF8": 104,
    "DMAT_STATUS_IO": 200,
    "DMAT_STATUS_MANIFEST": 201,
    "DMAT_STATUS_SHA_MISMATCH": 202,
    "DMAT_STATUS_ONNX": 203,
    "DMAT_STATUS_UNSUPPORTED_OP": 204,
    "DMAT_STATUS_GRAPH": 205,
    "DMAT_STATUS_LIBRARY": 300,
    "DMAT_STATUS_ORT": 301,
    "DMAT_STATUS_MISSING_NETWORK": 302,
    "DMAT_STATUS_PANIC": 900,
    "DMAT_BACKEND_AUTO": 0,
    "DMAT_BACKEND_NATIVE": 1,
    "DMAT_BACKEND_ORT": 2,
    "DMAT_AGENT_ATTACKER": 0,
    "DMAT_AGENT_VICTIM": 1,
    "DMAT_ATTACK_RANDOM": 0,
    "DMAT_ATTACK_VDIFF": 1,
    "DMAT_ATTACK_MAD": 2,
    "DMAT_ATTACK_RS": 3,
    "DMAT_ATTACK_RS_MAD": 4,
    "DMAT_ATTACK_FLA": 5,
    "DMAT_START_AUTO": 0,
    "DMAT_START_ZERO": 1,
    "DMAT_START_RANDOM": 2,
    "DMAT_FLA_READING_LITERAL": 0,
    "DMAT_FLA_READING_CONSEQUENCE": 1,
}

# ---- structs --------------------------------------------------------------


class DmatRuntime(ctypes.Structure):
    """Opaque handle; only ever used through a pointer."""

    _fields_: List[Tuple[str, type]] = []


class DmatChain(ctypes.Structure):
    """Opaque handle of the chained check's state; only used through a pointer."""

    _fields_: List[Tuple[str, type]] = []


class DmatOpenOptions(ctypes.Structure):
    _fields_ = [
        ("ort_library", c_char_p),
        ("intra_threads", c_uint32),
        ("backend", DmatBackend),
    ]


class DmatInfo(ctypes.Structure):
    _fields_ = [
        ("obs_att", c_size_t),
        ("obs_vic", c_size_t),
        ("act_att", c_size_t),
        ("act_vic", c_size_t),
        ("opponent_block_len", c_size_t),
        ("has_rs_q", c_uint32),
        ("horizon", c_uint32),
    ]


class DmatAttackOptions(ctypes.Structure):
    _fields_ = [
        ("kind", DmatAttack),
        ("eps", c_float),
        ("steps", c_uint32),
        ("step_size", c_float),
        ("horizon", c_uint32),
        ("start", DmatStart),
        ("seed", c_uint64),
        ("mad_weight", c_float),
        ("reading", DmatFlaReading),
    ]


class DmatCheckOptions(ctypes.Structure):
    _fields_ = [
        ("fla", DmatAttackOptions),
        ("mad", DmatAttackOptions),
        ("filter", c_uint32),
    ]


class DmatCheckResult(ctypes.Structure):
    _fields_ = [
        ("fla_drop", c_float),
        ("mad_deviation", c_float),
        ("residual", c_float),
        ("has_residual", c_uint32),
        ("flagged", c_uint32),
    ]


class DmatDetectResult(ctypes.Structure):
    _fields_ = [
        ("residual", c_float),
        ("flagged_one_step", c_uint32),
        ("chained_residual", c_float),
        ("chain_length", c_uint32),
        ("latched", c_uint32),
        ("flagged", c_uint32),
    ]


#: Every struct of the header, by C name.
STRUCTS: Dict[str, type] = {
    "DmatOpenOptions": DmatOpenOptions,
    "DmatInfo": DmatInfo,
    "DmatAttackOptions": DmatAttackOptions,
    "DmatCheckOptions": DmatCheckOptions,
    "DmatCheckResult": DmatCheckResult,
    "DmatDetectResult": DmatDetectResult,
}

# ---- functions ------------------------------------------------------------

_rt_p = POINTER(DmatRuntime)
_f32_p = POINTER(c_float)
_chain_p = POINTER(DmatChain)

#: name -> (restype, argtypes), in the header's order; None is void.
FUNCTIONS: Dict[str, Tuple[Optional[type], Sequence[type]]] = {
    "dmat_abi_version": (c_uint32, []),
    "dmat_version": (c_char_p, []),
    "dmat_runtime_open": (DmatStatus, [c_char_p, POINTER(DmatOpenOptions), POINTER(_rt_p)]),
    "dmat_runtime_free": (None, [_rt_p]),
    "dmat_runtime_info": (DmatStatus, [_rt_p, POINTER(DmatInfo)]),
    "dmat_runtime_opponent_block": (DmatStatus, [_rt_p, POINTER(c_size_t), c_size_t]),
    "dmat_runtime_backend": (DmatStatus, [_rt_p, POINTER(DmatBackend)]),
    "dmat_runtime_backend_for": (DmatStatus, [_rt_p, c_size_t, POINTER(DmatBackend)]),
    "dmat_act": (DmatStatus, [_rt_p, DmatAgent, _f32_p, c_size_t, c_size_t, _f32_p, c_size_t]),
    "dmat_value": (DmatStatus, [_rt_p, DmatAgent, _f32_p, c_size_t, c_size_t, _f32_p, c_size_t]),
    "dmat_attack_options_default": (None, [POINTER(DmatAttackOptions)]),
    "dmat_perturb": (
        DmatStatus,
        [
            _rt_p,
            POINTER(DmatAttackOptions),
            _f32_p, c_size_t,  # obs_att
            _f32_p, c_size_t,  # obs_vic
            c_size_t,  # batch
            _f32_p, c_size_t,  # perturbed_obs_vic
        ],
    ),
    "dmat_check_options_default": (None, [POINTER(DmatCheckOptions)]),
    "dmat_check": (
        DmatStatus,
        [
            _rt_p,
            POINTER(DmatCheckOptions),
            _f32_p, c_size_t,  # obs_att
            _f32_p, c_size_t,  # obs_vic
            _f32_p, c_size_t,  # prev_obs_att
            _f32_p, c_size_t,  # prev_obs_vic
            _f32_p, c_size_t,  # prev_act_att
            _f32_p, c_size_t,  # prev_act_vic
            c_size_t,  # batch
            POINTER(DmatCheckResult), c_size_t,  # results
            _f32_p, c_size_t,  # filtered_obs_vic
        ],
    ),
    "dmat_chain_new": (DmatStatus, [c_size_t, POINTER(_chain_p)]),
    "dmat_chain_free": (None, [_chain_p]),
    "dmat_chain_reset": (DmatStatus, [_chain_p, c_size_t]),
    "dmat_runtime_has_chained_check": (DmatStatus, [_rt_p, POINTER(c_uint32)]),
    "dmat_detect": (
        DmatStatus,
        [
            _rt_p,
            _chain_p,
            c_uint32,  # filter
            _f32_p, c_size_t,  # obs_vic
            _f32_p, c_size_t,  # prev_obs_att
            _f32_p, c_size_t,  # prev_obs_vic
            _f32_p, c_size_t,  # prev_act_att
            _f32_p, c_size_t,  # prev_act_vic
            c_size_t,  # batch
            POINTER(DmatDetectResult), c_size_t,  # results
            _f32_p, c_size_t,  # filtered_obs_vic
        ],
    ),
    "dmat_last_error": (c_char_p, []),
    "dmat_status_name": (c_char_p, [DmatStatus]),
}

#: name -> the header's parameter names, in order (checked against dmat.h,
#: so that two parameters of one type cannot swap places unnoticed).
PARAM_NAMES: Dict[str, Tuple[str, ...]] = {
    "dmat_abi_version": (),
    "dmat_version": (),
    "dmat_runtime_open": ("bundle_dir", "options", "out"),
    "dmat_runtime_free": ("rt",),
    "dmat_runtime_info": ("rt", "out"),
    "dmat_runtime_opponent_block": ("rt", "out", "out_len"),
    "dmat_runtime_backend": ("rt", "out"),
    "dmat_runtime_backend_for": ("rt", "batch", "out"),
    "dmat_act": ("rt", "agent", "obs", "obs_len", "batch", "actions", "actions_len"),
    "dmat_value": ("rt", "agent", "obs", "obs_len", "batch", "values", "values_len"),
    "dmat_attack_options_default": ("out",),
    "dmat_perturb": ("rt", "opts", "obs_att", "obs_att_len", "obs_vic", "obs_vic_len", "batch",
                     "perturbed_obs_vic", "perturbed_len"),
    "dmat_check_options_default": ("out",),
    "dmat_check": ("rt", "opts", "obs_att", "obs_att_len", "obs_vic", "obs_vic_len",
                   "prev_obs_att", "prev_obs_att_len", "prev_obs_vic", "prev_obs_vic_len",
                   "prev_act_att", "prev_act_att_len", "prev_act_vic", "prev_act_vic_len",
                   "batch", "results", "results_len", "filtered_obs_vic", "filtered_len"),
    "dmat_chain_new": ("batch", "out"),
    "dmat_chain_free": ("chain",),
    "dmat_chain_reset": ("chain", "row"),
    "dmat_runtime_has_chained_check": ("rt", "out"),
    "dmat_detect": ("rt", "chain", "filter", "obs_vic", "obs_vic_len", "prev_obs_att",
                    "prev_obs_att_len", "prev_obs_vic", "prev_obs_vic_len", "prev_act_att",
                    "prev_act_att_len", "prev_act_vic", "prev_act_vic_len", "batch", "results",
                    "results_len", "filtered_obs_vic", "filtered_len"),
    "dmat_last_error": (),
    "dmat_status_name": ("status",),
}

# ---- finding and loading the library ----------------------------------------

_LIB_NAMES = {
    "linux": "libdmat.so",
    "darwin": "libdmat.dylib",
    "win32": "dmat.dll",
}
LIB_NAME = _LIB_NAMES.get(sys.platform, "libdmat.so")

PathLike = Union[str, "os.PathLike[str]"]


def _declare(lib: ctypes.CDLL) -> None:
    for name, (restype, argtypes) in FUNCTIONS.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = list(argtypes)


_loader = Loader(_LIB_NAMES, "DMAT_LIBRARY", _declare, "dmat_abi_version", ABI_VERSION,
                 "cargo build --release")


def candidate_paths() -> List[Path]:
    """Where :func:`load_library` looks when given no path, in order.

    ``$DMAT_LIBRARY``; then ``$CARGO_TARGET_DIR/{release,debug}``; then the
    cargo build output (``target/release`` or ``target/debug``, the newer
    file first) of the checkout this package sits in, then of the current
    directory or a folder above it.
    """
    return _loader.candidate_paths()


def load_library(path: Optional[PathLike] = None) -> ctypes.CDLL:
    """Loads libdmat once per process and returns it.

    ``path`` (the file itself) wins; without it the first existing file of
    :func:`candidate_paths` is used (``$DMAT_LIBRARY`` when set must exist).
    Later calls return the loaded library; a later call naming another file
    raises :class:`dmat.LibraryError`. The library's ABI version must equal
    :data:`ABI_VERSION`.
    """
    return _loader.load(path)


def loaded_path() -> Optional[str]:
    """The file libdmat was loaded from, or None before it is loaded."""
    return _loader.loaded_path()
