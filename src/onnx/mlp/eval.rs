//! A small f64 interpreter of exactly the ops the writers emit, for
//! tests: an oracle independent of ONNX Runtime that checks the graphs'
//! wiring (names, attribute values, initializer layout) against
//! [`Mlp::forward_f64`].

use std::collections::HashMap;

use crate::onnx::proto::{GraphProto, ModelProto};

/// A dense tensor: shape and row-major values.
#[derive(Clone, Debug)]
pub struct T {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl T {
    pub fn matrix(rows: usize, cols: usize, data: Vec<f64>) -> T {
        assert_eq!(rows * cols, data.len());
        T {
            shape: vec![rows, cols],
            data,
        }
    }

    /// Row `r` of a rank-2 tensor.
    pub fn row(&self, r: usize) -> &[f64] {
        let c = self.shape[1];
        &self.data[r * c..(r + 1) * c]
    }
}

fn attr_i(n: &crate::onnx::proto::NodeProto, name: &str, default: i64) -> i64 {
    n.attribute
        .iter()
        .find(|a| a.name == name)
        .map_or(default, |a| a.i)
}

/// Broadcasts `b` (rank 0, 1 or equal shape) against rank-2 `a`.
fn binary(a: &T, b: &T, f: impl Fn(f64, f64) -> f64) -> T {
    let cols = a.shape[1];
    let data = a
        .data
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            let y = match b.shape.len() {
                0 => b.data[0],
                1 => b.data[i % cols],
                _ => b.data[i],
            };
            f(x, y)
        })
        .collect();
    T {
        shape: a.shape.clone(),
        data,
    }
}

/// Runs `model` on named inputs; returns every graph output by name.
pub fn run(model: &ModelProto, inputs: &[(&str, T)]) -> HashMap<String, T> {
    let g: &GraphProto = model.graph.as_ref().expect("graph");
    let mut env: HashMap<String, T> = HashMap::new();
    for init in &g.initializer {
        let data = if init.data_type == crate::onnx::proto::data_type::INT64 {
            init.to_i64()
                .unwrap()
                .into_iter()
                .map(|v| v as f64)
                .collect()
        } else {
            init.to_f32().unwrap().into_iter().map(f64::from).collect()
        };
        let shape = init.dims.iter().map(|&d| d as usize).collect();
        env.insert(init.name.clone(), T { shape, data });
    }
    for (name, t) in inputs {
        env.insert(name.to_string(), t.clone());
    }
    for n in &g.node {
        let x = |i: usize| -> &T {
            env.get(&n.input[i])
                .unwrap_or_else(|| panic!("node {} reads undefined `{}`", n.name, n.input[i]))
        };
        let out = match n.op_type.as_str() {
            "Sub" => binary(x(0), x(1), |a, b| a - b),
            "Div" => binary(x(0), x(1), |a, b| a / b),
            "Clip" => {
                let (lo, hi) = (x(1).data[0], x(2).data[0]);
                binary(x(0), x(1), |a, _| a.clamp(lo, hi))
            }
            "Tanh" => binary(x(0), x(0), |a, _| a.tanh()),
            "Relu" => binary(x(0), x(0), |a, _| a.max(0.0)),
            "Gemm" => {
                assert_eq!(attr_i(n, "transB", 0), 1, "writer uses transB = 1");
                assert_eq!(attr_i(n, "transA", 0), 0);
                let (a, w, b) = (x(0), x(1), x(2));
                let (rows, k) = (a.shape[0], a.shape[1]);
                let (out, kw) = (w.shape[0], w.shape[1]);
                assert_eq!(k, kw, "Gemm inner size in {}", n.name);
                let mut data = vec![0.0; rows * out];
                for r in 0..rows {
                    for o in 0..out {
                        data[r * out + o] = b.data[o]
                            + (0..k)
                                .map(|j| a.data[r * k + j] * w.data[o * k + j])
                                .sum::<f64>();
                    }
                }
                T::matrix(rows, out, data)
            }
            "Concat" => {
                assert_eq!(attr_i(n, "axis", 0), 1);
                let parts: Vec<&T> = (0..n.input.len()).map(x).collect();
                let rows = parts[0].shape[0];
                let cols: usize = parts.iter().map(|p| p.shape[1]).sum();
                let mut data = Vec::with_capacity(rows * cols);
                for r in 0..rows {
                    for p in &parts {
                        data.extend_from_slice(p.row(r));
                    }
                }
                T::matrix(rows, cols, data)
            }
            "Slice" => {
                let (d, s, e, ax) = (x(0), x(1).data[0], x(2).data[0], x(3).data[0]);
                assert_eq!(ax, 1.0);
                let (s, e) = (s as usize, e as usize);
                let rows = d.shape[0];
                let data = (0..rows).flat_map(|r| d.row(r)[s..e].to_vec()).collect();
                T::matrix(rows, e - s, data)
            }
            op => panic!("eval: op {op} not emitted by the writers"),
        };
        assert_eq!(n.output.len(), 1);
        env.insert(n.output[0].clone(), out);
    }
    g.output
        .iter()
        .map(|o| (o.name.clone(), env[&o.name].clone()))
        .collect()
}
