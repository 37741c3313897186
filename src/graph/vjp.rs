//! The per-node rules of reverse-mode differentiation: each op's
//! vector-Jacobian product, and the gradient values they pass around
//! (possibly restricted to a set of last-axis columns). Below both the
//! differentiator (`autodiff`) and its column-sparse rules (`columns`).

use super::{Dim, Graph, Op, Shape, ValueId};

/// Sorted last-axis indices of a value; `None` means all of them (or that
/// the value has no fixed last axis to speak of).
pub type Cols = Option<Vec<usize>>;

/// A gradient holding only the listed last-axis columns (`None`: all).
#[derive(Clone, Debug)]
pub(super) struct Grad {
    pub v: ValueId,
    pub cols: Cols,
}

/// Re-expresses a gradient of a value whose last axis has `width` entries
/// on the column set `to`. Columns it lacks are zero, which is exact: they
/// are columns no path from `wrt` reaches.
pub(super) fn recolumn(
    g: &mut Graph,
    grad: Grad,
    to: &Cols,
    width: usize,
) -> Result<ValueId, String> {
    let axis = g.shape(grad.v).len().saturating_sub(1);
    match (&grad.cols, to) {
        (None, None) => Ok(grad.v),
        (Some(c), Some(s)) if c == s => Ok(grad.v),
        (None, Some(s)) => g.add(
            Op::Gather {
                axis,
                indices: s.clone(),
                keep_axis: true,
            },
            &[grad.v],
        ),
        (Some(c), Some(s)) if s.iter().all(|j| c.contains(j)) => {
            let pos = s
                .iter()
                .map(|j| c.iter().position(|x| x == j).expect("subset"))
                .collect();
            g.add(
                Op::Gather {
                    axis,
                    indices: pos,
                    keep_axis: true,
                },
                &[grad.v],
            )
        }
        (Some(c), to) => {
            let full = g.add(
                Op::ScatterAxis {
                    axis,
                    indices: c.clone(),
                    size: width,
                },
                &[grad.v],
            )?;
            recolumn(
                g,
                Grad {
                    v: full,
                    cols: None,
                },
                to,
                width,
            )
        }
    }
}

/// Width of the last axis of `v` (1 for scalars and `[N]`, which never carry column sets).
pub(super) fn width(g: &Graph, v: ValueId) -> usize {
    match g.shape(v).last() {
        Some(Dim::Fixed(d)) if g.shape(v).len() >= 2 => *d,
        _ => 1,
    }
}

/// Sums `gx` (shaped like a broadcast result) down to `target`, undoing numpy broadcasting.
fn reduce_to(g: &mut Graph, gx: ValueId, target: &Shape) -> Result<ValueId, String> {
    let s = g.shape(gx).clone();
    if &s == target {
        return Ok(gx);
    }
    let lead = s.len() - target.len();
    let ones: Vec<usize> = (0..target.len())
        .filter(|&i| target[i] == Dim::Fixed(1) && s[lead + i] != Dim::Fixed(1))
        .map(|i| lead + i)
        .collect();
    let mut v = gx;
    if !ones.is_empty() {
        v = g.add(
            Op::ReduceSum {
                axes: ones,
                keepdims: true,
            },
            &[v],
        )?;
    }
    if lead > 0 {
        v = g.add(
            Op::ReduceSum {
                axes: (0..lead).collect(),
                keepdims: false,
            },
            &[v],
        )?;
    }
    Ok(v)
}

fn swap_last_two(g: &mut Graph, v: ValueId) -> Result<ValueId, String> {
    let r = g.shape(v).len();
    let mut perm: Vec<usize> = (0..r).collect();
    perm.swap(r - 2, r - 1);
    g.add(Op::Transpose { perm }, &[v])
}

