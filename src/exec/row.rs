//! The one-row product `c[n] = a[k] · b[k, n]`: a control loop's batch of one.
//!
//! The `gemm` crate streams such a product as `c += a_q · b[q, :]`, loading
//! and storing `c` at every `q`; here 32 columns of `c` at a time stay in
//! vector registers across all of `q`, which measured 1.5–3× faster for the
//! networks' shapes (64×64 to 256×256) at batch 1 (README, "Benchmarks").
//! Each output element is the same fused multiply-add chain over `q`, in
//! order, from zero, as the crate's own kernels compute, so a row gives the
//! same bits here as in a batch the crate multiplies (checked in
//! `kernels`' tests). Vectors come from `pulp`, which picks the widest
//! instruction set the CPU has at run time.

use pulp::{Simd, WithSimd};

/// Columns below which the crate's path is as fast (and, for one column,
/// sums in another order, so it must keep it).
pub(crate) const MIN_COLUMNS: usize = 8;

pub(crate) struct Row<'a> {
    /// `[k]`.
    pub a: &'a [f32],
    /// `[k, n]`, row-major, dense.
    pub b: &'a [f32],
    /// `[n]`.
    pub c: &'a mut [f32],
}

impl WithSimd for Row<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Row { a, b, c } = self;
        let (k, n) = (a.len(), c.len());
        debug_assert_eq!(b.len(), k * n);
        let lanes = S::F32_LANES;
        let zero = simd.splat_f32s(0.0);
        let mut j = 0;
        while j + 4 * lanes <= n {
            let mut acc = [zero; 4];
            for (q, &x) in a.iter().enumerate() {
                let x = simd.splat_f32s(x);
                let (bv, _) = S::as_simd_f32s(&b[q * n + j..q * n + j + 4 * lanes]);
                for (s, &bb) in acc.iter_mut().zip(bv) {
                    *s = simd.mul_add_f32s(x, bb, *s);
                }
            }
            let (cv, _) = S::as_mut_simd_f32s(&mut c[j..j + 4 * lanes]);
            cv.copy_from_slice(&acc);
            j += 4 * lanes;
        }
        while j + lanes <= n {
            let mut acc = zero;
            for (q, &x) in a.iter().enumerate() {
                let (bv, _) = S::as_simd_f32s(&b[q * n + j..q * n + j + lanes]);
                acc = simd.mul_add_f32s(simd.splat_f32s(x), bv[0], acc);
            }
            let (cv, _) = S::as_mut_simd_f32s(&mut c[j..j + lanes]);
            cv[0] = acc;
            j += lanes;
        }
        for (col, out) in c.iter_mut().enumerate().skip(j) {
            let mut s = 0.0f32;
            for (q, &x) in a.iter().enumerate() {
                s = x.mul_add(b[q * n + col], s);
            }
            *out = s;
        }
    }
}
