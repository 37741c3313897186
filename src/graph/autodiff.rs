//! Reverse-mode differentiation on the IR.
//!
//! `gradient` appends to the graph the nodes that compute the vector-Jacobian
//! product of one output with respect to chosen inputs. Only nodes that both
//! depend on those inputs and feed the output are differentiated, so the
//! frozen parts of an attack objective (clean policy branches, weights) cost
//! nothing in the backward pass. Broadcasting is undone with reductions
//! decided from the static shapes.

use super::columns;
use super::vjp::{Grad, recolumn, width};
use super::{Graph, Op, ValueId};

/// Appends `∂(Σ seed ⊙ y)/∂x` for each `x` in `wrt`, where `seed` is all ones
/// shaped like `y`: for a per-sample objective `y: [N]` this is the batch of
/// per-sample gradients. Returns one value per entry of `wrt`, shaped like it.
///
/// Gradients are kept only on the columns (last-axis entries) that depend on
/// `wrt` at all (see `graph::columns`): an attack moves a 15-entry block of
/// a 137-entry observation, so the first layer of every network it reaches
/// is differentiated through 15 columns of its weights, not 137.
pub fn gradient(g: &mut Graph, y: ValueId, wrt: &[ValueId]) -> Result<Vec<ValueId>, String> {
    let n_values = g.values.len();
    let n_nodes = g.nodes.len();
    let mut depends = vec![false; n_values];
    for &w in wrt {
        depends[w] = true;
    }
    for node in &g.nodes {
        if node.inputs.iter().any(|&i| depends[i]) {
            depends[node.output] = true;
        }
    }
    let cols = columns::dependent_columns(g, n_nodes, &depends);
    let one = g.scalar(1.0);
    let seed = g.add(Op::ExpandLike, &[one, y])?;
    let mut grads: Vec<Option<ValueId>> = vec![None; n_values];
    grads[y] = Some(recolumn(
        g,
        Grad {
            v: seed,
            cols: None,
        },
        &cols[y],
        width(g, y),
    )?);

    for k in (0..n_nodes).rev() {
        let node = g.nodes[k].clone();
        if !depends[node.output] {
            continue;
        }
        let Some(gy) = grads[node.output] else {
            continue;
        };
        let gy = Grad {
            v: gy,
            cols: cols[node.output].clone(),
        };
        let need: Vec<bool> = node.inputs.iter().map(|&i| depends[i]).collect();
        let contribs = columns::vjp_columns(g, &node, gy, &need, &cols)?;
        for (input, gx) in contribs {
            let w = width(g, input);
            let gx = recolumn(g, gx, &cols[input], w)?;
            grads[input] = Some(match grads[input] {
                None => gx,
                Some(prev) => g.add(Op::Add, &[prev, gx])?,
            });
        }
    }
    wrt.iter()
        .map(|&w| match grads[w] {
            Some(gw) => {
                let full = width(g, w);
                recolumn(
                    g,
                    Grad {
                        v: gw,
                        cols: cols[w].clone(),
                    },
                    &None,
                    full,
                )
            }
            None => {
                let zero = g.scalar(0.0);
                g.add(Op::ExpandLike, &[zero, w])
            }
        })
        .collect()
}
