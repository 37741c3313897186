"""Exceptions: one class per C status, all under :class:`dmat.Error`.

A failing C call raises the class of its status, carrying the library's
``dmat_last_error()`` message (what was wrong and where). Argument errors
(length, non-finite, invalid argument) are also :class:`ValueError`, so
``except ValueError`` catches every refused input, whether Python or the
library refused it.
"""

from __future__ import annotations

from typing import Dict, Optional, Type


class Error(Exception):
    """Base of every dmat error.

    Attributes:
        status: the C status code (``DmatStatus``), or None when the error
            was raised on the Python side.
        status_name: its C name, e.g. ``"DMAT_STATUS_LENGTH"``.
        message: the library's message (``dmat_last_error()``), or the
            Python side's.
    """

    status: Optional[int] = None
    status_name: Optional[str] = None

    def __init__(self, message: str, status: Optional[int] = None,
                 status_name: Optional[str] = None) -> None:
        super().__init__(message)
        self.message = message
        if status is not None:
            self.status = status
        if status_name is not None:
            self.status_name = status_name

    def __str__(self) -> str:
        if self.status_name:
            return f"{self.message} [{self.status_name}]"
        return self.message


class NullPointerError(Error):
    """DMAT_STATUS_NULL_POINTER: a pointer that must not be NULL was NULL
    (a bug in these bindings if it is ever raised)."""


class LengthError(Error, ValueError):
    """DMAT_STATUS_LENGTH: a count disagrees with the batch and the bundle's sizes."""


class NonFiniteError(Error, ValueError):
    """DMAT_STATUS_NON_FINITE: an input holds NaN or +-Inf, or a network produced one."""


class InvalidArgumentError(Error, ValueError):
    """DMAT_STATUS_INVALID_ARGUMENT: a setting out of range (agent, attack, eps, ...)."""


class Utf8Error(Error, ValueError):
    """DMAT_STATUS_UTF8: a string argument is not valid UTF-8."""


class BundleError(Error):
    """A bundle could not be opened; the subclasses say why."""


class IoError(BundleError):
    """DMAT_STATUS_IO: a file or folder could not be read (e.g. a missing bundle)."""


class ManifestError(BundleError):
    """DMAT_STATUS_MANIFEST: bundle.json is malformed or a field is out of range."""


class ShaMismatchError(BundleError):
    """DMAT_STATUS_SHA_MISMATCH: a network file does not match its recorded sha256."""


class OnnxError(BundleError):
    """DMAT_STATUS_ONNX: a network is not decodable ONNX or disagrees with bundle.json."""


class UnsupportedOpError(BundleError):
    """DMAT_STATUS_UNSUPPORTED_OP: a network uses an ONNX op outside the supported set."""


class GraphError(BundleError):
    """DMAT_STATUS_GRAPH: a supported op is used in a way the graph tools cannot handle."""


class LibraryError(Error):
    """DMAT_STATUS_LIBRARY: ONNX Runtime (or libdmat itself) could not be found or loaded."""


class OrtError(Error):
    """DMAT_STATUS_ORT: ONNX Runtime failed while building or running a session."""


class MissingNetworkError(Error):
    """DMAT_STATUS_MISSING_NETWORK: the attack needs a network the bundle lacks (rs_q)."""


class PanicError(Error):
    """DMAT_STATUS_PANIC: a bug in dmat; the runtime that raised it must be closed."""


class ClosedError(Error, ValueError):
    """The runtime was used after :meth:`dmat.Runtime.close`."""


#: C status code -> exception class.
STATUS_ERRORS: Dict[int, Type[Error]] = {
    100: NullPointerError,
    101: LengthError,
    102: NonFiniteError,
    103: InvalidArgumentError,
    104: Utf8Error,
    200: IoError,
    201: ManifestError,
    202: ShaMismatchError,
    203: OnnxError,
    204: UnsupportedOpError,
    205: GraphError,
    300: LibraryError,
    301: OrtError,
    302: MissingNetworkError,
    900: PanicError,
}
