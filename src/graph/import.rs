//! ONNX → IR. Every op-specific attribute and constant parameter input is
//! resolved here, per opset, so that an unsupported op or an unsupported
//! use of a supported one is refused at bundle load, naming file and node.

use std::collections::HashMap;
use std::path::Path;

use ndarray::{ArrayD, IxDyn};

use super::{Dim, Graph, Op, Shape, ValueId, shape_to_string};
use crate::error::{Error, Result};
use crate::onnx::proto::{self, AttributeProto, ModelProto, NodeProto, TensorProto};

/// The ONNX ops that import accepts.
pub const SUPPORTED_OPS: &[&str] = &[
    "Gemm",
    "MatMul",
    "Add",
    "Sub",
    "Mul",
    "Div",
    "Neg",
    "Tanh",
    "Relu",
    "LeakyRelu",
    "Sigmoid",
    "Elu",
    "Exp",
    "Log",
    "Softplus",
    "Identity",
    "Constant",
    "Concat",
    "Slice",
    "Gather",
    "Reshape",
    "Flatten",
    "Squeeze",
    "Unsqueeze",
    "ReduceSum",
    "ReduceMean",
    "Clip",
    "Transpose",
];

/// What a name in the ONNX graph stands for during import.
#[derive(Clone, Debug)]
enum Sym {
    /// A float tensor in the IR.
    Float(ValueId),
    /// An integer constant (shapes, axes, indices): consumed by import, never in the IR.
    Int { data: Vec<i64>, dims: Vec<usize> },
}

struct Importer<'a> {
    file: &'a Path,
    opset: i64,
    g: Graph,
    env: HashMap<String, Sym>,
}

/// Imports `model`, whose real inputs are `[N, input_dims[k]]` tensors.
pub fn import_model(model: &ModelProto, file: &Path, input_dims: &[usize]) -> Result<Graph> {
    let graph = model.graph.as_ref().ok_or_else(|| Error::OnnxDecode {
        file: file.into(),
        msg: "the model has no graph".into(),
    })?;
    let opset = proto::default_opset(model).unwrap_or(17);
    let mut imp = Importer {
        file,
        opset,
        g: Graph::new(),
        env: HashMap::new(),
    };
    for t in &graph.initializer {
        let sym = imp.tensor_sym(t, &format!("initializer `{}`", t.name))?;
        imp.env.insert(t.name.clone(), sym);
    }
    let real_inputs: Vec<_> = graph
        .input
        .iter()
        .filter(|i| !imp.env.contains_key(&i.name))
        .collect();
    if real_inputs.len() != input_dims.len() {
        return Err(Error::Interface {
            file: file.into(),
            field: "graph inputs".into(),
            msg: format!(
                "expected {} inputs, the model has {}",
                input_dims.len(),
                real_inputs.len()
            ),
        });
    }
    for (vi, &d) in real_inputs.iter().zip(input_dims) {
        let id = imp.g.input(&vi.name, vec![Dim::Batch, Dim::Fixed(d)]);
        imp.env.insert(vi.name.clone(), Sym::Float(id));
    }
    for node in &graph.node {
        imp.node(node)?;
    }
    for out in &graph.output {
        let v = imp.float_input(&out.name, "graph output", None)?;
        imp.g.output(&out.name, v);
    }
    Ok(imp.g)
}

fn attr<'n>(node: &'n NodeProto, name: &str) -> Option<&'n AttributeProto> {
    node.attribute.iter().find(|a| a.name == name)
}

fn attr_f(node: &NodeProto, name: &str, default: f32) -> f32 {
    attr(node, name).map_or(default, |a| a.f)
}

fn attr_i(node: &NodeProto, name: &str, default: i64) -> i64 {
    attr(node, name).map_or(default, |a| a.i)
}

fn attr_ints(node: &NodeProto, name: &str) -> Option<Vec<i64>> {
    attr(node, name).map(|a| a.ints.clone())
}

