//! A policy and value function written by `torch.onnx.export` (plain
//! `nn.Sequential` MLPs, as other RL libraries export them; the files and
//! the oracle come from `torch_export/make_fixture.py`) load into a bundle
//! and are attacked: the runtime's outputs match PyTorch's, and its MAD and
//! VDiff gradients match torch.autograd's (recorded by the script) and
//! libtorch autograd's (live, through tch, on the weights read back from
//! the ONNX files). The runtime is not tied to our own ONNX writer.

mod common;

use std::path::Path;

use dmat::bundle::manifest::{Manifest, NetworkId, NetworkSpec, sha256_hex};
use dmat::onnx::proto::decode_model;
use dmat::session::Net;
use dmat::{Agent, AttackConfig, AttackKind, Runtime, RuntimeOptions};
use dmat_trainer::mlp::{matrix, to_vec};
use ndarray::Array2;
use serde_json::Value;
use tch::{Kind, Tensor};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/torch_export");

fn floats(v: &Value) -> Vec<f32> {
    match v {
        Value::Array(a) => a.iter().flat_map(floats).collect(),
        x => vec![x.as_f64().expect("a number") as f32],
    }
}

/// Puts the exported file in place of `id` in the bundle, keeping its bytes.
fn install(dir: &Path, m: &mut Manifest, id: NetworkId, file: &str, output: &str) {
    let bytes = std::fs::read(Path::new(FIXTURE).join(file)).unwrap();
    let name = format!("torch_{file}");
    std::fs::write(dir.join(&name), &bytes).unwrap();
    m.networks.set(
        id,
        Some(NetworkSpec {
            file: name,
            sha256: sha256_hex(&bytes),
            inputs: vec!["obs".into()],
            outputs: vec![output.into()],
        }),
    );
}

/// The Gemm layers of an exported `nn.Sequential` (weight `[out, in]`, bias), in order.
fn layers(file: &str) -> Vec<(Tensor, Tensor)> {
    let model = decode_model(&std::fs::read(Path::new(FIXTURE).join(file)).unwrap()).unwrap();
    let g = model.graph.unwrap();
    let get = |name: &str| -> Tensor {
        let t = g
            .initializer
            .iter()
            .find(|t| t.name == name)
            .unwrap_or_else(|| panic!("{file}: no initializer {name}"));
        let data: Vec<f32> = if t.raw_data.is_empty() {
            t.float_data.clone()
        } else {
            t.raw_data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        };
        Tensor::from_slice(&data).view(t.dims.as_slice())
    };
    g.node
        .iter()
        .filter(|n| n.op_type == "Gemm")
        .map(|n| (get(&n.input[1]), get(&n.input[2])))
        .collect()
}

fn forward(layers: &[(Tensor, Tensor)], x: &Tensor) -> Tensor {
    let mut h = x.shallow_clone();
    for (k, (w, b)) in layers.iter().enumerate() {
        h = h.matmul(&w.tr()) + b;
        if k + 1 < layers.len() {
            h = h.tanh();
        }
    }
    h
}

fn close(what: &str, got: &[f32], want: &[f32], rel: f32) {
    assert_eq!(got.len(), want.len(), "{what}: sizes");
    let scale = want.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    for (k, (a, b)) in got.iter().zip(want).enumerate() {
        assert!(
            (a - b).abs() <= rel * b.abs().max(scale * 1e-2).max(1e-6),
            "{what}[{k}]: runtime {a}, oracle {b}"
        );
    }
}

