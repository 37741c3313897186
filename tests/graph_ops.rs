//! Every supported ONNX op, differentiated by `graph::autodiff`, checked
//! against two oracles that share nothing with the differentiator:
//!
//! 1. central finite differences of the forward graph (f32, step 1e-2):
//!    tolerance `2e-3 · max(1, |g|)` absolute per entry;
//! 2. a hand-written f64 derivative of the same function: tolerance
//!    `1e-4 · max(1, |g|)` per entry (f32 rounding only).
//!
//! Each case runs on both executors, ONNX Runtime (the exported model) and
//! the native one (`exec::Plan` on the IR), against both oracles with the
//! same tolerances; the two executors also agree within `1e-5` relative.
//!
//! Each case is an ONNX model built from protobuf messages (so the importer
//! sees real ONNX, with the opset's own parameter encoding), reduced to a
//! scalar `J = Σ out ⊙ C` with a fixed random `C`, so every output entry
//! matters to the gradient.

// Index loops mirror the formulas of the hand-written references.
#![allow(clippy::needless_range_loop)]

use std::path::Path;

use dmat::exec::Plan;
use dmat::graph::{Dim, Graph, Op, autodiff, export, import};
use dmat::onnx::proto::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto,
    ValueInfoProto,
};
use dmat::ort_library::init_runtime_library;
use dmat::session::Net;
use ndarray::{ArrayD, IxDyn};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const BATCH: usize = 3;

/// `(x, C) -> (J, ∂J/∂x)` in f64, written by hand per op.
type Reference = Box<dyn Fn(&[f64], &ArrayD<f64>) -> (f64, Vec<f64>)>;

fn node(op: &str, inputs: &[&str], output: &str, attrs: Vec<AttributeProto>) -> NodeProto {
    NodeProto::new(op, &format!("{op}_node"), inputs, output, attrs)
}

fn ai(name: &str, v: i64) -> AttributeProto {
    AttributeProto::int(name, v)
}
fn af(name: &str, v: f32) -> AttributeProto {
    AttributeProto::float(name, v)
}
fn aints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto::ints(name, v)
}
fn at(name: &str, t: TensorProto) -> AttributeProto {
    AttributeProto::tensor(name, t)
}

