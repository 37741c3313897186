//! Checks of what C passes in, each an early return with a status and a
//! message naming the argument: pointers, `(pointer, length)` pairs against
//! `batch x dim`, finiteness, overlap of outputs with inputs, C strings.
//!
//! Outputs are never borrowed as Rust references (C may hand us
//! uninitialised memory): an [`Out`] keeps the checked raw pointer and is
//! written once, at the end of a successful call.

use std::ffi::{CStr, c_char};

use super::error::{FfiError, fail};

/// A `(pointer, count)` region, for the overlap check.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Span {
    name: &'static str,
    start: usize,
    bytes: usize,
}

fn span<T>(name: &'static str, ptr: *const T, len: usize) -> Span {
    Span {
        name,
        start: ptr as usize,
        bytes: len.saturating_mul(size_of::<T>()),
    }
}

/// Aligned for `T`, else `DMAT_STATUS_INVALID_ARGUMENT`.
fn check_aligned<T>(ptr: *const T, name: &str) -> Result<(), FfiError> {
    if !ptr.is_aligned() {
        fail!(
            InvalidArgument,
            "{name} ({ptr:p}) is not aligned to {} bytes",
            align_of::<T>()
        );
    }
    Ok(())
}

/// Non-NULL, aligned, and not so long that its size overflows `isize`.
fn check_ptr<T>(ptr: *const T, len: usize, name: &str) -> Result<(), FfiError> {
    if ptr.is_null() {
        fail!(NullPointer, "{name} is NULL");
    }
    check_aligned(ptr, name)?;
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

/// An input array: `ptr` must hold `len` initialised values.
///
/// # Safety
/// A non-NULL `ptr` is valid for reads of `len` values of `T` while the
/// returned slice is used, and nothing writes them meanwhile.
pub(crate) unsafe fn input<'a, T>(
    ptr: *const T,
    len: usize,
    name: &'static str,
) -> Result<(&'a [T], Span), FfiError> {
    check_ptr(ptr, len, name)?;
    // SAFETY: checked non-NULL and aligned; validity for `len` is the caller's contract.
    Ok((
        unsafe { std::slice::from_raw_parts(ptr, len) },
        span(name, ptr, len),
    ))
}

/// An optional input array: NULL means absent and then `len` must be 0.
///
/// # Safety
/// As [`input`].
pub(crate) unsafe fn optional_input<'a, T>(
    ptr: *const T,
    len: usize,
    name: &'static str,
    len_name: &str,
) -> Result<Option<(&'a [T], Span)>, FfiError> {
    if ptr.is_null() {
        if len != 0 {
            fail!(NullPointer, "{name} is NULL but {len_name} is {len}");
        }
        return Ok(None);
    }
    // SAFETY: forwarded contract.
    unsafe { input(ptr, len, name) }.map(Some)
}

/// An optional struct argument (options): NULL is `None`.
///
/// # Safety
/// A non-NULL `ptr` points to an initialised `T` that outlives `'a`.
pub(crate) unsafe fn optional_ref<'a, T>(
    ptr: *const T,
    name: &str,
) -> Result<Option<&'a T>, FfiError> {
    if ptr.is_null() {
        return Ok(None);
    }
    check_aligned(ptr, name)?;
    // SAFETY: non-NULL and aligned; validity is the caller's contract.
    Ok(unsafe { ptr.as_ref() })
}

/// A checked output array, written once with [`Out::write`].
#[derive(Debug)]
pub(crate) struct Out<T> {
    ptr: *mut T,
    len: usize,
    name: &'static str,
}

impl<T: Copy> Out<T> {
    /// # Safety
    /// A non-NULL `ptr` is valid for writes of `len` values of `T` until
    /// the call returns.
    pub(crate) unsafe fn new(
        ptr: *mut T,
        len: usize,
        name: &'static str,
    ) -> Result<Self, FfiError> {
        check_ptr(ptr, len, name)?;
        Ok(Out { ptr, len, name })
    }

    /// A single value (an out-parameter).
    ///
    /// # Safety
    /// As [`Out::new`] with a length of 1.
    pub(crate) unsafe fn one(ptr: *mut T, name: &'static str) -> Result<Self, FfiError> {
        // SAFETY: forwarded contract.
        unsafe { Out::new(ptr, 1, name) }
    }

