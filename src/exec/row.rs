//! Products of a few rows (a control loop's batch of one, `dmat-run`'s 8)
//! by a constant operand, `c[m, n] = a[m, k] · b[k, n]`.
//!
//! Plans of up to [`STRIP_MAX_ROWS`] rows store each constant operand in
//! strips of 32 columns ([`pack_strips`]) and multiply with [`StripRow`]
//! (one row) or [`StripRows`]; a one-row product by a run-time operand reads
//! it row-major ([`Row`]). The `gemm` crate streams a one-row product as
//! `c += a_q · b[q, :]`, loading and storing `c` at every `q`, and pads a
//! few rows to its 16 × 6 kernels; here the outputs stay in vector
//! registers across all of `q` (timings in `docs/performance.md`).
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

/// Columns of one strip of a [`pack_strips`] operand: four AVX2 vectors.
pub(crate) const STRIP: usize = 32;

/// Width of the last strip when `n` is not a multiple of [`STRIP`]: the
/// remainder rounded up to 8 (a multiple of every lane count `pulp` picks).
fn last_width(n: usize) -> usize {
    (n % STRIP).next_multiple_of(8)
}

/// Offset and width of each strip of an operand of `k` rows, `n` columns.
fn strip_spans(k: usize, n: usize) -> impl Iterator<Item = (usize, usize)> {
    let full = n / STRIP;
    let last = (!n.is_multiple_of(STRIP)).then(|| (full * k * STRIP, last_width(n)));
    (0..full).map(move |s| (s * k * STRIP, STRIP)).chain(last)
}

/// `b` (`[k, n]`, row-major) as strips of [`STRIP`] columns, each strip
/// `[k, width]` contiguous; the last one, narrower, padded with zeros.
///
/// Row-major rows of 256 to 290 columns put four rows on a 4 KiB page, so a
/// one-row product that walks 32 columns down all `k` rows leaves the
/// hardware prefetcher a new page every fourth step; in strips each product
/// is a few sequential reads (measured: batch-1 fla 266 → 210 µs).
pub(crate) fn pack_strips(b: &[f32], k: usize, n: usize) -> Vec<f32> {
    debug_assert_eq!(b.len(), k * n);
    let len = (n / STRIP) * k * STRIP
        + if !n.is_multiple_of(STRIP) {
            k * last_width(n)
        } else {
            0
        };
    let mut out = vec![0.0; len];
    for (s, (at, w)) in strip_spans(k, n).enumerate() {
        let (j0, j1) = (s * STRIP, (s * STRIP + STRIP).min(n));
        for q in 0..k {
            out[at + q * w..at + q * w + (j1 - j0)].copy_from_slice(&b[q * n + j0..q * n + j1]);
        }
    }
    out
}

/// `c[j] = Σ_{q < a.len()} a[q] · b[k0 + q, j]` with `b` in strips of `k`
/// rows: the same fused multiply-add chain per element as [`Row`].
///
/// Two strips go at once: eight independent chains keep both FMA units of
/// a core busy where four would wait on the FMA latency (one strip alone
/// measured 24 multiply-adds per ns from L1, half the peak).
pub(crate) struct StripRow<'a> {
    pub a: &'a [f32],
    pub strips: &'a [f32],
    /// Rows of the whole operand.
    pub k: usize,
    /// First row of `b` that `a[0]` multiplies.
    pub k0: usize,
    pub c: &'a mut [f32],
}

impl WithSimd for StripRow<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let StripRow {
            a,
            strips,
            k,
            k0,
            c,
        } = self;
        let n = c.len();
        let kc = a.len();
        let lanes = S::F32_LANES;
        debug_assert!(k0 + kc <= k);
        let zero = simd.splat_f32s(0.0);
        let full = n / STRIP;
        let vectors = STRIP / lanes;
        let mut s = 0;
        if 8 % lanes == 0 && vectors == 4 {
            while s + 2 <= full {
                let (p0, p1) = (
                    &strips[(s * k + k0) * STRIP..(s * k + k0 + kc) * STRIP],
                    &strips[((s + 1) * k + k0) * STRIP..((s + 1) * k + k0 + kc) * STRIP],
                );
                let mut acc = [zero; 8];
                for ((r0, r1), &x) in p0.chunks_exact(STRIP).zip(p1.chunks_exact(STRIP)).zip(a) {
                    let x = simd.splat_f32s(x);
                    let (b0, _) = S::as_simd_f32s(r0);
                    let (b1, _) = S::as_simd_f32s(r1);
                    for v in 0..4 {
                        acc[v] = simd.mul_add_f32s(x, b0[v], acc[v]);
                        acc[4 + v] = simd.mul_add_f32s(x, b1[v], acc[4 + v]);
                    }
                }
                let (cv, _) = S::as_mut_simd_f32s(&mut c[s * STRIP..(s + 2) * STRIP]);
                cv.copy_from_slice(&acc);
                s += 2;
            }
        }
        // What is left: one full strip, a narrow last one, or any strip when
        // the lanes do not divide a strip into four vectors.
        for (idx, (at, w)) in strip_spans(k, n).enumerate().skip(s) {
            let base = at + k0 * w;
            let part = &strips[base..base + kc * w];
            let j0 = idx * STRIP;
            let j1 = (j0 + STRIP).min(n);
            let mut out = [0.0f32; STRIP];
            if w % lanes == 0 && w / lanes <= 4 {
                let mut acc = [zero; 4];
                let nv = w / lanes;
                for (r, &x) in part.chunks_exact(w).zip(a) {
                    let x = simd.splat_f32s(x);
                    let (bv, _) = S::as_simd_f32s(r);
                    for (acc, &bb) in acc[..nv].iter_mut().zip(bv) {
                        *acc = simd.mul_add_f32s(x, bb, *acc);
                    }
                }
                let (ov, _) = S::as_mut_simd_f32s(&mut out[..w]);
                ov.copy_from_slice(&acc[..nv]);
            } else {
                for (j, o) in out[..w].iter_mut().enumerate() {
                    let mut acc = 0.0f32;
                    for (r, &x) in part.chunks_exact(w).zip(a) {
                        acc = x.mul_add(r[j], acc);
                    }
                    *o = acc;
                }
            }
            c[j0..j1].copy_from_slice(&out[..j1 - j0]);
        }
    }
}

