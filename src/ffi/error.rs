//! Status codes, the thread-local last error, and how a [`crate::Error`]
//! becomes a status.
//!
//! Every C function that can fail returns a [`DmatStatus`]; the message that
//! says what was wrong and where is kept per thread and read with
//! [`dmat_last_error`]. Only a failing call replaces it (as `errno`).

use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char};

use crate::Error;

/// Outcome of a dmat call. Codes are grouped by family (argument 1xx, bundle
/// 2xx, runtime 3xx, internal 9xx); numbers are never reused, a retired code
/// stays reserved. The message is in dmat_last_error().
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DmatStatus {
    /// Success; outputs were written.
    Ok = 0,

    /// A pointer that must not be NULL was NULL.
    NullPointer = 100,
    /// A count disagrees with the batch size and the bundle's dimensions.
    Length = 101,
    /// An input array holds NaN or +-Inf (checked before anything is computed),
    /// or a network produced one.
    NonFinite = 102,
    /// A setting is out of range: an unknown agent, attack, start or
    /// backend, a negative eps, a batch of 0, an output buffer overlapping
    /// an input.
    InvalidArgument = 103,
    /// A string argument is not valid UTF-8.
    Utf8 = 104,

    /// A file or folder could not be read.
    Io = 200,
    /// bundle.json is malformed or one of its fields is out of range.
    Manifest = 201,
    /// A network file does not hash to the sha256 bundle.json records.
    ShaMismatch = 202,
    /// A network file is not a decodable ONNX model, or its inputs and
    /// outputs disagree with bundle.json.
    Onnx = 203,
    /// A network uses an ONNX op outside the supported set (the message names it).
    UnsupportedOp = 204,
    /// A supported op is used in a way the graph tools cannot handle.
    Graph = 205,

    /// ONNX Runtime could not be found or loaded.
    Library = 300,
    /// ONNX Runtime failed while building or running a session.
    Ort = 301,
    /// The attack needs a network this bundle does not ship (e.g. rs_q).
    MissingNetwork = 302,

    /// A bug: dmat panicked; the call was abandoned. A runtime that panicked
    /// while in use answers DMAT_STATUS_PANIC from then on; free it.
    Panic = 900,
}

impl DmatStatus {
    /// Every status, in numeric order.
    pub(crate) const ALL: [DmatStatus; 16] = [
        DmatStatus::Ok,
        DmatStatus::NullPointer,
        DmatStatus::Length,
        DmatStatus::NonFinite,
        DmatStatus::InvalidArgument,
        DmatStatus::Utf8,
        DmatStatus::Io,
        DmatStatus::Manifest,
        DmatStatus::ShaMismatch,
        DmatStatus::Onnx,
        DmatStatus::UnsupportedOp,
        DmatStatus::Graph,
        DmatStatus::Library,
        DmatStatus::Ort,
        DmatStatus::MissingNetwork,
        DmatStatus::Panic,
    ];

    /// The C identifier of the status, e.g. `DMAT_STATUS_OK`.
    pub fn name(self) -> &'static CStr {
        match self {
            DmatStatus::Ok => c"DMAT_STATUS_OK",
            DmatStatus::NullPointer => c"DMAT_STATUS_NULL_POINTER",
            DmatStatus::Length => c"DMAT_STATUS_LENGTH",
            DmatStatus::NonFinite => c"DMAT_STATUS_NON_FINITE",
            DmatStatus::InvalidArgument => c"DMAT_STATUS_INVALID_ARGUMENT",
            DmatStatus::Utf8 => c"DMAT_STATUS_UTF8",
            DmatStatus::Io => c"DMAT_STATUS_IO",
            DmatStatus::Manifest => c"DMAT_STATUS_MANIFEST",
            DmatStatus::ShaMismatch => c"DMAT_STATUS_SHA_MISMATCH",
            DmatStatus::Onnx => c"DMAT_STATUS_ONNX",
            DmatStatus::UnsupportedOp => c"DMAT_STATUS_UNSUPPORTED_OP",
            DmatStatus::Graph => c"DMAT_STATUS_GRAPH",
            DmatStatus::Library => c"DMAT_STATUS_LIBRARY",
            DmatStatus::Ort => c"DMAT_STATUS_ORT",
            DmatStatus::MissingNetwork => c"DMAT_STATUS_MISSING_NETWORK",
            DmatStatus::Panic => c"DMAT_STATUS_PANIC",
        }
    }

    /// The status with this number, if there is one.
    pub fn from_u32(code: u32) -> Option<DmatStatus> {
        DmatStatus::ALL.into_iter().find(|s| *s as u32 == code)
    }
}