/// Contributions `(input, ∂)` of one node, for the inputs that need them.
pub(super) fn vjp(
    g: &mut Graph,
    op: &Op,
    x: &[ValueId],
    y: ValueId,
    gy: ValueId,
    needs: &[bool],
) -> Result<Vec<(ValueId, ValueId)>, String> {
    let mut out = Vec::new();
    let need = |i: usize| needs[i];
    match op {
        Op::Add | Op::Sub => {
            if need(0) {
                let s = g.shape(x[0]).clone();
                out.push((x[0], reduce_to(g, gy, &s)?));
            }
            if need(1) {
                let s = g.shape(x[1]).clone();
                let gb = if *op == Op::Sub {
                    g.add(Op::Neg, &[gy])?
                } else {
                    gy
                };
                out.push((x[1], reduce_to(g, gb, &s)?));
            }
        }
        Op::Mul => {
            for (i, j) in [(0, 1), (1, 0)] {
                if need(i) {
                    let s = g.shape(x[i]).clone();
                    let p = g.add(Op::Mul, &[gy, x[j]])?;
                    out.push((x[i], reduce_to(g, p, &s)?));
                }
            }
        }
        Op::Div => {
            if need(0) {
                let s = g.shape(x[0]).clone();
                let p = g.add(Op::Div, &[gy, x[1]])?;
                out.push((x[0], reduce_to(g, p, &s)?));
            }
            if need(1) {
                // ∂(a/b)/∂b = -y/b
                let s = g.shape(x[1]).clone();
                let gyy = g.add(Op::Mul, &[gy, y])?;
                let q = g.add(Op::Div, &[gyy, x[1]])?;
                let n = g.add(Op::Neg, &[q])?;
                out.push((x[1], reduce_to(g, n, &s)?));
            }
        }
        Op::Neg => out.push((x[0], g.add(Op::Neg, &[gy])?)),
        Op::Tanh => {
            let yy = g.add(Op::Mul, &[y, y])?;
            let one = g.scalar(1.0);
            let d = g.add(Op::Sub, &[one, yy])?;
            out.push((x[0], g.add(Op::Mul, &[gy, d])?));
        }
        Op::Sigmoid => {
            let one = g.scalar(1.0);
            let c = g.add(Op::Sub, &[one, y])?;
            let d = g.add(Op::Mul, &[y, c])?;
            out.push((x[0], g.add(Op::Mul, &[gy, d])?));
        }
        Op::Exp => out.push((x[0], g.add(Op::Mul, &[gy, y])?)),
        Op::Log => out.push((x[0], g.add(Op::Div, &[gy, x[0]])?)),
        Op::Softplus => {
            let s = g.add(Op::Sigmoid, &[x[0]])?;
            out.push((x[0], g.add(Op::Mul, &[gy, s])?));
        }
        Op::Relu => out.push((x[0], g.add(Op::ReluGrad, &[gy, x[0]])?)),
        Op::LeakyRelu { alpha } => out.push((
            x[0],
            g.add(Op::LeakyReluGrad { alpha: *alpha }, &[gy, x[0]])?,
        )),
        Op::Elu { alpha } => {
            out.push((x[0], g.add(Op::EluGrad { alpha: *alpha }, &[gy, x[0], y])?))
        }
        Op::Clip { min, max } if min.is_infinite() && max.is_infinite() => out.push((x[0], gy)),
        Op::Clip { .. } => out.push((x[0], g.add(Op::ClipGrad, &[gy, x[0], y])?)),
        // Piecewise constant: zero almost everywhere.
        Op::Sign => {
            let zero = g.scalar(0.0);
            out.push((x[0], g.add(Op::ExpandLike, &[zero, x[0]])?));
        }
        Op::Gemm {
            alpha,
            beta,
            trans_a,
            trans_b,
        } => {
            let (a, b) = (x[0], x[1]);
            let (alpha, ta, tb) = (*alpha, *trans_a, *trans_b);
            if need(0) {
                let o = if !ta {
                    g.add(
                        Op::Gemm {
                            alpha,
                            beta: 1.0,
                            trans_a: false,
                            trans_b: !tb,
                        },
                        &[gy, b],
                    )?
                } else {
                    g.add(
                        Op::Gemm {
                            alpha,
                            beta: 1.0,
                            trans_a: tb,
                            trans_b: true,
                        },
                        &[b, gy],
                    )?
                };
                out.push((a, o));
            }
            if need(1) {
                let o = if !tb {
                    g.add(
                        Op::Gemm {
                            alpha,
                            beta: 1.0,
                            trans_a: !ta,
                            trans_b: false,
                        },
                        &[a, gy],
                    )?
                } else {
                    g.add(
                        Op::Gemm {
                            alpha,
                            beta: 1.0,
                            trans_a: true,
                            trans_b: ta,
                        },
                        &[gy, a],
                    )?
                };
                out.push((b, o));
            }
            if x.len() == 3 && need(2) {
                let s = g.shape(x[2]).clone();
                let gc = if *beta == 1.0 {
                    gy
                } else {
                    let bv = g.scalar(*beta);
                    g.add(Op::Mul, &[gy, bv])?
                };
                out.push((x[2], reduce_to(g, gc, &s)?));
            }
        }
        Op::MatMul => {
            if need(0) {
                let s = g.shape(x[0]).clone();
                let bt = swap_last_two(g, x[1])?;
                let p = g.add(Op::MatMul, &[gy, bt])?;
                out.push((x[0], reduce_to(g, p, &s)?));
            }
            if need(1) {
                let s = g.shape(x[1]).clone();
                let at = swap_last_two(g, x[0])?;
                let p = g.add(Op::MatMul, &[at, gy])?;
                out.push((x[1], reduce_to(g, p, &s)?));
            }
        }
        Op::Concat { axis } => {
            let mut offset = 0;
            for (i, &xi) in x.iter().enumerate() {
                let Dim::Fixed(d) = g.shape(xi)[*axis] else {
                    return Err("Concat along N".into());
                };
                if needs[i] {
                    let part = if x.len() == 1 {
                        gy
                    } else {
                        g.add(
                            Op::Slice {
                                axis: *axis,
                                start: offset,
                                end: offset + d,
                                step: 1,
                            },
                            &[gy],
                        )?
                    };
                    out.push((xi, part));
                }
                offset += d;
            }
        }
        Op::Slice {
            axis,
            start,
            end,
            step,
        } => {
            let Dim::Fixed(size) = g.shape(x[0])[*axis] else {
                return Err("Slice along N".into());
            };
            let indices = (*start..*end).step_by(*step).collect();
            out.push((
                x[0],
                g.add(
                    Op::ScatterAxis {
                        axis: *axis,
                        indices,
                        size,
                    },
                    &[gy],
                )?,
            ));
        }
        Op::Gather {
            axis,
            indices,
            keep_axis,
        } => {
            let Dim::Fixed(size) = g.shape(x[0])[*axis] else {
                return Err("Gather along N".into());
            };
            let mut gv = gy;
            if !keep_axis {
                let mut s = g.shape(gy).clone();
                s.insert(*axis, Dim::Fixed(1));
                gv = g.add(Op::Reshape { shape: s }, &[gy])?;
            }
            out.push((
                x[0],
                g.add(
                    Op::ScatterAxis {
                        axis: *axis,
                        indices: indices.clone(),
                        size,
                    },
                    &[gv],
                )?,
            ));
        }
        Op::Reshape { .. } => {
            let s = g.shape(x[0]).clone();
            out.push((x[0], g.add(Op::Reshape { shape: s }, &[gy])?));
        }
        Op::Transpose { perm } => {
            let mut inv = vec![0; perm.len()];
            for (i, &p) in perm.iter().enumerate() {
                inv[p] = i;
            }
            out.push((x[0], g.add(Op::Transpose { perm: inv }, &[gy])?));
        }
        Op::ReduceSum { axes, keepdims } | Op::ReduceMean { axes, keepdims } => {
            let xs = g.shape(x[0]).clone();
            let mut gv = gy;
            if !keepdims {
                let kept: Shape = xs
                    .iter()
                    .enumerate()
                    .map(|(i, &d)| if axes.contains(&i) { Dim::Fixed(1) } else { d })
                    .collect();
                gv = g.add(Op::Reshape { shape: kept }, &[gv])?;
            }
            if matches!(op, Op::ReduceMean { .. }) {
                if axes.iter().any(|&a| xs[a] == Dim::Batch) {
                    // The divisor involves N: count at run time.
                    let one = g.scalar(1.0);
                    let ones = g.add(Op::ExpandLike, &[one, x[0]])?;
                    let count = g.add(
                        Op::ReduceSum {
                            axes: axes.clone(),
                            keepdims: true,
                        },
                        &[ones],
                    )?;
                    gv = g.add(Op::Div, &[gv, count])?;
                } else {
                    let count: usize = axes
                        .iter()
                        .map(|&a| if let Dim::Fixed(n) = xs[a] { n } else { 1 })
                        .product();
                    let c = g.scalar(1.0 / count as f32);
                    gv = g.add(Op::Mul, &[gv, c])?;
                }
            }
            out.push((x[0], g.add(Op::ExpandLike, &[gv, x[0]])?));
        }
        // Placing δ into an observation is a ScatterAxis; its adjoint reads the block back.
        Op::ScatterAxis { axis, indices, .. } => {
            out.push((
                x[0],
                g.add(
                    Op::Gather {
                        axis: *axis,
                        indices: indices.clone(),
                        keep_axis: true,
                    },
                    &[gy],
                )?,
            ));
        }
        Op::ExpandLike => {
            if need(0) {
                let s = g.shape(x[0]).clone();
                out.push((x[0], reduce_to(g, gy, &s)?));
            }
        }
        Op::ReluGrad | Op::LeakyReluGrad { .. } | Op::EluGrad { .. } | Op::ClipGrad => {
            return Err(format!(
                "second derivatives of {} are not supported",
                op.name()
            ));
        }
    }
    Ok(out)
}