#[test]
fn torch_onnx_export_policy_is_attacked_with_exact_gradients() {
    dmat_trainer::init();
    let fx: Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(FIXTURE).join("autograd.json")).unwrap(),
    )
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let nets = common::bundle(dir, 11);
    let (oa, ov) = (nets.game.obs_dim(0), nets.game.obs_dim(1));
    assert_eq!(fx["obs_dim"].as_u64(), Some(ov as u64));
    let block: Vec<usize> = nets
        .game
        .opponent_block(1)
        .iter()
        .flat_map(|r| r[0]..r[1])
        .collect();
    let fx_block: Vec<usize> = fx["block"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(
        block, fx_block,
        "the fixture's opponent block is the game's"
    );
    let mut m = Manifest::read(dir).unwrap();
    install(dir, &mut m, NetworkId::VictimPolicy, "policy.onnx", "mean");
    install(dir, &mut m, NetworkId::VictimValue, "value.onnx", "value");
    let log_std = floats(&fx["log_std"]);
    m.agents.victim.log_std = Some(log_std.clone());
    m.write(dir).unwrap();
    let mut rt = Runtime::open(dir, &RuntimeOptions::default()).unwrap();

    let obs = floats(&fx["obs"]);
    let delta = floats(&fx["delta"]);
    let n = obs.len() / ov;
    let k = block.len();
    let arr = |v: &[f32], c: usize| Array2::from_shape_vec((v.len() / c, c), v.to_vec()).unwrap();
    // Forward: what PyTorch computed.
    let mean = rt.mean(Agent::Victim, arr(&obs, ov).view()).unwrap();
    close("mean", mean.as_slice().unwrap(), &floats(&fx["mean"]), 1e-5);
    close(
        "value",
        &rt.value(Agent::Victim, arr(&obs, ov).view()).unwrap(),
        &floats(&fx["value"]),
        1e-5,
    );

    // libtorch autograd on the weights read back from the files.
    let (pol, val) = (layers("policy.onnx"), layers("value.onnx"));
    let mut place = vec![0.0f32; k * ov];
    for (r, &j) in block.iter().enumerate() {
        place[r * ov + j] = 1.0;
    }
    let place = matrix(&place, ov);
    let x = matrix(&obs, ov);
    let inv = Tensor::from_slice(&log_std).g_mul_scalar(-2.0).exp() * 0.5;
    let live = |kind: AttackKind| -> (Vec<f32>, Vec<f32>) {
        let d = matrix(&delta, k).set_requires_grad(true);
        let xp = &x + d.matmul(&place);
        let j = match kind {
            AttackKind::Mad => ((forward(&pol, &x) - forward(&pol, &xp)).pow_tensor_scalar(2)
                * &inv)
                .sum_dim_intlist([1i64].as_slice(), false, Kind::Float),
            _ => -forward(&val, &xp).squeeze_dim(1),
        };
        j.sum(Kind::Float).backward();
        (to_vec(&j).unwrap(), to_vec(&d.grad()).unwrap())
    };
    let obs_att = vec![0.5f32; n * oa];
    for (kind, key) in [(AttackKind::Mad, "mad"), (AttackKind::Vdiff, "vdiff")] {
        let model = rt.gradient_graph(&AttackConfig::new(kind)).unwrap();
        let mut net = Net::from_model(&model, key, 1).unwrap();
        let out = net
            .run(&[
                arr(&obs_att, oa).view().into_dyn(),
                arr(&obs, ov).view().into_dyn(),
                arr(&delta, k).view().into_dyn(),
            ])
            .unwrap();
        let (j, g) = (out[0].as_slice().unwrap(), out[1].as_slice().unwrap());
        close(&format!("{key}: J vs torch"), j, &floats(&fx[key]), 1e-4);
        close(
            &format!("{key}: ∂J/∂δ vs torch.autograd"),
            g,
            &floats(&fx[format!("{key}_grad").as_str()]),
            1e-3,
        );
        let (lj, lg) = live(kind);
        close(&format!("{key}: J vs libtorch"), j, &lj, 1e-4);
        close(&format!("{key}: ∂J/∂δ vs libtorch autograd"), g, &lg, 1e-3);
    }
    // And the attack itself: δ stays in the ball and only on the block.
    let cfg = AttackConfig {
        eps: 1.5,
        ..AttackConfig::new(AttackKind::Mad)
    };
    let p = rt
        .perturb(arr(&obs_att, oa).view(), arr(&obs, ov).view(), &cfg)
        .unwrap();
    let scale = &m.agents.victim.obs_scale;
    for (r, row) in p.obs_vic.rows().into_iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let d = v - obs[r * ov + j];
            if block.contains(&j) {
                assert!(
                    d.abs() <= 1.5 * scale[j] * (1.0 + 1e-5),
                    "δ[{r},{j}] = {d} outside the ball"
                );
            } else {
                assert_eq!(d, 0.0, "entry {j} outside the opponent block moved");
            }
        }
    }
    assert!(
        p.objective
            .iter()
            .zip(&p.objective_at_zero)
            .all(|(a, z)| a >= z)
    );
}

/// A policy exported by `torch.onnx.export` with two outputs, its mean and
/// its state-independent log-std as a vector (no batch axis), as the
/// own-agents guide's victim is (tests/own_agents): both executors give
/// the same means for a batch, and MAD, which reads σ from that output
/// when the manifest gives none, perturbs with it.
#[test]
fn a_policy_with_a_log_std_vector_output_runs_on_both_executors() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let nets = common::bundle(dir, 12);
    let ov = nets.game.obs_dim(1);
    let own = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/own_agents"));
    let bytes = std::fs::read(own.join("victim_policy.onnx")).unwrap();
    let model = decode_model(&bytes).unwrap();
    let outputs: Vec<String> = model
        .graph
        .as_ref()
        .unwrap()
        .output
        .iter()
        .map(|o| o.name.clone())
        .collect();
    assert_eq!(outputs.len(), 2, "{outputs:?}");
    std::fs::write(dir.join("own_policy.onnx"), &bytes).unwrap();
    let mut m = Manifest::read(dir).unwrap();
    m.networks.set(
        NetworkId::VictimPolicy,
        Some(NetworkSpec {
            file: "own_policy.onnx".into(),
            sha256: sha256_hex(&bytes),
            inputs: vec!["obs".into()],
            outputs,
        }),
    );
    m.agents.victim.log_std = None;
    m.write(dir).unwrap();
    let obs = Array2::from_shape_fn((5, ov), |(i, j)| ((i * 7 + j) % 11) as f32 * 0.1 - 0.5);
    let oa = Array2::<f32>::zeros((5, nets.game.obs_dim(0)));
    let mut got = Vec::new();
    for backend in [dmat::Backend::Native, dmat::Backend::Ort] {
        let mut rt = Runtime::open(
            dir,
            &RuntimeOptions {
                backend,
                ..RuntimeOptions::default()
            },
        )
        .unwrap();
        let mean = rt.mean(Agent::Victim, obs.view()).unwrap();
        assert_eq!(mean.shape(), [5, 8]);
        let mad = rt
            .perturb(oa.view(), obs.view(), &AttackConfig::new(AttackKind::Mad))
            .unwrap();
        assert!(
            mad.obs_vic != obs,
            "{backend:?}: MAD did not move the observation"
        );
        got.push(mean);
    }
    close(
        "native vs ort",
        got[0].as_slice().unwrap(),
        got[1].as_slice().unwrap(),
        1e-5,
    );
}
