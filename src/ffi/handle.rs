//! Casting between opaque C handles and the Rust values behind them, in one
//! place.
//!
//! A handle type (e.g. `DmatRuntime`) is a zero-sized struct C only ever
//! sees behind a pointer; [`BoxedHandle`] names the Rust type that pointer
//! really points to. Every cast goes through the functions here, typed by
//! the handle, so a handle cannot be read as another one's Rust type or
//! freed as something it is not.

use super::error::{DmatStatus, FfiError};

/// An opaque handle owned by C as a `Box<Self::Rust>`, created by
/// [`into_handle`] and destroyed by [`free_handle`].
pub(crate) trait BoxedHandle {
    /// What the handle pointer points to.
    type Rust;
}

/// Moves `value` to the heap and returns it as the handle C will hold.
pub(crate) fn into_handle<H: BoxedHandle>(value: H::Rust) -> *mut H {
    Box::into_raw(Box::new(value)).cast()
}

/// Borrows the value behind a handle; NULL is `DMAT_STATUS_NULL_POINTER`.
///
/// # Safety
/// `ptr` is NULL or was returned by [`into_handle`] for `H` and not freed.
pub(crate) unsafe fn handle_ref<'a, H: BoxedHandle>(
    ptr: *const H,
    name: &str,
) -> Result<&'a H::Rust, FfiError> {
    // SAFETY: by the contract, a non-NULL `ptr` is a live `Box<H::Rust>`.
    unsafe { ptr.cast::<H::Rust>().as_ref() }
        .ok_or_else(|| FfiError::new(DmatStatus::NullPointer, format!("{name} is NULL")))
}

/// Drops the value behind a handle; NULL does nothing.
///
/// # Safety
/// `ptr` is NULL or was returned by [`into_handle`] for `H`, is not freed
/// yet, and is used by no other call now or later.
pub(crate) unsafe fn free_handle<H: BoxedHandle>(ptr: *mut H) {
    if !ptr.is_null() {
        // SAFETY: by the contract, `ptr` came from `Box::into_raw` of an `H::Rust`.
        drop(unsafe { Box::from_raw(ptr.cast::<H::Rust>()) });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Counter {
        _private: [u8; 0],
    }
    impl BoxedHandle for Counter {
        type Rust = std::sync::Arc<()>;
    }

    #[test]
    fn round_trip_and_free() {
        let shared = std::sync::Arc::new(());
        let h: *mut Counter = into_handle(shared.clone());
        assert_eq!(std::sync::Arc::strong_count(&shared), 2);
        // SAFETY: `h` is live.
        let r = unsafe { handle_ref(h, "h") }.unwrap();
        assert!(std::sync::Arc::ptr_eq(r, &shared));
        // SAFETY: `h` is live and not used again.
        unsafe { free_handle(h) };
        assert_eq!(std::sync::Arc::strong_count(&shared), 1);
        // SAFETY: NULL is allowed.
        unsafe { free_handle::<Counter>(std::ptr::null_mut()) };
        let e = unsafe { handle_ref::<Counter>(std::ptr::null(), "rt") }.unwrap_err();
        assert_eq!(e.status, DmatStatus::NullPointer);
        assert_eq!(e.msg, "rt is NULL");
    }
}
