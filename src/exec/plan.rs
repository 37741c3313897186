//! Planning a graph for one batch size, and running the plan.

use super::kernels::{self, Binary, Idx, MatRef, Unary, broadcast_idx, strides, table};
use super::row;
use crate::graph::columns::dependent_columns;
use crate::graph::{Dim, Graph, Op, ValueDef, ValueId};

/// A constant second operand `[k, n]` of a product (transposed at plan
/// time if the graph said so), in the layout its product reads fastest.
/// Both layouts give a row the same bits.
#[derive(Clone, Debug)]
enum Weights {
    /// Row-major, as `gemm` reads it: larger plans.
    Rows(Vec<f32>),
    /// [`row::pack_strips`]: products of plans of up to
    /// [`row::STRIP_MAX_ROWS`] rows.
    Strips(Vec<f32>),
}

impl Weights {
    /// `rows` is `[k, n]` row-major; the product is `alpha · A[m, k] · B`
    /// with `A`'s columns `a_cs` apart.
    fn new(rows: Vec<f32>, m: usize, k: usize, n: usize, alpha: f32, a_cs: isize) -> Weights {
        if m <= row::STRIP_MAX_ROWS
            && alpha == 1.0
            && n >= row::MIN_COLUMNS
            && (a_cs == 1 || k == 1)
        {
            Weights::Strips(row::pack_strips(&rows, k, n))
        } else {
            Weights::Rows(rows)
        }
    }

    fn capacity(&self) -> usize {
        match self {
            Weights::Rows(v) | Weights::Strips(v) => v.capacity(),
        }
    }

    /// `c = (accumulate ? c : 0) + alpha · a · self`, as [`kernels::matmul`].
    ///
    /// # Safety
    /// `a` must describe an `m × k` matrix inside a live buffer, with unit
    /// column stride when `self` is in strips (as `new` chose them).
    #[allow(clippy::too_many_arguments)]
    unsafe fn product(
        &self,
        m: usize,
        k: usize,
        n: usize,
        a: MatRef,
        c: &mut [f32],
        alpha: f32,
        accumulate: bool,
        scratch: &mut [f32],
    ) {
        match self {
            Weights::Rows(b) => {
                let b_ref = MatRef {
                    ptr: b.as_ptr(),
                    rs: n as isize,
                    cs: 1,
                };
                // SAFETY: the caller's `a`; `b` is `[k, n]`.
                unsafe { kernels::matmul(m, k, n, a, b_ref, c, alpha, accumulate, scratch) }
            }
            Weights::Strips(b) => {
                debug_assert!(m <= row::STRIP_MAX_ROWS && alpha == 1.0 && (a.cs == 1 || k == 1));
                // SAFETY: the caller's `a`: `m` rows of `k` contiguous values,
                // `a.rs` apart.
                let rs = if m == 1 { k } else { a.rs as usize };
                let rows = unsafe { std::slice::from_raw_parts(a.ptr, (m - 1) * rs + k) };
                kernels::matmul_strips(m, k, rows, rs, b, n, c, accumulate, scratch);
            }
        }
    }
}

/// The second operand of a product.
#[derive(Clone, Debug)]
enum RhsOperand {
    /// A constant: the layout whose results do not depend on the batch.
    Packed(Weights),
    /// A run-time value read with these strides.
    Slot { slot: usize, rs: isize, cs: isize },
}

/// The δ-independent part of a first layer: `A[:, ¬S] · B[¬S, :] + bias`
/// is the same for every PGD step of a call, only `A[:, S] · B[S, :]` is not.
#[derive(Clone, Debug)]
struct Split {
    /// Columns of `A` that depend on the varying inputs.
    cols: Vec<usize>,
    /// `B` with the rows of `cols` zeroed (the clean part).
    b_clean: Weights,
    /// The rows of `cols` of `B`, `[|S|, n]`.
    b_varying: Weights,
    /// The clean part of the output, `[m, n]`, valid while `fresh` is false.
    cache: Vec<f32>,
    /// `A[:, S]`, `[m, |S|]`.
    a_varying: Vec<f32>,
}

#[derive(Clone, Debug)]
struct GemmStep {
    m: usize,
    k: usize,
    n: usize,
    a_rs: isize,
    a_cs: isize,
    b: RhsOperand,
    alpha: f32,
    /// `(slot, map, beta)`: `beta · C[map(i)]` is the start of output `i`.
    bias: Option<(usize, Idx, f32)>,
    act: Option<Unary>,
    split: Option<Split>,
    /// `[m, n]` for sums after a product (see `kernels::matmul`).
    scratch: Vec<f32>,
}

