use std::collections::HashSet;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::eval::{T, run};
use super::*;
use crate::onnx::proto::{
    DeclaredDim, GraphProto, ValueInfoProto, decode_model, default_opset, encode_model,
};

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn with_norm(mut net: Mlp, rng: &mut ChaCha8Rng) -> Mlp {
    let d = net.in_dim();
    net.norm = Some(ObsNorm {
        mean: (0..d).map(|_| rng.random_range(-1.0..1.0)).collect(),
        std: (0..d).map(|_| rng.random_range(0.3..3.0)).collect(),
        clip: 2.5,
    });
    net
}

/// `rows` input vectors with values in [-4, 4], wide enough that some
/// normalised entries hit the clip bounds.
fn batch(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    (0..rows)
        .map(|_| (0..cols).map(|_| rng.random_range(-4.0..4.0)).collect())
        .collect()
}

fn to_t(xs: &[Vec<f64>]) -> T {
    T::matrix(xs.len(), xs[0].len(), xs.concat())
}

fn assert_close(a: &[f64], b: &[f64], tol: f64) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "index {i}: {x} vs {y}"
        );
    }
}

fn is_batch_then(v: &ValueInfoProto, d: i64) -> bool {
    v.elem_type() == Some(crate::onnx::proto::data_type::FLOAT)
        && v.declared_shape()
            == Some(vec![
                DeclaredDim::Symbolic("N".into()),
                DeclaredDim::Fixed(d),
            ])
}

#[test]
fn hand_computed_two_layer_net() {
    // x = [1, 2]; norm: ((1-1)/1, (2-0)/0.5) = (0, 4) clipped to (0, 3);
    // layer 0: W = [[1, -1], [0.5, 0.5]], b = [0, 1] -> (-3, 2.5), relu -> (0, 2.5);
    // layer 1: W = [[2, 1]], b = [-1] -> 1.5, identity.
    let net = Mlp {
        norm: Some(ObsNorm {
            mean: vec![1.0, 0.0],
            std: vec![1.0, 0.5],
            clip: 3.0,
        }),
        layers: vec![
            Linear {
                in_dim: 2,
                out_dim: 2,
                weight: vec![1.0, -1.0, 0.5, 0.5],
                bias: vec![0.0, 1.0],
            },
            Linear {
                in_dim: 2,
                out_dim: 1,
                weight: vec![2.0, 1.0],
                bias: vec![-1.0],
            },
        ],
        hidden_activation: Activation::Relu,
        output_activation: Activation::Identity,
    };
    assert_eq!(net.forward_f64(&[1.0, 2.0]), vec![1.5]);
    let out = run(
        &value_model(&net),
        &[("obs", T::matrix(1, 2, vec![1.0, 2.0]))],
    );
    assert_eq!(out["value"].data, vec![1.5]);
}

#[test]
fn random_weights_are_orthogonal_and_deterministic() {
    for (rows, cols) in [(8, 5), (5, 8), (6, 6)] {
        let l = Linear::random(cols, rows, 1.0, &mut rng(3));
        assert_eq!(l, Linear::random(cols, rows, 1.0, &mut rng(3)));
        assert_ne!(l, Linear::random(cols, rows, 1.0, &mut rng(4)));
        // W Wᵀ = I when rows <= cols, Wᵀ W = I otherwise.
        let w = |r: usize, c: usize| l.weight[r * cols + c] as f64;
        let (k, n) = if rows <= cols {
            (rows, cols)
        } else {
            (cols, rows)
        };
        for a in 0..k {
            for b in 0..k {
                let dot: f64 = (0..n)
                    .map(|j| {
                        if rows <= cols {
                            w(a, j) * w(b, j)
                        } else {
                            w(j, a) * w(j, b)
                        }
                    })
                    .sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-5, "{rows}x{cols} ({a},{b}): {dot}");
            }
        }
        assert!(l.bias.iter().all(|b| b.abs() <= 0.1) && l.bias.iter().any(|&b| b != 0.0));
    }
}

#[test]
fn policy_graph_matches_reference() {
    let mut r = rng(7);
    for act in [Activation::Tanh, Activation::Relu, Activation::Identity] {
        let mut net = with_norm(Mlp::random(&[6, 16, 16, 3], act, &mut r), &mut r);
        net.output_activation = act;
        let model = policy_model(&net);
        assert_eq!(model.ir_version, 8);
        assert_eq!(default_opset(&model), Some(17));
        let g = model.graph.as_ref().unwrap();
        assert!(is_batch_then(&g.input[0], 6) && g.input[0].name == "obs");
        assert!(is_batch_then(&g.output[0], 3) && g.output[0].name == "mean");
        assert!(g.node.iter().any(|n| n.op_type == "Clip"));
        let xs = batch(5, 6, &mut r);
        let out = run(&model, &[("obs", to_t(&xs))]);
        assert_eq!(out["mean"].shape, vec![5, 3]);
        for (i, x) in xs.iter().enumerate() {
            assert_close(out["mean"].row(i), &net.forward_f64(x), 1e-5);
        }
    }
}

#[test]
fn q_graph_concatenates_obs_then_act() {
    let mut r = rng(8);
    let net = with_norm(Mlp::random(&[7, 12, 1], Activation::Tanh, &mut r), &mut r);
    let model = q_model(&net, 5, 2);
    let g = model.graph.as_ref().unwrap();
    let names: Vec<_> = g.input.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["obs", "act"]);
    assert!(is_batch_then(&g.output[0], 1) && g.output[0].name == "q");
    let xs = batch(4, 7, &mut r);
    let obs: Vec<Vec<f64>> = xs.iter().map(|x| x[..5].to_vec()).collect();
    let act: Vec<Vec<f64>> = xs.iter().map(|x| x[5..].to_vec()).collect();
    let out = run(&model, &[("obs", to_t(&obs)), ("act", to_t(&act))]);
    for (i, x) in xs.iter().enumerate() {
        assert_close(out["q"].row(i), &net.forward_f64(x), 1e-5);
    }
}

