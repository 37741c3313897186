//! A small, typed graph IR for the networks in a bundle.
//!
//! ONNX graphs are imported into this IR (`import`), several of them are
//! inlined into one attack objective (`Graph::inline`), the objective is
//! differentiated in reverse mode (`autodiff`), and the result is written back
//! as ONNX (`export`) for ONNX Runtime to execute. Working on a typed IR
//! rather than on raw `NodeProto`s means every op's parameters are resolved
//! and checked once, at import, and every shape is known statically up to
//! the batch size `N`, which is what the differentiator needs to undo
//! broadcasting.

pub mod autodiff;
pub(crate) mod columns;
pub mod export;
pub mod import;
mod shape;
mod vjp;

use std::collections::HashMap;

use ndarray::ArrayD;

pub use shape::{Dim, Shape, shape_to_string};

/// Index of a value in [`Graph::values`].
pub type ValueId = usize;

/// How a value comes to be.
#[derive(Clone, Debug)]
pub enum ValueDef {
    /// A graph input, fed at run time.
    Input,
    /// A float constant (weights, biases, literals).
    Const(ArrayD<f32>),
    /// The output of node `nodes[i]`.
    Node(usize),
}

#[derive(Clone, Debug)]
pub struct Value {
    pub name: String,
    pub shape: Shape,
    pub def: ValueDef,
}

/// Operators of the IR. Import resolves every ONNX attribute and constant
/// parameter input into these fields, so later passes never look at opsets.
#[derive(Clone, Debug, PartialEq)]
pub enum Op {
    Gemm {
        alpha: f32,
        beta: f32,
        trans_a: bool,
        trans_b: bool,
    },
    MatMul,
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    Tanh,
    Relu,
    LeakyRelu {
        alpha: f32,
    },
    Sigmoid,
    Elu {
        alpha: f32,
    },
    Exp,
    Log,
    Softplus,
    Sign,
    Concat {
        axis: usize,
    },
    /// One axis, positive step; multi-axis ONNX slices become chains.
    Slice {
        axis: usize,
        start: usize,
        end: usize,
        step: usize,
    },
    /// Constant indices; `keep_axis` is false for a scalar index (the axis disappears).
    Gather {
        axis: usize,
        indices: Vec<usize>,
        keep_axis: bool,
    },
    Reshape {
        shape: Shape,
    },
    Transpose {
        perm: Vec<usize>,
    },
    ReduceSum {
        axes: Vec<usize>,
        keepdims: bool,
    },
    ReduceMean {
        axes: Vec<usize>,
        keepdims: bool,
    },
    /// `min`/`max` are ±∞ when absent.
    Clip {
        min: f32,
        max: f32,
    },
    // ---- ops produced only by the differentiator -------------------------
    /// `(g, x) -> g · [x > 0]`
    ReluGrad,
    /// `(g, x) -> g · (x > 0 ? 1 : alpha)`
    LeakyReluGrad {
        alpha: f32,
    },
    /// `(g, x, y) -> g · (x > 0 ? 1 : y + alpha)`
    EluGrad {
        alpha: f32,
    },
    /// `(g, x, y) -> g · [x = y]` with `y = clip(x)`: one comparison where
    /// the bounds would need two.
    ClipGrad,
    /// `(t, like) -> t` broadcast to the run-time shape of `like`.
    ExpandLike,
    /// Adjoint of `Slice`/`Gather` along one axis: a tensor of `size` along
    /// `axis`, zero except that slice `j` of the input is added at `indices[j]`.
    ScatterAxis {
        axis: usize,
        indices: Vec<usize>,
        size: usize,
    },
}

impl Op {
    /// The ONNX-style name, for messages.
    pub fn name(&self) -> &'static str {
        match self {
            Op::Gemm { .. } => "Gemm",
            Op::MatMul => "MatMul",
            Op::Add => "Add",
            Op::Sub => "Sub",
            Op::Mul => "Mul",
            Op::Div => "Div",
            Op::Neg => "Neg",
            Op::Tanh => "Tanh",
            Op::Relu => "Relu",
            Op::LeakyRelu { .. } => "LeakyRelu",
            Op::Sigmoid => "Sigmoid",
            Op::Elu { .. } => "Elu",
            Op::Exp => "Exp",
            Op::Log => "Log",
            Op::Softplus => "Softplus",
            Op::Sign => "Sign",
            Op::Concat { .. } => "Concat",
            Op::Slice { .. } => "Slice",
            Op::Gather { .. } => "Gather",
            Op::Reshape { .. } => "Reshape",
            Op::Transpose { .. } => "Transpose",
            Op::ReduceSum { .. } => "ReduceSum",
            Op::ReduceMean { .. } => "ReduceMean",
            Op::Clip { .. } => "Clip",
            Op::ReluGrad => "ReluGrad",
            Op::LeakyReluGrad { .. } => "LeakyReluGrad",
            Op::EluGrad { .. } => "EluGrad",
            Op::ClipGrad => "ClipGrad",
            Op::ExpandLike => "ExpandLike",
            Op::ScatterAxis { .. } => "ScatterAxis",
        }
    }
}

