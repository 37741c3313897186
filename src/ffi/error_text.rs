//! The two C calls that describe a failure: this thread's last message and
//! a status code's name. They run inside the panic boundary, which itself
//! reports through `error`, so they live apart from it.

use std::ffi::c_char;

use super::error::{DmatStatus, last_error_ptr};

/// The message of the most recent failing dmat call on this thread, saying
/// what was wrong and where; successful calls leave it as it was.
/// Returns a NUL-terminated string owned by dmat, "" if no call on this
/// thread has failed; valid until the next dmat call on this thread.
/// Nullable: none (never returns NULL).
#[unsafe(no_mangle)]
pub extern "C" fn dmat_last_error() -> *const c_char {
    crate::ffi::panic::boundary!("dmat_last_error", c"".as_ptr(), last_error_ptr)
}

/// The C name of a status code, e.g. "DMAT_STATUS_LENGTH" for DMAT_STATUS_LENGTH.
/// Returns a static NUL-terminated string; "DMAT_STATUS_UNKNOWN" for a
/// number that is no status.
/// Nullable: none (never returns NULL).
#[unsafe(no_mangle)]
pub extern "C" fn dmat_status_name(status: super::raw::DmatStatus) -> *const c_char {
    crate::ffi::panic::boundary!("dmat_status_name", c"DMAT_STATUS_UNKNOWN".as_ptr(), || {
        DmatStatus::from_u32(status)
            .map_or(c"DMAT_STATUS_UNKNOWN", DmatStatus::name)
            .as_ptr()
    })
}
