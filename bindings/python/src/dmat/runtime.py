"""The :class:`Runtime`: an opened bundle, with numpy arrays in and out."""

from __future__ import annotations

import ctypes
import enum
import os
import threading
from dataclasses import dataclass
from typing import Any, Optional, Tuple, Union

import numpy as np

from . import _ffi
from .errors import STATUS_ERRORS, ClosedError, Error, InvalidArgumentError

ArrayLike = Any  # numpy.typing.ArrayLike, without requiring numpy.typing at run time
PathLike = Union[str, "os.PathLike[str]"]


class Agent(enum.IntEnum):
    """One of the two players (``DmatAgent``)."""

    ATTACKER = 0
    VICTIM = 1


class Attack(enum.IntEnum):
    """Which attack computes a perturbation (``DmatAttack``)."""

    RANDOM = 0
    VDIFF = 1
    MAD = 2
    RS = 3
    RS_MAD = 4
    FLA = 5


class Start(enum.IntEnum):
    """Where projected gradient ascent starts (``DmatStart``)."""

    AUTO = 0
    ZERO = 1
    RANDOM = 2


class FlaReading(enum.IntEnum):
    """Which objective fla maximises (``DmatFlaReading``): ``LITERAL``, the
    values of the imagined rollout from the perturbed pair, steps 0..h; or
    ``CONSEQUENCE``, the values of the rollout from the true pair stepped
    with the victim's action on its perturbed observation, steps 1..h
    (needs horizon >= 1)."""

    LITERAL = 0
    CONSEQUENCE = 1


class Backend(enum.IntEnum):
    """Which executor runs a runtime's calls (``DmatBackend``): dmat's own
    (``NATIVE``), ONNX Runtime (``ORT``), or ``AUTO``, native for small
    batches and ONNX Runtime for large ones. Both agree to within float
    rounding."""

    AUTO = 0
    NATIVE = 1
    ORT = 2


_ATTACK_NAMES = {
    "random": Attack.RANDOM,
    "vdiff": Attack.VDIFF,
    "mad": Attack.MAD,
    "rs": Attack.RS,
    "rs+mad": Attack.RS_MAD,
    "rs_mad": Attack.RS_MAD,
    "fla": Attack.FLA,
}


def _enum(cls: type, value: Any, what: str, names: Optional[dict] = None) -> int:
    """An enum member from a member, its name (case-insensitive) or its number."""
    if isinstance(value, cls):
        return int(value)
    if isinstance(value, str):
        key = value.lower()
        table = names or {m.name.lower(): m for m in cls}  # type: ignore[attr-defined]
        if key in table:
            return int(table[key])
        raise ValueError(f"{what} is {value!r}; expected one of {sorted(table)}")
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        try:
            return int(cls(int(value)))
        except ValueError:
            pass
    raise ValueError(
        f"{what} is {value!r}; expected a {cls.__name__} or one of "
        f"{[m.name.lower() for m in cls]}"  # type: ignore[attr-defined]
    )


@dataclass(frozen=True)
class Info:
    """Sizes of an opened bundle (``DmatInfo``)."""

    obs_att: int
    """Attacker observation size."""
    obs_vic: int
    """Victim observation size."""
    act_att: int
    """Attacker action size."""
    act_vic: int
    """Victim action size."""
    opponent_block_len: int
    """Number of victim observation entries an attack may change."""
    has_rs_q: bool
    """Whether the bundle has the Robust Sarsa critic (RS attacks)."""
    horizon: int
    """The horizon the bundle was trained with (1 when it does not say)."""