    pub(crate) fn span(&self) -> Span {
        span(self.name, self.ptr.cast_const(), self.len)
    }

    /// Fills the buffer with `values`: all of them or, when the counts
    /// differ, none (an error).
    pub(crate) fn write(self, values: impl ExactSizeIterator<Item = T>) -> Result<(), FfiError> {
        if values.len() != self.len {
            fail!(
                Length,
                "{} holds {} values but the result has {}",
                self.name,
                self.len,
                values.len()
            );
        }
        for (i, v) in values.enumerate() {
            // SAFETY: `i < len` and the buffer is valid for `len` writes (see `new`).
            unsafe { self.ptr.add(i).write(v) };
        }
        Ok(())
    }
}

/// `len == batch * dim`, else `DMAT_STATUS_LENGTH` in the form
/// "obs_len is 10 but batch 2 x obs_vic 12 = 24".
pub(crate) fn expect_len(
    len_name: &str,
    len: usize,
    batch: usize,
    dim_name: &str,
    dim: usize,
) -> Result<(), FfiError> {
    match batch.checked_mul(dim) {
        Some(want) if want == len => Ok(()),
        Some(want) => {
            fail!(
                Length,
                "{len_name} is {len} but batch {batch} x {dim_name} {dim} = {want}"
            )
        }
        None => fail!(Length, "batch {batch} x {dim_name} {dim} overflows size_t"),
    }
}

/// A batch of at least one row.
pub(crate) fn expect_batch(batch: usize) -> Result<(), FfiError> {
    if batch == 0 {
        fail!(InvalidArgument, "batch is 0; it must be at least 1");
    }
    Ok(())
}

/// Every value finite, else `DMAT_STATUS_NON_FINITE` naming the first bad
/// entry by flat index, row and column.
pub(crate) fn expect_finite(name: &str, values: &[f32], dim: usize) -> Result<(), FfiError> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let (row, col) = (i / dim.max(1), i % dim.max(1));
        fail!(
            NonFinite,
            "{name}[{i}] (row {row}, column {col}) is {}; nothing was computed",
            values[i]
        );
    }
    Ok(())
}

/// No output overlaps an input or another output.
pub(crate) fn expect_disjoint(outputs: &[Span], inputs: &[Span]) -> Result<(), FfiError> {
    let overlap = |a: &Span, b: &Span| {
        a.bytes > 0
            && b.bytes > 0
            && a.start < b.start.saturating_add(b.bytes)
            && b.start < a.start.saturating_add(a.bytes)
    };
    for (k, o) in outputs.iter().enumerate() {
        for other in inputs.iter().chain(&outputs[k + 1..]) {
            if overlap(o, other) {
                fail!(
                    InvalidArgument,
                    "{} overlaps {}; outputs must not alias any other argument",
                    o.name,
                    other.name
                );
            }
        }
    }
    Ok(())
}

/// A NUL-terminated UTF-8 string.
///
/// # Safety
/// A non-NULL `ptr` points to a NUL-terminated string that outlives `'a`.
pub(crate) unsafe fn c_str<'a>(ptr: *const c_char, name: &str) -> Result<&'a str, FfiError> {
    if ptr.is_null() {
        fail!(NullPointer, "{name} is NULL");
    }
    // SAFETY: non-NULL and NUL-terminated by the contract.
    let c = unsafe { CStr::from_ptr(ptr) };
    match c.to_str() {
        Ok(s) => Ok(s),
        Err(e) => fail!(
            Utf8,
            "{name} is not valid UTF-8 (byte {} of \"{}\")",
            e.valid_up_to(),
            c.to_string_lossy()
        ),
    }
}