fn model(opset: i64, in_dim: usize, nodes: Vec<NodeProto>, inits: Vec<TensorProto>) -> ModelProto {
    ModelProto {
        ir_version: 8,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: opset,
        }],
        graph: Some(GraphProto {
            node: nodes,
            name: "case".into(),
            initializer: inits,
            input: vec![ValueInfoProto::float_tensor(
                "x",
                &[None, Some(in_dim as i64)],
            )],
            output: vec![ValueInfoProto::float_tensor("out", &[])],
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn rand_vec(rng: &mut ChaCha8Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

/// One op under test: the ONNX model, the input range, and the f64 reference
/// `(x, C) -> (J, ∂J/∂x)`, with `x` as `[BATCH, in_dim]` row-major.
struct Case {
    name: &'static str,
    model: ModelProto,
    in_dim: usize,
    lo: f32,
    hi: f32,
    reference: Reference,
}

/// One executor of a case's graph: outputs as flat row-major vectors.
enum Exec {
    Ort(Net),
    Native(Graph, Option<Plan>),
}

impl Exec {
    fn new(native: bool, g: &Graph, name: &str) -> Exec {
        if native {
            Exec::Native(g.clone(), None)
        } else {
            let model = export::to_model(g, name).unwrap();
            Exec::Ort(Net::from_model(&model, name, 1).expect("ONNX Runtime session"))
        }
    }

    fn label(&self) -> &'static str {
        match self {
            Exec::Ort(_) => "ort",
            Exec::Native(..) => "native",
        }
    }

    fn run(&mut self, x: &ArrayD<f32>) -> Vec<Vec<f32>> {
        match self {
            Exec::Ort(net) => net
                .run(&[x.view()])
                .expect("run")
                .into_iter()
                .map(|o| o.iter().copied().collect())
                .collect(),
            Exec::Native(g, plan) => {
                let n = x.shape()[0];
                if plan.as_ref().is_none_or(|p| p.batch() != n) {
                    *plan = Some(Plan::new(g, n, &[]).expect("native plan"));
                }
                let p = plan.as_mut().expect("planned");
                p.set_input(0, x.as_slice().unwrap()).unwrap();
                p.run_all();
                (0..g.outputs.len()).map(|k| p.output(k).to_vec()).collect()
            }
        }
    }
}

/// Builds forward (J) and gradient (J, ∂J/∂x) graphs for a case.
fn objective(case: &Case, c: &ArrayD<f32>) -> (Graph, Graph, Vec<usize>) {
    let g0 =
        import::import_model(&case.model, Path::new(case.name), &[case.in_dim]).expect("import");
    let out = g0.outputs[0].1;
    let out_shape: Vec<usize> = g0
        .shape(out)
        .iter()
        .map(|d| if let Dim::Fixed(n) = d { *n } else { 1 })
        .collect();
    let mut g = Graph::new();
    let x = g.input("x", vec![Dim::Batch, Dim::Fixed(case.in_dim)]);
    let mut consts = Default::default();
    let y = g.inline(&g0, &[x], &mut consts).expect("inline")[0];
    let cv = g.constant(c.clone().into_shape_with_order(IxDyn(&out_shape)).unwrap());
    let prod = g.add(Op::Mul, &[y, cv]).unwrap();
    let rank = g.shape(prod).len();
    let j = g
        .add(
            Op::ReduceSum {
                axes: (0..rank).collect(),
                keepdims: false,
            },
            &[prod],
        )
        .unwrap();
    let mut fwd = g.clone();
    fwd.output("J", j);
    let grad = autodiff::gradient(&mut g, j, &[x]).expect("gradient")[0];
    g.output("J", j);
    g.output("grad", grad);
    (fwd, g, out_shape)
}

fn run_case(case: &Case) {
    let ort = run_case_on(case, false);
    let native = run_case_on(case, true);
    for (k, (a, b)) in ort.iter().zip(&native).enumerate() {
        for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 * x.abs().max(y.abs()).max(1.0),
                "{}: output {k}[{i}]: ONNX Runtime {x}, native {y}",
                case.name
            );
        }
    }
}

/// Runs a case on one executor against both oracles; returns `(J, ∂J/∂x)`.
fn run_case_on(case: &Case, native: bool) -> Vec<Vec<f32>> {
    init_runtime_library(None).expect("ONNX Runtime (run scripts/setup.sh)");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let g0 =
        import::import_model(&case.model, Path::new(case.name), &[case.in_dim]).expect("import");
    let out_shape: Vec<usize> = g0
        .shape(g0.outputs[0].1)
        .iter()
        .map(|d| if let Dim::Fixed(n) = d { *n } else { BATCH })
        .collect();
    let mut c_shape = out_shape.clone();
    if let Some(pos) = g0
        .shape(g0.outputs[0].1)
        .iter()
        .position(|d| *d == Dim::Batch)
    {
        c_shape[pos] = 1;
    }
    let n_c: usize = c_shape.iter().product();
    let c = ArrayD::from_shape_vec(IxDyn(&c_shape), rand_vec(&mut rng, n_c, -1.0, 1.0)).unwrap();
    let (fwd, grad_graph, _) = objective(case, &c);
    let mut fwd = Exec::new(native, &fwd, case.name);
    let mut grad = Exec::new(native, &grad_graph, case.name);
    let name = format!("{} ({})", case.name, fwd.label());
    let name = name.as_str();

    let n = BATCH * case.in_dim;
    let xv = rand_vec(&mut rng, n, case.lo, case.hi);
    let x = ArrayD::from_shape_vec(IxDyn(&[BATCH, case.in_dim]), xv.clone()).unwrap();
    let outs = grad.run(&x);
    let (j, g) = (outs[0][0], outs[1].clone());
    assert_eq!(outs[0].len(), 1, "{name}: J is a scalar");
    assert_eq!(g.len(), BATCH * case.in_dim, "{name}: gradient shape");

    // Oracle 2: hand-written f64 derivative.
    let xd: Vec<f64> = xv.iter().map(|&v| v as f64).collect();
    let cd = c.mapv(|v| v as f64);
    let (j_ref, g_ref) = (case.reference)(&xd, &cd);
    assert!(
        (j as f64 - j_ref).abs() <= 1e-4 * j_ref.abs().max(1.0),
        "{}: objective {j} vs f64 reference {j_ref}",
        name
    );
    for (i, (&a, &r)) in g.iter().zip(&g_ref).enumerate() {
        assert!(
            (a as f64 - r).abs() <= 1e-4 * r.abs().max(1.0),
            "{}: ∂J/∂x[{i}] = {a}, f64 reference {r}",
            name
        );
    }

    // Oracle 1: central finite differences through the same executor.
    let h = 1e-2f32;
    for i in 0..n {
        let mut eval = |delta: f32| -> f64 {
            let mut xp = xv.clone();
            xp[i] += delta;
            let xa = ArrayD::from_shape_vec(IxDyn(&[BATCH, case.in_dim]), xp).unwrap();
            fwd.run(&xa)[0][0] as f64
        };
        let fd = (eval(h) - eval(-h)) / (2.0 * h as f64);
        let a = g[i] as f64;
        assert!(
            (a - fd).abs() <= 2e-3 * a.abs().max(1.0),
            "{}: ∂J/∂x[{i}] = {a}, finite difference {fd}",
            name
        );
    }
    outs
}