#[derive(Clone, Debug)]
enum Kernel {
    Gemm(Box<GemmStep>),
    /// Batched `MatMul`: one product per `(a offset, b offset)` pair.
    MatMul {
        m: usize,
        k: usize,
        n: usize,
        offsets: Vec<(usize, usize)>,
        scratch: Vec<f32>,
    },
    Unary(Unary),
    Binary(Binary, Idx, Idx),
    /// `out[i] = in[map(i)]` (slices, gathers, transposes, expansions).
    Gather(Idx),
    /// Columns picked within each row: slices and gathers on the last axis.
    Cols(ColMap),
    /// Zero, then columns placed within each row (distinct targets): the
    /// adjoint of `Cols`, and δ placed on the opponent block.
    ScatterCols(ColMap),
    /// Each row summed, times `scale` (a reduction over the last axis).
    RowSum {
        width: usize,
        scale: f32,
    },
    /// One copy of `len` elements per `(input, source offset, output offset)`.
    Concat(Vec<(usize, usize, usize, usize)>),
    /// `out = 0; out[t[i]] += in[i]; out *= scale`.
    Accumulate(Vec<u32>, f32),
    /// `(g, x) -> x > 0 ? g : g · slope` (ReluGrad: slope 0; LeakyReluGrad).
    PosGrad(f32, Idx, Idx),
    /// `(g, x, y) -> x > 0 ? g : g · (y + alpha)`.
    EluGrad(f32, [Idx; 3]),
    /// `(g, x, y) -> x == y ? g : 0`.
    ClipGrad([Idx; 3]),
    /// `(g, y) -> g · (1 − y · y)`, tanh's backward (three IR nodes), same shapes.
    TanhGrad,
}

/// Copies of contiguous column runs, the same in every row.
#[derive(Clone, Debug)]
struct ColMap {
    rows: usize,
    w_in: usize,
    w_out: usize,
    /// `(source column, target column, length)`.
    runs: Vec<(usize, usize, usize)>,
}

impl ColMap {
    /// `pairs[j] = (source column, target column)`, in target order.
    fn new(rows: usize, w_in: usize, w_out: usize, pairs: &[(usize, usize)]) -> ColMap {
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for &(src, dst) in pairs {
            match runs.last_mut() {
                Some((s, d, len)) if *s + *len == src && *d + *len == dst => *len += 1,
                _ => runs.push((src, dst, 1)),
            }
        }
        ColMap {
            rows,
            w_in,
            w_out,
            runs,
        }
    }

    #[inline(always)]
    fn copy(&self, src: &[f32], out: &mut [f32]) {
        for r in 0..self.rows {
            let (i0, o0) = (r * self.w_in, r * self.w_out);
            for &(s, d, len) in &self.runs {
                out[o0 + d..o0 + d + len].copy_from_slice(&src[i0 + s..i0 + s + len]);
            }
        }
    }
}

#[derive(Clone, Debug)]
struct Step {
    kernel: Kernel,
    inputs: Vec<usize>,
    out: usize,
    /// Depends on a varying input: runs every time; otherwise once per call.
    varying: bool,
    /// Bit `o` set: output `o` needs this step.
    needed_by: u64,
}

/// A graph planned for one batch size: every shape resolved, every buffer
/// allocated, constants folded, products fused with their bias and
/// activation. Running it allocates nothing.
///
/// Inputs are either *varying* (the perturbation δ, new at every PGD step)
/// or *per call* (the observations): work that depends on per-call inputs
/// only runs once after they are set, however many times the varying ones
/// change.
#[derive(Clone, Debug)]
pub struct Plan {
    batch: usize,
    bufs: Vec<Vec<f32>>,
    input_slots: Vec<usize>,
    input_varying: Vec<bool>,
    output_slots: Vec<usize>,
    output_shapes: Vec<Vec<usize>>,
    steps: Vec<Step>,
    /// Per step: its per-call result is current.
    done: Vec<bool>,
    /// The instruction set the element loops are compiled for, detected once.
    arch: pulp::Arch,
}

fn concrete(shape: &[Dim], batch: usize) -> Vec<usize> {
    shape
        .iter()
        .map(|d| match d {
            Dim::Batch => batch,
            Dim::Fixed(n) => *n,
        })
        .collect()
}

fn unary_of(op: &Op) -> Option<Unary> {
    Some(match op {
        Op::Neg => Unary::Neg,
        Op::Tanh => Unary::Tanh,
        Op::Relu => Unary::Relu,
        Op::LeakyRelu { alpha } => Unary::LeakyRelu(*alpha),
        Op::Sigmoid => Unary::Sigmoid,
        Op::Elu { alpha } => Unary::Elu(*alpha),
        Op::Exp => Unary::Exp,
        Op::Log => Unary::Log,
        Op::Softplus => Unary::Softplus,
        Op::Sign => Unary::Sign,
        Op::Clip { min, max } => Unary::Clip(*min, *max),
        _ => return None,
    })
}

struct Planner {
    shapes: Vec<Vec<usize>>,
    slot: Vec<Option<usize>>,
    is_const: Vec<bool>,
    bufs: Vec<Vec<f32>>,
    uses: Vec<usize>,
    varying: Vec<bool>,
}

impl Planner {
    fn new_slot(&mut self, len: usize) -> usize {
        self.bufs.push(vec![0.0; len]);
        self.bufs.len() - 1
    }

    fn slot(&self, v: ValueId) -> usize {
        self.slot[v].expect("planned in topological order")
    }

    fn data(&self, v: ValueId) -> &[f32] {
        &self.bufs[self.slot(v)]
    }

    /// Row-major `[k, n]` copy of a constant matrix operand.
    fn packed(&self, v: ValueId, trans: bool) -> Vec<f32> {
        let d = self.data(v);
        let s = &self.shapes[v];
        if !trans {
            return d.to_vec();
        }
        // Stored [n, k]; want [k, n].
        let (n, k) = (s[0], s[1]);
        let mut out = vec![0.0; k * n];
        for j in 0..n {
            for q in 0..k {
                out[q * n + j] = d[j * k + q];
            }
        }
        out
    }
}