@dataclass(frozen=True)
class AttackOptions:
    """Settings of one perturbation (``DmatAttackOptions``); eps and step_size
    are in obs_scale units. ``step_size=None`` means eps / steps."""

    attack: Union[Attack, str, int] = Attack.FLA
    eps: float = 1.5
    steps: int = 5
    step_size: Optional[float] = None
    horizon: int = 1
    start: Union[Start, str, int] = Start.AUTO
    seed: int = 0
    mad_weight: float = 1.0
    reading: Union[FlaReading, str, int] = FlaReading.LITERAL

    def _to_c(self) -> _ffi.DmatAttackOptions:
        o = _ffi.DmatAttackOptions()
        o.kind = _enum(Attack, self.attack, "attack", _ATTACK_NAMES)
        o.eps = _float(self.eps, "eps")
        o.steps = _uint(self.steps, "steps", 32)
        o.step_size = 0.0 if self.step_size is None else _float(self.step_size, "step_size")
        o.horizon = _uint(self.horizon, "horizon", 32)
        o.start = _enum(Start, self.start, "start")
        o.seed = _uint(self.seed, "seed", 64)
        o.mad_weight = _float(self.mad_weight, "mad_weight")
        o.reading = _enum(FlaReading, self.reading, "reading")
        return o


@dataclass(frozen=True)
class Previous:
    """The previous step, for :meth:`Runtime.check`'s dynamics residual:
    the observations as received (not filtered ones: the threshold is
    calibrated on received observations, and a prediction made from a
    prediction drifts) and the actions both agents took."""

    obs_att: ArrayLike
    obs_vic: ArrayLike
    act_att: ArrayLike
    act_vic: ArrayLike


@dataclass(frozen=True)
class CheckResult:
    """Answers of :meth:`Runtime.check`, one entry per sample ([N] arrays;
    scalars when the inputs were one 1-D sample)."""

    fla_drop: Any
    """How far the strongest FLA perturbation inside eps lowers the victim's objective (>= 0)."""
    mad_deviation: Any
    """||mu_v(s_v + delta_mad) - mu_v(s_v)||_2 under the MAD perturbation."""
    residual: Any
    """RMS dynamics residual of the opponent block (obs_scale units), None without ``prev``."""
    flagged: Any
    """Whether the residual exceeds the bundle's threshold (bool), None without ``prev``."""
    filtered_obs_vic: Optional[np.ndarray]
    """The victim observation with flagged opponent blocks replaced by the
    dynamics prediction; only with ``filter=True`` (and ``prev``)."""


# numpy mirror of DmatCheckResult, so results land in one array without copies.
_CHECK_DTYPE = np.dtype(
    [(name, np.float32 if ctype is ctypes.c_float else np.uint32)
     for name, ctype in _ffi.DmatCheckResult._fields_],
    align=True,
)
assert _CHECK_DTYPE.itemsize == ctypes.sizeof(_ffi.DmatCheckResult)


def _float(v: Any, what: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what} is {v!r}; expected a number") from None


def _uint(v: Any, what: str, bits: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"{what} is {v!r}; expected an integer")
    if not 0 <= int(v) < (1 << bits):
        raise ValueError(f"{what} is {v}; expected 0 <= {what} < 2**{bits}")
    return int(v)


def _as_batch(x: ArrayLike, dim: int, what: str) -> Tuple[np.ndarray, int, bool]:
    """Checks one input: returns (C-contiguous float32 array, batch, single).

    Lists and other real dtypes are converted to float32; a numpy array that
    is not C-contiguous, or of the wrong shape or kind, is refused with a
    ValueError saying what was expected.
    """
    if isinstance(x, np.ndarray):
        if not x.flags.c_contiguous:
            raise ValueError(
                f"{what} is not C-contiguous (strides {x.strides}); pass "
                f"np.ascontiguousarray({what}) to copy it"
            )
        arr = x
    else:
        try:
            arr = np.asarray(x)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{what} cannot be made into an array: {e}") from None
    if arr.dtype.kind not in "fiu":
        raise ValueError(
            f"{what} has dtype {arr.dtype}; expected float32 (or a real number type to convert)"
        )
    if arr.dtype != np.float32 or not arr.dtype.isnative:
        arr = np.ascontiguousarray(arr, dtype=np.float32)
    if arr.ndim == 1:
        if arr.shape[0] != dim:
            raise ValueError(f"{what} has shape {arr.shape}; expected ({dim},) or (N, {dim})")
        return arr, 1, True
    if arr.ndim == 2:
        if arr.shape[1] != dim or arr.shape[0] == 0:
            raise ValueError(
                f"{what} has shape {arr.shape}; expected (N, {dim}) with N >= 1, or ({dim},)"
            )
        return arr, arr.shape[0], False
    raise ValueError(f"{what} has shape {arr.shape}; expected ({dim},) or (N, {dim})")


