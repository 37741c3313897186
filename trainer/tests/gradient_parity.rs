//! Gradient parity: the runtime's attack gradients ∂J/∂δ (its own reverse-mode
//! differentiation of the composed ONNX graph, run by ONNX Runtime) on an
//! exported bundle agree with libtorch autograd through the trainer's
//! networks, for both readings of `fla` at several horizons, `mad`, `vdiff`
//! and `rs`.

mod common;

use common::random_rows;
use dmat::session::Net;
use dmat::{AttackConfig, AttackKind, FlaReading, Runtime, RuntimeOptions};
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
        // Σ V_a − V_v over `terms` states of the rollout from (sa, sv), both
        // policies acting on the imagined states.
        let step = |sa: &Tensor, sv: &Tensor, seen_a: &Tensor, seen_v: &Tensor| {
            let x = Tensor::cat(
                &[
                    sa,
                    sv,
                    &nets.attacker.mean(seen_a),
                    &nets.victim.mean(seen_v),
                ],
                1,
            );
            let d = nets.dynamics.forward(&x);
            (
                sa + d.narrow(1, 0, oa as i64),
                sv + d.narrow(1, oa as i64, ov as i64),
            )
        };
        let rollout = |mut sa: Tensor, mut sv: Tensor, terms: usize| {
            let mut total = Tensor::zeros([n as i64], (Kind::Float, tch::Device::Cpu));
            for i in 0..terms {
                total = total + nets.attacker.values(&sa) - nets.victim.values(&sv);
                if i + 1 < terms {
                    (sa, sv) = step(&sa, &sv, &sa, &sv);
                }
            }
            total
        };
        let j = match kind {
            // The victim acts on what it is shown; the true pair steps.
            AttackKind::Fla if reading == FlaReading::Consequence => {
                let (sa, sv) = step(&ta, &tv, &ta, &sv0);
                rollout(sa, sv, horizon)
            }
            AttackKind::Fla => rollout(&ta + delta.matmul(&pa), sv0.shallow_clone(), horizon + 1),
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
        let want_j = to_vec(&j).unwrap();
        let want_g = to_vec(&delta.grad()).unwrap();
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
        let gmax = want_g.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(
            gmax > 1e-6,
            "{name}: libtorch's gradient is zero, the test would prove nothing"
        );
        for (s, (a, b)) in got_j.iter().zip(&want_j).enumerate() {
            assert!(
                (a - b).abs() <= 1e-4 * b.abs().max(1.0),
                "{name}: J[{s}] runtime {a}, libtorch {b}"
            );
        }
        for (c, (a, b)) in got_g.iter().zip(&want_g).enumerate() {
            assert!(
                (a - b).abs() <= 1e-3 * b.abs().max(gmax * 1e-2),
                "{name}: ∂J/∂δ[{}, {}] runtime {a}, libtorch autograd {b}",
                c / k,
                c % k
            );
        }
    }
}