impl Plan {
    /// Plans `g` for batch size `batch`. `varying` lists the inputs (by
    /// position in `g.inputs`) that change between runs of one call.
    pub fn new(g: &Graph, batch: usize, varying: &[usize]) -> Result<Plan, String> {
        if batch == 0 {
            return Err("a plan needs a batch of at least one row".into());
        }
        if g.outputs.len() > 64 {
            return Err(format!(
                "{} outputs; at most 64 are supported",
                g.outputs.len()
            ));
        }
        let nv = g.values.len();
        let live = g.live();
        let mut vary = vec![false; nv];
        for &k in varying {
            let v = *g
                .inputs
                .get(k)
                .ok_or_else(|| format!("varying input {k} of {}", g.inputs.len()))?;
            vary[v] = true;
        }
        for node in &g.nodes {
            if node.inputs.iter().any(|&i| vary[i]) {
                vary[node.output] = true;
            }
        }
        let mut uses = vec![0usize; nv];
        for node in g.nodes.iter().filter(|n| live[n.output]) {
            for &i in &node.inputs {
                uses[i] += 1;
            }
        }
        for (_, v) in &g.outputs {
            uses[*v] += 1;
        }
        let mut p = Planner {
            shapes: g.values.iter().map(|v| concrete(&v.shape, batch)).collect(),
            slot: vec![None; nv],
            is_const: vec![false; nv],
            bufs: Vec::new(),
            uses,
            varying: vary,
        };
        let mut input_slots = Vec::new();
        for &i in &g.inputs {
            let len = p.shapes[i].iter().product();
            let s = p.new_slot(len);
            p.slot[i] = Some(s);
            input_slots.push(s);
        }
        for (id, v) in g.values.iter().enumerate() {
            if let (true, ValueDef::Const(a)) = (live[id], &v.def) {
                let s = p.new_slot(0);
                p.bufs[s] = a.iter().copied().collect();
                p.slot[id] = Some(s);
                p.is_const[id] = true;
            }
        }
        let cols = {
            let depends: Vec<bool> = p.varying.clone();
            dependent_columns(g, g.nodes.len(), &depends)
        };
        let mut steps: Vec<Step> = Vec::new();
        let mut absorbed = vec![false; g.nodes.len()];
        let tanh_grads = tanh_grad_patterns(g, &live, &p, &mut absorbed);
        // Value ids replaced by another (a Relu's input read by ReluGrad,
        // when the product before the Relu is fused with it).
        let mut relu_out_of: Vec<Option<ValueId>> = vec![None; nv];
        let consumer = node_consumers(g, &live);
        for (ni, node) in g.nodes.iter().enumerate() {
            if !live[node.output] || absorbed[ni] {
                continue;
            }
            let out = node.output;
            let out_len: usize = p.shapes[out].iter().product();
            if let Op::Reshape { .. } = node.op {
                // Row-major data does not move: an alias.
                p.slot[out] = p.slot[node.inputs[0]];
                p.is_const[out] = p.is_const[node.inputs[0]];
                continue;
            }
            let ins: Vec<ValueId> = node
                .inputs
                .iter()
                .map(|&i| relu_out_of[i].unwrap_or(i))
                .collect();
            let all_const = ins.iter().all(|&i| p.is_const[i]);
            // Fusion: a product whose only use is an activation.
            let mut target = out;
            let mut act = None;
            let gemm_like = matches!(node.op, Op::Gemm { .. })
                || (matches!(node.op, Op::MatMul)
                    && p.shapes[ins[0]].len() == 2
                    && p.shapes[ins[1]].len() == 2);
            if gemm_like
                && !all_const
                && let Some((cn, other_uses)) = consumer.get(&out)
                && let cn = *cn
                && let Some(u) = unary_of(&g.nodes[cn].op)
                && fusable(u)
            {
                // A Relu's backward reads its input only for its sign, which
                // the Relu's output has too: those reads move to the output.
                let relu_ok = u == Unary::Relu
                    && other_uses.iter().all(|&k| {
                        matches!(g.nodes[k].op, Op::ReluGrad)
                            && g.nodes[k].inputs[1] == out
                            && g.nodes[k].inputs[0] != out
                    });
                if p.uses[out] == 1 || relu_ok {
                    absorbed[cn] = true;
                    target = g.nodes[cn].output;
                    act = Some(u);
                    if relu_ok && p.uses[out] > 1 {
                        relu_out_of[out] = Some(target);
                    }
                }
            }
            let target_len: usize = p.shapes[target].iter().product();
            let (kernel, ins) = match tanh_grads.get(&ni) {
                Some(&(gv, yv)) => (Kernel::TanhGrad, vec![gv, yv]),
                None => (plan_kernel(&p, node, &ins, out, act, &cols)?, ins),
            };
            let all_const = ins.iter().all(|&i| p.is_const[i]);
            let s = p.new_slot(target_len.max(out_len));
            p.slot[target] = Some(s);
            if target != out {
                p.slot[out] = Some(s);
            }
            let in_slots: Vec<usize> = ins.iter().map(|&i| p.slot(i)).collect();
            let mut step = Step {
                kernel,
                inputs: in_slots,
                out: s,
                varying: p.varying[target],
                needed_by: 0,
            };
            if all_const {
                // Fold: run once now, keep the result as a constant.
                run_step(&mut p.bufs, &mut step, pulp::Arch::new());
                p.is_const[out] = true;
                p.is_const[target] = true;
                continue;
            }
            steps.push(step);
        }
        // Which outputs need which steps: a backward sweep over slots.
        let output_slots: Vec<usize> = g.outputs.iter().map(|(_, v)| p.slot(*v)).collect();
        let mut need_slot = vec![0u64; p.bufs.len()];
        for (o, &s) in output_slots.iter().enumerate() {
            need_slot[s] |= 1 << o;
        }
        for step in steps.iter_mut().rev() {
            step.needed_by = need_slot[step.out];
            for &i in &step.inputs {
                need_slot[i] |= step.needed_by;
            }
        }
        let output_shapes = g
            .outputs
            .iter()
            .map(|(_, v)| p.shapes[*v].clone())
            .collect();
        let n_steps = steps.len();
        let input_varying = g.inputs.iter().map(|&i| p.varying[i]).collect();
        Ok(Plan {
            batch,
            bufs: p.bufs,
            input_slots,
            input_varying,
            output_slots,
            output_shapes,
            steps,
            done: vec![false; n_steps],
            arch: pulp::Arch::new(),
        })
    }

    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Number of kernels a full run executes (after folding and fusion).
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Copies input `k` (row-major, `batch × …` elements). Setting a per-call
    /// input starts a new call: its δ-independent work is redone.
    pub fn set_input(&mut self, k: usize, data: &[f32]) -> Result<(), String> {
        let slot = *self
            .input_slots
            .get(k)
            .ok_or_else(|| format!("input {k} of {}", self.input_slots.len()))?;
        let buf = &mut self.bufs[slot];
        if buf.len() != data.len() {
            return Err(format!(
                "input {k} needs {} values for a batch of {}, got {}",
                buf.len(),
                self.batch,
                data.len()
            ));
        }
        buf.copy_from_slice(data);
        if !self.input_varying[k] {
            self.done.fill(false);
            for step in &mut self.steps {
                if let Kernel::Gemm(gs) = &mut step.kernel
                    && let Some(sp) = &mut gs.split
                {
                    sp.cache.clear();
                }
            }
        }
        Ok(())
    }

