//! IR → ONNX (opset [`OPSET`]). Backward-only IR ops expand into small groups of
//! standard ONNX ops here, so the IR stays closed under differentiation while
//! ONNX Runtime sees only ops it ships.

use super::{Dim, Graph, Op, ValueDef, ValueId};
use crate::onnx::proto::{
    AttributeProto, GraphProto, ModelProto, NodeProto, TensorProto, ValueInfoProto,
    model_from_graph,
};
pub use crate::onnx::proto::{IR_VERSION, OPSET};

struct Emitter {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    tmp: usize,
}

impl Emitter {
    fn fresh(&mut self, hint: &str) -> String {
        self.tmp += 1;
        format!("{hint}_{}", self.tmp)
    }

    fn node(&mut self, op: &str, inputs: &[&str], output: &str, attrs: Vec<AttributeProto>) {
        self.nodes
            .push(NodeProto::new(op, output, inputs, output, attrs));
    }

    /// A fresh temporary computed by `op`.
    fn tmp(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_ascii_lowercase());
        self.node(op, inputs, &out, attrs);
        out
    }

    fn i64s(&mut self, data: &[i64]) -> String {
        let name = self.fresh("i64");
        self.initializers
            .push(TensorProto::from_i64(&name, &[data.len()], data));
        name
    }

    fn f32_scalar(&mut self, v: f32) -> String {
        let name = self.fresh("f32");
        self.initializers
            .push(TensorProto::from_f32(&name, &[], &[v]));
        name
    }
}

fn onnx_shape(shape: &[Dim]) -> Result<Vec<i64>, String> {
    let batch = shape.iter().filter(|d| **d == Dim::Batch).count();
    if batch > 1 {
        return Err("a reshape target with more than one batch dimension".into());
    }
    Ok(shape
        .iter()
        .map(|d| match d {
            Dim::Batch => -1,
            Dim::Fixed(n) => *n as i64,
        })
        .collect())
}

fn declared(shape: &[Dim]) -> Vec<Option<i64>> {
    shape
        .iter()
        .map(|d| match d {
            Dim::Batch => None,
            Dim::Fixed(n) => Some(*n as i64),
        })
        .collect()
}

/// Writes `g` as an ONNX model, keeping only what the outputs need.
pub fn to_model(g: &Graph, graph_name: &str) -> Result<ModelProto, String> {
    let live = g.live();
    let name = |v: ValueId| -> String {
        match &g.values[v].def {
            ValueDef::Input => g.values[v].name.clone(),
            ValueDef::Const(_) => format!("c{v}"),
            ValueDef::Node(_) => format!("v{v}"),
        }
    };
    let mut e = Emitter {
        nodes: Vec::new(),
        initializers: Vec::new(),
        tmp: 0,
    };
    for (id, v) in g.values.iter().enumerate() {
        if let (true, ValueDef::Const(a)) = (live[id], &v.def) {
            let data: Vec<f32> = a.iter().copied().collect();
            e.initializers
                .push(TensorProto::from_f32(&name(id), a.shape(), &data));
        }
    }
    for node in &g.nodes {
        if !live[node.output] {
            continue;
        }
        let ins: Vec<String> = node.inputs.iter().map(|&i| name(i)).collect();
        let ins: Vec<&str> = ins.iter().map(String::as_str).collect();
        let out = name(node.output);
        emit(&mut e, g, &node.op, &node.inputs, &ins, &out)?;
    }
    let mut outputs = Vec::new();
    for (out_name, v) in &g.outputs {
        // Outputs get their own names through Identity, so an input or a
        // constant can be an output and two outputs can share a value.
        let src = name(*v);
        e.node("Identity", &[&src], out_name, vec![]);
        outputs.push(ValueInfoProto::float_tensor(
            out_name,
            &declared(&g.values[*v].shape),
        ));
    }
    let inputs = g
        .inputs
        .iter()
        .map(|&i| ValueInfoProto::float_tensor(&g.values[i].name, &declared(&g.values[i].shape)))
        .collect();
    Ok(model_from_graph(GraphProto {
        node: e.nodes,
        name: graph_name.into(),
        initializer: e.initializers,
        input: inputs,
        output: outputs,
        ..Default::default()
    }))
}

