//! Status codes, the thread-local last error, and the panic boundary every
//! C function body sits in (the conventions of `dmat.h`, for this library).

use std::any::Any;
use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};

/// Outcome of a dmat_games call. Codes are grouped by family (argument
/// 1xx, model 2xx, episode 3xx, internal 9xx) and numbered as dmat.h's
/// where the meaning is the same; a retired code stays reserved. The
/// message is in dmat_games_last_error().
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DmatGamesStatus {
    /// Success; outputs were written.
    Ok = 0,
    /// A pointer that must not be NULL was NULL.
    NullPointer = 100,
    /// A count disagrees with the number of games and the game's dimensions.
    Length = 101,
    /// An action holds NaN or +-Inf (checked before any game moves).
    NonFinite = 102,
    /// A setting is out of range: an unknown game, start distribution or
    /// agent, 0 games, a step limit above the rules' 500.
    InvalidArgument = 103,
    /// A string argument is not valid UTF-8.
    Utf8 = 104,
    /// MuJoCo could not compile the game's model (a bug of dmat's).
    Model = 200,
    /// A game whose episode has ended (terminated or truncated) was
    /// stepped; reset it first. Nothing was stepped.
    EpisodeOver = 300,
    /// A bug: the library panicked; the call was abandoned. A batch that
    /// panicked while in use answers DMAT_GAMES_STATUS_PANIC from then on.
    Panic = 900,
}

impl DmatGamesStatus {
    /// Every status, in numeric order.
    /// cbindgen:ignore
    pub const ALL: [DmatGamesStatus; 9] = [
        DmatGamesStatus::Ok,
        DmatGamesStatus::NullPointer,
        DmatGamesStatus::Length,
        DmatGamesStatus::NonFinite,
        DmatGamesStatus::InvalidArgument,
        DmatGamesStatus::Utf8,
        DmatGamesStatus::Model,
        DmatGamesStatus::EpisodeOver,
        DmatGamesStatus::Panic,
    ];

    /// The C identifier, e.g. `DMAT_GAMES_STATUS_OK`.
    pub fn name(self) -> &'static CStr {
        match self {
            DmatGamesStatus::Ok => c"DMAT_GAMES_STATUS_OK",
            DmatGamesStatus::NullPointer => c"DMAT_GAMES_STATUS_NULL_POINTER",
            DmatGamesStatus::Length => c"DMAT_GAMES_STATUS_LENGTH",
            DmatGamesStatus::NonFinite => c"DMAT_GAMES_STATUS_NON_FINITE",
            DmatGamesStatus::InvalidArgument => c"DMAT_GAMES_STATUS_INVALID_ARGUMENT",
            DmatGamesStatus::Utf8 => c"DMAT_GAMES_STATUS_UTF8",
            DmatGamesStatus::Model => c"DMAT_GAMES_STATUS_MODEL",
            DmatGamesStatus::EpisodeOver => c"DMAT_GAMES_STATUS_EPISODE_OVER",
            DmatGamesStatus::Panic => c"DMAT_GAMES_STATUS_PANIC",
        }
    }

    /// The status with this number, if there is one.
    pub fn from_u32(code: u32) -> Option<DmatGamesStatus> {
        DmatGamesStatus::ALL.into_iter().find(|s| *s as u32 == code)
    }
}

/// A failure on its way to C: the status and the message (the boundary
/// prefixes it with the function's name).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CallError {
    pub status: DmatGamesStatus,
    pub msg: String,
}

impl CallError {
    pub fn new(status: DmatGamesStatus, msg: impl Into<String>) -> CallError {
        CallError {
            status,
            msg: msg.into(),
        }
    }
}

/// Shorthand for an early return with a status and a formatted message.
macro_rules! fail {
    ($status:ident, $($fmt:tt)+) => {
        return Err($crate::status::CallError::new(
            $crate::status::DmatGamesStatus::$status,
            format!($($fmt)+),
        ))
    };
}
pub(crate) use fail;

thread_local! {
    static LAST_ERROR: RefCell<Option<CString>> = const { RefCell::new(None) };
}

/// Replaces this thread's last error. Never panics: interior NUL bytes
/// become `?`, and a thread whose locals are torn down keeps no message.
pub fn set_last_error(msg: &str) {
    let c = CString::new(msg.replace('\0', "?")).unwrap_or_default();
    let _ = LAST_ERROR.try_with(|slot| {
        if let Ok(mut slot) = slot.try_borrow_mut() {
            *slot = Some(c);
        }
    });
}

/// This thread's last error as a C string owned by the thread ("" if none).
pub fn last_error_ptr() -> *const c_char {
    LAST_ERROR
        .try_with(|slot| match slot.try_borrow() {
            Ok(s) => s.as_ref().map_or(c"".as_ptr(), |c| c.as_ptr()),
            Err(_) => c"".as_ptr(),
        })
        .unwrap_or(c"".as_ptr())
}

/// Runs a status-returning body under `catch_unwind`: an error or a panic
/// becomes this thread's last error (prefixed with `name`) and a status.
pub fn status_call(
    name: &'static str,
    body: impl FnOnce() -> Result<(), CallError>,
) -> DmatGamesStatus {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => DmatGamesStatus::Ok,
        Ok(Err(e)) => {
            set_last_error(&format!("{name}: {}", e.msg));
            e.status
        }
        Err(payload) => {
            record_panic(name, payload.as_ref());
            DmatGamesStatus::Panic
        }
    }
}

/// Runs a value-returning body; after a panic returns `on_panic`.
pub fn value_call<T>(name: &'static str, on_panic: T, body: impl FnOnce() -> T) -> T {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(v) => v,
        Err(payload) => {
            record_panic(name, payload.as_ref());
            on_panic
        }
    }
}

fn record_panic(name: &str, payload: &(dyn Any + Send)) {
    let what = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or("(no message)");
    set_last_error(&format!(
        "{name}: internal error, dmat_games panicked (a bug, please report it): {what}"
    ));
}