    /// Runs what the outputs in `mask` (bit `o` for output `o`) need.
    pub fn run(&mut self, mask: u64) {
        for (i, step) in self.steps.iter_mut().enumerate() {
            if step.needed_by & mask == 0 {
                continue;
            }
            if !step.varying {
                if self.done[i] {
                    continue;
                }
                self.done[i] = true;
            }
            run_step(&mut self.bufs, step, self.arch);
        }
    }

    /// Runs everything.
    pub fn run_all(&mut self) {
        self.run(u64::MAX);
    }

    pub fn output(&self, k: usize) -> &[f32] {
        &self.bufs[self.output_slots[k]]
    }

    pub fn output_shape(&self, k: usize) -> &[usize] {
        &self.output_shapes[k]
    }

    /// Multiply-adds of the matrix products of one run of the outputs in
    /// `mask`, as `(per-call part, per-run part)`: the first is done once
    /// per call, the second every time the varying inputs change.
    pub fn macs(&self, mask: u64) -> (usize, usize) {
        let (mut fixed, mut varying) = (0, 0);
        for s in self.steps.iter().filter(|s| s.needed_by & mask != 0) {
            let (f, v) = match &s.kernel {
                Kernel::Gemm(g) => match &g.split {
                    Some(sp) => (g.m * g.k * g.n, g.m * sp.cols.len() * g.n),
                    None => (0, g.m * g.k * g.n),
                },
                Kernel::MatMul {
                    m, k, n, offsets, ..
                } => (0, m * k * n * offsets.len()),
                _ => (0, 0),
            };
            if s.varying {
                fixed += f;
                varying += v;
            } else {
                fixed += f + v;
            }
        }
        (fixed, varying)
    }

    /// Bytes held by the plan's buffers.
    pub fn bytes(&self) -> usize {
        let mut total: usize = self.bufs.iter().map(|b| b.capacity() * 4).sum();
        for s in &self.steps {
            if let Kernel::Gemm(gs) = &s.kernel {
                if let RhsOperand::Packed(b) = &gs.b {
                    total += b.capacity() * 4;
                }
                if let Some(sp) = &gs.split {
                    total += (sp.b_clean.capacity()
                        + sp.b_varying.capacity()
                        + sp.cache.capacity()
                        + sp.a_varying.capacity())
                        * 4;
                }
            }
        }
        total
    }
}

/// `Mul(g, Sub(1, Mul(y, y)))` with single-use intermediates and one shape
/// throughout: the backward of tanh, run as one loop. Returns, by the index
/// of the outer `Mul`, its `(g, y)`; marks the inner nodes absorbed.
fn tanh_grad_patterns(
    g: &Graph,
    live: &[bool],
    p: &Planner,
    absorbed: &mut [bool],
) -> std::collections::HashMap<usize, (ValueId, ValueId)> {
    let node_of = |v: ValueId| match g.values[v].def {
        ValueDef::Node(k) => Some(k),
        _ => None,
    };
    let is_one = |v: ValueId| {
        g.const_value(v)
            .is_some_and(|a| a.len() == 1 && a.iter().all(|&x| x == 1.0))
    };
    let mut found = std::collections::HashMap::new();
    for (r, node) in g.nodes.iter().enumerate() {
        if !live[node.output] || node.op != Op::Mul {
            continue;
        }
        for side in 0..2 {
            let (gv, d) = (node.inputs[side], node.inputs[1 - side]);
            let Some(sk) = node_of(d) else { continue };
            let sub = &g.nodes[sk];
            if sub.op != Op::Sub || !is_one(sub.inputs[0]) || p.uses[d] != 1 {
                continue;
            }
            let yy = sub.inputs[1];
            let Some(mk) = node_of(yy) else { continue };
            let sq = &g.nodes[mk];
            if sq.op != Op::Mul || sq.inputs[0] != sq.inputs[1] || p.uses[yy] != 1 {
                continue;
            }
            let y = sq.inputs[0];
            let shape = &p.shapes[node.output];
            if &p.shapes[gv] != shape || &p.shapes[y] != shape || absorbed[sk] || absorbed[mk] {
                continue;
            }
            absorbed[sk] = true;
            absorbed[mk] = true;
            found.insert(r, (gv, y));
            break;
        }
    }
    found
}

