//! Checks of what C passes in, each an early return with a status and a
//! message naming the argument. Outputs are never borrowed as Rust
//! references before a call has succeeded (C may hand us uninitialised
//! memory): an [`Out`] keeps the checked pointer and is written once, at
//! the end.

use std::ffi::{CStr, c_char};

use crate::status::{CallError, fail};

/// Non-NULL, aligned, and not so long that its size overflows `isize`.
fn check_ptr<T>(ptr: *const T, len: usize, name: &str) -> Result<(), CallError> {
    if ptr.is_null() {
        fail!(NullPointer, "{name} is NULL");
    }
    if !ptr.is_aligned() {
        fail!(
            InvalidArgument,
            "{name} ({ptr:p}) is not aligned to {} bytes",
            align_of::<T>()
        );
    }
    if len
        .checked_mul(size_of::<T>())
        .is_none_or(|b| b > isize::MAX as usize)
    {
        fail!(
            Length,
            "{name}: a length of {len} is larger than any buffer"
        );
    }
    Ok(())
}

/// `len` must be `want` (`what` says how `want` was reckoned).
pub fn expect_len(name: &str, len: usize, want: usize, what: &str) -> Result<(), CallError> {
    if len != want {
        fail!(Length, "{name} has {len} values but {what} = {want}");
    }
    Ok(())
}

/// An input array of `len` values.
///
/// # Safety
/// A non-NULL `ptr` is valid for reads of `len` values while the slice is used.
pub unsafe fn input<'a, T>(ptr: *const T, len: usize, name: &str) -> Result<&'a [T], CallError> {
    check_ptr(ptr, len, name)?;
    // SAFETY: checked non-NULL and aligned; validity for `len` is the caller's.
    Ok(unsafe { std::slice::from_raw_parts(ptr, len) })
}

/// An optional input: NULL is absent, and then `len` must be 0.
///
/// # Safety
/// As [`input`].
pub unsafe fn optional_input<'a, T>(
    ptr: *const T,
    len: usize,
    name: &str,
) -> Result<Option<&'a [T]>, CallError> {
    if ptr.is_null() {
        if len != 0 {
            fail!(Length, "{name} is NULL but its length is {len}");
        }
        return Ok(None);
    }
    // SAFETY: forwarded contract.
    unsafe { input(ptr, len, name) }.map(Some)
}

/// Every value finite, else `DMAT_GAMES_STATUS_NON_FINITE` naming the first.
pub fn expect_finite(name: &str, values: &[f32], row: usize) -> Result<(), CallError> {
    if let Some((k, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        fail!(
            NonFinite,
            "{name}[{k}] (game {}, entry {}) is {v}; no game was stepped",
            k / row.max(1),
            k % row.max(1)
        );
    }
    Ok(())
}

/// A checked output region, written at the end of a successful call.
pub struct Out<T> {
    ptr: *mut T,
    len: usize,
}

impl<T: Copy> Out<T> {
    /// # Safety
    /// A non-NULL `ptr` is valid for writes of `len` values until the call returns.
    pub unsafe fn new(
        ptr: *mut T,
        len: usize,
        want: usize,
        name: &str,
        what: &str,
    ) -> Result<Out<T>, CallError> {
        check_ptr(ptr.cast_const(), len, name)?;
        expect_len(name, len, want, what)?;
        Ok(Out { ptr, len })
    }

    /// An optional output: NULL is not wanted (and then `len` must be 0).
    ///
    /// # Safety
    /// As [`Out::new`].
    pub unsafe fn optional(
        ptr: *mut T,
        len: usize,
        want: usize,
        name: &str,
        what: &str,
    ) -> Result<Option<Out<T>>, CallError> {
        if ptr.is_null() {
            if len != 0 {
                fail!(Length, "{name} is NULL but its length is {len}");
            }
            return Ok(None);
        }
        // SAFETY: forwarded contract.
        unsafe { Out::new(ptr, len, want, name, what) }.map(Some)
    }

    /// Writes `values` (exactly the checked length).
    pub fn write(self, values: &[T]) {
        assert_eq!(
            values.len(),
            self.len,
            "an output written with its checked length"
        );
        // SAFETY: checked non-NULL, aligned and valid for `len` writes (contract of `new`).
        unsafe { std::ptr::copy_nonoverlapping(values.as_ptr(), self.ptr, self.len) };
    }

    /// The region's address range, for the overlap check.
    pub fn range(&self) -> (usize, usize) {
        let a = self.ptr as usize;
        (a, a + self.len * size_of::<T>())
    }
}

/// An input's address range, for the overlap check.
pub fn range_of<T>(values: &[T]) -> (usize, usize) {
    let a = values.as_ptr() as usize;
    (a, a + size_of_val(values))
}

/// No two of `regions` (name, [start, end)) overlap.
pub fn expect_disjoint(regions: &[(&str, (usize, usize))]) -> Result<(), CallError> {
    for (i, (a, (s0, e0))) in regions.iter().enumerate() {
        for (b, (s1, e1)) in &regions[i + 1..] {
            if s0 < e1 && s1 < e0 && s0 != e0 && s1 != e1 {
                fail!(InvalidArgument, "{a} overlaps {b}");
            }
        }
    }
    Ok(())
}

/// A NUL-terminated UTF-8 string.
///
/// # Safety
/// A non-NULL `ptr` points to a NUL-terminated string alive during the call.
pub unsafe fn c_str<'a>(ptr: *const c_char, name: &str) -> Result<&'a str, CallError> {
    if ptr.is_null() {
        fail!(NullPointer, "{name} is NULL");
    }
    // SAFETY: non-NULL; NUL termination is the caller's contract.
    let s = unsafe { CStr::from_ptr(ptr) };
    match s.to_str() {
        Ok(s) => Ok(s),
        Err(e) => fail!(Utf8, "{name} is not UTF-8: {e}"),
    }
}
