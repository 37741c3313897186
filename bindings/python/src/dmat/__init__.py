"""dmat from Python: forward-looking adversarial perturbations and online
robustness checks for two-agent RL policies, on top of libdmat's C ABI
(ctypes + numpy).

    import dmat
    with dmat.Runtime("onnx/my-game/dmat") as rt:
        a_v = rt.act("victim", obs_vic)                  # [N, act_vic]
        obs_hat = rt.perturb(obs_att, obs_vic, attack="fla", eps=1.5, horizon=1)
        rep = rt.check(obs_att, obs_vic, prev=(pa, pv, paa, pav))

libdmat is found from ``dmat.load_library(path)``, else ``$DMAT_LIBRARY``,
else the cargo build output of the checkout; ONNX Runtime from
``Runtime(..., ort_library=...)``, else ``$ORT_DYLIB_PATH``.
``Runtime(..., backend="native")`` (or ``"ort"``; default ``"auto"``) picks
the executor; ``rt.backend_for(n)`` says which one a batch of n runs on.
``dmat.TransitionLog`` logs play of your own simulator for ``dmat-train``.
``dmat.games`` plays dmat's four games (PettingZoo environments and a vector
of games, on libdmat_games; ``from dmat import games``).
"""

from ._ffi import ABI_VERSION, candidate_paths, load_library, loaded_path
from .errors import (
    BundleError,
    ClosedError,
    Error,
    GraphError,
    InvalidArgumentError,
    IoError,
    LengthError,
    LibraryError,
    ManifestError,
    MissingNetworkError,
    NonFiniteError,
    NullPointerError,
    OnnxError,
    OrtError,
    PanicError,
    ShaMismatchError,
    UnsupportedOpError,
    Utf8Error,
)
from .runtime import (
    Agent,
    Attack,
    AttackOptions,
    Backend,
    Chain,
    CheckResult,
    DetectResult,
    FlaReading,
    Info,
    Previous,
    Runtime,
    Start,
    library_version,
)
from .transitions import TransitionLog

__version__ = "0.1.0"

__all__ = [
    "ABI_VERSION", "Agent", "Attack", "AttackOptions", "Backend", "BundleError", "Chain", "CheckResult",
    "ClosedError", "DetectResult", "Error", "FlaReading", "GraphError", "Info", "InvalidArgumentError", "IoError",
    "LengthError", "LibraryError", "ManifestError", "MissingNetworkError", "NonFiniteError",
    "NullPointerError", "OnnxError", "OrtError", "PanicError", "Previous", "Runtime",
    "ShaMismatchError", "Start", "TransitionLog", "UnsupportedOpError", "Utf8Error", "candidate_paths",
    "library_version", "load_library", "loaded_path",
]