fn distinct(indices: &[usize]) -> bool {
    let mut seen = std::collections::HashSet::new();
    indices.iter().all(|i| seen.insert(*i))
}

fn fusable(u: Unary) -> bool {
    matches!(
        u,
        Unary::Tanh | Unary::Relu | Unary::Sigmoid | Unary::LeakyRelu(_) | Unary::Elu(_)
    )
}

/// For each value consumed by live nodes: the first consumer node and every other one.
fn node_consumers(
    g: &Graph,
    live: &[bool],
) -> std::collections::HashMap<ValueId, (usize, Vec<usize>)> {
    let mut by_value: std::collections::HashMap<ValueId, Vec<usize>> = Default::default();
    for (k, node) in g.nodes.iter().enumerate() {
        if !live[node.output] {
            continue;
        }
        for &i in &node.inputs {
            let e = by_value.entry(i).or_default();
            if !e.contains(&k) {
                e.push(k);
            }
        }
    }
    by_value
        .into_iter()
        .map(|(v, ks)| {
            // The activation candidate: the first unary consumer.
            let pos = ks
                .iter()
                .position(|&k| unary_of(&g.nodes[k].op).is_some())
                .unwrap_or(0);
            let first = ks[pos];
            let rest = ks.iter().copied().filter(|&k| k != first).collect();
            (v, (first, rest))
        })
        .collect()
}