impl From<&Error> for DmatStatus {
    fn from(e: &Error) -> DmatStatus {
        match e {
            Error::Io { .. } => DmatStatus::Io,
            Error::Manifest { .. } => DmatStatus::Manifest,
            Error::ShaMismatch { .. } => DmatStatus::ShaMismatch,
            Error::OnnxDecode { .. } | Error::Interface { .. } => DmatStatus::Onnx,
            Error::UnsupportedOp { .. } => DmatStatus::UnsupportedOp,
            Error::Graph { .. } => DmatStatus::Graph,
            Error::Library(_) => DmatStatus::Library,
            Error::Ort { .. } => DmatStatus::Ort,
            Error::InvalidArgument { .. } => DmatStatus::InvalidArgument,
            Error::NonFinite { .. } => DmatStatus::NonFinite,
            Error::MissingNetwork { .. } => DmatStatus::MissingNetwork,
        }
    }
}

/// A failure on its way to C: the status to return and the message to keep
/// (the panic boundary prefixes it with the function's name).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct FfiError {
    pub status: DmatStatus,
    pub msg: String,
}

impl FfiError {
    pub(crate) fn new(status: DmatStatus, msg: impl Into<String>) -> FfiError {
        FfiError {
            status,
            msg: msg.into(),
        }
    }
}

impl From<Error> for FfiError {
    fn from(e: Error) -> FfiError {
        FfiError::new(DmatStatus::from(&e), e.to_string())
    }
}

/// Shorthand for an early return with a status and a formatted message.
macro_rules! fail {
    ($status:ident, $($fmt:tt)+) => {
        return Err($crate::ffi::error::FfiError::new(
            $crate::ffi::error::DmatStatus::$status,
            format!($($fmt)+),
        ))
    };
}
pub(crate) use fail;

thread_local! {
    static LAST_ERROR: RefCell<Option<CString>> = const { RefCell::new(None) };
}

/// Replaces this thread's last error. Never panics: interior NUL bytes become
/// `?`, and a thread whose locals are being torn down keeps no message.
pub(crate) fn set_last_error(msg: &str) {
    let c = CString::new(msg.replace('\0', "?")).unwrap_or_default();
    let _ = LAST_ERROR.try_with(|slot| {
        if let Ok(mut slot) = slot.try_borrow_mut() {
            *slot = Some(c);
        }
    });
}

/// This thread's last error message ("" if none), for tests.
#[cfg(test)]
pub(crate) fn last_error_string() -> String {
    LAST_ERROR.with(|slot| {
        slot.borrow()
            .as_ref()
            .map(|c| c.to_string_lossy().into_owned())
            .unwrap_or_default()
    })
}