// ---- f64 reference helpers --------------------------------------------------

/// Elementwise op: J = Σ C_j f(x_bj), ∂J/∂x_bj = C_j f'(x_bj), C of shape [1, d].
fn elementwise(f: fn(f64) -> f64, df: fn(f64) -> f64) -> Reference {
    Box::new(move |x, c| {
        let d = c.len();
        let cs: Vec<f64> = c.iter().copied().collect();
        let j = x.iter().enumerate().map(|(k, &v)| cs[k % d] * f(v)).sum();
        let g = x
            .iter()
            .enumerate()
            .map(|(k, &v)| cs[k % d] * df(v))
            .collect();
        (j, g)
    })
}

fn unary_case(
    name: &'static str,
    op: &str,
    attrs: Vec<AttributeProto>,
    lo: f32,
    hi: f32,
    f: fn(f64) -> f64,
    df: fn(f64) -> f64,
) -> Case {
    Case {
        name,
        model: model(17, 5, vec![node(op, &["x"], "out", attrs)], vec![]),
        in_dim: 5,
        lo,
        hi,
        reference: elementwise(f, df),
    }
}

fn sigmoid(v: f64) -> f64 {
    1.0 / (1.0 + (-v).exp())
}

#[test]
fn unary_ops() {
    let cases = vec![
        unary_case("Neg", "Neg", vec![], -2.0, 2.0, |v| -v, |_| -1.0),
        unary_case("Tanh", "Tanh", vec![], -2.0, 2.0, f64::tanh, |v| {
            1.0 - v.tanh().powi(2)
        }),
        unary_case("Sigmoid", "Sigmoid", vec![], -3.0, 3.0, sigmoid, |v| {
            sigmoid(v) * (1.0 - sigmoid(v))
        }),
        unary_case("Exp", "Exp", vec![], -1.0, 1.0, f64::exp, f64::exp),
        unary_case("Log", "Log", vec![], 0.5, 3.0, f64::ln, |v| 1.0 / v),
        unary_case(
            "Softplus",
            "Softplus",
            vec![],
            -3.0,
            3.0,
            |v| v.exp().ln_1p(),
            sigmoid,
        ),
        unary_case("Identity", "Identity", vec![], -2.0, 2.0, |v| v, |_| 1.0),
        // Kinks: inputs kept away from 0 by sampling |x| in [0.1, 2] with random sign below.
        unary_case(
            "Relu",
            "Relu",
            vec![],
            0.1,
            2.0,
            |v| v.max(0.0),
            |v| if v > 0.0 { 1.0 } else { 0.0 },
        ),
        unary_case(
            "LeakyRelu",
            "LeakyRelu",
            vec![af("alpha", 0.2)],
            0.1,
            2.0,
            |v| if v > 0.0 { v } else { 0.2 * v },
            |v| if v > 0.0 { 1.0 } else { 0.2 },
        ),
        unary_case(
            "Elu",
            "Elu",
            vec![af("alpha", 0.7)],
            0.1,
            2.0,
            |v| if v > 0.0 { v } else { 0.7 * (v.exp() - 1.0) },
            |v| if v > 0.0 { 1.0 } else { 0.7 * v.exp() },
        ),
    ];
    for case in &cases {
        run_case(case);
    }
}