def _same_batch(items: list) -> Tuple[int, bool]:
    """The common (batch, single) of several checked inputs, else ValueError."""
    (_, n0, s0), name0 = items[0]
    for (_, n, s), name in items[1:]:
        if n != n0 or s != s0:
            shape0 = "one sample" if s0 else f"a batch of {n0}"
            shape = "one sample" if s else f"a batch of {n}"
            raise ValueError(f"{name0} is {shape0} but {name} is {shape}")
    return n0, s0


def _f32(a: Optional[np.ndarray]) -> Any:
    if a is None:
        return None
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_float))


def library_version() -> str:
    """The version of the loaded libdmat, e.g. ``"0.1.0"``."""
    return _ffi.load_library().dmat_version().decode()


@dataclass(frozen=True)
class DetectResult:
    """Answers of :meth:`Runtime.detect`, one entry per sample ([N] arrays;
    scalars when the inputs were one 1-D sample)."""

    residual: Any
    """The one-step residual (as :meth:`Runtime.check` reports it)."""
    flagged_one_step: Any
    """Whether the one-step residual exceeds ``detector.residual_threshold`` (bool)."""
    chained_residual: Any
    """The residual against the prediction chained from the last unflagged step."""
    chain_length: Any
    """Dynamics steps from the chain's anchor to this prediction (1: the one-step one)."""
    latched: Any
    """Whether the sample's chain is latched: flagged by the chained residual alone
    on ``detector.latch_steps`` steps in a row, it is taken to carry the offset held
    since its first step (bool)."""
    flagged: Any
    """Whether either check flagged the sample (bool)."""
    filtered_obs_vic: Optional[np.ndarray]
    """The victim observation with flagged opponent blocks replaced by the
    chain's estimate (the chained prediction, or when latched the block less
    the offset); only with ``filter=True``."""


_DETECT_DTYPE = np.dtype(
    [(name, np.float32 if ctype is ctypes.c_float else np.uint32)
     for name, ctype in _ffi.DmatDetectResult._fields_],
    align=True,
)
assert _DETECT_DTYPE.itemsize == ctypes.sizeof(_ffi.DmatDetectResult)


class Chain:
    """The state of the detector's chained check for a batch of ``batch``
    rows (one chain per row, e.g. one per simulated episode), carried from
    one :meth:`Runtime.detect` call to the next. New rows are anchored, as
    at an episode start; :meth:`reset` anchors rows again. Use one chain
    with one bundle only. Close it with :meth:`close` or use it as a
    context manager.
    """

    def __init__(self, batch: int = 1, *, library: Optional[PathLike] = None) -> None:
        self._ptr: Optional[Any] = None
        self._lock = threading.Lock()
        self._lib = _ffi.load_library(library)
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
            raise ValueError(f"batch is {batch!r}; expected an integer >= 1")
        ptr = ctypes.POINTER(_ffi.DmatChain)()
        _raise(self._lib, self._lib.dmat_chain_new(int(batch), ctypes.byref(ptr)))
        self._ptr = ptr
        self.batch = int(batch)

    def _handle(self) -> Any:
        if self._ptr is None:
            raise ClosedError("this dmat.Chain is closed")
        return self._ptr

    def reset(self, row: Optional[int] = None) -> None:
        """Anchors ``row`` again (its episode restarted), or every row."""
        rows = range(self.batch) if row is None else [row]
        with self._lock:
            for r in rows:
                if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or r < 0:
                    raise ValueError(f"row is {r!r}; expected an integer in [0, {self.batch})")
                _raise(self._lib, self._lib.dmat_chain_reset(self._handle(), int(r)))

    def close(self) -> None:
        """Frees the native state; safe to call twice."""
        lock = getattr(self, "_lock", None)
        if lock is None:
            return
        with lock:
            if self._ptr is not None:
                self._lib.dmat_chain_free(self._ptr)
                self._ptr = None

    def __enter__(self) -> "Chain":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


