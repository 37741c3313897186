//! The arithmetic of the native executor: element maps, broadcasting index
//! maps, and matrix products through the `gemm` crate.
//!
//! Every kernel computes each output element from its own inputs in an order
//! fixed at plan time, never from how many rows the batch has, so a row gives
//! the same bits alone, in a batch of 256, or on another thread.

use super::row;

/// Which input element feeds output element `i`: the shapes of a broadcast
/// or a data movement, resolved once at plan time.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Idx {
    /// Same shape: element `i`.
    Full,
    /// The input repeats along the leading axes: element `i % len`.
    Mod(usize),
    /// The input is constant along the trailing axes: element `i / inner`.
    Div(usize),
    /// Anything else (transposes, slices, gathers, mixed broadcasts).
    Table(Vec<u32>),
}

impl Idx {
    #[inline(always)]
    pub(crate) fn at(&self, i: usize) -> usize {
        match self {
            Idx::Full => i,
            Idx::Mod(m) => i % m,
            Idx::Div(d) => i / d,
            Idx::Table(t) => t[i] as usize,
        }
    }
}

/// Row-major strides of `shape`.
pub(crate) fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

/// For every element of `out` (row-major), the element of the input given by
/// `src(multi_index)`.
pub(crate) fn table(out: &[usize], mut src: impl FnMut(&[usize]) -> usize) -> Vec<u32> {
    let n: usize = out.iter().product();
    let mut t = Vec::with_capacity(n);
    let mut idx = vec![0usize; out.len()];
    for _ in 0..n {
        t.push(src(&idx) as u32);
        for a in (0..out.len()).rev() {
            idx[a] += 1;
            if idx[a] < out[a] {
                break;
            }
            idx[a] = 0;
        }
    }
    t
}

/// The index map of a numpy-style broadcast of `inp` to `out`.
pub(crate) fn broadcast_idx(out: &[usize], inp: &[usize]) -> Idx {
    let r = out.len();
    let mut padded = vec![1usize; r - inp.len().min(r)];
    padded.extend_from_slice(inp);
    let n_in: usize = padded.iter().product();
    let n_out: usize = out.iter().product();
    if padded == out {
        return Idx::Full;
    }
    if n_in == 1 {
        return Idx::Mod(1);
    }
    // Leading ones, then the output's own trailing dims.
    if let Some(p) = padded.iter().position(|&d| d != 1)
        && padded[p..] == out[p..]
    {
        return Idx::Mod(n_in);
    }
    // The output's own leading dims, then ones.
    if let Some(p) = padded.iter().rposition(|&d| d != 1)
        && padded[..=p] == out[..=p]
    {
        return Idx::Div(n_out / n_in);
    }
    let st = strides(&padded);
    Idx::Table(table(out, |ix| {
        ix.iter()
            .zip(&padded)
            .zip(&st)
            .map(|((&i, &d), &s)| if d == 1 { 0 } else { i * s })
            .sum()
    }))
}

/// Element maps of one input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Unary {
    Neg,
    Tanh,
    Relu,
    LeakyRelu(f32),
    Sigmoid,
    Elu(f32),
    Exp,
    Log,
    Softplus,
    Sign,
    Clip(f32, f32),
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `e^x` for `x ≤ 0` down to where it underflows, branch-free so a loop of
/// it vectorises: `x = n ln 2 + r`, `|r| ≤ ln 2 / 2`, `e^r` by its Taylor
/// series to `r^7` (truncation below 6e-9 relative), `2^n` written into the
/// exponent bits. Used by `tanh`, whose libm form is a function call per
/// element and was most of a batch-256 policy's time.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n · LN2_HI is exact for the n that occur here.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding 1.5 · 2^23 rounds to the nearest integer in f32 arithmetic.
    const ROUND: f32 = 12_582_912.0;
    let x = if x < -87.0 { -87.0 } else { x };
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    let r = (-n).mul_add(LN2_LO, (-n).mul_add(LN2_HI, x));
    // Horner steps as fused multiply-adds: one instruction each where the
    // CPU has FMA (the element loops are compiled for it), the same bits
    // everywhere else (`mul_add` is always fused).
    let mut p: f32 = 1.0 / 5040.0;
    p = p.mul_add(r, 1.0 / 720.0);
    p = p.mul_add(r, 1.0 / 120.0);
    p = p.mul_add(r, 1.0 / 24.0);
    p = p.mul_add(r, 1.0 / 6.0);
    p = p.mul_add(r, 0.5);
    p = p.mul_add(r, 1.0);
    p = p.mul_add(r, 1.0);
    let ni = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let scale = f32::from_bits(((ni + 127) << 23) as u32);
    p * scale
}