/// The kinked activations, on the negative side too.
#[test]
fn kinked_ops_negative_side() {
    let cases = vec![
        unary_case(
            "Relu-neg",
            "Relu",
            vec![],
            -2.0,
            -0.1,
            |v| v.max(0.0),
            |v| if v > 0.0 { 1.0 } else { 0.0 },
        ),
        unary_case(
            "LeakyRelu-neg",
            "LeakyRelu",
            vec![af("alpha", 0.2)],
            -2.0,
            -0.1,
            |v| if v > 0.0 { v } else { 0.2 * v },
            |v| if v > 0.0 { 1.0 } else { 0.2 },
        ),
        unary_case(
            "Elu-neg",
            "Elu",
            vec![af("alpha", 0.7)],
            -2.0,
            -0.1,
            |v| if v > 0.0 { v } else { 0.7 * (v.exp() - 1.0) },
            |v| if v > 0.0 { 1.0 } else { 0.7 * v.exp() },
        ),
    ];
    for case in &cases {
        run_case(case);
    }
}

#[test]
fn clip_opset_11_inputs_and_opset_6_attributes() {
    // Inputs in [-2, 2], bounds ±0.8: both the clipped and the passing regions, kinks avoided by the seed.
    let f = |v: f64| v.clamp(-0.8, 0.8);
    let df = |v: f64| if (-0.8..=0.8).contains(&v) { 1.0 } else { 0.0 };
    let m17 = model(
        17,
        5,
        vec![node("Clip", &["x", "lo", "hi"], "out", vec![])],
        vec![
            TensorProto::from_f32("lo", &[], &[-0.8]),
            TensorProto::from_f32("hi", &[], &[0.8]),
        ],
    );
    let m6 = model(
        6,
        5,
        vec![node(
            "Clip",
            &["x"],
            "out",
            vec![af("min", -0.8), af("max", 0.8)],
        )],
        vec![],
    );
    for (name, m) in [("Clip-11", m17), ("Clip-6", m6)] {
        run_case(&Case {
            name,
            model: m,
            in_dim: 5,
            lo: -2.0,
            hi: 2.0,
            reference: elementwise(f, df),
        });
    }
}

/// Binary ops against a constant row `k` ([1, 4], broadcast over N), on both sides.
#[test]
fn binary_ops_broadcast() {
    let k = [0.5f32, -1.5, 2.0, 0.75];
    let kd: Vec<f64> = k.iter().map(|&v| v as f64).collect();
    type F = fn(f64, f64) -> f64;
    let ops: Vec<(&'static str, &'static str, bool, F, F)> = vec![
        ("Add-xk", "Add", false, |x, k| x + k, |_, _| 1.0),
        ("Add-kx", "Add", true, |x, k| k + x, |_, _| 1.0),
        ("Sub-xk", "Sub", false, |x, k| x - k, |_, _| 1.0),
        ("Sub-kx", "Sub", true, |x, k| k - x, |_, _| -1.0),
        ("Mul-xk", "Mul", false, |x, k| x * k, |_, k| k),
        ("Mul-kx", "Mul", true, |x, k| k * x, |_, k| k),
        ("Div-xk", "Div", false, |x, k| x / k, |_, k| 1.0 / k),
        ("Div-kx", "Div", true, |x, k| k / x, |x, k| -k / (x * x)),
    ];
    for (name, op, swap, f, df) in ops {
        let ins: [&str; 2] = if swap { ["k", "x"] } else { ["x", "k"] };
        let m = model(
            17,
            4,
            vec![node(op, &ins, "out", vec![])],
            vec![TensorProto::from_f32("k", &[1, 4], &k)],
        );
        let kd = kd.clone();
        run_case(&Case {
            name,
            model: m,
            in_dim: 4,
            lo: 0.5,
            hi: 2.0,
            reference: Box::new(move |x, c| {
                let cs: Vec<f64> = c.iter().copied().collect();
                let j = x
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| cs[i % 4] * f(v, kd[i % 4]))
                    .sum();
                let g = x
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| cs[i % 4] * df(v, kd[i % 4]))
                    .collect();
                (j, g)
            }),
        });
    }
}

