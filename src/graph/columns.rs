//! Column sparsity for the differentiator.
//!
//! An attack perturbs a few entries of an observation. Every value's last
//! axis ("columns") is analysed for which entries can depend on the inputs
//! being differentiated at all; the backward pass then carries gradients
//! only on those columns. The payoff is in the first layer of each network
//! the perturbation reaches: its input gradient is `g · W[:, S]` with `S` the
//! perturbed columns, a constant slice of the weights cut at build time,
//! instead of the full `g · W` followed by a selection.

use std::collections::BTreeSet;

use ndarray::Axis;

use super::vjp::{Grad, recolumn, vjp};
use super::{Dim, Graph, Node, Op, ValueDef, ValueId};

pub use super::vjp::Cols;

fn last_fixed(g: &Graph, v: ValueId) -> Option<usize> {
    let s = g.shape(v);
    match s.last() {
        Some(Dim::Fixed(d)) if s.len() >= 2 => Some(*d),
        _ => None,
    }
}

fn is_elementwise_unary(op: &Op) -> bool {
    matches!(
        op,
        Op::Neg
            | Op::Tanh
            | Op::Relu
            | Op::LeakyRelu { .. }
            | Op::Sigmoid
            | Op::Elu { .. }
            | Op::Exp
            | Op::Log
            | Op::Softplus
            | Op::Sign
            | Op::Clip { .. }
    )
}

fn is_elementwise_binary(op: &Op) -> bool {
    matches!(op, Op::Add | Op::Sub | Op::Mul | Op::Div)
}

fn normalize(set: BTreeSet<usize>, width: usize) -> Cols {
    if set.len() == width {
        None
    } else {
        Some(set.into_iter().collect())
    }
}

/// For each value that depends on the differentiation inputs, the columns
/// that can (structurally) depend on them.
pub fn dependent_columns(g: &Graph, n_nodes: usize, depends: &[bool]) -> Vec<Cols> {
    let mut cols: Vec<Cols> = vec![None; g.values.len()];
    let all = |d: usize| (0..d).collect::<BTreeSet<usize>>();
    for node in &g.nodes[..n_nodes] {
        let out = node.output;
        if !depends[out] {
            continue;
        }
        let Some(d_out) = last_fixed(g, out) else {
            continue;
        };
        let set_of = |v: ValueId| -> Option<BTreeSet<usize>> {
            let d = last_fixed(g, v)?;
            Some(match &cols[v] {
                Some(c) => c.iter().copied().collect(),
                None => all(d),
            })
        };
        let x = &node.inputs;
        let rank = g.shape(out).len();
        let set: Option<BTreeSet<usize>> = match &node.op {
            op if is_elementwise_unary(op) => {
                if g.shape(x[0]) == g.shape(out) {
                    set_of(x[0])
                } else {
                    None
                }
            }
            op if is_elementwise_binary(op) => {
                let mut u = BTreeSet::new();
                let mut ok = true;
                for &i in x {
                    if !depends[i] {
                        continue;
                    }
                    match (g.shape(i) == g.shape(out), set_of(i)) {
                        (true, Some(s)) => u.extend(s),
                        _ => ok = false,
                    }
                }
                ok.then_some(u)
            }
            Op::ScatterAxis { axis, indices, .. } if *axis == rank - 1 => {
                set_of(x[0]).map(|s| s.into_iter().map(|c| indices[c]).collect())
            }
            Op::Concat { axis } if *axis == rank - 1 => {
                let mut u = BTreeSet::new();
                let mut off = 0;
                for &i in x {
                    let d = last_fixed(g, i).unwrap_or(0);
                    if depends[i] {
                        u.extend(set_of(i).unwrap_or_default().into_iter().map(|c| c + off));
                    }
                    off += d;
                }
                Some(u)
            }
            Op::Slice {
                axis, start, step, ..
            } if *axis == rank - 1 => set_of(x[0]).map(|s| {
                (0..d_out)
                    .filter(|j| s.contains(&(start + j * step)))
                    .collect()
            }),
            Op::Gather {
                axis,
                indices,
                keep_axis: true,
            } if *axis == rank - 1 => {
                set_of(x[0]).map(|s| (0..d_out).filter(|&j| s.contains(&indices[j])).collect())
            }
            _ => None,
        };
        cols[out] = set.and_then(|s| normalize(s, d_out));
    }
    cols
}

/// `v` restricted to the columns `c` (on its last axis), constants sliced at build time.
fn take_columns(g: &mut Graph, v: ValueId, c: &[usize], width: usize) -> Result<ValueId, String> {
    let s = g.shape(v).clone();
    match s.last() {
        Some(Dim::Fixed(d)) if *d == width && !s.is_empty() => {}
        // Scalars, `[.., 1]` broadcasts: the same for every column.
        _ => return Ok(v),
    }
    let axis = s.len() - 1;
    if let ValueDef::Const(a) = &g.values[v].def {
        let sliced = a.select(Axis(axis), c).into_dyn();
        return Ok(g.constant(sliced));
    }
    g.add(
        Op::Gather {
            axis,
            indices: c.to_vec(),
            keep_axis: true,
        },
        &[v],
    )
}