def _raise(lib: Any, status: int) -> None:
    """Raises the exception of a failing status with the C message."""
    if status == 0:
        return
    message = lib.dmat_last_error().decode("utf-8", "replace")
    name = lib.dmat_status_name(status).decode()
    cls = STATUS_ERRORS.get(int(status), Error)
    raise cls(message or name, int(status), name)


class Runtime:
    """An opened bundle: networks, ONNX Runtime sessions and attack graphs.

    Args:
        bundle_dir: the bundle folder (``bundle.json`` plus its ONNX files).
        ort_library: the ONNX Runtime shared library (file or folder); None
            means ``$ORT_DYLIB_PATH``, then beside libdmat. ONNX Runtime is
            loaded once per process: the first successful load wins.
        intra_threads: intra-op threads of every session (>= 1).
        backend: the executor of every call: "auto" (the default: native
            for small batches, ONNX Runtime for large ones; see
            :meth:`backend_for`), "native" or "ort", or a :class:`Backend`.
            ONNX Runtime is loaded whatever the backend.
        library: libdmat itself; see :func:`dmat.load_library`.

    Raises a :class:`dmat.BundleError` subclass when the bundle is missing or
    broken, :class:`dmat.LibraryError` when a library cannot be loaded, and
    :class:`dmat.InvalidArgumentError` (a ``ValueError``) for an unknown
    backend.

    Inputs are numpy arrays: one sample (1-D, ``[dim]``) or a batch
    (``[N, dim]``), float32 and C-contiguous; lists and other real dtypes
    are converted, non-contiguous arrays and wrong shapes raise
    ``ValueError``. Outputs are new float32 arrays shaped like the inputs.

    A runtime may be shared between threads (calls are serialised); open
    one per thread to compute in parallel (the GIL is released during
    calls). Close it with :meth:`close` or use it as a context manager.
    """

    def __init__(self, bundle_dir: PathLike, ort_library: Optional[PathLike] = None,
                 intra_threads: int = 1, *, backend: Union[Backend, str] = "auto",
                 library: Optional[PathLike] = None) -> None:
        self._ptr: Optional[Any] = None
        self._lock = threading.Lock()
        self._lib = _ffi.load_library(library)
        opts = _ffi.DmatOpenOptions()
        opts.ort_library = None if ort_library is None else os.fsencode(ort_library)
        if isinstance(intra_threads, bool) or not isinstance(intra_threads, (int, np.integer)) \
                or not 1 <= int(intra_threads) < (1 << 32):
            raise ValueError(f"intra_threads is {intra_threads!r}; expected an integer >= 1")
        opts.intra_threads = int(intra_threads)
        try:
            opts.backend = _enum(Backend, backend, "backend")
        except ValueError as e:
            raise InvalidArgumentError(str(e)) from None
        ptr = ctypes.POINTER(_ffi.DmatRuntime)()
        self._call(self._lib.dmat_runtime_open(os.fsencode(bundle_dir), ctypes.byref(opts),
                                               ctypes.byref(ptr)))
        self._ptr = ptr
        self.bundle_dir = os.fspath(bundle_dir)
        info = _ffi.DmatInfo()
        self._call(self._lib.dmat_runtime_info(ptr, ctypes.byref(info)))
        self._info = Info(int(info.obs_att), int(info.obs_vic), int(info.act_att),
                          int(info.act_vic), int(info.opponent_block_len),
                          bool(info.has_rs_q), int(info.horizon))
        block = np.zeros(max(self._info.opponent_block_len, 1), dtype=np.uintp)
        self._call(self._lib.dmat_runtime_opponent_block(
            ptr, block.ctypes.data_as(ctypes.POINTER(ctypes.c_size_t)),
            self._info.opponent_block_len))
        block = block[: self._info.opponent_block_len].astype(np.int64)
        block.flags.writeable = False
        self._block = block

    # ---- plumbing ----------------------------------------------------------

    def _call(self, status: int) -> None:
        """Raises the exception of a failing status with the C message."""
        if status == 0:
            return
        lib = self._lib
        message = lib.dmat_last_error().decode("utf-8", "replace")
        name = lib.dmat_status_name(status).decode()
        cls = STATUS_ERRORS.get(int(status), Error)
        raise cls(message or name, int(status), name)

    def _handle(self) -> Any:
        if self._ptr is None:
            raise ClosedError("this dmat.Runtime is closed")
        return self._ptr

    # ---- lifetime ----------------------------------------------------------

    def close(self) -> None:
        """Frees the native runtime; safe to call twice. Later calls raise
        :class:`dmat.ClosedError`."""
        lock = getattr(self, "_lock", None)
        if lock is None:
            return
        with lock:
            ptr, self._ptr = getattr(self, "_ptr", None), None
            if ptr is not None:
                self._lib.dmat_runtime_free(ptr)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._ptr is None

    def __enter__(self) -> "Runtime":
        self._handle()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"<dmat.Runtime {self.bundle_dir!r} {state}>" if hasattr(self, "bundle_dir") \
            else "<dmat.Runtime (not opened)>"

    # ---- sizes -------------------------------------------------------------

    @property
    def info(self) -> Info:
        """Sizes of the bundle."""
        return self._info

    @property
    def opponent_block(self) -> np.ndarray:
        """Indices (ascending, read-only int64 array) of the victim observation
        entries an attack may change."""
        return self._block

    # ---- backend -----------------------------------------------------------

    def _backend_name(self, code: int) -> str:
        try:
            return Backend(code).name.lower()
        except ValueError:  # pragma: no cover - a libdmat newer than this package
            raise Error(f"libdmat answered backend {code}, which this package does not know") \
                from None

    @property
    def backend(self) -> str:
        """The backend asked for at open: "auto", "native" or "ort"."""
        out = _ffi.DmatBackend()
        with self._lock:
            self._call(self._lib.dmat_runtime_backend(self._handle(), ctypes.byref(out)))
        return self._backend_name(out.value)

    def backend_for(self, batch: int) -> str:
        """The executor a call of ``batch`` rows runs on: "native" or "ort"
        (never "auto"; batch >= 1)."""
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) \
                or not 0 <= int(batch) < (1 << (8 * ctypes.sizeof(ctypes.c_size_t))):
            raise ValueError(f"batch is {batch!r}; expected an integer >= 1")
        out = _ffi.DmatBackend()
        with self._lock:
            self._call(self._lib.dmat_runtime_backend_for(self._handle(), int(batch),
                                                          ctypes.byref(out)))
        return self._backend_name(out.value)

    def _obs_dim(self, agent: int) -> Tuple[int, int]:
        i = self._info
        return (i.obs_att, i.act_att) if agent == Agent.ATTACKER else (i.obs_vic, i.act_vic)

    # ---- calls -------------------------------------------------------------

    def act(self, agent: Union[Agent, str, int], obs: ArrayLike) -> np.ndarray:
        """Deterministic actions of ``agent`` (the policy mean clipped to the
        bundle's bounds): ``[act_dim]`` for one ``[obs_dim]`` sample,
        ``[N, act_dim]`` for ``[N, obs_dim]``."""
        a = _enum(Agent, agent, "agent")
        od, ad = self._obs_dim(a)
        x, n, single = _as_batch(obs, od, "obs")
        out = np.empty((n, ad), dtype=np.float32)
        with self._lock:
            self._call(self._lib.dmat_act(self._handle(), a, _f32(x), x.size, n, _f32(out),
                                          out.size))
        return out[0] if single else out

    def value(self, agent: Union[Agent, str, int], obs: ArrayLike) -> Any:
        """Value estimates of ``agent``: a float32 scalar for one sample,
        ``[N]`` for a batch."""
        a = _enum(Agent, agent, "agent")
        od, _ = self._obs_dim(a)
        x, n, single = _as_batch(obs, od, "obs")
        out = np.empty(n, dtype=np.float32)
        with self._lock:
            self._call(self._lib.dmat_value(self._handle(), a, _f32(x), x.size, n, _f32(out),
                                            out.size))
        return out[0] if single else out

    def perturb(self, obs_att: ArrayLike, obs_vic: ArrayLike,
                attack: Union[Attack, str, int] = "fla", eps: float = 1.5, steps: int = 5,
                step_size: Optional[float] = None, horizon: int = 1,
                start: Union[Start, str, int] = "auto", seed: int = 0,
                mad_weight: float = 1.0,
                reading: Union[FlaReading, str, int] = "literal") -> np.ndarray:
        """The victim observation perturbed by ``attack`` on the opponent
        block, ``|delta_j| <= eps * obs_scale_j``; every other entry is copied.

        ``attack``: "random", "vdiff", "mad", "rs", "rs+mad" or "fla" (or an
        :class:`Attack`); ``steps`` PGD steps of ``step_size`` (None:
        eps / steps); ``horizon`` of fla; ``start`` "auto", "zero" or
        "random"; ``seed`` of random starts and of "random" (same seed,
        same result); ``mad_weight`` of rs+mad; ``reading`` of fla,
        "literal" or "consequence" (horizon >= 1; see :class:`FlaReading`).
        Shaped like ``obs_vic``.
        """
        opts = AttackOptions(attack, eps, steps, step_size, horizon, start, seed,
                             mad_weight, reading)._to_c()
        i = self._info
        xa = _as_batch(obs_att, i.obs_att, "obs_att")
        xv = _as_batch(obs_vic, i.obs_vic, "obs_vic")
        n, single = _same_batch([(xa, "obs_att"), (xv, "obs_vic")])
        out = np.empty((n, i.obs_vic), dtype=np.float32)
        with self._lock:
            self._call(self._lib.dmat_perturb(
                self._handle(), ctypes.byref(opts), _f32(xa[0]), xa[0].size, _f32(xv[0]),
                xv[0].size, n, _f32(out), out.size))
        return out[0] if single else out

    def check(self, obs_att: ArrayLike, obs_vic: ArrayLike,
              prev: Union[Previous, Tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike], None] = None,
              *, fla: Optional[AttackOptions] = None, mad: Optional[AttackOptions] = None,
              filter: bool = False) -> CheckResult:
        """Online robustness check of the current state.

        ``prev``: the previous step (a :class:`Previous` or a tuple
        ``(obs_att, obs_vic, act_att, act_vic)``) for the dynamics residual
        and the flag; ``fla`` / ``mad``: the attacks measured (their
        ``attack`` and fla's ``start`` are ignored; defaults as
        :class:`AttackOptions`; fla's drop is that of ``fla.reading``); ``filter``: also return the victim
        observation with flagged opponent blocks replaced by the dynamics
        prediction (needs ``prev``).
        """
        copts = _ffi.DmatCheckOptions()
        copts.fla = (fla or AttackOptions(Attack.FLA))._to_c()
        copts.mad = (mad or AttackOptions(Attack.MAD))._to_c()
        copts.filter = 1 if filter else 0
        i = self._info
        items = [(_as_batch(obs_att, i.obs_att, "obs_att"), "obs_att"),
                 (_as_batch(obs_vic, i.obs_vic, "obs_vic"), "obs_vic")]
        if prev is not None:
            if not isinstance(prev, Previous):
                try:
                    prev = Previous(*prev)
                except TypeError:
                    raise ValueError(
                        "prev must be a dmat.Previous or a tuple (obs_att, obs_vic, act_att, "
                        "act_vic)") from None
            items += [(_as_batch(prev.obs_att, i.obs_att, "prev.obs_att"), "prev.obs_att"),
                      (_as_batch(prev.obs_vic, i.obs_vic, "prev.obs_vic"), "prev.obs_vic"),
                      (_as_batch(prev.act_att, i.act_att, "prev.act_att"), "prev.act_att"),
                      (_as_batch(prev.act_vic, i.act_vic, "prev.act_vic"), "prev.act_vic")]
        n, single = _same_batch(items)
        arrays = [it[0][0] for it in items] + [None] * (6 - len(items))
        args = []
        for a in arrays:
            args += [_f32(a), 0 if a is None else a.size]
        results = np.zeros(n, dtype=_CHECK_DTYPE)
        filtered = np.empty((n, i.obs_vic), dtype=np.float32) if filter else None
        with self._lock:
            self._call(self._lib.dmat_check(
                self._handle(), ctypes.byref(copts), *args, n,
                results.ctypes.data_as(ctypes.POINTER(_ffi.DmatCheckResult)), n,
                _f32(filtered), 0 if filtered is None else filtered.size))
        has_prev = prev is not None
        fla_drop = results["fla_drop"].copy()
        mad_dev = results["mad_deviation"].copy()
        residual = results["residual"].copy() if has_prev else None
        flagged = results["flagged"].astype(bool) if has_prev else None
        if single:
            return CheckResult(
                float(fla_drop[0]), float(mad_dev[0]),
                None if residual is None else float(residual[0]),
                None if flagged is None else bool(flagged[0]),
                None if filtered is None else filtered[0])
        return CheckResult(fla_drop, mad_dev, residual, flagged, filtered)

    @property
    def has_chained_check(self) -> bool:
        """Whether the bundle has the chained check's thresholds
        (``detector.chained_residual_thresholds``), which :meth:`detect` needs."""
        out = ctypes.c_uint32(7)
        with self._lock:
            self._call(self._lib.dmat_runtime_has_chained_check(self._handle(),
                                                                ctypes.byref(out)))
        return bool(out.value)

    def detect(self, obs_vic: ArrayLike,
               prev: Union[Previous, Tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike]],
               chain: Chain, *, filter: bool = False) -> DetectResult:
        """Both detector checks of one step: the one-step dynamics residual
        of ``obs_vic`` against the prediction from ``prev`` (the previous
        step as received, as for :meth:`check`) and the chained residual
        against the prediction from each row's chain (``chain``: a
        :class:`Chain` of as many rows as the batch, advanced by the call;
        unchanged when it raises; a chain flagged by the chained residual alone on
        ``detector.latch_steps`` steps in a row latches, see
        :attr:`DetectResult.latched`). ``filter``:
        also return the observation with flagged opponent blocks replaced by
        the chain's estimate.

        Raises :class:`dmat.InvalidArgumentError` when the bundle has no
        chained thresholds (see :attr:`has_chained_check`), and as
        :meth:`check` on bad inputs.
        """
        if not isinstance(chain, Chain):
            raise ValueError(f"chain is {type(chain).__name__}; expected a dmat.Chain")
        if not isinstance(prev, Previous):
            try:
                prev = Previous(*prev)
            except TypeError:
                raise ValueError(
                    "prev must be a dmat.Previous or a tuple (obs_att, obs_vic, act_att, "
                    "act_vic)") from None
        i = self._info
        items = [(_as_batch(obs_vic, i.obs_vic, "obs_vic"), "obs_vic"),
                 (_as_batch(prev.obs_att, i.obs_att, "prev.obs_att"), "prev.obs_att"),
                 (_as_batch(prev.obs_vic, i.obs_vic, "prev.obs_vic"), "prev.obs_vic"),
                 (_as_batch(prev.act_att, i.act_att, "prev.act_att"), "prev.act_att"),
                 (_as_batch(prev.act_vic, i.act_vic, "prev.act_vic"), "prev.act_vic")]
        n, single = _same_batch(items)
        args = []
        for (a, _, _), _ in items:
            args += [_f32(a), a.size]
        results = np.zeros(n, dtype=_DETECT_DTYPE)
        filtered = np.empty((n, i.obs_vic), dtype=np.float32) if filter else None
        with chain._lock, self._lock:
            self._call(self._lib.dmat_detect(
                self._handle(), chain._handle(), 1 if filter else 0, *args, n,
                results.ctypes.data_as(ctypes.POINTER(_ffi.DmatDetectResult)), n,
                _f32(filtered), 0 if filtered is None else filtered.size))
        residual = results["residual"].copy()
        first = results["flagged_one_step"].astype(bool)
        chained = results["chained_residual"].copy()
        length = results["chain_length"].astype(np.int64)
        latched = results["latched"].astype(bool)
        flagged = results["flagged"].astype(bool)
        if single:
            return DetectResult(float(residual[0]), bool(first[0]), float(chained[0]),
                                int(length[0]), bool(latched[0]), bool(flagged[0]),
                                None if filtered is None else filtered[0])
        return DetectResult(residual, first, chained, length, latched, flagged, filtered)