fn plan_kernel(
    p: &Planner,
    node: &crate::graph::Node,
    ins: &[ValueId],
    out: ValueId,
    act: Option<Unary>,
    cols: &[Option<Vec<usize>>],
) -> Result<Kernel, String> {
    let sh = |v: ValueId| p.shapes[v].as_slice();
    let out_shape = sh(out).to_vec();
    Ok(match &node.op {
        Op::Gemm {
            alpha,
            beta,
            trans_a,
            trans_b,
        } => gemm_step(p, ins, *alpha, *beta, *trans_a, *trans_b, act, cols)?,
        Op::MatMul if sh(ins[0]).len() == 2 && sh(ins[1]).len() == 2 => {
            gemm_step(p, ins, 1.0, 0.0, false, false, act, cols)?
        }
        Op::MatMul => {
            let (a, b) = (sh(ins[0]), sh(ins[1]));
            let (m, k) = (a[a.len() - 2], a[a.len() - 1]);
            let n = b[b.len() - 1];
            let lead = &out_shape[..out_shape.len() - 2];
            let ia = broadcast_idx(lead, &a[..a.len() - 2]);
            let ib = broadcast_idx(lead, &b[..b.len() - 2]);
            let count: usize = lead.iter().product();
            let offsets = (0..count)
                .map(|t| (ia.at(t) * m * k, ib.at(t) * k * n))
                .collect();
            Kernel::MatMul {
                m,
                k,
                n,
                offsets,
                scratch: vec![0.0; if k > kernels::K_CHUNK { m * n } else { 0 }],
            }
        }
        Op::Add | Op::Sub | Op::Mul | Op::Div => {
            let op = match node.op {
                Op::Add => Binary::Add,
                Op::Sub => Binary::Sub,
                Op::Mul => Binary::Mul,
                _ => Binary::Div,
            };
            Kernel::Binary(
                op,
                broadcast_idx(&out_shape, sh(ins[0])),
                broadcast_idx(&out_shape, sh(ins[1])),
            )
        }
        op if unary_of(op).is_some() => Kernel::Unary(unary_of(op).expect("checked")),
        Op::ReluGrad => Kernel::PosGrad(
            0.0,
            broadcast_idx(&out_shape, sh(ins[0])),
            broadcast_idx(&out_shape, sh(ins[1])),
        ),
        Op::LeakyReluGrad { alpha } => Kernel::PosGrad(
            *alpha,
            broadcast_idx(&out_shape, sh(ins[0])),
            broadcast_idx(&out_shape, sh(ins[1])),
        ),
        Op::EluGrad { alpha } => Kernel::EluGrad(
            *alpha,
            [0, 1, 2].map(|k| broadcast_idx(&out_shape, sh(ins[k]))),
        ),
        Op::ClipGrad => Kernel::ClipGrad([0, 1, 2].map(|k| broadcast_idx(&out_shape, sh(ins[k])))),
        Op::ExpandLike => Kernel::Gather(broadcast_idx(&out_shape, sh(ins[0]))),
        Op::Concat { axis } => {
            let outer: usize = out_shape[..*axis].iter().product();
            let out_inner: usize = out_shape[*axis..].iter().product();
            let mut copies = Vec::new();
            for o in 0..outer {
                let mut off = o * out_inner;
                for (k, &i) in ins.iter().enumerate() {
                    let inner: usize = sh(i)[*axis..].iter().product();
                    if inner > 0 {
                        copies.push((k, o * inner, off, inner));
                    }
                    off += inner;
                }
            }
            Kernel::Concat(copies)
        }
        Op::Slice {
            axis, start, step, ..
        } if *axis + 1 == out_shape.len() => {
            let w_in = sh(ins[0])[*axis];
            let w_out = out_shape[*axis];
            let rows = out_shape[..*axis].iter().product();
            let pairs: Vec<_> = (0..w_out).map(|j| (start + j * step, j)).collect();
            Kernel::Cols(ColMap::new(rows, w_in, w_out, &pairs))
        }
        Op::Gather {
            axis,
            indices,
            keep_axis: true,
        } if *axis + 1 == out_shape.len() => {
            let w_in = sh(ins[0])[*axis];
            let rows = out_shape[..*axis].iter().product();
            let pairs: Vec<_> = indices.iter().enumerate().map(|(j, &i)| (i, j)).collect();
            Kernel::Cols(ColMap::new(rows, w_in, indices.len(), &pairs))
        }
        Op::ScatterAxis {
            axis,
            indices,
            size,
        } if *axis + 1 == out_shape.len() && distinct(indices) => {
            let rows = out_shape[..*axis].iter().product();
            let mut pairs: Vec<_> = indices.iter().enumerate().map(|(j, &i)| (j, i)).collect();
            pairs.sort_by_key(|&(_, d)| d);
            Kernel::ScatterCols(ColMap::new(rows, indices.len(), *size, &pairs))
        }
        Op::ReduceSum { axes, .. } | Op::ReduceMean { axes, .. }
            if axes.len() == 1 && axes[0] + 1 == sh(ins[0]).len() =>
        {
            let width = sh(ins[0])[axes[0]];
            let scale = match node.op {
                Op::ReduceMean { .. } if width > 0 => 1.0 / width as f32,
                _ => 1.0,
            };
            Kernel::RowSum { width, scale }
        }
        Op::Slice {
            axis, start, step, ..
        } => {
            let st = strides(sh(ins[0]));
            Kernel::Gather(Idx::Table(table(&out_shape, |ix| {
                ix.iter()
                    .enumerate()
                    .map(|(a, &i)| {
                        if a == *axis {
                            (start + i * step) * st[a]
                        } else {
                            i * st[a]
                        }
                    })
                    .sum()
            })))
        }
        Op::Gather {
            axis,
            indices,
            keep_axis,
        } => {
            let st = strides(sh(ins[0]));
            let rank_in = sh(ins[0]).len();
            Kernel::Gather(Idx::Table(table(&out_shape, |ix| {
                let mut full: Vec<usize> = Vec::with_capacity(rank_in);
                if *keep_axis {
                    full.extend_from_slice(ix);
                    full[*axis] = indices[ix[*axis]];
                } else {
                    full.extend_from_slice(&ix[..*axis]);
                    full.push(indices[0]);
                    full.extend_from_slice(&ix[*axis..]);
                }
                full.iter().zip(&st).map(|(i, s)| i * s).sum()
            })))
        }
        Op::Transpose { perm } => {
            let st = strides(sh(ins[0]));
            Kernel::Gather(Idx::Table(table(&out_shape, |ix| {
                ix.iter().enumerate().map(|(a, &i)| i * st[perm[a]]).sum()
            })))
        }
        Op::ReduceSum { axes, .. } | Op::ReduceMean { axes, .. } => {
            let in_shape = sh(ins[0]);
            let kept: Vec<usize> = in_shape
                .iter()
                .enumerate()
                .map(|(a, &d)| if axes.contains(&a) { 1 } else { d })
                .collect();
            let ks = strides(&kept);
            let t = table(in_shape, |ix| {
                ix.iter()
                    .enumerate()
                    .map(|(a, &i)| if axes.contains(&a) { 0 } else { i * ks[a] })
                    .sum()
            });
            let count: usize = axes.iter().map(|&a| in_shape[a]).product();
            let scale = match node.op {
                Op::ReduceMean { .. } if count > 0 => 1.0 / count as f32,
                _ => 1.0,
            };
            Kernel::Accumulate(t, scale)
        }
        Op::ScatterAxis { axis, indices, .. } => {
            let ost = strides(&out_shape);
            Kernel::Accumulate(
                table(sh(ins[0]), |ix| {
                    ix.iter()
                        .enumerate()
                        .map(|(a, &i)| if a == *axis { indices[i] } else { i } * ost[a])
                        .sum()
                }),
                1.0,
            )
        }
        other => {
            return Err(format!(
                "the native executor has no kernel for {}",
                other.name()
            ));
        }
    })
}