/// Most rows a plan multiplies by an operand in strips ([`StripRows`]).
/// Measured with `examples/profile_perturb` (fla h 1 K 5, realistic
/// bundle): strips 20 % faster than `gemm` at 4 rows and 15 % at 8, equal
/// at 12, slower at 16, where `gemm`'s 16-row kernels waste nothing.
pub(crate) const STRIP_MAX_ROWS: usize = 8;

/// `c[r, j] = Σ_{q < kc} a[r, k0 + q] · b[k0 + q, j]` for a few rows, `b` in
/// strips of `k` rows: the same fused multiply-add chain per element as
/// [`Row`] and the `gemm` crate compute, so a row gives the same bits in
/// any batch.
///
/// Four rows and 16 columns at a time: eight independent chains keep both
/// FMA units busy, and each weight loaded serves four rows (the `gemm`
/// crate's 16 × 6 kernels spend a third of their work on padding at 8
/// rows). A half strip (16 KiB at 256 rows) stays in L1 while the next
/// group of rows reads it.
pub(crate) struct StripRows<'a> {
    /// Row `r` of `a` starts at `a[r * a_rs]`; its `kc` entries from `k0`.
    pub a: &'a [f32],
    pub a_rs: usize,
    pub rows: usize,
    pub kc: usize,
    pub strips: &'a [f32],
    /// Rows of the whole operand.
    pub k: usize,
    /// First row of `b` (and column of `a`) of this product.
    pub k0: usize,
    /// `[rows, n]`, row-major.
    pub c: &'a mut [f32],
    pub n: usize,
}

/// One block: `R` rows, `V` vectors of columns starting at column `v0` of a
/// strip part of width `w`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn block<S: Simd, const R: usize, const V: usize>(
    simd: S,
    a: &[f32],
    a_rs: usize,
    r0: usize,
    k0: usize,
    part: &[f32],
    w: usize,
    v0: usize,
    out: &mut [[S::f32s; V]; R],
) {
    let lanes = S::F32_LANES;
    let zero = simd.splat_f32s(0.0);
    let mut acc = [[zero; V]; R];
    let rows: [&[f32]; R] = std::array::from_fn(|r| &a[(r0 + r) * a_rs + k0..]);
    for (q, line) in part.chunks_exact(w).enumerate() {
        let (bv, _) = S::as_simd_f32s(&line[v0..v0 + V * lanes]);
        for r in 0..R {
            let x = simd.splat_f32s(rows[r][q]);
            for v in 0..V {
                acc[r][v] = simd.mul_add_f32s(x, bv[v], acc[r][v]);
            }
        }
    }
    *out = acc;
}

impl WithSimd for StripRows<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let StripRows {
            a,
            a_rs,
            rows,
            kc,
            strips,
            k,
            k0,
            c,
            n,
        } = self;
        let lanes = S::F32_LANES;
        debug_assert!(k0 + kc <= k && c.len() >= rows * n);
        if lanes != 8 {
            // Other vector widths: one row at a time, the same chains.
            for r in 0..rows {
                let row = &a[r * a_rs + k0..r * a_rs + k0 + kc];
                StripRow {
                    a: row,
                    strips,
                    k,
                    k0,
                    c: &mut c[r * n..(r + 1) * n],
                }
                .with_simd(simd);
            }
            return;
        }
        let zero = simd.splat_f32s(0.0);
        for (idx, (at, w)) in strip_spans(k, n).enumerate() {
            let base = at + k0 * w;
            let part = &strips[base..base + kc * w];
            let j0 = idx * STRIP;
            let mut v0 = 0;
            while v0 < w {
                let two = w - v0 >= 2 * lanes;
                let width = if two { 2 * lanes } else { lanes };
                let cols = width.min(n - (j0 + v0));
                let mut r0 = 0;
                while r0 < rows {
                    let nr = (rows - r0).min(4);
                    let mut tmp = [[0.0f32; 16]; 4];
                    macro_rules! go {
                        ($r:literal, $v:literal) => {{
                            let mut out = [[zero; $v]; $r];
                            block::<S, $r, $v>(simd, a, a_rs, r0, k0, part, w, v0, &mut out);
                            for r in 0..$r {
                                for v in 0..$v {
                                    let (t, _) = S::as_mut_simd_f32s(
                                        &mut tmp[r][v * lanes..(v + 1) * lanes],
                                    );
                                    t[0] = out[r][v];
                                }
                            }
                        }};
                    }
                    match (nr, two) {
                        (4, true) => go!(4, 2),
                        (3, true) => go!(3, 2),
                        (2, true) => go!(2, 2),
                        (1, true) => go!(1, 2),
                        (4, false) => go!(4, 1),
                        (3, false) => go!(3, 1),
                        (2, false) => go!(2, 1),
                        _ => go!(1, 1),
                    }
                    for (r, t) in tmp.iter().enumerate().take(nr) {
                        let at = (r0 + r) * n + j0 + v0;
                        c[at..at + cols].copy_from_slice(&t[..cols]);
                    }
                    r0 += nr;
                }
                v0 += width;
            }
        }
    }
}