/// x · x, x / x-shaped expressions: both operands depend on the input, and
/// the broadcast operand is the differentiated one (Unsqueeze to [N,1,4]
/// against a [3,4] constant: the gradient must sum over the broadcast axis).
#[test]
fn binary_ops_both_sides_and_reduction_of_broadcast() {
    let m = model(17, 4, vec![node("Mul", &["x", "x"], "out", vec![])], vec![]);
    run_case(&Case {
        name: "Mul-xx",
        model: m,
        in_dim: 4,
        lo: -2.0,
        hi: 2.0,
        reference: Box::new(|x, c| {
            let cs: Vec<f64> = c.iter().copied().collect();
            let j = x.iter().enumerate().map(|(i, &v)| cs[i % 4] * v * v).sum();
            let g = x
                .iter()
                .enumerate()
                .map(|(i, &v)| cs[i % 4] * 2.0 * v)
                .collect();
            (j, g)
        }),
    });
    let k: Vec<f32> = (0..12).map(|i| 0.5 + i as f32 * 0.1).collect();
    let kd: Vec<f64> = k.iter().map(|&v| v as f64).collect();
    let m = model(
        17,
        4,
        vec![
            node("Unsqueeze", &["x", "ax"], "u", vec![]),
            node("Div", &["k", "u"], "out", vec![]),
        ],
        vec![
            TensorProto::from_i64("ax", &[1], &[1]),
            TensorProto::from_f32("k", &[3, 4], &k),
        ],
    );
    run_case(&Case {
        name: "Div-broadcast-denominator",
        model: m,
        in_dim: 4,
        lo: 0.5,
        hi: 2.0,
        reference: Box::new(move |x, c| {
            // out[b, r, j] = k[r, j] / x[b, j]; C is [1, 3, 4].
            let cs: Vec<f64> = c.iter().copied().collect();
            let mut j = 0.0;
            let mut g = vec![0.0; x.len()];
            for b in 0..BATCH {
                for r in 0..3 {
                    for col in 0..4 {
                        let xv = x[b * 4 + col];
                        let kv = kd[r * 4 + col];
                        j += cs[r * 4 + col] * kv / xv;
                        g[b * 4 + col] += -cs[r * 4 + col] * kv / (xv * xv);
                    }
                }
            }
            (j, g)
        }),
    });
}

fn mat(rng: &mut ChaCha8Rng, r: usize, c: usize) -> Vec<f32> {
    rand_vec(rng, r * c, -1.0, 1.0)
}

/// out = x·W (+ b), W given as [in, out] (`w_t = false`) or [out, in].
fn linear_ref(
    w: Vec<f64>,
    b: Vec<f64>,
    din: usize,
    dout: usize,
    w_is_out_in: bool,
    alpha: f64,
    beta: f64,
) -> Reference {
    Box::new(move |x, c| {
        let cs: Vec<f64> = c.iter().copied().collect();
        let wv = |i: usize, o: usize| {
            if w_is_out_in {
                w[o * din + i]
            } else {
                w[i * dout + o]
            }
        };
        let mut j = 0.0;
        let mut g = vec![0.0; x.len()];
        for bi in 0..BATCH {
            for o in 0..dout {
                let mut s = beta * b.get(o).copied().unwrap_or(0.0);
                for i in 0..din {
                    s += alpha * x[bi * din + i] * wv(i, o);
                }
                j += cs[o] * s;
                for i in 0..din {
                    g[bi * din + i] += cs[o] * alpha * wv(i, o);
                }
            }
        }
        (j, g)
    })
}