#[allow(clippy::too_many_arguments)]
fn gemm_step(
    p: &Planner,
    ins: &[ValueId],
    alpha: f32,
    beta: f32,
    trans_a: bool,
    trans_b: bool,
    act: Option<Unary>,
    cols: &[Option<Vec<usize>>],
) -> Result<Kernel, String> {
    let (a, b) = (ins[0], ins[1]);
    let (sa, sb) = (&p.shapes[a], &p.shapes[b]);
    let (m, k) = if trans_a {
        (sa[1], sa[0])
    } else {
        (sa[0], sa[1])
    };
    let n = if trans_b { sb[0] } else { sb[1] };
    let (a_rs, a_cs) = if trans_a {
        (1, sa[1] as isize)
    } else {
        (sa[1] as isize, 1)
    };
    let rhs = if p.is_const[b] {
        RhsOperand::Packed(Weights::Rows(p.packed(b, trans_b)))
    } else {
        let (rs, cs) = if trans_b {
            (1, sb[1] as isize)
        } else {
            (sb[1] as isize, 1)
        };
        RhsOperand::Slot {
            slot: p.slot(b),
            rs,
            cs,
        }
    };
    let bias = match ins.get(2) {
        Some(&c) if beta != 0.0 => Some((p.slot(c), broadcast_idx(&[m, n], &p.shapes[c]), beta)),
        _ => None,
    };
    // The first-layer split: A varies with δ on a few columns only, B is a
    // constant, and the bias (if any) is per call.
    let split = match (&rhs, &cols[a]) {
        (RhsOperand::Packed(Weights::Rows(bp)), Some(s))
            if !trans_a
                && p.varying[a]
                && s.len() * 2 <= k
                && bias.as_ref().is_none_or(|_| !p.varying[ins[2]]) =>
        {
            let mut b_clean = bp.clone();
            let mut b_varying = Vec::with_capacity(s.len() * n);
            for &c in s {
                b_varying.extend_from_slice(&bp[c * n..(c + 1) * n]);
                b_clean[c * n..(c + 1) * n].fill(0.0);
            }
            Some(Split {
                cols: s.clone(),
                b_clean: Weights::new(b_clean, m, k, n, alpha, a_cs),
                b_varying: Weights::new(b_varying, m, s.len(), n, alpha, 1),
                cache: Vec::with_capacity(m * n),
                a_varying: vec![0.0; m * s.len()],
            })
        }
        _ => None,
    };
    // A split product reads its own two parts only; any other constant
    // operand takes the layout of its batch.
    let rhs = match rhs {
        RhsOperand::Packed(_) if split.is_some() => RhsOperand::Packed(Weights::Rows(Vec::new())),
        RhsOperand::Packed(Weights::Rows(bp)) => {
            RhsOperand::Packed(Weights::new(bp, m, k, n, alpha, a_cs))
        }
        other => other,
    };
    Ok(Kernel::Gemm(Box::new(GemmStep {
        m,
        k,
        n,

        a_rs,
        a_cs,
        b: rhs,
        alpha,
        bias,
        act,
        split,
        scratch: vec![0.0; m * n],
    })))
}

/// Runs one step: its output buffer is taken out of `bufs` while its inputs
/// are read (a step never reads its own output).
fn run_step(bufs: &mut [Vec<f32>], step: &mut Step, arch: pulp::Arch) {
    let mut out = std::mem::take(&mut bufs[step.out]);
    arch.dispatch(Compute {
        bufs,
        inputs: &step.inputs,
        kernel: &mut step.kernel,
        out: &mut out,
    });
    bufs[step.out] = out;
}

/// One step as `pulp` runs it: `with_simd` is instantiated inside a
/// function compiled for the detected instruction set (AVX2 on the
/// reference machine), and everything `compute` calls is inlined into it,
/// so the element loops are vectorised for that set rather than for the
/// x86-64 baseline. (A closure would not do: its body is a function of its
/// own, compiled for the baseline.)
struct Compute<'a> {
    bufs: &'a [Vec<f32>],
    inputs: &'a [usize],
    kernel: &'a mut Kernel,
    out: &'a mut [f32],
}

impl pulp::WithSimd for Compute<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        compute(self.bufs, self.inputs, self.kernel, self.out)
    }
}

