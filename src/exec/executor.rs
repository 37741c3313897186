//! A graph with its plans: one set per batch size seen (a few kept), the
//! rows split across threads where the batch is large enough to gain.

use super::Plan;
use crate::graph::{Dim, Graph, ValueDef};

/// Batch sizes whose plans are kept; a caller alternating between more
/// sizes re-plans (planning costs about as much as a few runs).
const KEEP: usize = 4;

/// Rows per thread below which splitting a batch across threads loses to
/// one thread (the cost of starting the threads of one run).
pub const MIN_ROWS_PER_THREAD: usize = 64;

/// One graph, runnable at any batch size.
#[derive(Debug)]
pub struct Executor {
    graph: Graph,
    varying: Vec<usize>,
    threads: usize,
    /// Every row's result depends on that row only (batch axis first
    /// everywhere, never reduced or moved): the batch may be split.
    rows_independent: bool,
    /// Most recently used first: `(batch, one plan per chunk of rows)`.
    plans: Vec<(usize, Vec<Plan>)>,
    /// Widths (elements per row) of the inputs and outputs.
    in_width: Vec<usize>,
    out_width: Vec<usize>,
}

fn row_width(shape: &[Dim]) -> Option<usize> {
    match shape.first() {
        Some(Dim::Batch) => Some(
            shape[1..]
                .iter()
                .map(|d| match d {
                    Dim::Fixed(n) => *n,
                    Dim::Batch => 0,
                })
                .product(),
        ),
        _ => None,
    }
}

fn rows_independent(g: &Graph) -> bool {
    let batch_first = |s: &[Dim]| -> bool {
        match s.iter().position(|d| *d == Dim::Batch) {
            None => true,
            Some(p) => p == 0 && s.iter().filter(|d| **d == Dim::Batch).count() == 1,
        }
    };
    let has_batch = |s: &[Dim]| s.contains(&Dim::Batch);
    g.values.iter().all(|v| batch_first(&v.shape))
        && g.nodes.iter().all(|n| {
            let out = &g.values[n.output].shape;
            n.inputs.iter().all(|&i| !has_batch(&g.values[i].shape)) || has_batch(out)
        })
        && g.inputs
            .iter()
            .chain(g.outputs.iter().map(|(_, v)| v))
            .all(|&v| has_batch(&g.values[v].shape))
        && !g
            .values
            .iter()
            .any(|v| matches!(v.def, ValueDef::Input) && !has_batch(&v.shape))
}

impl Executor {
    /// `varying`: the inputs (by position) that change between runs of one
    /// call; `threads`: the most threads one run may use.
    pub fn new(graph: Graph, varying: Vec<usize>, threads: usize) -> Executor {
        let rows_independent = rows_independent(&graph);
        let in_width = graph
            .inputs
            .iter()
            .map(|&i| row_width(&graph.values[i].shape).unwrap_or(0))
            .collect();
        let out_width = graph
            .outputs
            .iter()
            .map(|(_, v)| row_width(&graph.values[*v].shape).unwrap_or(0))
            .collect();
        Executor {
            graph,
            varying,
            threads: threads.max(1),
            rows_independent,
            plans: Vec::new(),
            in_width,
            out_width,
        }
    }

    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    /// How many threads a run of `batch` rows uses.
    pub fn threads_for(&self, batch: usize) -> usize {
        if !self.rows_independent {
            return 1;
        }
        self.threads.min(batch / MIN_ROWS_PER_THREAD).max(1)
    }

    /// Makes the plans of `batch` current (planning them if needed).
    fn select(&mut self, batch: usize) -> Result<(), String> {
        if let Some(pos) = self.plans.iter().position(|(b, _)| *b == batch) {
            let entry = self.plans.remove(pos);
            self.plans.insert(0, entry);
            return Ok(());
        }
        let t = self.threads_for(batch);
        let mut chunk_plans = Vec::with_capacity(t);
        for c in 0..t {
            let rows = chunk_rows(batch, t, c);
            chunk_plans.push(Plan::new(&self.graph, rows.1 - rows.0, &self.varying)?);
        }
        self.plans.insert(0, (batch, chunk_plans));
        self.plans.truncate(KEEP);
        Ok(())
    }