fn node_label(node: &NodeProto) -> String {
    if !node.name.is_empty() {
        node.name.clone()
    } else {
        node.output.first().cloned().unwrap_or_default()
    }
}

fn normalize_axis(axis: i64, rank: usize) -> Option<usize> {
    let a = if axis < 0 { axis + rank as i64 } else { axis };
    (0..rank as i64).contains(&a).then_some(a as usize)
}

/// Large ends mean "to the end" in ONNX Slice.
const SLICE_TO_END: i64 = i32::MAX as i64;

impl Importer<'_> {
    fn err(&self, node: &NodeProto, msg: impl Into<String>) -> Error {
        Error::Graph {
            file: self.file.into(),
            node: node_label(node),
            op: node.op_type.clone(),
            msg: msg.into(),
        }
    }

    fn tensor_sym(&mut self, t: &TensorProto, what: &str) -> Result<Sym> {
        let dims: Vec<usize> = t.dims.iter().map(|&d| d.max(0) as usize).collect();
        let bad = |msg: String| Error::OnnxDecode {
            file: self.file.into(),
            msg: format!("{what}: {msg}"),
        };
        match t.data_type {
            proto::data_type::INT64 | proto::data_type::INT32 => Ok(Sym::Int {
                data: t.to_i64().map_err(bad)?,
                dims,
            }),
            _ => {
                let data = t.to_f32().map_err(bad)?;
                let arr =
                    ArrayD::from_shape_vec(IxDyn(&dims), data).map_err(|e| bad(e.to_string()))?;
                Ok(Sym::Float(self.g.constant(arr)))
            }
        }
    }

    fn lookup(&self, name: &str, node: Option<&NodeProto>) -> Result<&Sym> {
        self.env.get(name).ok_or_else(|| match node {
            Some(n) => self.err(n, format!("input `{name}` is not defined before this node")),
            None => Error::Interface {
                file: self.file.into(),
                field: format!("output `{name}`"),
                msg: "no node produces it".into(),
            },
        })
    }

    fn float_input(&self, name: &str, what: &str, node: Option<&NodeProto>) -> Result<ValueId> {
        match self.lookup(name, node)? {
            Sym::Float(v) => Ok(*v),
            Sym::Int { .. } => Err(match node {
                Some(n) => self.err(
                    n,
                    format!("{what} `{name}` is an integer tensor; only float data is supported"),
                ),
                None => Error::Interface {
                    file: self.file.into(),
                    field: format!("output `{name}`"),
                    msg: "is an integer tensor".into(),
                },
            }),
        }
    }

    /// Integer constant input `k` of `node`, or `None` when absent/empty.
    fn int_param(&self, node: &NodeProto, k: usize) -> Result<Option<Vec<i64>>> {
        let Some(name) = node.input.get(k).filter(|n| !n.is_empty()) else {
            return Ok(None);
        };
        match self.lookup(name, Some(node))? {
            Sym::Int { data, .. } => Ok(Some(data.clone())),
            Sym::Float(v) => match self.g.const_value(*v) {
                Some(a) => Ok(Some(a.iter().map(|&x| x as i64).collect())),
                None => Err(self.err(
                    node,
                    format!(
                        "parameter input `{name}` must be a constant (initializer or Constant node)"
                    ),
                )),
            },
        }
    }

    /// Scalar float constant input `k` of `node`.
    fn float_param(&self, node: &NodeProto, k: usize) -> Result<Option<f32>> {
        let Some(name) = node.input.get(k).filter(|n| !n.is_empty()) else {
            return Ok(None);
        };
        let vals: Vec<f32> = match self.lookup(name, Some(node))? {
            Sym::Int { data, .. } => data.iter().map(|&x| x as f32).collect(),
            Sym::Float(v) => match self.g.const_value(*v) {
                Some(a) => a.iter().copied().collect(),
                None => {
                    return Err(
                        self.err(node, format!("parameter input `{name}` must be a constant"))
                    );
                }
            },
        };
        match vals.as_slice() {
            [x] => Ok(Some(*x)),
            _ => Err(self.err(node, format!("parameter input `{name}` must be a scalar"))),
        }
    }

    fn add(&mut self, node: &NodeProto, op: Op, inputs: &[ValueId]) -> Result<ValueId> {
        self.g.add(op, inputs).map_err(|m| self.err(node, m))
    }

    fn bind(&mut self, node: &NodeProto, v: ValueId) {
        self.env.insert(node.output[0].clone(), Sym::Float(v));
    }

    fn reshape(&mut self, node: &NodeProto, x: ValueId, shape: Shape) -> Result<ValueId> {
        if *self.g.shape(x) == shape {
            return Ok(x);
        }
        self.add(node, Op::Reshape { shape }, &[x])
    }

    fn node(&mut self, node: &NodeProto) -> Result<()> {
        let op = node.op_type.as_str();
        if !(node.domain.is_empty() || node.domain == "ai.onnx") || !SUPPORTED_OPS.contains(&op) {
            return Err(Error::UnsupportedOp {
                file: self.file.into(),
                node: node_label(node),
                op: node.op_type.clone(),
                domain: if node.domain.is_empty() {
                    "ai.onnx".into()
                } else {
                    node.domain.clone()
                },
            });
        }
        if node.output.len() != 1 {
            return Err(self.err(
                node,
                format!("expected one output, found {}", node.output.len()),
            ));
        }
        if op == "Constant" {
            return self.constant(node);
        }
        let x0 = || -> Result<ValueId> {
            let name = node
                .input
                .first()
                .ok_or_else(|| self.err(node, "missing input 0"))?;
            self.float_input(name, "input", Some(node))
        };
        let v = match op {
            "Identity" => {
                let x = x0()?;
                self.bind(node, x);
                return Ok(());
            }
            "Neg" => {
                let x = x0()?;
                self.add(node, Op::Neg, &[x])?
            }
            "Tanh" => {
                let x = x0()?;
                self.add(node, Op::Tanh, &[x])?
            }
            "Relu" => {
                let x = x0()?;
                self.add(node, Op::Relu, &[x])?
            }
            "Sigmoid" => {
                let x = x0()?;
                self.add(node, Op::Sigmoid, &[x])?
            }
            "Exp" => {
                let x = x0()?;
                self.add(node, Op::Exp, &[x])?
            }
            "Log" => {
                let x = x0()?;
                self.add(node, Op::Log, &[x])?
            }
            "Softplus" => {
                let x = x0()?;
                self.add(node, Op::Softplus, &[x])?
            }
            "LeakyRelu" => {
                let x = x0()?;
                self.add(
                    node,
                    Op::LeakyRelu {
                        alpha: attr_f(node, "alpha", 0.01),
                    },
                    &[x],
                )?
            }
            "Elu" => {
                let x = x0()?;
                self.add(
                    node,
                    Op::Elu {
                        alpha: attr_f(node, "alpha", 1.0),
                    },
                    &[x],
                )?
            }
            "Add" | "Sub" | "Mul" | "Div" => {
                let ins = self.float_inputs(node, 2)?;
                let o = match op {
                    "Add" => Op::Add,
                    "Sub" => Op::Sub,
                    "Mul" => Op::Mul,
                    _ => Op::Div,
                };
                self.add(node, o, &ins)?
            }
            "Gemm" => {
                let mut ins = self.float_inputs(node, 2)?;
                if let Some(c) = node.input.get(2).filter(|n| !n.is_empty()) {
                    ins.push(self.float_input(c, "input", Some(node))?);
                }
                let o = Op::Gemm {
                    alpha: attr_f(node, "alpha", 1.0),
                    beta: attr_f(node, "beta", 1.0),
                    trans_a: attr_i(node, "transA", 0) != 0,
                    trans_b: attr_i(node, "transB", 0) != 0,
                };
                self.add(node, o, &ins)?
            }
            "MatMul" => self.matmul(node)?,
            "Concat" => {
                let ins: Vec<ValueId> = node
                    .input
                    .iter()
                    .map(|n| self.float_input(n, "input", Some(node)))
                    .collect::<Result<_>>()?;
                let rank = self.g.shape(ins[0]).len();
                let axis = normalize_axis(attr_i(node, "axis", 0), rank)
                    .ok_or_else(|| self.err(node, "axis out of range"))?;
                self.add(node, Op::Concat { axis }, &ins)?
            }
            "Transpose" => {
                let x = x0()?;
                let rank = self.g.shape(x).len();
                let perm = match attr_ints(node, "perm") {
                    Some(p) => p
                        .iter()
                        .map(|&a| {
                            normalize_axis(a, rank)
                                .ok_or_else(|| self.err(node, "perm out of range"))
                        })
                        .collect::<Result<Vec<_>>>()?,
                    None => (0..rank).rev().collect(),
                };
                self.add(node, Op::Transpose { perm }, &[x])?
            }
            "Slice" => self.slice(node)?,
            "Gather" => self.gather(node)?,
            "Reshape" => self.reshape_op(node)?,
            "Flatten" => self.flatten(node)?,
            "Squeeze" | "Unsqueeze" => self.squeeze(node, op == "Squeeze")?,
            "ReduceSum" | "ReduceMean" => self.reduce(node, op == "ReduceSum")?,
            "Clip" => {
                let x = x0()?;
                let (min, max) = if self.opset < 11 {
                    (
                        attr_f(node, "min", f32::NEG_INFINITY),
                        attr_f(node, "max", f32::INFINITY),
                    )
                } else {
                    (
                        self.float_param(node, 1)?.unwrap_or(f32::NEG_INFINITY),
                        self.float_param(node, 2)?.unwrap_or(f32::INFINITY),
                    )
                };
                if min.is_nan() || max.is_nan() || min > max {
                    return Err(self.err(node, format!("invalid bounds [{min}, {max}]")));
                }
                self.add(node, Op::Clip { min, max }, &[x])?
            }
            _ => unreachable!("every SUPPORTED_OPS entry is handled"),
        };
        self.bind(node, v);
        Ok(())
    }

    fn float_inputs(&self, node: &NodeProto, n: usize) -> Result<Vec<ValueId>> {
        if node.input.len() < n {
            return Err(self.err(node, format!("needs {n} inputs, has {}", node.input.len())));
        }
        node.input[..n]
            .iter()
            .map(|name| self.float_input(name, "input", Some(node)))
            .collect()
    }

    fn constant(&mut self, node: &NodeProto) -> Result<()> {
        let sym = if let Some(a) = attr(node, "value") {
            let t =
                a.t.as_ref()
                    .ok_or_else(|| self.err(node, "attribute `value` holds no tensor"))?;
            self.tensor_sym(t, &format!("Constant `{}`", node_label(node)))?
        } else if let Some(a) = attr(node, "value_float") {
            Sym::Float(self.g.scalar(a.f))
        } else if let Some(a) = attr(node, "value_floats") {
            let arr =
                ArrayD::from_shape_vec(IxDyn(&[a.floats.len()]), a.floats.clone()).expect("1-D");
            Sym::Float(self.g.constant(arr))
        } else if let Some(a) = attr(node, "value_int") {
            Sym::Int {
                data: vec![a.i],
                dims: vec![],
            }
        } else if let Some(a) = attr(node, "value_ints") {
            Sym::Int {
                data: a.ints.clone(),
                dims: vec![a.ints.len()],
            }
        } else {
            return Err(self.err(
                node,
                "no supported value attribute (value, value_float(s), value_int(s))",
            ));
        };
        self.env.insert(node.output[0].clone(), sym);
        Ok(())
    }

    fn matmul(&mut self, node: &NodeProto) -> Result<ValueId> {
        let ins = self.float_inputs(node, 2)?;
        let (mut a, mut b) = (ins[0], ins[1]);
        let (ra, rb) = (self.g.shape(a).len(), self.g.shape(b).len());
        if ra == 0 || rb == 0 {
            return Err(self.err(node, "MatMul of a scalar"));
        }
        // Rank-1 operands follow numpy: promoted to a matrix, the added axis removed after.
        if ra == 1 {
            let mut s = self.g.shape(a).clone();
            s.insert(0, Dim::Fixed(1));
            a = self.reshape(node, a, s)?;
        }
        if rb == 1 {
            let mut s = self.g.shape(b).clone();
            s.push(Dim::Fixed(1));
            b = self.reshape(node, b, s)?;
        }
        let mut y = self.add(node, Op::MatMul, &[a, b])?;
        if ra == 1 || rb == 1 {
            let mut s = self.g.shape(y).clone();
            if rb == 1 {
                s.pop();
            }
            if ra == 1 {
                s.remove(s.len() - 1 - usize::from(rb != 1));
            }
            y = self.reshape(node, y, s)?;
        }
        Ok(y)
    }

    fn slice(&mut self, node: &NodeProto) -> Result<ValueId> {
        let x0 = self.float_inputs(node, 1)?[0];
        let rank = self.g.shape(x0).len();
        let (starts, ends, axes, steps) = if self.opset < 10 {
            let starts =
                attr_ints(node, "starts").ok_or_else(|| self.err(node, "missing `starts`"))?;
            let ends = attr_ints(node, "ends").ok_or_else(|| self.err(node, "missing `ends`"))?;
            let axes = attr_ints(node, "axes");
            (starts, ends, axes, None)
        } else {
            let starts = self
                .int_param(node, 1)?
                .ok_or_else(|| self.err(node, "missing `starts`"))?;
            let ends = self
                .int_param(node, 2)?
                .ok_or_else(|| self.err(node, "missing `ends`"))?;
            (
                starts,
                ends,
                self.int_param(node, 3)?,
                self.int_param(node, 4)?,
            )
        };
        let axes = axes.unwrap_or_else(|| (0..starts.len() as i64).collect());
        let steps = steps.unwrap_or_else(|| vec![1; starts.len()]);
        if ends.len() != starts.len() || axes.len() != starts.len() || steps.len() != starts.len() {
            return Err(self.err(node, "starts, ends, axes and steps differ in length"));
        }
        let mut x = x0;
        for k in 0..starts.len() {
            let axis = normalize_axis(axes[k], rank)
                .ok_or_else(|| self.err(node, format!("axis {} out of range", axes[k])))?;
            let step = steps[k];
            if step <= 0 {
                return Err(self.err(
                    node,
                    format!("step {step}: only positive steps are supported"),
                ));
            }
            match self.g.shape(x)[axis] {
                Dim::Batch => {
                    if starts[k] != 0 || ends[k] < SLICE_TO_END || step != 1 {
                        return Err(self.err(
                            node,
                            "slicing the batch axis N is not supported (only the full range)",
                        ));
                    }
                }
                Dim::Fixed(d) => {
                    let clamp = |v: i64| -> usize {
                        let v = if v < 0 { v + d as i64 } else { v };
                        v.clamp(0, d as i64) as usize
                    };
                    let start = clamp(starts[k]);
                    let end = clamp(ends[k]).max(start);
                    if start == 0 && end == d && step == 1 {
                        continue;
                    }
                    x = self.add(
                        node,
                        Op::Slice {
                            axis,
                            start,
                            end,
                            step: step as usize,
                        },
                        &[x],
                    )?;
                }
            }
        }
        Ok(x)
    }

    fn gather(&mut self, node: &NodeProto) -> Result<ValueId> {
        let x = self.float_inputs(node, 1)?[0];
        let rank = self.g.shape(x).len();
        let axis = normalize_axis(attr_i(node, "axis", 0), rank)
            .ok_or_else(|| self.err(node, "axis out of range"))?;
        let name = node
            .input
            .get(1)
            .ok_or_else(|| self.err(node, "missing indices"))?;
        let (data, dims) = match self.lookup(name, Some(node))? {
            Sym::Int { data, dims } => (data.clone(), dims.clone()),
            Sym::Float(_) => {
                return Err(self.err(node, "indices must be a constant integer tensor"));
            }
        };
        if dims.len() > 1 {
            return Err(self.err(node, "only scalar or 1-D constant indices are supported"));
        }
        let d = match self.g.shape(x)[axis] {
            Dim::Fixed(d) => d as i64,
            Dim::Batch => {
                return Err(self.err(node, "gathering along the batch axis N is not supported"));
            }
        };
        let indices =
            data.iter()
                .map(|&i| {
                    let j = if i < 0 { i + d } else { i };
                    (0..d).contains(&j).then_some(j as usize).ok_or_else(|| {
                        self.err(node, format!("index {i} out of range for size {d}"))
                    })
                })
                .collect::<Result<Vec<_>>>()?;
        self.add(
            node,
            Op::Gather {
                axis,
                indices,
                keep_axis: dims.len() == 1,
            },
            &[x],
        )
    }

    fn reshape_op(&mut self, node: &NodeProto) -> Result<ValueId> {
        let x = self.float_inputs(node, 1)?[0];
        let target = self
            .int_param(node, 1)?
            .ok_or_else(|| self.err(node, "missing shape input"))?;
        let allowzero = attr_i(node, "allowzero", 0) != 0;
        let s = self.g.shape(x).clone();
        let in_batch = s.contains(&Dim::Batch);
        let in_prod: usize = s
            .iter()
            .map(|d| if let Dim::Fixed(n) = d { *n } else { 1 })
            .product();
        let mut out: Vec<Option<Dim>> = Vec::with_capacity(target.len());
        for (i, &t) in target.iter().enumerate() {
            out.push(match t {
                0 if !allowzero => Some(
                    *s.get(i)
                        .ok_or_else(|| self.err(node, "0 copies a dimension the input lacks"))?,
                ),
                -1 => None,
                t if t >= 0 => Some(Dim::Fixed(t as usize)),
                t => return Err(self.err(node, format!("invalid target dimension {t}"))),
            });
        }
        let holes = out.iter().filter(|d| d.is_none()).count();
        let out_batch = out.contains(&Some(Dim::Batch));
        let out_prod: usize = out
            .iter()
            .map(|d| if let Some(Dim::Fixed(n)) = d { *n } else { 1 })
            .product();
        let fill = match (holes, in_batch, out_batch) {
            (0, _, _) => None,
            (1, true, false) if out_prod == in_prod => Some(Dim::Batch),
            (1, _, _)
                if out_prod > 0 && in_prod.is_multiple_of(out_prod) && (in_batch == out_batch) =>
            {
                Some(Dim::Fixed(in_prod / out_prod))
            }
            (1, _, _) => {
                return Err(self.err(
                    node,
                    format!(
                        "cannot infer -1 of {target:?} from input {} without knowing N",
                        shape_to_string(&s)
                    ),
                ));
            }
            _ => return Err(self.err(node, "more than one -1 in the target shape")),
        };
        let shape: Shape = out
            .into_iter()
            .map(|d| d.or(fill).expect("filled"))
            .collect();
        if in_batch && !shape.contains(&Dim::Batch) {
            return Err(self.err(
                node,
                format!(
                    "reshapes {} to the fixed shape {target:?}: the model was exported with a fixed batch size; re-export it with a dynamic batch axis",
                    shape_to_string(&s)
                ),
            ));
        }
        self.add(node, Op::Reshape { shape }, &[x])
    }

    fn flatten(&mut self, node: &NodeProto) -> Result<ValueId> {
        let x = self.float_inputs(node, 1)?[0];
        let s = self.g.shape(x).clone();
        let axis = normalize_axis(attr_i(node, "axis", 1), s.len() + 1)
            .ok_or_else(|| self.err(node, "axis out of range"))?;
        let merge = |part: &[Dim]| -> std::result::Result<Dim, ()> {
            let prod: usize = part
                .iter()
                .map(|d| if let Dim::Fixed(n) = d { *n } else { 1 })
                .product();
            match (part.contains(&Dim::Batch), prod) {
                (false, p) => Ok(Dim::Fixed(p)),
                (true, 1) => Ok(Dim::Batch),
                (true, _) => Err(()),
            }
        };
        let (a, b) = (merge(&s[..axis]), merge(&s[axis..]));
        match (a, b) {
            (Ok(a), Ok(b)) => self.reshape(node, x, vec![a, b]),
            _ => Err(self.err(
                node,
                format!(
                    "flattening {} at axis {axis} would mix N with other sizes",
                    shape_to_string(&s)
                ),
            )),
        }
    }

    fn squeeze(&mut self, node: &NodeProto, squeeze: bool) -> Result<ValueId> {
        let x = self.float_inputs(node, 1)?[0];
        let s = self.g.shape(x).clone();
        let axes = if self.opset < 13 {
            attr_ints(node, "axes")
        } else {
            self.int_param(node, 1)?
        };
        let shape = if squeeze {
            let axes: Vec<usize> = match axes {
                Some(a) => a
                    .iter()
                    .map(|&v| {
                        normalize_axis(v, s.len())
                            .ok_or_else(|| self.err(node, format!("axis {v} out of range")))
                    })
                    .collect::<Result<_>>()?,
                None => (0..s.len()).filter(|&i| s[i] == Dim::Fixed(1)).collect(),
            };
            if let Some(&bad) = axes.iter().find(|&&a| s[a] != Dim::Fixed(1)) {
                return Err(self.err(
                    node,
                    format!("axis {bad} of {} is not of size 1", shape_to_string(&s)),
                ));
            }
            s.iter()
                .enumerate()
                .filter(|(i, _)| !axes.contains(i))
                .map(|(_, d)| *d)
                .collect()
        } else {
            let a = axes.ok_or_else(|| self.err(node, "missing axes"))?;
            let rank = s.len() + a.len();
            let mut axes: Vec<usize> = a
                .iter()
                .map(|&v| {
                    normalize_axis(v, rank)
                        .ok_or_else(|| self.err(node, format!("axis {v} out of range")))
                })
                .collect::<Result<_>>()?;
            axes.sort_unstable();
            let mut out = s.clone();
            for a in axes {
                out.insert(a, Dim::Fixed(1));
            }
            out
        };
        self.reshape(node, x, shape)
    }

    fn reduce(&mut self, node: &NodeProto, sum: bool) -> Result<ValueId> {
        let x = self.float_inputs(node, 1)?[0];
        let rank = self.g.shape(x).len();
        let axes_from_input = if sum {
            self.opset >= 13
        } else {
            self.opset >= 18
        };
        let axes = if axes_from_input {
            self.int_param(node, 1)?
        } else {
            attr_ints(node, "axes")
        };
        let keepdims = attr_i(node, "keepdims", 1) != 0;
        let axes: Vec<usize> = match axes {
            Some(a) if !a.is_empty() => a
                .iter()
                .map(|&v| {
                    normalize_axis(v, rank)
                        .ok_or_else(|| self.err(node, format!("axis {v} out of range")))
                })
                .collect::<Result<_>>()?,
            _ if attr_i(node, "noop_with_empty_axes", 0) != 0 => return Ok(x),
            _ => (0..rank).collect(),
        };
        let op = if sum {
            Op::ReduceSum { axes, keepdims }
        } else {
            Op::ReduceMean { axes, keepdims }
        };
        self.add(node, op, &[x])
    }
}