#[test]
fn gemm_matmul() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (din, dout) = (5, 3);
    let w_oi = mat(&mut rng, dout, din);
    let w_io = mat(&mut rng, din, dout);
    let b = rand_vec(&mut rng, dout, -1.0, 1.0);
    let f64v = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    let gemm_t = model(
        17,
        din,
        vec![node(
            "Gemm",
            &["x", "w", "b"],
            "out",
            vec![ai("transB", 1), af("alpha", 0.5), af("beta", 2.0)],
        )],
        vec![
            TensorProto::from_f32("w", &[dout, din], &w_oi),
            TensorProto::from_f32("b", &[dout], &b),
        ],
    );
    run_case(&Case {
        name: "Gemm-transB",
        model: gemm_t,
        in_dim: din,
        lo: -1.0,
        hi: 1.0,
        reference: linear_ref(f64v(&w_oi), f64v(&b), din, dout, true, 0.5, 2.0),
    });
    let gemm = model(
        17,
        din,
        vec![node("Gemm", &["x", "w"], "out", vec![])],
        vec![TensorProto::from_f32("w", &[din, dout], &w_io)],
    );
    run_case(&Case {
        name: "Gemm-plain",
        model: gemm,
        in_dim: din,
        lo: -1.0,
        hi: 1.0,
        reference: linear_ref(f64v(&w_io), vec![], din, dout, false, 1.0, 1.0),
    });
    // transA: x^T is [din, N]; compute (x^T)^T W via a Transpose first so the output keeps N.
    let gemm_ta = model(
        17,
        din,
        vec![
            node("Transpose", &["x"], "xt", vec![aints("perm", &[1, 0])]),
            node("Gemm", &["xt", "w", "b"], "out", vec![ai("transA", 1)]),
        ],
        vec![
            TensorProto::from_f32("w", &[din, dout], &w_io),
            TensorProto::from_f32("b", &[1, dout], &b),
        ],
    );
    run_case(&Case {
        name: "Gemm-transA+Transpose",
        model: gemm_ta,
        in_dim: din,
        lo: -1.0,
        hi: 1.0,
        reference: linear_ref(f64v(&w_io), f64v(&b), din, dout, false, 1.0, 1.0),
    });
    let mm = model(
        17,
        din,
        vec![node("MatMul", &["x", "w"], "out", vec![])],
        vec![TensorProto::from_f32("w", &[din, dout], &w_io)],
    );
    run_case(&Case {
        name: "MatMul",
        model: mm,
        in_dim: din,
        lo: -1.0,
        hi: 1.0,
        reference: linear_ref(f64v(&w_io), vec![], din, dout, false, 1.0, 1.0),
    });
    // Matrix-vector: rank-1 right operand.
    let v = rand_vec(&mut rng, din, -1.0, 1.0);
    let mv = model(
        17,
        din,
        vec![node("MatMul", &["x", "v"], "out", vec![])],
        vec![TensorProto::from_f32("v", &[din], &v)],
    );
    run_case(&Case {
        name: "MatMul-vector",
        model: mv,
        in_dim: din,
        lo: -1.0,
        hi: 1.0,
        reference: linear_ref(f64v(&v), vec![], din, 1, false, 1.0, 1.0),
    });
}

/// Shape ops: out is a re-indexing of x; J = Σ C ⊙ out, so ∂J/∂x[src] = Σ C[dst] over the dsts reading src.
fn reindex_ref(map: Vec<usize>, in_dim: usize) -> Reference {
    // `map[k]` = the input column that output entry k (per sample, row-major) reads.
    Box::new(move |x, c| {
        let cs: Vec<f64> = c.iter().copied().collect();
        let mut j = 0.0;
        let mut g = vec![0.0; x.len()];
        for b in 0..BATCH {
            for (k, &src) in map.iter().enumerate() {
                j += cs[k] * x[b * in_dim + src];
                g[b * in_dim + src] += cs[k];
            }
        }
        (j, g)
    })
}