#[derive(Clone, Debug)]
pub struct Node {
    pub op: Op,
    pub inputs: Vec<ValueId>,
    pub output: ValueId,
}

/// A dataflow graph whose nodes are stored in topological order (every
/// builder call appends a node after its inputs exist), so passes are
/// single forward or backward sweeps.
#[derive(Clone, Debug, Default)]
pub struct Graph {
    pub values: Vec<Value>,
    pub nodes: Vec<Node>,
    pub inputs: Vec<ValueId>,
    pub outputs: Vec<(String, ValueId)>,
}

impl Graph {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn shape(&self, v: ValueId) -> &Shape {
        &self.values[v].shape
    }

    /// Adds a run-time input of the given shape.
    pub fn input(&mut self, name: &str, shape: Shape) -> ValueId {
        let id = self.values.len();
        self.values.push(Value {
            name: name.into(),
            shape,
            def: ValueDef::Input,
        });
        self.inputs.push(id);
        id
    }

    /// Adds a float constant.
    pub fn constant(&mut self, data: ArrayD<f32>) -> ValueId {
        let id = self.values.len();
        let shape = data.shape().iter().map(|&d| Dim::Fixed(d)).collect();
        self.values.push(Value {
            name: String::new(),
            shape,
            def: ValueDef::Const(data),
        });
        id
    }

    /// A rank-0 constant.
    pub fn scalar(&mut self, v: f32) -> ValueId {
        self.constant(ArrayD::from_elem(ndarray::IxDyn(&[]), v))
    }

    pub fn const_value(&self, v: ValueId) -> Option<&ArrayD<f32>> {
        match &self.values[v].def {
            ValueDef::Const(a) => Some(a),
            _ => None,
        }
    }

    /// Appends `op(inputs)`, inferring its output shape; the error says why
    /// the shapes do not fit.
    pub fn add(&mut self, op: Op, inputs: &[ValueId]) -> Result<ValueId, String> {
        let in_shapes: Vec<&Shape> = inputs.iter().map(|&i| &self.values[i].shape).collect();
        let shape = shape::infer(&op, &in_shapes)?;
        let id = self.values.len();
        self.values.push(Value {
            name: String::new(),
            shape,
            def: ValueDef::Node(self.nodes.len()),
        });
        self.nodes.push(Node {
            op,
            inputs: inputs.to_vec(),
            output: id,
        });
        Ok(id)
    }

    /// Names `v` as a graph output.
    pub fn output(&mut self, name: &str, v: ValueId) {
        self.outputs.push((name.into(), v));
    }

    /// Copies `sub` into this graph as if calling a function: `sub`'s inputs
    /// are bound to `args` (shapes must agree), its nodes are appended with
    /// fresh ids, and the ids of its outputs are returned. `consts` caches the
    /// constants already copied from the same `sub`, so a network inlined h
    /// times (the unrolled dynamics) keeps one copy of its weights.
    pub fn inline(
        &mut self,
        sub: &Graph,
        args: &[ValueId],
        consts: &mut HashMap<ValueId, ValueId>,
    ) -> Result<Vec<ValueId>, String> {
        if args.len() != sub.inputs.len() {
            return Err(format!(
                "inlining a graph of {} inputs with {} arguments",
                sub.inputs.len(),
                args.len()
            ));
        }
        let mut map: Vec<Option<ValueId>> = vec![None; sub.values.len()];
        for (k, (&formal, &actual)) in sub.inputs.iter().zip(args).enumerate() {
            if sub.values[formal].shape != self.values[actual].shape {
                return Err(format!(
                    "input {k} (`{}`) has shape {} but the argument has shape {}",
                    sub.values[formal].name,
                    shape_to_string(&sub.values[formal].shape),
                    shape_to_string(&self.values[actual].shape)
                ));
            }
            map[formal] = Some(actual);
        }
        for (id, v) in sub.values.iter().enumerate() {
            if let ValueDef::Const(a) = &v.def {
                let new = match consts.get(&id) {
                    Some(&n) => n,
                    None => {
                        let n = self.constant(a.clone());
                        consts.insert(id, n);
                        n
                    }
                };
                map[id] = Some(new);
            }
        }
        for node in &sub.nodes {
            let ins: Vec<ValueId> = node
                .inputs
                .iter()
                .map(|&i| map[i].expect("topological order: inputs exist"))
                .collect();
            map[node.output] = Some(self.add(node.op.clone(), &ins)?);
        }
        Ok(sub
            .outputs
            .iter()
            .map(|(_, v)| map[*v].expect("outputs are defined"))
            .collect())
    }