fn emit(
    e: &mut Emitter,
    g: &Graph,
    op: &Op,
    ids: &[ValueId],
    ins: &[&str],
    out: &str,
) -> Result<(), String> {
    match op {
        Op::Gemm {
            alpha,
            beta,
            trans_a,
            trans_b,
        } => e.node(
            "Gemm",
            ins,
            out,
            vec![
                AttributeProto::float("alpha", *alpha),
                AttributeProto::float("beta", *beta),
                AttributeProto::int("transA", *trans_a as i64),
                AttributeProto::int("transB", *trans_b as i64),
            ],
        ),
        Op::MatMul
        | Op::Add
        | Op::Sub
        | Op::Mul
        | Op::Div
        | Op::Neg
        | Op::Tanh
        | Op::Relu
        | Op::Sigmoid
        | Op::Exp
        | Op::Log
        | Op::Softplus
        | Op::Sign => e.node(op.name(), ins, out, vec![]),
        Op::LeakyRelu { alpha } | Op::Elu { alpha } => e.node(
            op.name(),
            ins,
            out,
            vec![AttributeProto::float("alpha", *alpha)],
        ),
        Op::Concat { axis } => e.node(
            "Concat",
            ins,
            out,
            vec![AttributeProto::int("axis", *axis as i64)],
        ),
        Op::Slice {
            axis,
            start,
            end,
            step,
        } => {
            let s = e.i64s(&[*start as i64]);
            let en = e.i64s(&[*end as i64]);
            let a = e.i64s(&[*axis as i64]);
            let st = e.i64s(&[*step as i64]);
            e.node("Slice", &[ins[0], &s, &en, &a, &st], out, vec![]);
        }
        Op::Gather {
            axis,
            indices,
            keep_axis,
        } => {
            let shape = g.shape(ids[0]);
            if *keep_axis && shape.len() == 2 && *axis == 1 && g.const_value(ids[0]).is_none() {
                // Column selection as a one-hot Gemm: ONNX Runtime's Gather
                // along the last axis copies element by element and is the
                // slower of the two by an order of magnitude at batch 256.
                let Dim::Fixed(d) = shape[1] else {
                    return Err("Gather along N".into());
                };
                let k = indices.len();
                let mut m = vec![0f32; d * k];
                for (j, &i) in indices.iter().enumerate() {
                    m[i * k + j] = 1.0;
                }
                let mname = e.fresh("select");
                e.initializers
                    .push(TensorProto::from_f32(&mname, &[d, k], &m));
                e.node("Gemm", &[ins[0], &mname], out, vec![]);
                return Ok(());
            }
            let idx: Vec<i64> = indices.iter().map(|&i| i as i64).collect();
            let name = e.fresh("idx");
            let dims: &[usize] = if *keep_axis { &[idx.len()] } else { &[] };
            e.initializers
                .push(TensorProto::from_i64(&name, dims, &idx));
            e.node(
                "Gather",
                &[ins[0], &name],
                out,
                vec![AttributeProto::int("axis", *axis as i64)],
            );
        }
        Op::Reshape { shape } => {
            let s = e.i64s(&onnx_shape(shape)?);
            e.node("Reshape", &[ins[0], &s], out, vec![]);
        }
        Op::Transpose { perm } => {
            let p: Vec<i64> = perm.iter().map(|&p| p as i64).collect();
            e.node(
                "Transpose",
                ins,
                out,
                vec![AttributeProto::ints("perm", &p)],
            );
        }
        Op::ReduceSum { axes, keepdims } => {
            if axes.is_empty() {
                e.node("Identity", ins, out, vec![]);
            } else {
                let a: Vec<i64> = axes.iter().map(|&a| a as i64).collect();
                let an = e.i64s(&a);
                e.node(
                    "ReduceSum",
                    &[ins[0], &an],
                    out,
                    vec![AttributeProto::int("keepdims", *keepdims as i64)],
                );
            }
        }
        Op::ReduceMean { axes, keepdims } => {
            if axes.is_empty() {
                e.node("Identity", ins, out, vec![]);
            } else {
                let a: Vec<i64> = axes.iter().map(|&a| a as i64).collect();
                e.node(
                    "ReduceMean",
                    ins,
                    out,
                    vec![
                        AttributeProto::ints("axes", &a),
                        AttributeProto::int("keepdims", *keepdims as i64),
                    ],
                );
            }
        }
        Op::Clip { min, max } => {
            let lo = if min.is_finite() {
                e.f32_scalar(*min)
            } else {
                String::new()
            };
            let hi = if max.is_finite() {
                e.f32_scalar(*max)
            } else {
                String::new()
            };
            e.node("Clip", &[ins[0], &lo, &hi], out, vec![]);
        }
        Op::ReluGrad | Op::LeakyReluGrad { .. } | Op::EluGrad { .. } => {
            let zero = e.f32_scalar(0.0);
            let pos = e.tmp("Greater", &[ins[1], &zero], vec![]);
            let other = match op {
                Op::ReluGrad => zero.clone(),
                Op::LeakyReluGrad { alpha } => {
                    let a = e.f32_scalar(*alpha);
                    e.tmp("Mul", &[ins[0], &a], vec![])
                }
                Op::EluGrad { alpha } => {
                    let a = e.f32_scalar(*alpha);
                    let ya = e.tmp("Add", &[ins[2], &a], vec![]);
                    e.tmp("Mul", &[ins[0], &ya], vec![])
                }
                _ => unreachable!(),
            };
            e.node("Where", &[&pos, ins[0], &other], out, vec![]);
        }
        Op::ClipGrad => {
            let inside = e.tmp("Equal", &[ins[1], ins[2]], vec![]);
            let zero = e.f32_scalar(0.0);
            e.node("Where", &[&inside, ins[0], &zero], out, vec![]);
        }
        Op::ExpandLike => {
            let shape = e.tmp("Shape", &[ins[1]], vec![]);
            e.node("Expand", &[ins[0], &shape], out, vec![]);
        }
        Op::ScatterAxis {
            axis,
            indices,
            size,
        } => {
            let rank = g.shape(ids[0]).len();
            let len = indices.len();
            if len > 0 && indices.windows(2).all(|w| w[1] == w[0] + 1) {
                // A contiguous run (the adjoint of a step-1 Slice): zero padding.
                let mut pads = vec![0i64; 2 * rank];
                pads[*axis] = indices[0] as i64;
                pads[rank + *axis] = (*size - indices[len - 1] - 1) as i64;
                let p = e.i64s(&pads);
                e.node("Pad", &[ins[0], &p], out, vec![]);
                return Ok(());
            }
            // One-hot matrix M [len, size]: x ⋅ M places slice j at indices[j]
            // (and sums repeated indices), along the last axis.
            let mut m = vec![0f32; len * size];
            for (j, &i) in indices.iter().enumerate() {
                m[j * size + i] += 1.0;
            }
            let mname = e.fresh("onehot");
            e.initializers
                .push(TensorProto::from_f32(&mname, &[len, *size], &m));
            if rank == 2 && *axis == 1 {
                e.node("Gemm", &[ins[0], &mname], out, vec![]);
            } else if *axis == rank - 1 {
                e.node("MatMul", &[ins[0], &mname], out, vec![]);
            } else {
                let mut perm: Vec<i64> = (0..rank as i64).collect();
                perm.swap(*axis, rank - 1);
                let t = e.tmp(
                    "Transpose",
                    &[ins[0]],
                    vec![AttributeProto::ints("perm", &perm)],
                );
                let mm = e.tmp("MatMul", &[&t, &mname], vec![]);
                e.node(
                    "Transpose",
                    &[&mm],
                    out,
                    vec![AttributeProto::ints("perm", &perm)],
                );
            }
        }
    }
    Ok(())
}