#[test]
fn shape_ops() {
    let d = 6;
    let i64t = |n: &str, v: &[i64]| TensorProto::from_i64(n, &[v.len()], v);
    let cases = vec![
        Case {
            name: "Slice-13-step2",
            model: model(
                17,
                d,
                vec![node("Slice", &["x", "s", "e", "a", "st"], "out", vec![])],
                vec![
                    i64t("s", &[1]),
                    i64t("e", &[6]),
                    i64t("a", &[1]),
                    i64t("st", &[2]),
                ],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref(vec![1, 3, 5], d),
        },
        Case {
            name: "Slice-negative-and-batch-full",
            model: model(
                17,
                d,
                vec![node("Slice", &["x", "s", "e", "a"], "out", vec![])],
                vec![
                    i64t("s", &[0, -4]),
                    i64t("e", &[i64::MAX, -1]),
                    i64t("a", &[0, 1]),
                ],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref(vec![2, 3, 4], d),
        },
        Case {
            name: "Slice-opset9-attributes",
            model: model(
                9,
                d,
                vec![node(
                    "Slice",
                    &["x"],
                    "out",
                    vec![
                        aints("starts", &[2]),
                        aints("ends", &[5]),
                        aints("axes", &[1]),
                    ],
                )],
                vec![],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref(vec![2, 3, 4], d),
        },
        Case {
            name: "Gather-1d-repeated",
            model: model(
                17,
                d,
                vec![node("Gather", &["x", "i"], "out", vec![ai("axis", 1)])],
                vec![i64t("i", &[4, 0, 4, -1])],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref(vec![4, 0, 4, 5], d),
        },
        Case {
            name: "Gather-scalar",
            model: model(
                17,
                d,
                vec![node("Gather", &["x", "i"], "out", vec![ai("axis", 1)])],
                vec![TensorProto::from_i64("i", &[], &[3])],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref(vec![3], d),
        },
        Case {
            name: "Concat-x-slice",
            model: model(
                17,
                d,
                vec![
                    node("Slice", &["x", "s", "e", "a"], "p", vec![]),
                    node("Concat", &["p", "x"], "out", vec![ai("axis", -1)]),
                ],
                vec![i64t("s", &[1]), i64t("e", &[3]), i64t("a", &[1])],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref(vec![1, 2, 0, 1, 2, 3, 4, 5], d),
        },
        Case {
            name: "Reshape-Transpose-Flatten",
            // [N,6] -> [N,2,3] -> [N,3,2] -> Flatten -> [N,6]: out[k] for k = (r,c) in [3,2] reads x[c*3 + r].
            model: model(
                17,
                d,
                vec![
                    node("Reshape", &["x", "shape"], "r", vec![]),
                    node("Transpose", &["r"], "t", vec![aints("perm", &[0, 2, 1])]),
                    node("Flatten", &["t"], "out", vec![ai("axis", 1)]),
                ],
                vec![i64t("shape", &[0, 2, -1])],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref(vec![0, 3, 1, 4, 2, 5], d),
        },
        Case {
            name: "Reshape-minus1-batch",
            model: model(
                17,
                d,
                vec![node("Reshape", &["x", "shape"], "out", vec![])],
                vec![i64t("shape", &[-1, 3, 2])],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref((0..6).collect(), d),
        },
        Case {
            name: "Unsqueeze-Squeeze-13",
            model: model(
                17,
                d,
                vec![
                    node("Unsqueeze", &["x", "ax"], "u", vec![]),
                    node("Squeeze", &["u", "ax"], "out", vec![]),
                ],
                vec![i64t("ax", &[-1])],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref((0..6).collect(), d),
        },
        Case {
            name: "Unsqueeze-Squeeze-11-attributes",
            model: model(
                11,
                d,
                vec![
                    node("Unsqueeze", &["x"], "u", vec![aints("axes", &[1])]),
                    node("Squeeze", &["u"], "out", vec![aints("axes", &[1])]),
                ],
                vec![],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: reindex_ref((0..6).collect(), d),
        },
        Case {
            name: "Constant-node",
            model: model(
                17,
                d,
                vec![
                    node(
                        "Constant",
                        &[],
                        "k",
                        vec![at(
                            "value",
                            TensorProto::from_f32("", &[d], &[1., 2., 3., 4., 5., 6.]),
                        )],
                    ),
                    node("Mul", &["x", "k"], "out", vec![]),
                ],
                vec![],
            ),
            in_dim: d,
            lo: -1.0,
            hi: 1.0,
            reference: Box::new(|x, c| {
                let cs: Vec<f64> = c.iter().copied().collect();
                let j = x
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| cs[i % 6] * v * ((i % 6) + 1) as f64)
                    .sum();
                let g = x
                    .iter()
                    .enumerate()
                    .map(|(i, _)| cs[i % 6] * ((i % 6) + 1) as f64)
                    .collect();
                (j, g)
            }),
        },
    ];
    for case in &cases {
        run_case(case);
    }
}

#[test]
fn reductions() {
    let d = 6;
    // ReduceSum over features (opset 13 input axes), keepdims 0: out [N]; C [1].
    let rs = model(
        17,
        d,
        vec![node(
            "ReduceSum",
            &["x", "a"],
            "out",
            vec![ai("keepdims", 0)],
        )],
        vec![TensorProto::from_i64("a", &[1], &[1])],
    );
    run_case(&Case {
        name: "ReduceSum-features",
        model: rs,
        in_dim: d,
        lo: -1.0,
        hi: 1.0,
        reference: Box::new(|x, c| {
            let c0 = c.iter().copied().next().unwrap();
            (x.iter().map(|v| c0 * v).sum(), vec![c0; x.len()])
        }),
    });
    // ReduceMean (opset 17 attribute axes) with keepdims: out [N,1].
    let rm = model(
        17,
        d,
        vec![node(
            "ReduceMean",
            &["x"],
            "out",
            vec![aints("axes", &[-1])],
        )],
        vec![],
    );
    run_case(&Case {
        name: "ReduceMean-features",
        model: rm,
        in_dim: d,
        lo: -1.0,
        hi: 1.0,
        reference: Box::new(|x, c| {
            let c0 = c.iter().copied().next().unwrap();
            (
                x.iter().map(|v| c0 * v / 6.0).sum(),
                vec![c0 / 6.0; x.len()],
            )
        }),
    });
    // ReduceMean over the batch axis (divisor N, known only at run time), opset 18 input axes.
    let rmb = model(
        18,
        d,
        vec![node(
            "ReduceMean",
            &["x", "a"],
            "out",
            vec![ai("keepdims", 0)],
        )],
        vec![TensorProto::from_i64("a", &[1], &[0])],
    );
    run_case(&Case {
        name: "ReduceMean-batch",
        model: rmb,
        in_dim: d,
        lo: -1.0,
        hi: 1.0,
        reference: Box::new(|x, c| {
            let cs: Vec<f64> = c.iter().copied().collect();
            let j = x
                .iter()
                .enumerate()
                .map(|(i, &v)| cs[i % 6] * v / BATCH as f64)
                .sum();
            let g = (0..x.len()).map(|i| cs[i % 6] / BATCH as f64).collect();
            (j, g)
        }),
    });
    // ReduceSum of everything (no axes): a scalar.
    let rall = model(
        17,
        d,
        vec![node("ReduceSum", &["x"], "out", vec![ai("keepdims", 0)])],
        vec![],
    );
    run_case(&Case {
        name: "ReduceSum-all",
        model: rall,
        in_dim: d,
        lo: -1.0,
        hi: 1.0,
        reference: Box::new(|x, c| {
            let c0 = c.iter().copied().next().unwrap();
            (x.iter().map(|v| c0 * v).sum(), vec![c0; x.len()])
        }),
    });
}

/// Unsupported ops are refused at import, naming the op, the node and the file.
#[test]
fn unsupported_op_is_named() {
    let m = model(17, 4, vec![node("Cos", &["x"], "out", vec![])], vec![]);
    let err = import::import_model(&m, Path::new("policy.onnx"), &[4])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("Cos") && err.contains("policy.onnx") && err.contains("Cos_node"),
        "{err}"
    );
    let m = model(
        17,
        4,
        vec![NodeProto {
            domain: "com.microsoft".into(),
            ..node("Gemm", &["x"], "out", vec![])
        }],
        vec![],
    );
    let err = import::import_model(&m, Path::new("p.onnx"), &[4])
        .unwrap_err()
        .to_string();
    assert!(err.contains("com.microsoft"), "{err}");
}

/// A non-constant shape input, and a fixed-batch reshape, are clear errors too.
#[test]
fn unsupported_uses_are_named() {
    let m = model(
        17,
        4,
        vec![node("Reshape", &["x", "x"], "out", vec![])],
        vec![],
    );
    let err = import::import_model(&m, Path::new("v.onnx"), &[4])
        .unwrap_err()
        .to_string();
    assert!(err.contains("Reshape") && err.contains("constant"), "{err}");
    let m = model(
        17,
        4,
        vec![node("Reshape", &["x", "s"], "out", vec![])],
        vec![TensorProto::from_i64("s", &[2], &[1, 4])],
    );
    let err = import::import_model(&m, Path::new("v.onnx"), &[4])
        .unwrap_err()
        .to_string();
    assert!(err.contains("fixed batch"), "{err}");
}