#[test]
fn dynamics_graph_splits_output() {
    let mut r = rng(9);
    let (oa, ov, aa, av) = (4, 5, 2, 3);
    let net = Mlp::random(
        &[oa + ov + aa + av, 20, 20, oa + ov],
        Activation::Tanh,
        &mut r,
    );
    let model = dynamics_model(&net, oa, ov, aa, av);
    // Survives a serialisation round trip unchanged.
    assert_eq!(decode_model(&encode_model(&model)).unwrap(), model);
    let g = model.graph.as_ref().unwrap();
    let ins: Vec<_> = g.input.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(ins, ["obs_att", "obs_vic", "act_att", "act_vic"]);
    let outs: Vec<_> = g.output.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(outs, ["dobs_att", "dobs_vic"]);
    for (v, d) in g.input.iter().zip([oa, ov, aa, av]) {
        assert!(is_batch_then(v, d as i64));
    }
    assert!(is_batch_then(&g.output[0], oa as i64) && is_batch_then(&g.output[1], ov as i64));
    // Node and initializer names are unique (ONNX requires SSA form).
    let mut seen = HashSet::new();
    for name in g
        .node
        .iter()
        .flat_map(|n| &n.output)
        .chain(g.initializer.iter().map(|t| &t.name))
    {
        assert!(seen.insert(name.clone()), "duplicate value name {name}");
    }
    let xs = batch(3, oa + ov + aa + av, &mut r);
    let part = |a: usize, b: usize| to_t(&xs.iter().map(|x| x[a..b].to_vec()).collect::<Vec<_>>());
    let out = run(
        &model,
        &[
            ("obs_att", part(0, oa)),
            ("obs_vic", part(oa, oa + ov)),
            ("act_att", part(oa + ov, oa + ov + aa)),
            ("act_vic", part(oa + ov + aa, oa + ov + aa + av)),
        ],
    );
    for (i, x) in xs.iter().enumerate() {
        let want = net.forward_f64(x);
        assert_close(out["dobs_att"].row(i), &want[..oa], 1e-5);
        assert_close(out["dobs_vic"].row(i), &want[oa..], 1e-5);
    }
}

#[test]
fn prefixed_networks_share_a_graph() {
    let mut r = rng(10);
    let a = Mlp::random(&[3, 4, 2], Activation::Tanh, &mut r);
    let b = Mlp::random(&[2, 4, 1], Activation::Relu, &mut r);
    let mut g = GraphProto {
        input: vec![ValueInfoProto::float_tensor("x", &[None, Some(3)])],
        output: vec![ValueInfoProto::float_tensor("y", &[None, Some(1)])],
        ..Default::default()
    };
    a.append_to_graph(&mut g, "x", "mid", "a/");
    b.append_to_graph(&mut g, "mid", "y", "b/");
    let x = vec![0.3, -1.2, 2.0];
    let out = run(&model_from_graph(g), &[("x", T::matrix(1, 3, x.clone()))]);
    assert_close(&out["y"].data, &b.forward_f64(&a.forward_f64(&x)), 1e-5);
}

#[test]
fn validate_names_the_bad_part() {
    let mut r = rng(11);
    let good = Mlp::random(&[3, 4, 2], Activation::Tanh, &mut r);
    good.validate().unwrap();
    let mut bad = good.clone();
    bad.layers[1].in_dim = 5;
    bad.layers[1].weight = vec![0.0; 10];
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("layers[1].in_dim")
    );
    let mut bad = good.clone();
    bad.layers[0].bias.pop();
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("layers[0].bias")
    );
    let mut bad = good.clone();
    bad.layers[0].weight[2] = f32::NAN;
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("layers[0]")
    );
    let mut bad = good.clone();
    bad.norm = Some(ObsNorm {
        mean: vec![0.0; 3],
        std: vec![1.0, 0.0, 1.0],
        clip: 5.0,
    });
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("norm.std[1]")
    );
    let bad = Mlp {
        layers: vec![],
        ..good
    };
    assert!(bad.validate().is_err());
}

/// What the writers write, the reader reads back exactly: policies,
/// values, the Q network and the dynamics model.
#[test]
fn read_mlp_inverts_every_writer() {
    let mut r = rng(17);
    let net = with_norm(Mlp::random(&[5, 7, 6, 3], Activation::Tanh, &mut r), &mut r);
    for model in [
        policy_model(&net),
        decode_model(&encode_model(&policy_model(&net))).unwrap(),
    ] {
        assert_eq!(read_mlp(&model, "").unwrap(), net);
    }
    let v = with_norm(Mlp::random(&[5, 4, 1], Activation::Relu, &mut r), &mut r);
    assert_eq!(read_mlp(&value_model(&v), "").unwrap(), v);
    let q = with_norm(
        Mlp::random(&[5 + 2, 4, 1], Activation::Tanh, &mut r),
        &mut r,
    );
    assert_eq!(read_mlp(&q_model(&q, 5, 2), "").unwrap(), q);
    let d = Mlp::random(&[3 + 4 + 1 + 2, 8, 3 + 4], Activation::Tanh, &mut r);
    assert_eq!(read_mlp(&dynamics_model(&d, 3, 4, 1, 2), "").unwrap(), d);
    let err = read_mlp(&policy_model(&net), "other.")
        .unwrap_err()
        .to_string();
    assert!(err.contains("no initializer `other.l0.weight`"), "{err}");
}
