//! Static shapes with one symbolic dimension, the batch size `N`.
//!
//! Every network in a bundle maps `[N, d]` to `[N, k]`; knowing all other
//! sizes statically lets the differentiator undo broadcasting with fixed
//! reductions and lets import refuse, up front, graphs whose shapes would
//! depend on `N` in ways a gradient cannot follow.

use super::Op;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Dim {
    /// The batch size, unknown until run time.
    Batch,
    Fixed(usize),
}

pub type Shape = Vec<Dim>;

pub fn shape_to_string(s: &Shape) -> String {
    let parts: Vec<String> = s
        .iter()
        .map(|d| match d {
            Dim::Batch => "N".to_string(),
            Dim::Fixed(n) => n.to_string(),
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

fn fixed(d: Dim, what: &str) -> Result<usize, String> {
    match d {
        Dim::Fixed(n) => Ok(n),
        Dim::Batch => Err(format!(
            "{what} is the batch dimension N, which must stay untouched here"
        )),
    }
}

/// Numpy-style broadcast of two shapes.
pub fn broadcast(a: &Shape, b: &Shape) -> Result<Shape, String> {
    let r = a.len().max(b.len());
    let mut out = Vec::with_capacity(r);
    for i in 0..r {
        let da = if i + a.len() >= r {
            a[i + a.len() - r]
        } else {
            Dim::Fixed(1)
        };
        let db = if i + b.len() >= r {
            b[i + b.len() - r]
        } else {
            Dim::Fixed(1)
        };
        out.push(match (da, db) {
            (x, y) if x == y => x,
            (Dim::Fixed(1), y) => y,
            (x, Dim::Fixed(1)) => x,
            _ => {
                return Err(format!(
                    "shapes {} and {} do not broadcast",
                    shape_to_string(a),
                    shape_to_string(b)
                ));
            }
        });
    }
    Ok(out)
}

fn same_rank(op: &Op, inputs: &[&Shape], n: usize) -> Result<(), String> {
    if inputs.len() != n {
        return Err(format!(
            "{} takes {n} inputs, got {}",
            op.name(),
            inputs.len()
        ));
    }
    Ok(())
}

/// Output shape of `op` applied to inputs of the given shapes.
pub fn infer(op: &Op, inputs: &[&Shape]) -> Result<Shape, String> {
    use Op::*;
    match op {
        Gemm {
            trans_a, trans_b, ..
        } => {
            if inputs.len() != 2 && inputs.len() != 3 {
                return Err(format!("Gemm takes 2 or 3 inputs, got {}", inputs.len()));
            }
            let (a, b) = (inputs[0], inputs[1]);
            if a.len() != 2 || b.len() != 2 {
                return Err(format!(
                    "Gemm needs rank-2 operands, got {} and {}",
                    shape_to_string(a),
                    shape_to_string(b)
                ));
            }
            let (m, ka) = if *trans_a { (a[1], a[0]) } else { (a[0], a[1]) };
            let (kb, n) = if *trans_b { (b[1], b[0]) } else { (b[0], b[1]) };
            if ka != kb {
                return Err(format!(
                    "Gemm inner sizes differ: {} vs {}",
                    shape_to_string(a),
                    shape_to_string(b)
                ));
            }
            let out = vec![m, n];
            if let Some(c) = inputs.get(2) {
                let bc = broadcast(&out, c)?;
                if bc != out {
                    return Err(format!(
                        "Gemm bias {} does not broadcast to {}",
                        shape_to_string(c),
                        shape_to_string(&out)
                    ));
                }
            }
            Ok(out)
        }
        MatMul => {
            same_rank(op, inputs, 2)?;
            let (a, b) = (inputs[0], inputs[1]);
            if a.len() < 2 || b.len() < 2 {
                return Err("MatMul operands must have rank >= 2 here".into());
            }
            let (m, ka) = (a[a.len() - 2], a[a.len() - 1]);
            let (kb, n) = (b[b.len() - 2], b[b.len() - 1]);
            if ka != kb {
                return Err(format!(
                    "MatMul inner sizes differ: {} vs {}",
                    shape_to_string(a),
                    shape_to_string(b)
                ));
            }
            let mut out = broadcast(&a[..a.len() - 2].to_vec(), &b[..b.len() - 2].to_vec())?;
            out.push(m);
            out.push(n);
            Ok(out)
        }
        Add | Sub | Mul | Div => {
            same_rank(op, inputs, 2)?;
            broadcast(inputs[0], inputs[1])
        }
        Neg
        | Tanh
        | Relu
        | LeakyRelu { .. }
        | Sigmoid
        | Elu { .. }
        | Exp
        | Log
        | Softplus
        | Sign
        | Clip { .. } => {
            same_rank(op, inputs, 1)?;
            Ok(inputs[0].clone())
        }
        ReluGrad | LeakyReluGrad { .. } => {
            same_rank(op, inputs, 2)?;
            if inputs[0] != inputs[1] {
                return Err("gradient and input shapes differ".into());
            }
            Ok(inputs[0].clone())
        }
        EluGrad { .. } | ClipGrad => {
            same_rank(op, inputs, 3)?;
            Ok(inputs[0].clone())
        }
        ExpandLike => {
            same_rank(op, inputs, 2)?;
            let out = broadcast(inputs[0], inputs[1])?;
            if &out != inputs[1] {
                return Err(format!(
                    "{} does not expand to {}",
                    shape_to_string(inputs[0]),
                    shape_to_string(inputs[1])
                ));
            }
            Ok(out)
        }
        Concat { axis } => {
            if inputs.is_empty() {
                return Err("Concat of nothing".into());
            }
            let first = inputs[0];
            if *axis >= first.len() {
                return Err(format!(
                    "Concat axis {axis} out of range for {}",
                    shape_to_string(first)
                ));
            }
            let mut total = 0;
            for s in inputs {
                if s.len() != first.len() {
                    return Err("Concat inputs differ in rank".into());
                }
                for (i, (&d, &f)) in s.iter().zip(first.iter()).enumerate() {
                    if i != *axis && d != f {
                        return Err(format!(
                            "Concat inputs {} and {} differ off the axis",
                            shape_to_string(first),
                            shape_to_string(s)
                        ));
                    }
                }
                total += fixed(s[*axis], "the Concat axis")?;
            }
            let mut out = first.clone();
            out[*axis] = Dim::Fixed(total);
            Ok(out)
        }
        Slice {
            axis,
            start,
            end,
            step,
        } => {
            same_rank(op, inputs, 1)?;
            let s = inputs[0];
            let d = fixed(
                *s.get(*axis).ok_or("Slice axis out of range")?,
                "the sliced axis",
            )?;
            if *step == 0 || start > end || *end > d {
                return Err(format!(
                    "Slice {start}..{end} step {step} is outside axis {axis} of size {d}"
                ));
            }
            let mut out = s.clone();
            out[*axis] = Dim::Fixed((end - start).div_ceil(*step));
            Ok(out)
        }
        Gather {
            axis,
            indices,
            keep_axis,
        } => {
            same_rank(op, inputs, 1)?;
            let s = inputs[0];
            let d = fixed(
                *s.get(*axis).ok_or("Gather axis out of range")?,
                "the gathered axis",
            )?;
            if let Some(&bad) = indices.iter().find(|&&i| i >= d) {
                return Err(format!(
                    "Gather index {bad} is outside axis {axis} of size {d}"
                ));
            }
            let mut out = s.clone();
            if *keep_axis {
                out[*axis] = Dim::Fixed(indices.len());
            } else {
                if indices.len() != 1 {
                    return Err("scalar Gather needs exactly one index".into());
                }
                out.remove(*axis);
            }
            Ok(out)
        }
        ScatterAxis {
            axis,
            indices,
            size,
        } => {
            same_rank(op, inputs, 1)?;
            let s = inputs[0];
            let d = fixed(
                *s.get(*axis).ok_or("ScatterAxis axis out of range")?,
                "the scattered axis",
            )?;
            if d != indices.len() || indices.iter().any(|&i| i >= *size) {
                return Err("ScatterAxis indices do not fit".into());
            }
            let mut out = s.clone();
            out[*axis] = Dim::Fixed(*size);
            Ok(out)
        }
        Reshape { shape } => {
            same_rank(op, inputs, 1)?;
            let s = inputs[0];
            let count = |sh: &Shape| -> (usize, usize) {
                let b = sh.iter().filter(|d| **d == Dim::Batch).count();
                let p = sh
                    .iter()
                    .map(|d| if let Dim::Fixed(n) = d { *n } else { 1 })
                    .product();
                (b, p)
            };
            if count(s) != count(shape) {
                return Err(format!(
                    "cannot reshape {} to {}",
                    shape_to_string(s),
                    shape_to_string(shape)
                ));
            }
            Ok(shape.clone())
        }
        Transpose { perm } => {
            same_rank(op, inputs, 1)?;
            let s = inputs[0];
            let mut seen = vec![false; s.len()];
            if perm.len() != s.len()
                || perm
                    .iter()
                    .any(|&p| p >= s.len() || std::mem::replace(&mut seen[p], true))
            {
                return Err(format!(
                    "Transpose perm {perm:?} is not a permutation of rank {}",
                    s.len()
                ));
            }
            Ok(perm.iter().map(|&p| s[p]).collect())
        }
        ReduceSum { axes, keepdims } | ReduceMean { axes, keepdims } => {
            same_rank(op, inputs, 1)?;
            let s = inputs[0];
            if axes.iter().any(|&a| a >= s.len()) {
                return Err(format!(
                    "reduction axes {axes:?} out of range for {}",
                    shape_to_string(s)
                ));
            }
            Ok(s.iter()
                .enumerate()
                .filter_map(|(i, &d)| match (axes.contains(&i), keepdims) {
                    (false, _) => Some(d),
                    (true, true) => Some(Dim::Fixed(1)),
                    (true, false) => None,
                })
                .collect())
        }
    }
}