fn full(g: &mut Graph, gy: &Grad, width: usize) -> Result<ValueId, String> {
    recolumn(g, gy.clone(), &None, width)
}

/// Contributions of one node to its inputs' gradients, each with its column set.
pub(super) fn vjp_columns(
    g: &mut Graph,
    node: &Node,
    gy: Grad,
    need: &[bool],
    cols: &[Cols],
) -> Result<Vec<(ValueId, Grad)>, String> {
    let (op, x, y) = (&node.op, &node.inputs, node.output);
    let rank = g.shape(y).len();
    let width = last_fixed(g, y).unwrap_or(1);

    // Gemm whose first operand carries a column set and whose weights are
    // constant: differentiate through the needed weight columns only.
    if let Op::Gemm {
        alpha,
        trans_a: false,
        trans_b,
        ..
    } = op
        && need[0]
        && let Some(s) = &cols[x[0]]
        && let ValueDef::Const(b) = &g.values[x[1]].def
    {
        // op(B) is [K, M]; the gradient's columns S are rows S of op(B).
        let (bs, tb) = if *trans_b {
            (b.select(Axis(1), s).into_dyn(), false)
        } else {
            (b.select(Axis(0), s).into_dyn(), true)
        };
        let alpha = *alpha;
        let bs = g.constant(bs);
        let gfull = full(g, &gy, width)?;
        let ga = g.add(
            Op::Gemm {
                alpha,
                beta: 1.0,
                trans_a: false,
                trans_b: tb,
            },
            &[gfull, bs],
        )?;
        let mut out = vec![(
            x[0],
            Grad {
                v: ga,
                cols: Some(s.clone()),
            },
        )];
        let mut rest = need.to_vec();
        rest[0] = false;
        if rest.iter().any(|&n| n) {
            for (i, v) in vjp(g, op, x, y, gfull, &rest)? {
                out.push((i, Grad { v, cols: None }));
            }
        }
        return Ok(out);
    }

    if let Some(c) = gy.cols.clone() {
        // Elementwise ops on a column set: the same rule on the selected columns.
        let same_shape = x
            .iter()
            .zip(need)
            .all(|(&i, &n)| !n || g.shape(i) == g.shape(y));
        if (is_elementwise_unary(op) || is_elementwise_binary(op)) && same_shape {
            let xs: Vec<ValueId> = x
                .iter()
                .map(|&i| take_columns(g, i, &c, width))
                .collect::<Result<_, _>>()?;
            let ys = take_columns(g, y, &c, width)?;
            let contribs = vjp(g, op, &xs, ys, gy.v, need)?;
            return Ok(contribs
                .into_iter()
                .map(|(xi, v)| {
                    let pos = xs
                        .iter()
                        .position(|&s| s == xi)
                        .expect("a contribution is to an input");
                    (
                        x[pos],
                        Grad {
                            v,
                            cols: Some(c.clone()),
                        },
                    )
                })
                .collect());
        }
        // Placing δ: read the gradient back at the placed columns.
        if let Op::ScatterAxis { axis, indices, .. } = op
            && *axis == rank - 1
            && indices.iter().all(|j| c.contains(j))
        {
            let pos: Vec<usize> = indices
                .iter()
                .map(|j| c.iter().position(|x| x == j).expect("in c"))
                .collect();
            let v = if pos.iter().enumerate().all(|(k, &p)| k == p) && pos.len() == c.len() {
                gy.v
            } else {
                g.add(
                    Op::Gather {
                        axis: *axis,
                        indices: pos,
                        keep_axis: true,
                    },
                    &[gy.v],
                )?
            };
            return Ok(vec![(x[0], Grad { v, cols: None })]);
        }
        if let Op::Concat { axis } = op
            && *axis == rank - 1
        {
            let mut out = Vec::new();
            let mut off = 0;
            for (k, &xi) in x.iter().enumerate() {
                let d = last_fixed(g, xi).unwrap_or(0);
                if need[k] {
                    let (pos, sub): (Vec<usize>, Vec<usize>) = c
                        .iter()
                        .enumerate()
                        .filter(|(_, j)| (off..off + d).contains(*j))
                        .map(|(p, j)| (p, j - off))
                        .unzip();
                    if !pos.is_empty() {
                        let v = if pos.len() == c.len() {
                            gy.v
                        } else {
                            g.add(
                                Op::Gather {
                                    axis: *axis,
                                    indices: pos,
                                    keep_axis: true,
                                },
                                &[gy.v],
                            )?
                        };
                        let cols = if sub.len() == d { None } else { Some(sub) };
                        out.push((xi, Grad { v, cols }));
                    }
                }
                off += d;
            }
            return Ok(out);
        }
    }
    // Everything else: the plain rule on the full-width gradient.
    let gfull = full(g, &gy, width)?;
    Ok(vjp(g, op, x, y, gfull, need)?
        .into_iter()
        .map(|(i, v)| (i, Grad { v, cols: None }))
        .collect())
}
