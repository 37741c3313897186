//! The panic boundary every C function body sits in.
//!
//! [`boundary!`] runs the body under `catch_unwind`. A status-returning body
//! evaluates to `Result<(), FfiError>` (so `?` and early `return Err(..)` are
//! the argument checks); an error or a panic is recorded as this thread's
//! last error, prefixed with the function's name, and turned into a status.
//! A value-returning body (a string getter, a `void` function) evaluates to
//! its value, and a panic returns the given fallback instead. Nothing ever
//! unwinds into C.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Mutex, MutexGuard};

use super::error::{DmatStatus, FfiError, set_last_error};

/// `boundary!("dmat_x", || { ...; Ok(()) })` returns a [`DmatStatus`];
/// `boundary!("dmat_x", fallback, || value)` returns the value, or
/// `fallback` after a panic.
macro_rules! boundary {
    ($name:literal, $body:expr) => {
        $crate::ffi::panic::status_call($name, $body)
    };
    ($name:literal, $on_panic:expr, $body:expr) => {
        $crate::ffi::panic::value_call($name, $on_panic, $body)
    };
}
pub(crate) use boundary;

/// Runs a status-returning body; see [`boundary!`].
pub(crate) fn status_call(
    name: &'static str,
    body: impl FnOnce() -> Result<(), FfiError>,
) -> DmatStatus {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => DmatStatus::Ok,
        Ok(Err(e)) => {
            set_last_error(&format!("{name}: {}", e.msg));
            e.status
        }
        Err(payload) => {
            record_panic(name, payload.as_ref());
            DmatStatus::Panic
        }
    }
}

/// Runs a value-returning body; see [`boundary!`].
pub(crate) fn value_call<T>(name: &'static str, on_panic: T, body: impl FnOnce() -> T) -> T {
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
        "{name}: internal error, dmat panicked (a bug, please report it): {what}"
    ));
}

/// Locks a handle's state. A lock poisoned by a panic in an earlier call
/// means the state may be half-updated, so the handle is refused from then on.
pub(crate) fn lock<T>(m: &Mutex<T>) -> Result<MutexGuard<'_, T>, FfiError> {
    m.lock().map_err(|_| {
        FfiError::new(
            DmatStatus::Panic,
            "this runtime panicked during an earlier call and may be inconsistent; \
             free it and open the bundle again",
        )
    })
}

#[cfg(test)]
mod tests {
    use std::ffi::CStr;

    use super::*;
    use crate::ffi::error::{fail, last_error_string};

    extern "C" fn panics_inside(code: u32) -> DmatStatus {
        boundary!("panics_inside", || {
            if std::hint::black_box(code) == 7 {
                panic!("boom at code {code}");
            }
            Ok(())
        })
    }

    extern "C" fn fails_with_length(len: usize) -> DmatStatus {
        boundary!("fails_with_length", || {
            if len != 24 {
                fail!(Length, "obs_len is {len} but batch 2 x obs_vic 12 = 24");
            }
            Ok(())
        })
    }

    extern "C" fn string_getter(code: u32) -> *const std::ffi::c_char {
        boundary!("string_getter", c"fallback".as_ptr(), || {
            if std::hint::black_box(code) == 7 {
                panic!("getter boom");
            }
            c"value".as_ptr()
        })
    }

    #[test]
    fn a_panic_becomes_dmat_panic_with_its_message() {
        assert_eq!(panics_inside(7), DmatStatus::Panic);
        let msg = last_error_string();
        assert!(msg.starts_with("panics_inside: internal error"), "{msg}");
        assert!(msg.contains("boom at code 7"), "{msg}");
    }

    #[test]
    fn an_error_sets_the_message_and_success_keeps_it() {
        assert_eq!(fails_with_length(10), DmatStatus::Length);
        let msg = last_error_string();
        assert_eq!(
            msg,
            "fails_with_length: obs_len is 10 but batch 2 x obs_vic 12 = 24"
        );
        assert_eq!(fails_with_length(24), DmatStatus::Ok);
        assert_eq!(panics_inside(1), DmatStatus::Ok);
        assert_eq!(last_error_string(), msg, "success leaves the message alone");
    }

    #[test]
    fn a_value_function_returns_its_fallback_on_panic() {
        // SAFETY: both are static C strings.
        let (ok, bad) = unsafe {
            (
                CStr::from_ptr(string_getter(1)),
                CStr::from_ptr(string_getter(7)),
            )
        };
        assert_eq!(ok, c"value");
        assert_eq!(bad, c"fallback");
        assert!(last_error_string().contains("getter boom"));
    }

    #[test]
    fn a_poisoned_lock_is_refused() {
        let m = Mutex::new(5);
        assert_eq!(*lock(&m).unwrap(), 5);
        let _ = std::thread::scope(|s| {
            s.spawn(|| {
                let _guard = m.lock().unwrap();
                panic!("poison it");
            })
            .join()
        });
        let e = lock(&m).unwrap_err();
        assert_eq!(e.status, DmatStatus::Panic);
        assert!(e.msg.contains("free it"), "{}", e.msg);
    }
}
