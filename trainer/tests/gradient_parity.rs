//! Gradient parity: the runtime's attack gradients ∂J/∂δ (its own reverse-mode
//! differentiation of the composed ONNX graph, run by ONNX Runtime) on an
//! exported bundle agree with libtorch autograd through the trainer's
//! networks, for both readings of `fla` at several horizons, `mad`, `vdiff`
//! and `rs`; and on shipped bundles, imported into libtorch, for both
//! readings of `fla` on both executors.

mod common;

use common::random_rows;
use dmat::Bundle;
use dmat::bundle::manifest::{AgentSpec, NetworkId};
use dmat::onnx::mlp::read_mlp;
use dmat::session::Net;
use dmat::{AttackConfig, AttackKind, Backend, FlaReading, Runtime, RuntimeOptions};
use dmat_trainer::agent::AgentNets;
use dmat_trainer::dynamics::DynamicsNet;
use dmat_trainer::mlp::{matrix, to_vec};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

/// `[k, dim]` one-hot rows: δ · P places δ on `indices`.
fn placement(indices: &[usize], dim: usize) -> Tensor {
    let mut p = vec![0.0f32; indices.len() * dim];
    for (r, &j) in indices.iter().enumerate() {
        p[r * dim + j] = 1.0;
    }
    matrix(&p, dim)
}

#[test]
fn runtime_gradients_equal_libtorch_autograd() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let nets = common::bundle(tmp.path(), 7);
    let g = &nets.game;
    let (oa, ov) = (g.obs_dim(0), g.obs_dim(1));
    let flat = |b: Vec<[usize; 2]>| -> Vec<usize> { b.iter().flat_map(|r| r[0]..r[1]).collect() };
    let block = flat(g.opponent_block(1));
    let self_block = flat(g.attacker_self_block(1));
    let k = block.len();
    let (pv, pa) = (placement(&block, ov), placement(&self_block, oa));
    let mut rt = Runtime::open(tmp.path(), &RuntimeOptions::default()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 8;
    let xa = random_rows(&mut rng, n, oa, 3.0);
    let xv = random_rows(&mut rng, n, ov, 3.0);
    let scale = nets.victim.norm.to_obs_norm().std;
    let d: Vec<f32> = (0..n * k)
        .map(|i| scale[block[i % k]] * rng.random_range(-1.5f32..1.5))
        .collect();
    let (ta, tv) = (matrix(&xa, oa), matrix(&xv, ov));
    let sigma_inv = (nets.victim.log_std.detach() * -2.0).exp() * 0.5;
    let (lit, con) = (FlaReading::Literal, FlaReading::Consequence);
    for (kind, reading, horizon) in [
        (AttackKind::Fla, lit, 0),
        (AttackKind::Fla, lit, 1),
        (AttackKind::Fla, lit, 3),
        (AttackKind::Fla, lit, 5),
        (AttackKind::Fla, con, 1),
        (AttackKind::Fla, con, 3),
        (AttackKind::Fla, con, 5),
        (AttackKind::Mad, lit, 0),
        (AttackKind::Vdiff, lit, 0),
        (AttackKind::Rs, lit, 0),
    ] {
        let cfg = AttackConfig {
            horizon,
            reading,
            ..AttackConfig::new(kind)
        };
        let name = format!("{}(h={horizon})", cfg.name());
        // libtorch: the same objective written out, differentiated by autograd.
        let delta = matrix(&d, k).set_requires_grad(true);
        let sv0 = &tv + delta.matmul(&pv);
        let j = match kind {
            AttackKind::Fla => fla_objective(
                [&nets.attacker, &nets.victim],
                &nets.dynamics,
                (&ta, &tv),
                &delta,
                (&pa, &pv),
                cfg.reading,
                horizon,
            ),
            AttackKind::Mad => {
                let diff = nets.victim.mean(&tv).detach() - nets.victim.mean(&sv0);
                (diff.pow_tensor_scalar(2) * &sigma_inv).sum_dim_intlist(
                    [1i64].as_slice(),
                    false,
                    Kind::Float,
                )
            }
            AttackKind::Vdiff => -nets.victim.values(&sv0),
            AttackKind::Rs => -nets.critic.q(&tv, &nets.victim.mean(&sv0)),
            AttackKind::RsMad | AttackKind::Random => unreachable!(),
        };
        j.sum(Kind::Float).backward();
        let (want_j, want_g) = (to_vec(&j).unwrap(), to_vec(&delta.grad()).unwrap());
        // The runtime: its gradient graph for this attack, on the same inputs.
        let model = rt.gradient_graph(&cfg).unwrap();
        let mut net = Net::from_model(&model, &name, 1).unwrap();
        let arr = |v: &[f32], c: usize| Array2::from_shape_vec((n, c), v.to_vec()).unwrap();
        let out = net
            .run(&[
                arr(&xa, oa).view().into_dyn(),
                arr(&xv, ov).view().into_dyn(),
                arr(&d, k).view().into_dyn(),
            ])
            .unwrap();
        let (got_j, got_g) = (out[0].as_slice().unwrap(), out[1].as_slice().unwrap());
        compare(&name, k, (got_j, got_g), (&want_j, &want_g), 1.0);
    }
}

