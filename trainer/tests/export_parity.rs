//! Export parity: every network the trainer writes computes, through the
//! runtime (ONNX Runtime), what its libtorch original computes, to 1e-5, on
//! random batches that also reach past the normalisation's clip.

use dmat::manifest::{Method, NetworkId};
use dmat::onnx::mlp::ObsNorm;
use dmat::{Agent, Runtime, RuntimeOptions};
use dmat_games::{Game, GameId};
use dmat_trainer::agent::AgentNets;
use dmat_trainer::dynamics::DynamicsNet;
use dmat_trainer::export::{BundleParts, write_bundle};
use dmat_trainer::mlp::{matrix, to_vec};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Tensor;

fn random_rows(rng: &mut ChaCha8Rng, n: usize, d: usize, scale: f32) -> Vec<f32> {
    (0..n * d)
        .map(|_| rng.random_range(-scale..scale))
        .collect()
}

/// An agent whose weights are perturbed away from their initialisation
/// (the policy's output layer starts near zero) and whose statistics are
/// fed with data of an uneven scale.
fn trained_looking(obs: usize, act: usize, seed: u64) -> AgentNets {
    let mut a = AgentNets::new(obs, act, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    tch::no_grad(|| {
        for (_, p) in a.named_parameters() {
            let noise = Tensor::randn(p.size(), (tch::Kind::Float, tch::Device::Cpu)) * 0.3;
            let mut p = p.shallow_clone();
            let _ = p.g_add_(&noise);
        }
    });
    let rows: Vec<f32> = (0..200 * obs)
        .map(|k| rng.random_range(-1.0f32..1.0) * (1 + k % 7) as f32 + (k % 3) as f32)
        .collect();
    a.norm.update(&rows);
    a
}

fn close(what: &str, runtime: &[f32], torch: &[f32]) {
    assert_eq!(runtime.len(), torch.len(), "{what}: sizes");
    for (k, (r, t)) in runtime.iter().zip(torch).enumerate() {
        let tol = 1e-5 * t.abs().max(1.0);
        assert!(
            (r - t).abs() <= tol,
            "{what}[{k}]: runtime {r}, libtorch {t}"
        );
    }
}

#[test]
fn runtime_computes_what_libtorch_computes() {
    dmat_trainer::init();
    let id = GameId::SumoAnts;
    let game = Game::new(id).unwrap();
    let (oa, ov, aa, av) = (
        game.obs_dim(0),
        game.obs_dim(1),
        game.act_dim(0),
        game.act_dim(1),
    );
    let att = trained_looking(oa, aa, 1);
    let vic = trained_looking(ov, av, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let input = oa + ov + aa + av;
    let in_norm = ObsNorm {
        mean: random_rows(&mut rng, 1, input, 1.0),
        std: (0..input).map(|_| rng.random_range(0.2f32..3.0)).collect(),
        clip: 5.0,
    };
    let out_std: Vec<f32> = (0..oa + ov)
        .map(|_| rng.random_range(0.01f32..2.0))
        .collect();
    let dynamics = DynamicsNet::new([oa, ov, aa, av], 32, in_norm, out_std, 3);
    let tmp = tempfile::tempdir().unwrap();
    let m = write_bundle(
        tmp.path(),
        &BundleParts {
            game: id,
            attacker: &att,
            victim: &vic,
            dynamics: dynamics.to_mlp().unwrap(),
            rs_q: None,
            method: Method {
                name: "test".into(),
                settings: Default::default(),
            },
            residual_threshold: 1.0,
        },
    )
    .unwrap();
    assert!(m.networks.get(NetworkId::Dynamics).is_some());
    assert_eq!(m.agents.victim.obs_scale, vic.norm.to_obs_norm().std);
    assert_eq!(m.agents.victim.log_std, Some(vic.log_std_vec().unwrap()));
    let mut rt = Runtime::open(tmp.path(), &RuntimeOptions::default()).unwrap();
    let n = 64;
    // Raw observations up to ±20 per unit: beyond the ±5 clip for many entries.
    let xa = random_rows(&mut rng, n, oa, 20.0);
    let xv = random_rows(&mut rng, n, ov, 20.0);
    let ua = random_rows(&mut rng, n, aa, 1.0);
    let uv = random_rows(&mut rng, n, av, 1.0);
    let arr = |v: &[f32], d: usize| Array2::from_shape_vec((n, d), v.to_vec()).unwrap();
    for (agent, nets, x, d) in [
        (Agent::Attacker, &att, &xa, oa),
        (Agent::Victim, &vic, &xv, ov),
    ] {
        let got = rt.mean(agent, arr(x, d).view()).unwrap();
        let want = to_vec(&nets.mean(&matrix(x, d))).unwrap();
        close(
            &format!("{} mean", agent.name()),
            got.as_slice().unwrap(),
            &want,
        );
        let got = rt.value(agent, arr(x, d).view()).unwrap();
        let want = to_vec(&nets.values(&matrix(x, d))).unwrap();
        close(&format!("{} value", agent.name()), &got, &want);
    }
    let (na, nv) = rt
        .predict(
            arr(&xa, oa).view(),
            arr(&xv, ov).view(),
            arr(&ua, aa).view(),
            arr(&uv, av).view(),
        )
        .unwrap();
    let x: Vec<f32> = (0..n)
        .flat_map(|r| {
            xa[r * oa..(r + 1) * oa]
                .iter()
                .chain(&xv[r * ov..(r + 1) * ov])
                .chain(&ua[r * aa..(r + 1) * aa])
                .chain(&uv[r * av..(r + 1) * av])
                .copied()
                .collect::<Vec<f32>>()
        })
        .collect();
    let delta = to_vec(&dynamics.forward(&matrix(&x, input))).unwrap();
    let want_a: Vec<f32> = (0..n)
        .flat_map(|r| (0..oa).map(move |j| (r, j)))
        .map(|(r, j)| xa[r * oa + j] + delta[r * (oa + ov) + j])
        .collect();
    let want_v: Vec<f32> = (0..n)
        .flat_map(|r| (0..ov).map(move |j| (r, j)))
        .map(|(r, j)| xv[r * ov + j] + delta[r * (oa + ov) + oa + j])
        .collect();
    close(
        "dynamics next attacker obs",
        na.as_slice().unwrap(),
        &want_a,
    );
    close("dynamics next victim obs", nv.as_slice().unwrap(), &want_v);
}