    /// Starts a call at batch `batch` with every input set, row-major.
    pub fn begin(&mut self, batch: usize, inputs: &[&[f32]]) -> Result<(), String> {
        if batch == 0 {
            return Err("an empty batch".into());
        }
        if inputs.len() != self.graph.inputs.len() {
            return Err(format!(
                "{} inputs given, the graph has {}",
                inputs.len(),
                self.graph.inputs.len()
            ));
        }
        self.select(batch)?;
        for (k, data) in inputs.iter().enumerate() {
            self.set(k, data)?;
        }
        Ok(())
    }

    /// Sets input `k` of the current call.
    pub fn set(&mut self, k: usize, data: &[f32]) -> Result<(), String> {
        let (batch, plans) = self.plans.first_mut().ok_or("no call started")?;
        let t = plans.len();
        if t == 1 {
            return plans[0].set_input(k, data);
        }
        let w = self.in_width[k];
        if data.len() != *batch * w {
            return Err(format!(
                "input {k} needs {} values for a batch of {batch}, got {}",
                *batch * w,
                data.len()
            ));
        }
        for (c, plan) in plans.iter_mut().enumerate() {
            let (r0, r1) = chunk_rows(*batch, t, c);
            plan.set_input(k, &data[r0 * w..r1 * w])?;
        }
        Ok(())
    }

    /// Runs what the outputs in `mask` need (bit `o` for output `o`).
    pub fn run(&mut self, mask: u64) -> Result<(), String> {
        let (_, plans) = self.plans.first_mut().ok_or("no call started")?;
        if plans.len() == 1 {
            plans[0].run(mask);
            return Ok(());
        }
        std::thread::scope(|s| {
            let (first, rest) = plans.split_first_mut().expect("two or more chunks");
            for plan in rest {
                s.spawn(move || plan.run(mask));
            }
            first.run(mask);
        });
        Ok(())
    }

    /// Copies output `k` of the last run into `out` (row-major).
    pub fn output_into(&self, k: usize, out: &mut Vec<f32>) {
        out.clear();
        if let Some((_, plans)) = self.plans.first() {
            for plan in plans {
                out.extend_from_slice(plan.output(k));
            }
        }
    }

    /// Output `k` of the last run.
    pub fn output(&self, k: usize) -> Vec<f32> {
        let mut v = Vec::new();
        self.output_into(k, &mut v);
        v
    }

    /// Elements per row of output `k` (0 when it has no batch axis).
    pub fn output_width(&self, k: usize) -> usize {
        self.out_width[k]
    }

    /// [`Plan::macs`] of the plan of `batch` (planned if needed).
    pub fn macs(&mut self, batch: usize, mask: u64) -> Result<(usize, usize), String> {
        self.select(batch)?;
        Ok(self.plans[0].1.iter().fold((0, 0), |(a, b), p| {
            let (x, y) = p.macs(mask);
            (a + x, b + y)
        }))
    }

    /// Kernels one run executes, over all chunks of `batch`.
    pub fn kernels(&mut self, batch: usize) -> Result<usize, String> {
        self.select(batch)?;
        Ok(self.plans[0].1.iter().map(Plan::len).sum())
    }

    /// Bytes held by the plans kept.
    pub fn bytes(&self) -> usize {
        self.plans
            .iter()
            .flat_map(|(_, p)| p.iter())
            .map(Plan::bytes)
            .sum()
    }
}

/// Rows `[r0, r1)` of chunk `c` of `t` over `batch` rows.
fn chunk_rows(batch: usize, t: usize, c: usize) -> (usize, usize) {
    let base = batch / t;
    let extra = batch % t;
    let r0 = c * base + c.min(extra);
    let r1 = r0 + base + usize::from(c < extra);
    (r0, r1)
}