#[inline(always)]
fn compute(bufs: &[Vec<f32>], inputs: &[usize], kernel: &mut Kernel, out: &mut [f32]) {
    let inp = |k: usize| -> &[f32] { &bufs[inputs[k]] };
    match kernel {
        Kernel::Gemm(gs) => run_gemm(gs, bufs, inputs, out),
        Kernel::MatMul {
            m,
            k,
            n,
            offsets,
            scratch,
        } => {
            let (a, b) = (inp(0), inp(1));
            for (t, &(oa, ob)) in offsets.iter().enumerate() {
                let c = &mut out[t * *m * *n..(t + 1) * *m * *n];
                // SAFETY: offsets and sizes come from the resolved shapes.
                unsafe {
                    kernels::matmul(
                        *m,
                        *k,
                        *n,
                        MatRef {
                            ptr: a.as_ptr().add(oa),
                            rs: *k as isize,
                            cs: 1,
                        },
                        MatRef {
                            ptr: b.as_ptr().add(ob),
                            rs: *n as isize,
                            cs: 1,
                        },
                        c,
                        1.0,
                        false,
                        scratch,
                    )
                };
            }
        }
        Kernel::Unary(u) => u.map(inp(0), out),
        Kernel::Binary(op, ia, ib) => kernels::binary(*op, inp(0), ia, inp(1), ib, out),
        Kernel::Gather(idx) => kernels::gather(inp(0), idx, out),
        Kernel::Cols(map) => map.copy(inp(0), out),
        Kernel::ScatterCols(map) => {
            out.fill(0.0);
            map.copy(inp(0), out);
        }
        Kernel::RowSum { width, scale } => {
            let x = inp(0);
            for (o, row) in out.iter_mut().zip(x.chunks(*width)) {
                let mut acc = 0.0;
                for &v in row {
                    acc += v;
                }
                *o = if *scale != 1.0 { acc * *scale } else { acc };
            }
        }
        Kernel::Concat(copies) => {
            for &(k, src, dst, len) in copies.iter() {
                out[dst..dst + len].copy_from_slice(&inp(k)[src..src + len]);
            }
        }
        Kernel::Accumulate(t, scale) => {
            kernels::scatter_add(inp(0), t, out);
            if *scale != 1.0 {
                for v in out.iter_mut() {
                    *v *= *scale;
                }
            }
        }
        Kernel::PosGrad(slope, Idx::Full, Idx::Full) => {
            let (g, x) = (inp(0), inp(1));
            for ((o, &gv), &xv) in out.iter_mut().zip(g).zip(x) {
                *o = if xv > 0.0 { gv } else { gv * *slope };
            }
        }
        Kernel::PosGrad(slope, ig, ix) => {
            let (g, x) = (inp(0), inp(1));
            for (i, o) in out.iter_mut().enumerate() {
                let gv = g[ig.at(i)];
                *o = if x[ix.at(i)] > 0.0 { gv } else { gv * *slope };
            }
        }
        Kernel::EluGrad(alpha, [ig, ix, iy]) => {
            let (g, x, y) = (inp(0), inp(1), inp(2));
            for (i, o) in out.iter_mut().enumerate() {
                let gv = g[ig.at(i)];
                *o = if x[ix.at(i)] > 0.0 {
                    gv
                } else {
                    gv * (y[iy.at(i)] + *alpha)
                };
            }
        }
        Kernel::TanhGrad => {
            let (g, y) = (inp(0), inp(1));
            for ((o, &gv), &yv) in out.iter_mut().zip(g).zip(y) {
                let yy = yv * yv;
                *o = gv * (1.0 - yy);
            }
        }
        Kernel::ClipGrad([Idx::Full, Idx::Full, Idx::Full]) => {
            let (g, x, y) = (inp(0), inp(1), inp(2));
            for (((o, &gv), &xv), &yv) in out.iter_mut().zip(g).zip(x).zip(y) {
                *o = if xv == yv { gv } else { 0.0 };
            }
        }
        Kernel::ClipGrad([ig, ix, iy]) => {
            let (g, x, y) = (inp(0), inp(1), inp(2));
            for (i, o) in out.iter_mut().enumerate() {
                *o = if x[ix.at(i)] == y[iy.at(i)] {
                    g[ig.at(i)]
                } else {
                    0.0
                };
            }
        }
    }
}

#[inline(always)]
fn run_gemm(gs: &mut GemmStep, bufs: &[Vec<f32>], inputs: &[usize], out: &mut [f32]) {
    let (m, k, n) = (gs.m, gs.k, gs.n);
    let a = &bufs[inputs[0]];
    let fill_bias = |c: &mut [f32]| match &gs.bias {
        Some((slot, idx, beta)) => {
            kernels::gather(&bufs[*slot], idx, &mut c[..m * n]);
            if *beta != 1.0 {
                for v in c[..m * n].iter_mut() {
                    *v *= *beta;
                }
            }
            true
        }
        None => false,
    };
    let a_ref = MatRef {
        ptr: a.as_ptr(),
        rs: gs.a_rs,
        cs: gs.a_cs,
    };
    match (&mut gs.split, &gs.b) {
        (Some(sp), _) => {
            if sp.cache.is_empty() {
                sp.cache.resize(m * n, 0.0);
                let acc = fill_bias(&mut sp.cache);
                // SAFETY: A is [m, k] row-major (no transpose when split), B [k, n].
                unsafe {
                    sp.b_clean.product(
                        m,
                        k,
                        n,
                        a_ref,
                        &mut sp.cache,
                        gs.alpha,
                        acc,
                        &mut gs.scratch,
                    )
                };
            }
            let s = sp.cols.len();
            for r in 0..m {
                for (j, &c) in sp.cols.iter().enumerate() {
                    sp.a_varying[r * s + j] = a[r * k + c];
                }
            }
            out[..m * n].copy_from_slice(&sp.cache);
            // SAFETY: a_varying is [m, s], b_varying [s, n].
            unsafe {
                sp.b_varying.product(
                    m,
                    s,
                    n,
                    MatRef {
                        ptr: sp.a_varying.as_ptr(),
                        rs: s as isize,
                        cs: 1,
                    },
                    out,
                    gs.alpha,
                    true,
                    &mut gs.scratch,
                )
            };
        }
        (None, RhsOperand::Packed(b)) => {
            let acc = fill_bias(out);
            // SAFETY: shapes resolved at plan time.
            unsafe { b.product(m, k, n, a_ref, out, gs.alpha, acc, &mut gs.scratch) };
        }
        (None, RhsOperand::Slot { slot, rs, cs }) => {
            let acc = fill_bias(out);
            let b_ref = MatRef {
                ptr: bufs[*slot].as_ptr(),
                rs: *rs,
                cs: *cs,
            };
            // SAFETY: shapes resolved at plan time.
            unsafe { kernels::matmul(m, k, n, a_ref, b_ref, out, gs.alpha, acc, &mut gs.scratch) };
        }
    }
    if let Some(u) = gs.act {
        u.map_inplace(&mut out[..m * n]);
    }
}