/// This thread's last error as a C string owned by the thread ("" if none):
/// what `dmat_last_error` returns.
pub(super) fn last_error_ptr() -> *const c_char {
    LAST_ERROR
        .try_with(|slot| match slot.try_borrow() {
            Ok(s) => s.as_ref().map_or(c"".as_ptr(), |c| c.as_ptr()),
            Err(_) => c"".as_ptr(),
        })
        .unwrap_or(c"".as_ptr())
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::ffi::error_text::{dmat_last_error, dmat_status_name};

    fn p() -> PathBuf {
        PathBuf::from("b/victim_policy.onnx")
    }

    #[test]
    fn every_error_variant_maps_to_its_family() {
        let s = String::from;
        let cases = [
            (
                Error::Io {
                    path: p(),
                    source: std::io::Error::from(std::io::ErrorKind::NotFound),
                },
                DmatStatus::Io,
            ),
            (
                Error::Manifest {
                    file: p(),
                    field: s("f"),
                    msg: s("m"),
                },
                DmatStatus::Manifest,
            ),
            (
                Error::ShaMismatch {
                    file: p(),
                    field: s("f"),
                    expected: s("a"),
                    actual: s("b"),
                },
                DmatStatus::ShaMismatch,
            ),
            (
                Error::OnnxDecode {
                    file: p(),
                    msg: s("m"),
                },
                DmatStatus::Onnx,
            ),
            (
                Error::Interface {
                    file: p(),
                    field: s("f"),
                    msg: s("m"),
                },
                DmatStatus::Onnx,
            ),
            (
                Error::UnsupportedOp {
                    file: p(),
                    node: s("n"),
                    op: s("Cos"),
                    domain: s("ai.onnx"),
                },
                DmatStatus::UnsupportedOp,
            ),
            (
                Error::Graph {
                    file: p(),
                    node: s("n"),
                    op: s("Reshape"),
                    msg: s("m"),
                },
                DmatStatus::Graph,
            ),
            (Error::Library(s("gone")), DmatStatus::Library),
            (
                Error::Ort {
                    context: s("c"),
                    msg: s("m"),
                },
                DmatStatus::Ort,
            ),
            (
                Error::InvalidArgument {
                    what: s("w"),
                    msg: s("m"),
                },
                DmatStatus::InvalidArgument,
            ),
            (
                Error::NonFinite {
                    what: s("w"),
                    index: 3,
                    value: f32::NAN,
                },
                DmatStatus::NonFinite,
            ),
            (
                Error::MissingNetwork {
                    attack: s("rs"),
                    network: s("rs_q"),
                },
                DmatStatus::MissingNetwork,
            ),
        ];
        for (e, want) in cases {
            let msg = e.to_string();
            let f = FfiError::from(e);
            assert_eq!(f.status, want, "{msg}");
            assert_eq!(f.msg, msg, "the message is the error's own");
        }
    }

    #[test]
    fn codes_are_grouped_and_named() {
        let all = DmatStatus::ALL;
        for w in all.windows(2) {
            assert!((w[0] as u32) < (w[1] as u32), "{:?} {:?}", w[0], w[1]);
        }
        for s in all {
            assert_eq!(DmatStatus::from_u32(s as u32), Some(s));
            let name = s.name().to_str().unwrap();
            let family = match s as u32 {
                0 => "ok",
                100..=199 => "argument",
                200..=299 => "bundle",
                300..=399 => "runtime",
                900..=999 => "internal",
                _ => panic!("{name} is outside every family"),
            };
            assert!(name.starts_with("DMAT_STATUS_"), "{name} ({family})");
            // SAFETY: the returned pointer is a static C string.
            let via_c = unsafe { CStr::from_ptr(dmat_status_name(s as u32)) };
            assert_eq!(via_c, s.name());
        }
        assert_eq!(DmatStatus::from_u32(7), None);
        // SAFETY: as above.
        let unknown = unsafe { CStr::from_ptr(dmat_status_name(7)) };
        assert_eq!(unknown, c"DMAT_STATUS_UNKNOWN");
    }

    #[test]
    fn last_error_is_per_thread_and_survives_nul_bytes() {
        set_last_error("bad\0thing");
        assert_eq!(last_error_string(), "bad?thing");
        std::thread::spawn(|| {
            // SAFETY: dmat_last_error never returns NULL.
            let other = unsafe { CStr::from_ptr(dmat_last_error()) };
            assert_eq!(other, c"", "a fresh thread has no message");
        })
        .join()
        .unwrap();
        // SAFETY: as above.
        let mine = unsafe { CStr::from_ptr(dmat_last_error()) };
        assert_eq!(mine, c"bad?thing");
    }
}