/// `tanh`, vectorisable: near 0 its odd Taylor series to `x^13` (below 0.4
/// the remainder is under 1e-8 relative), elsewhere
/// `1 − 2 / (e^{2|x|} + 1)` written with `e^{−2|x|}`, which cannot overflow.
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    let a = x.abs();
    let x2 = x * x;
    let mut p: f32 = (21_844.0f32 / 6_081_075.0).mul_add(x2, -1382.0 / 155_925.0);
    p = p.mul_add(x2, 62.0 / 2835.0);
    p = p.mul_add(x2, -17.0 / 315.0);
    p = p.mul_add(x2, 2.0 / 15.0);
    p = p.mul_add(x2, -1.0 / 3.0);
    let small = x * x2.mul_add(p, 1.0);
    let e = exp_nonpositive(-2.0 * a);
    let large = ((1.0 - e) / (1.0 + e)).copysign(x);
    if a < 0.4 { small } else { large }
}

impl Unary {
    #[inline(always)]
    pub(crate) fn f(self, x: f32) -> f32 {
        match self {
            Unary::Neg => -x,
            Unary::Tanh => tanh(x),
            Unary::Relu => {
                if x > 0.0 {
                    x
                } else {
                    0.0
                }
            }
            Unary::LeakyRelu(a) => {
                if x > 0.0 {
                    x
                } else {
                    a * x
                }
            }
            Unary::Sigmoid => sigmoid(x),
            Unary::Elu(a) => {
                if x > 0.0 {
                    x
                } else {
                    a * (x.exp() - 1.0)
                }
            }
            Unary::Exp => x.exp(),
            Unary::Log => x.ln(),
            // ln(1 + e^x) without overflow for large x.
            Unary::Softplus => {
                if x > 0.0 {
                    x + (-x).exp().ln_1p()
                } else {
                    x.exp().ln_1p()
                }
            }
            Unary::Sign => {
                if x > 0.0 {
                    1.0
                } else if x < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            Unary::Clip(lo, hi) => x.max(lo).min(hi),
        }
    }

    /// `dst[i] = f(src[i])`, one loop per map so each one is a tight loop.
    #[inline(always)]
    pub(crate) fn map(self, src: &[f32], dst: &mut [f32]) {
        macro_rules! each {
            ($op:expr) => {
                for (d, &x) in dst.iter_mut().zip(src) {
                    *d = $op(x);
                }
            };
        }
        match self {
            Unary::Neg => each!(|x: f32| -x),
            Unary::Relu => each!(|x: f32| if x > 0.0 { x } else { 0.0 }),
            Unary::Clip(lo, hi) => each!(|x: f32| x.max(lo).min(hi)),
            Unary::Tanh => each!(tanh),
            other => each!(|x: f32| other.f(x)),
        }
    }

    /// In place.
    #[inline(always)]
    pub(crate) fn map_inplace(self, buf: &mut [f32]) {
        macro_rules! each {
            ($op:expr) => {
                for v in buf.iter_mut() {
                    *v = $op(*v);
                }
            };
        }
        match self {
            Unary::Relu => each!(|x: f32| if x > 0.0 { x } else { 0.0 }),
            Unary::Tanh => each!(tanh),
            other => each!(|x: f32| other.f(x)),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Binary {
    Add,
    Sub,
    Mul,
    Div,
}

/// `out[i] = a[ia(i)] ∘ b[ib(i)]`, with tight loops for the common shapes.
#[inline(always)]
pub(crate) fn binary(op: Binary, a: &[f32], ia: &Idx, b: &[f32], ib: &Idx, out: &mut [f32]) {
    macro_rules! with_op {
        ($f:expr) => {{
            let f = $f;
            match (ia, ib) {
                (Idx::Full, Idx::Full) => {
                    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
                        *o = f(x, y);
                    }
                }
                (Idx::Full, Idx::Mod(m)) => {
                    for (oc, ac) in out.chunks_mut(*m).zip(a.chunks(*m)) {
                        for ((o, &x), &y) in oc.iter_mut().zip(ac).zip(b) {
                            *o = f(x, y);
                        }
                    }
                }
                (Idx::Mod(m), Idx::Full) => {
                    for (oc, bc) in out.chunks_mut(*m).zip(b.chunks(*m)) {
                        for ((o, &x), &y) in oc.iter_mut().zip(a).zip(bc) {
                            *o = f(x, y);
                        }
                    }
                }
                (Idx::Full, Idx::Div(d)) => {
                    for ((oc, ac), &y) in out.chunks_mut(*d).zip(a.chunks(*d)).zip(b) {
                        for (o, &x) in oc.iter_mut().zip(ac) {
                            *o = f(x, y);
                        }
                    }
                }
                _ => {
                    for (i, o) in out.iter_mut().enumerate() {
                        *o = f(a[ia.at(i)], b[ib.at(i)]);
                    }
                }
            }
        }};
    }
    match op {
        Binary::Add => with_op!(|x: f32, y: f32| x + y),
        Binary::Sub => with_op!(|x: f32, y: f32| x - y),
        Binary::Mul => with_op!(|x: f32, y: f32| x * y),
        Binary::Div => with_op!(|x: f32, y: f32| x / y),
    }
}

/// `out[i] = src[idx(i)]`.
#[inline(always)]
pub(crate) fn gather(src: &[f32], idx: &Idx, out: &mut [f32]) {
    match idx {
        Idx::Full => out.copy_from_slice(&src[..out.len()]),
        Idx::Mod(m) => {
            for oc in out.chunks_mut(*m) {
                oc.copy_from_slice(&src[..oc.len()]);
            }
        }
        Idx::Div(d) => {
            for (oc, &v) in out.chunks_mut(*d).zip(src) {
                oc.fill(v);
            }
        }
        Idx::Table(t) => {
            for (o, &j) in out.iter_mut().zip(t) {
                *o = src[j as usize];
            }
        }
    }
}

/// `out = 0; out[dst(i)] += src[i]` in the order of `i`.
#[inline(always)]
pub(crate) fn scatter_add(src: &[f32], dst: &[u32], out: &mut [f32]) {
    out.fill(0.0);
    for (&v, &j) in src.iter().zip(dst) {
        out[j as usize] += v;
    }
}

/// The instruction set, detected once per process.
fn arch() -> pulp::Arch {
    static ARCH: std::sync::OnceLock<pulp::Arch> = std::sync::OnceLock::new();
    *ARCH.get_or_init(pulp::Arch::new)
}

/// `dst = alpha · a[:, k0..k0+kc] · b[k0..k0+kc, :]` through the `gemm` crate.
///
/// # Safety
/// As [`matmul`].
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_call(
    m: usize,
    n: usize,
    kc: usize,
    dst: &mut [f32],
    a: MatRef,
    b: MatRef,
    k0: usize,
    alpha: f32,
) {
    // SAFETY: the caller's shapes; the offsets stay inside a and b.
    unsafe {
        gemm::gemm(
            m,
            n,
            kc,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.ptr.offset(k0 as isize * a.cs),
            a.cs,
            a.rs,
            b.ptr.offset(k0 as isize * b.rs),
            b.cs,
            b.rs,
            0.0,
            alpha,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// A matrix operand of a product as the `gemm` crate reads it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatRef {
    pub ptr: *const f32,
    pub rs: isize,
    pub cs: isize,
}

/// Largest inner size given to one `gemm` call. Up to 512 the crate's result
/// for a row does not depend on how many rows the call has (checked in the
/// tests); longer inner products are summed chunk by chunk, in order.
pub(crate) const K_CHUNK: usize = 384;

/// The inner sum of a product in chunks of at most [`K_CHUNK`]: `product(k0,
/// kc, dst)` writes the plain product of one chunk into `dst` (`len`
/// elements); the first goes straight into `c` unless accumulating, the
/// others through `scratch`, added after, in order. Every product path
/// shares this, so a row's sum has the same order on each.
fn in_chunks(
    k: usize,
    len: usize,
    c: &mut [f32],
    accumulate: bool,
    scratch: &mut [f32],
    mut product: impl FnMut(usize, usize, &mut [f32]),
) {
    if len == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..len].fill(0.0);
        }
        return;
    }
    let mut k0 = 0;
    let mut first = !accumulate;
    while k0 < k {
        let kc = K_CHUNK.min(k - k0);
        let dst: &mut [f32] = if first {
            &mut c[..len]
        } else {
            &mut scratch[..len]
        };
        product(k0, kc, dst);
        if !first {
            for (o, &v) in c[..len].iter_mut().zip(&scratch[..len]) {
                *o += v;
            }
        }
        first = false;
        k0 += kc;
    }
}

/// `c[m, n] (row-major) = (accumulate ? c : 0) + alpha · a[m, k] · b[k, n]`.
///
/// The crate is only ever asked for a plain product (`read_dst` off): its
/// single-row path adds into the destination in another order than its
/// tiled one, so sums onto `c` are done here, after the product, in
/// `scratch` (`m · n` elements; unused when `k ≤ K_CHUNK` and not accumulating).
///
/// # Safety
/// `a` and `b` must describe `m × k` and `k × n` matrices inside live
/// buffers, `c` must hold `m · n` elements and not overlap them.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn matmul(
    m: usize,
    k: usize,
    n: usize,
    a: MatRef,
    b: MatRef,
    c: &mut [f32],
    alpha: f32,
    accumulate: bool,
    scratch: &mut [f32],
) {
    let len = m * n;
    debug_assert!(c.len() >= len);
    in_chunks(k, len, c, accumulate, scratch, |k0, kc, dst| {
        if m == 1
            && n >= row::MIN_COLUMNS
            && alpha == 1.0
            && a.cs == 1
            && b.cs == 1
            && b.rs == n as isize
        {
            // SAFETY: the caller's shapes: `kc` entries of `a`, `kc` dense rows of `b`.
            let (av, bv) = unsafe {
                (
                    std::slice::from_raw_parts(a.ptr.add(k0), kc),
                    std::slice::from_raw_parts(b.ptr.offset(k0 as isize * b.rs), kc * n),
                )
            };
            arch().dispatch(row::Row {
                a: av,
                b: bv,
                c: &mut dst[..n],
            });
        } else {
            // SAFETY: the caller's shapes; the offsets stay inside a and b.
            unsafe { gemm_call(m, n, kc, dst, a, b, k0, alpha) };
        }
    });
}

/// [`matmul`] for a few rows (`m ≤ row::STRIP_MAX_ROWS`) against an
/// operand in [`row::pack_strips`] layout (`b` is `[k, n]`, `alpha` 1): the
/// same chunks, the same sums after the product, so the same bits as
/// `matmul` on the row-major operand. Row `r` of `a` is `a[r * a_rs..][..k]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_strips(
    m: usize,
    k: usize,
    a: &[f32],
    a_rs: usize,
    strips: &[f32],
    n: usize,
    c: &mut [f32],
    accumulate: bool,
    scratch: &mut [f32],
) {
    in_chunks(k, m * n, c, accumulate, scratch, |k0, kc, dst| {
        if m == 1 {
            arch().dispatch(row::StripRow {
                a: &a[k0..k0 + kc],
                strips,
                k,
                k0,
                c: dst,
            });
        } else {
            arch().dispatch(row::StripRows {
                a,
                a_rs,
                rows: m,
                kc,
                strips,
                k,
                k0,
                c: dst,
                n,
            });
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize, seed: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7919 + seed * 104_729) % 1013) as f32) / 1013.0 - 0.5)
            .collect()
    }

    /// `matmul` of dense row-major `a` (`m × k`) and `b` (`k × n`) into `c`.
    fn matmul_dense(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32], acc: bool) {
        assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
        let mut scratch = vec![0.0; m * n];
        let ar = MatRef {
            ptr: a.as_ptr(),
            rs: k as isize,
            cs: 1,
        };
        let br = MatRef {
            ptr: b.as_ptr(),
            rs: n as isize,
            cs: 1,
        };
        // SAFETY: shapes checked above.
        unsafe { matmul(m, k, n, ar, br, c, 1.0, acc, &mut scratch) };
    }

    fn product(m: usize, k: usize, n: usize, a: &[f32], b: &[f32]) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        matmul_dense(m, k, n, a, b, &mut c, false);
        // Accumulating onto a start value: the same bits as adding after.
        let start: Vec<f32> = (0..m * n).map(|i| (i % 7) as f32 * 0.1).collect();
        let mut acc = start.clone();
        matmul_dense(m, k, n, a, b, &mut acc, true);
        if k <= K_CHUNK {
            for i in 0..m * n {
                assert_eq!(acc[i], start[i] + c[i]);
            }
        }
        let _ = acc;
        c
    }

    /// The f64 oracle and the row-independence the executor's bit-identity
    /// across batch splits rests on, including inner sizes past one chunk.
    #[test]
    fn matmul_matches_f64_and_rows_do_not_depend_on_the_batch() {
        for &(k, n) in &[
            (137, 64),
            (290, 256),
            (15, 8),
            (700, 33),
            (1, 5),
            (64, 15),
            (64, 1),
            (8, 64),
        ] {
            let big = 40;
            let a = data(big * k, 1);
            let b = data(k * n, 2);
            let full = product(big, k, n, &a, &b);
            for i in 0..big {
                for j in 0..n {
                    let want: f64 = (0..k)
                        .map(|q| a[i * k + q] as f64 * b[q * n + j] as f64)
                        .sum();
                    let got = full[i * n + j] as f64;
                    assert!(
                        (got - want).abs() <= 1e-5 * want.abs().max(1.0),
                        "{got} {want}"
                    );
                }
            }
            for &(m, start) in &[(1, 0), (1, 7), (2, 3), (5, 11), (17, 20), (33, 1)] {
                let part = product(m, k, n, &a[start * k..(start + m) * k], &b);
                assert_eq!(
                    part[..],
                    full[start * n..(start + m) * n],
                    "k {k} n {n}: rows {start}..{} differ from the same rows in a batch of {big}",
                    start + m
                );
            }
        }
    }

    /// The strip layout gives each row the bits `matmul` gives it in a
    /// batch, for one row and for every row count up to the strips' limit,
    /// onto zero and accumulating, including a last strip padded with zeros
    /// and inner sizes past one chunk.
    #[test]
    fn strip_products_equal_batched_rows() {
        for &(k, n) in &[
            (137, 64),
            (290, 256),
            (256, 274),
            (15, 8),
            (700, 33),
            (64, 8),
            (46, 137),
        ] {
            let big = row::STRIP_MAX_ROWS + 3;
            let a = data(big * k, 3);
            let b = data(k * n, 4);
            let full = product(big, k, n, &a, &b);
            let strips = row::pack_strips(&b, k, n);
            for m in 1..=row::STRIP_MAX_ROWS {
                let start = (m * 7) % (big - m + 1);
                let rows = &a[start * k..(start + m) * k];
                let mut scratch = vec![0.0; m * n];
                let mut c = vec![f32::NAN; m * n];
                matmul_strips(m, k, rows, k, &strips, n, &mut c, false, &mut scratch);
                assert_eq!(
                    c[..],
                    full[start * n..(start + m) * n],
                    "k {k} n {n}: {m} rows from {start}"
                );
                let begin: Vec<f32> = (0..m * n).map(|j| (j % 5) as f32 * 0.3).collect();
                let mut acc = begin.clone();
                matmul_strips(m, k, rows, k, &strips, n, &mut acc, true, &mut scratch);
                let mut want = begin.clone();
                matmul_dense(m, k, n, rows, &b, &mut want, true);
                assert_eq!(acc, want, "accumulating, k {k} n {n}, {m} rows");
            }
        }
    }

    #[test]
    fn broadcast_maps() {
        assert_eq!(broadcast_idx(&[4, 3], &[4, 3]), Idx::Full);
        assert_eq!(broadcast_idx(&[4, 3], &[3]), Idx::Mod(3));
        assert_eq!(broadcast_idx(&[4, 3], &[1, 3]), Idx::Mod(3));
        assert_eq!(broadcast_idx(&[4, 3], &[]), Idx::Mod(1));
        assert_eq!(broadcast_idx(&[4, 3], &[4, 1]), Idx::Div(3));
        // [2, 1, 3] → [2, 4, 3]: a table.
        let Idx::Table(t) = broadcast_idx(&[2, 4, 3], &[2, 1, 3]) else {
            panic!("expected a table");
        };
        assert_eq!(&t[..6], &[0, 1, 2, 0, 1, 2]);
        assert_eq!(&t[12..15], &[3, 4, 5]);
    }

    /// The hand-written tanh against f64's on a dense grid and at the
    /// edges (tiny, huge, signed zero, infinities, NaN).
    #[test]
    fn fast_tanh_is_within_two_ulp_scale_of_f64() {
        let mut worst = 0.0f64;
        let mut x = -20.0f32;
        while x <= 20.0 {
            let want = (x as f64).tanh();
            let got = tanh(x) as f64;
            let err = (got - want).abs() / want.abs().max(1e-30);
            worst = worst.max(if want == 0.0 { got.abs() } else { err });
            x += 1.0 / 4096.0;
        }
        assert!(worst <= 5e-7, "worst relative error {worst}");
        for &x in &[
            1e-30f32,
            -1e-20,
            1e-5,
            0.399_999_98,
            0.4,
            88.0,
            -100.0,
            1e30,
        ] {
            let want = (x as f64).tanh();
            let got = tanh(x) as f64;
            assert!(
                (got - want).abs() <= 5e-7 * want.abs(),
                "tanh({x}) = {got}, want {want}"
            );
        }
        assert_eq!(tanh(0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0.0f32).to_bits());
        assert_eq!(tanh(f32::INFINITY), 1.0);
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert!(tanh(f32::NAN).is_nan());
    }

    #[test]
    fn unary_maps_match_their_definitions() {
        for &x in &[-3.0f32, -0.5, 0.0, 0.25, 4.0, 30.0, -30.0] {
            let xd = x as f64;
            let sp = (1.0 + xd.exp()).ln();
            assert!((Unary::Softplus.f(x) as f64 - sp).abs() <= 1e-6 * sp.max(1.0));
            let s = 1.0 / (1.0 + (-xd).exp());
            assert!((Unary::Sigmoid.f(x) as f64 - s).abs() <= 1e-7);
            assert_eq!(Unary::Sign.f(x), x.signum() * (x != 0.0) as u8 as f32);
            assert_eq!(Unary::Relu.f(x), x.max(0.0));
        }
    }
}