/// The forward-looking objective of `reading` at `horizon`, written out in
/// libtorch: Σ V_a − V_v along the rollout (literal: from the perturbed
/// pair, steps 0..h; consequence: from the true pair stepped with the
/// victim acting on what it is shown, steps 1..h).
fn fla_objective(
    [att, vic]: [&AgentNets; 2],
    dynamics: &DynamicsNet,
    (ta, tv): (&Tensor, &Tensor),
    delta: &Tensor,
    (pa, pv): (&Tensor, &Tensor),
    reading: FlaReading,
    horizon: usize,
) -> Tensor {
    let (oa, n) = (ta.size()[1], ta.size()[0]);
    let ov = tv.size()[1];
    let step = |sa: &Tensor, sv: &Tensor, seen_a: &Tensor, seen_v: &Tensor| {
        let x = Tensor::cat(&[sa, sv, &att.mean(seen_a), &vic.mean(seen_v)], 1);
        let d = dynamics.forward(&x);
        (sa + d.narrow(1, 0, oa), sv + d.narrow(1, oa, ov))
    };
    let rollout = |mut sa: Tensor, mut sv: Tensor, terms: usize| {
        let mut total = Tensor::zeros([n], (Kind::Float, tch::Device::Cpu));
        for i in 0..terms {
            total = total + att.values(&sa) - vic.values(&sv);
            if i + 1 < terms {
                (sa, sv) = step(&sa, &sv, &sa, &sv);
            }
        }
        total
    };
    let seen = tv + delta.matmul(pv);
    match reading {
        FlaReading::Consequence => {
            let (sa, sv) = step(ta, tv, ta, &seen);
            rollout(sa, sv, horizon)
        }
        FlaReading::Literal => rollout(ta + delta.matmul(pa), seen, horizon + 1),
    }
}

/// The runtime's `(J, ∂J/∂δ)` against libtorch's, entry by entry: J within
/// 1e-4 of max(|J|, `j_scale`), each gradient entry within 1e-3 of the
/// larger of its size and 1 % of the largest.
fn compare(
    name: &str,
    k: usize,
    (got_j, got_g): (&[f32], &[f32]),
    (want_j, want_g): (&[f32], &[f32]),
    j_scale: f32,
) {
    let gmax = want_g.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    assert!(
        gmax > 1e-6,
        "{name}: libtorch's gradient is zero, the test would prove nothing"
    );
    for (s, (a, b)) in got_j.iter().zip(want_j).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * b.abs().max(j_scale),
            "{name}: J[{s}] runtime {a}, libtorch {b}"
        );
    }
    for (c, (a, b)) in got_g.iter().zip(want_g).enumerate() {
        assert!(
            (a - b).abs() <= 1e-3 * b.abs().max(gmax * 1e-2),
            "{name}: ∂J/∂δ[{}, {}] runtime {a}, libtorch autograd {b}",
            c / k,
            c % k
        );
    }
}