/// A `bool` passed as `uint32_t`: 0 is false, 1 is true, anything else is refused.
pub(crate) fn flag(v: u32, name: &str) -> Result<bool, FfiError> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => fail!(InvalidArgument, "{name} is {v}; it must be 0 or 1"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ffi::error::DmatStatus;

    #[test]
    fn lengths_and_finiteness() {
        let e = expect_len("obs_len", 10, 2, "obs_vic", 12).unwrap_err();
        assert_eq!(e.status, DmatStatus::Length);
        assert_eq!(e.msg, "obs_len is 10 but batch 2 x obs_vic 12 = 24");
        expect_len("obs_len", 24, 2, "obs_vic", 12).unwrap();
        let e = expect_len("obs_len", 1, usize::MAX, "obs_vic", 2).unwrap_err();
        assert_eq!(e.status, DmatStatus::Length);
        let e = expect_finite("obs", &[0.0, 1.0, 2.0, f32::NAN], 3).unwrap_err();
        assert_eq!(e.status, DmatStatus::NonFinite);
        assert_eq!(
            e.msg,
            "obs[3] (row 1, column 0) is NaN; nothing was computed"
        );
        expect_finite("obs", &[0.0, -1.0], 2).unwrap();
        assert_eq!(
            expect_batch(0).unwrap_err().status,
            DmatStatus::InvalidArgument
        );
    }

    #[test]
    fn pointers_and_overlap() {
        let buf = [0f32; 8];
        let e = unsafe { input::<f32>(std::ptr::null(), 3, "obs") }.unwrap_err();
        assert_eq!(
            (e.status, e.msg.as_str()),
            (DmatStatus::NullPointer, "obs is NULL")
        );
        let misaligned = (buf.as_ptr() as usize + 1) as *const f32;
        let e = unsafe { input(misaligned, 1, "obs") }.unwrap_err();
        assert_eq!(e.status, DmatStatus::InvalidArgument);
        let e = unsafe { input(buf.as_ptr(), usize::MAX / 2, "obs") }.unwrap_err();
        assert_eq!(e.status, DmatStatus::Length);
        assert!(
            unsafe { optional_input::<f32>(std::ptr::null(), 0, "p", "p_len") }
                .unwrap()
                .is_none()
        );
        let e = unsafe { optional_input::<f32>(std::ptr::null(), 4, "p", "p_len") }.unwrap_err();
        assert_eq!(e.msg, "p is NULL but p_len is 4");

        let (_, a) = unsafe { input(buf.as_ptr(), 4, "a") }.unwrap();
        let (_, b) = unsafe { input(buf.as_ptr().wrapping_add(4), 4, "b") }.unwrap();
        let mut out = [0f32; 8];
        let o = unsafe { Out::new(out.as_mut_ptr(), 8, "out") }
            .unwrap()
            .span();
        expect_disjoint(&[o], &[a, b]).unwrap();
        let e =
            expect_disjoint(&[b], &[a, span("c", buf.as_ptr().wrapping_add(3), 2)]).unwrap_err();
        assert_eq!(e.status, DmatStatus::InvalidArgument);
        assert!(e.msg.starts_with("b overlaps c"), "{}", e.msg);
    }

    #[test]
    fn out_writes_all_or_nothing() {
        let mut buf = [7f32; 3];
        let out = unsafe { Out::new(buf.as_mut_ptr(), 3, "out") }.unwrap();
        let e = out.write([1.0, 2.0, 3.0, 4.0].into_iter()).unwrap_err();
        assert_eq!(e.status, DmatStatus::Length);
        assert_eq!(buf, [7.0; 3]);
        let out = unsafe { Out::new(buf.as_mut_ptr(), 3, "out") }.unwrap();
        assert!(out.write([1.0, 2.0].into_iter()).is_err());
        assert_eq!(buf, [7.0; 3]);
        let out = unsafe { Out::new(buf.as_mut_ptr(), 3, "out") }.unwrap();
        out.write([1.0, 2.0, 3.0].into_iter()).unwrap();
        assert_eq!(buf, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn strings_and_flags() {
        assert_eq!(
            unsafe { c_str(c"dir".as_ptr(), "bundle_dir") }.unwrap(),
            "dir"
        );
        let bad = [0xffu8 as c_char, 0];
        let e = unsafe { c_str(bad.as_ptr(), "bundle_dir") }.unwrap_err();
        assert_eq!(e.status, DmatStatus::Utf8);
        let e = unsafe { c_str(std::ptr::null(), "bundle_dir") }.unwrap_err();
        assert_eq!(e.status, DmatStatus::NullPointer);
        assert!(flag(1, "f").unwrap());
        assert_eq!(
            flag(2, "opts->filter").unwrap_err().msg,
            "opts->filter is 2; it must be 0 or 1"
        );
    }
}