    /// Merges nodes that compute the same thing: the same op on the same
    /// inputs, where equal small constants (normalisation vectors, literals)
    /// count as the same input. Networks of one agent usually share their
    /// observation normalisation; once inlined side by side, each step of an
    /// attack objective then normalises each observation once, and the
    /// backward pass goes through it once. Merged nodes stay in the graph,
    /// unreferenced (export drops them); returns each value's replacement.
    pub fn merge_common_subexpressions(&mut self) -> Vec<ValueId> {
        const SMALL: usize = 4096;
        let mut canon: Vec<ValueId> = (0..self.values.len()).collect();
        let mut consts: HashMap<(Vec<usize>, Vec<u32>), ValueId> = HashMap::new();
        for (id, v) in self.values.iter().enumerate() {
            if let ValueDef::Const(a) = &v.def
                && a.len() <= SMALL
            {
                let key = (a.shape().to_vec(), a.iter().map(|x| x.to_bits()).collect());
                canon[id] = *consts.entry(key).or_insert(id);
            }
        }
        let mut seen: HashMap<(String, Vec<ValueId>), ValueId> = HashMap::new();
        for node in &mut self.nodes {
            for i in &mut node.inputs {
                *i = canon[*i];
            }
            let key = (format!("{:?}", node.op), node.inputs.clone());
            match seen.get(&key) {
                Some(&first) => canon[node.output] = first,
                None => {
                    seen.insert(key, node.output);
                }
            }
        }
        for (_, v) in &mut self.outputs {
            *v = canon[*v];
        }
        canon
    }

    /// Per value: whether the outputs need it (a backward sweep over the
    /// nodes, which are in topological order). What is not live is neither
    /// exported nor planned.
    pub fn live(&self) -> Vec<bool> {
        let mut live = vec![false; self.values.len()];
        for (_, v) in &self.outputs {
            live[*v] = true;
        }
        for node in self.nodes.iter().rev() {
            if live[node.output] {
                for &i in &node.inputs {
                    live[i] = true;
                }
            }
        }
        live
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::IxDyn;

    /// Two copies of `tanh((x - m) · W)` whose `m` are equal but separate
    /// constants collapse into one; a copy with another `m` does not.
    #[test]
    fn equal_subexpressions_merge_and_different_ones_do_not() {
        let mut g = Graph::new();
        let x = g.input("x", vec![Dim::Batch, Dim::Fixed(3)]);
        let chain = |g: &mut Graph, m: f32| {
            let mv = g.constant(ArrayD::from_elem(IxDyn(&[3]), m));
            let d = g.add(Op::Sub, &[x, mv]).unwrap();
            g.add(Op::Tanh, &[d]).unwrap()
        };
        let (a, b, c) = (chain(&mut g, 0.5), chain(&mut g, 0.5), chain(&mut g, 0.25));
        let s = g.add(Op::Add, &[a, b]).unwrap();
        g.output("s", s);
        g.output("c", c);
        let canon = g.merge_common_subexpressions();
        assert_eq!(canon[b], a);
        assert_ne!(canon[c], a);
        let s_node = &g.nodes[match g.values[s].def {
            ValueDef::Node(k) => k,
            _ => unreachable!(),
        }];
        assert_eq!(s_node.inputs, vec![a, a]);
        let model = export::to_model(&g, "t").unwrap();
        // Sub + Tanh once for m = 0.5, once for m = 0.25, the Add, two Identity outputs.
        assert_eq!(model.graph.unwrap().node.len(), 7);
    }
}