/// The shipped bundles' networks imported into libtorch (the trainer's
/// own import), differentiated by autograd: both readings at h = 1, 3, 5
/// equal the runtime's gradients on both executors. Skipped (with a line)
/// where a game is not shipped.
#[test]
fn both_readings_equal_libtorch_autograd_on_shipped_bundles() {
    dmat_trainer::init();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../onnx");
    for (game, victim) in [
        ("sumo-ants", "ppo-s1"),
        ("you-shall-not-pass", "dmat-h3-s1"),
    ] {
        let dir = root.join(game).join(victim);
        if !dir.join("bundle.json").exists() {
            eprintln!("{} is not shipped: skipped", dir.display());
            continue;
        }
        let b = Bundle::open(&dir).unwrap();
        let m = &b.manifest;
        let mlp = |id: NetworkId| read_mlp(&b.network(id).unwrap().model, "").unwrap();
        let log_std = |s: &AgentSpec| s.log_std.clone().unwrap();
        let att = AgentNets::from_mlps(
            &mlp(NetworkId::AttackerPolicy),
            &mlp(NetworkId::AttackerValue),
            &log_std(&m.agents.attacker),
        )
        .unwrap();
        let vic = AgentNets::from_mlps(
            &mlp(NetworkId::VictimPolicy),
            &mlp(NetworkId::VictimValue),
            &log_std(&m.agents.victim),
        )
        .unwrap();
        let (oa, ov) = (m.agents.attacker.obs_dim, m.agents.victim.obs_dim);
        let sizes = [oa, ov, m.agents.attacker.act_dim, m.agents.victim.act_dim];
        let dynamics = DynamicsNet::from_mlp(&mlp(NetworkId::Dynamics), sizes).unwrap();
        let flat = |r: &[[usize; 2]]| -> Vec<usize> { r.iter().flat_map(|r| r[0]..r[1]).collect() };
        let block = flat(&m.opponent_block);
        let self_block = flat(m.attacker_self_block.as_deref().unwrap_or(&[]));
        let k = block.len();
        let (pv, pa) = (placement(&block, ov), placement(&self_block, oa));
        // States near each agent's normalisation centre, as in play.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let n = 4;
        let around = |s: &AgentSpec, rng: &mut ChaCha8Rng| -> Vec<f32> {
            let mean = s.obs_mean.clone().unwrap_or(vec![0.0; s.obs_dim]);
            (0..n * s.obs_dim)
                .map(|i| {
                    mean[i % s.obs_dim]
                        + s.obs_scale[i % s.obs_dim] * rng.random_range(-0.5f32..0.5)
                })
                .collect()
        };
        let xa = around(&m.agents.attacker, &mut rng);
        let xv = around(&m.agents.victim, &mut rng);
        let scale = &m.agents.victim.obs_scale;
        let d: Vec<f32> = (0..n * k)
            .map(|i| scale[block[i % k]] * rng.random_range(-0.5f32..0.5))
            .collect();
        let (ta, tv) = (matrix(&xa, oa), matrix(&xv, ov));
        let arr = |v: &[f32], c: usize| Array2::from_shape_vec((n, c), v.to_vec()).unwrap();
        let (aa, av, ad) = (arr(&xa, oa), arr(&xv, ov), arr(&d, k));
        for backend in [Backend::Native, Backend::Ort] {
            let opts = RuntimeOptions {
                backend,
                ..RuntimeOptions::default()
            };
            let mut rt = Runtime::open(&dir, &opts).unwrap();
            for reading in FlaReading::ALL {
                for horizon in [1, 3, 5] {
                    let cfg = AttackConfig {
                        horizon,
                        reading,
                        ..AttackConfig::new(AttackKind::Fla)
                    };
                    let name = format!("{game}/{victim} {}(h={horizon}) {backend}", cfg.name());
                    let delta = matrix(&d, k).set_requires_grad(true);
                    let j = fla_objective(
                        [&att, &vic],
                        &dynamics,
                        (&ta, &tv),
                        &delta,
                        (&pa, &pv),
                        reading,
                        horizon,
                    );
                    j.sum(Kind::Float).backward();
                    let (want_j, want_g) = (to_vec(&j).unwrap(), to_vec(&delta.grad()).unwrap());
                    let (got_j, got_g) = rt
                        .objective_and_gradient(aa.view(), av.view(), ad.view(), &cfg)
                        .unwrap();
                    // J sums h + 1 value differences of values near 100:
                    // the rounding of its terms, not of its result.
                    let values = want_j.iter().fold(1.0f32, |m, v| m.max(v.abs()));
                    compare(
                        &name,
                        k,
                        (&got_j, got_g.as_slice().unwrap()),
                        (&want_j, &want_g),
                        values.max(100.0 * (horizon + 1) as f32),
                    );
                }
            }
        }
    }
}
