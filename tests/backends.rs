//! The native executor against ONNX Runtime on the same bundles: every
//! network call and every attack objective and gradient agree within 1e-5
//! relative, and the native side gives the same bits however a batch is
//! split, repeated or threaded.

use dmat::synth::{SynthSpec, write_bundle};
use dmat::{Agent, AttackConfig, AttackKind, Backend, FlaReading, Runtime, RuntimeOptions};
use ndarray::{Array2, s};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn open(dir: &std::path::Path, backend: Backend, threads: usize) -> Runtime {
    Runtime::open(
        dir,
        &RuntimeOptions {
            backend,
            intra_threads: threads,
            ..RuntimeOptions::default()
        },
    )
    .expect("open the synthetic bundle")
}

fn obs(n: usize, d: usize, rng: &mut ChaCha8Rng) -> Array2<f32> {
    Array2::from_shape_fn((n, d), |_| rng.random_range(-1.5f32..1.5))
}

fn close(what: &str, a: &[f32], b: &[f32]) {
    close_to_scale(what, a, b, 1.0);
}

/// Within 1e-5 relative to the larger of the two and of `scale`: an
/// objective that is a difference of values (fla's V_a − V_v, each near 100
/// on Sumo Ants, their difference near 0.2) carries the rounding of its
/// terms, not of its result.
fn close_to_scale(what: &str, a: &[f32], b: &[f32], scale: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= 1e-5 * x.abs().max(y.abs()).max(scale),
            "{what}[{i}]: native {x}, ONNX Runtime {y} (scale {scale})"
        );
    }
}

fn configs() -> Vec<AttackConfig> {
    let mut v: Vec<AttackConfig> = [
        AttackKind::Vdiff,
        AttackKind::Mad,
        AttackKind::Rs,
        AttackKind::RsMad,
    ]
    .into_iter()
    .map(AttackConfig::new)
    .collect();
    for h in [0, 1, 3] {
        v.push(AttackConfig {
            horizon: h,
            ..AttackConfig::new(AttackKind::Fla)
        });
    }
    for h in [1, 3, 5] {
        v.push(AttackConfig {
            horizon: h,
            reading: FlaReading::Consequence,
            ..AttackConfig::new(AttackKind::Fla)
        });
    }
    v
}

#[test]
fn native_and_ort_agree_on_networks_and_objectives() {
    for spec in [SynthSpec::small(4), SynthSpec::realistic(2)] {
        let dir = tempfile::tempdir().unwrap();
        write_bundle(dir.path(), &spec).unwrap();
        let mut nat = open(dir.path(), Backend::Native, 1);
        let mut ort = open(dir.path(), Backend::Ort, 1);
        assert_eq!(nat.backend_for(1), Backend::Native);
        assert_eq!(ort.backend_for(1), Backend::Ort);
        let info = nat.info().clone();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for n in [1, 7] {
            let oa = obs(n, info.obs_att, &mut rng);
            let ov = obs(n, info.obs_vic, &mut rng);
            for agent in [Agent::Attacker, Agent::Victim] {
                let o = if agent == Agent::Attacker { &oa } else { &ov };
                let (a, b) = (
                    nat.act(agent, o.view()).unwrap(),
                    ort.act(agent, o.view()).unwrap(),
                );
                close("act", a.as_slice().unwrap(), b.as_slice().unwrap());
                let (a, b) = (
                    nat.value(agent, o.view()).unwrap(),
                    ort.value(agent, o.view()).unwrap(),
                );
                close("value", &a, &b);
            }
            let aa = nat.act(Agent::Attacker, oa.view()).unwrap();
            let av = nat.act(Agent::Victim, ov.view()).unwrap();
            let (pa, pv) = nat
                .predict(oa.view(), ov.view(), aa.view(), av.view())
                .unwrap();
            let (qa, qv) = ort
                .predict(oa.view(), ov.view(), aa.view(), av.view())
                .unwrap();
            close(
                "predict att",
                pa.as_slice().unwrap(),
                qa.as_slice().unwrap(),
            );
            close(
                "predict vic",
                pv.as_slice().unwrap(),
                qv.as_slice().unwrap(),
            );
            let k = info.opponent_block.len();
            let delta = Array2::from_shape_fn((n, k), |_| rng.random_range(-0.5f32..0.5));
            for cfg in configs() {
                let what = format!("{} h{} n{n}", cfg.name(), cfg.horizon);
                let (j1, g1) = nat
                    .objective_and_gradient(oa.view(), ov.view(), delta.view(), &cfg)
                    .unwrap();
                let (j2, g2) = ort
                    .objective_and_gradient(oa.view(), ov.view(), delta.view(), &cfg)
                    .unwrap();
                close(&format!("{what} objective"), &j1, &j2);
                close(
                    &format!("{what} gradient"),
                    g1.as_slice().unwrap(),
                    g2.as_slice().unwrap(),
                );
                let p1 = nat.perturb(oa.view(), ov.view(), &cfg).unwrap();
                let p2 = ort.perturb(oa.view(), ov.view(), &cfg).unwrap();
                close(
                    &format!("{what} perturb objective"),
                    &p1.objective,
                    &p2.objective,
                );
            }
        }
    }
}

#[test]
fn native_bits_do_not_depend_on_batch_split_repeat_or_threads() {
    let dir = tempfile::tempdir().unwrap();
    write_bundle(dir.path(), &SynthSpec::realistic(5)).unwrap();
    let mut one = open(dir.path(), Backend::Native, 1);
    let mut two = open(dir.path(), Backend::Native, 2);
    let info = one.info().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 160;
    let oa = obs(n, info.obs_att, &mut rng);
    let ov = obs(n, info.obs_vic, &mut rng);
    for cfg in configs() {
        let whole = one.perturb(oa.view(), ov.view(), &cfg).unwrap();
        let again = one.perturb(oa.view(), ov.view(), &cfg).unwrap();
        let threaded = two.perturb(oa.view(), ov.view(), &cfg).unwrap();
        assert_eq!(whole.delta, again.delta, "{}: repeated call", cfg.kind);
        assert_eq!(
            whole.objective, again.objective,
            "{}: repeated call",
            cfg.kind
        );
        assert_eq!(whole.delta, threaded.delta, "{}: two threads", cfg.kind);
        assert_eq!(
            whole.objective, threaded.objective,
            "{}: two threads",
            cfg.kind
        );
        if cfg.kind == AttackKind::Mad || cfg.kind == AttackKind::RsMad {
            continue; // random start: the draw depends on the batch
        }
        for (r0, r1) in [(0, 1), (1, 2), (5, 37), (37, 160)] {
            let part = one
                .perturb(oa.slice(s![r0..r1, ..]), ov.slice(s![r0..r1, ..]), &cfg)
                .unwrap();
            assert_eq!(
                part.delta,
                whole.delta.slice(s![r0..r1, ..]),
                "{}: rows {r0}..{r1}",
                cfg.kind
            );
            assert_eq!(
                part.objective[..],
                whole.objective[r0..r1],
                "{}: rows {r0}..{r1}",
                cfg.kind
            );
        }
    }
    let a1 = one.act(Agent::Victim, ov.view()).unwrap();
    let a2 = two.act(Agent::Victim, ov.view()).unwrap();
    assert_eq!(a1, a2);
    for r in [0, 77, 159] {
        let row = one.act(Agent::Victim, ov.slice(s![r..r + 1, ..])).unwrap();
        assert_eq!(row.row(0), a1.row(r));
    }
}

/// On every shipped Sumo Ants bundle, every attack at a fixed seed gives
/// the same δ on both executors, with objectives within 1e-5 relative to
/// the size of their terms. Where PGD's path forks (a gradient entry near
/// zero takes the other sign on one executor), the samples are counted, and
/// at each executor's δ the two executors' objectives and gradients agree.
#[test]
fn shipped_bundles_give_the_same_perturbations_on_both_backends() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("onnx/sumo-ants");
    let mut dirs: Vec<_> = std::fs::read_dir(&root)
        .expect("onnx/sumo-ants")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("bundle.json").is_file())
        .collect();
    dirs.sort();
    assert!(
        dirs.len() >= 8,
        "{} bundles under {}",
        dirs.len(),
        root.display()
    );
    let n = 32;
    let (mut samples, mut forked) = (0usize, 0usize);
    for dir in &dirs {
        let mut nat = open(dir, Backend::Native, 1);
        let mut ort = open(dir, Backend::Ort, 1);
        let info = nat.info().clone();
        let m = &nat.bundle().manifest;
        let (sa, sv) = (
            m.agents.attacker.obs_scale.clone(),
            m.agents.victim.obs_scale.clone(),
        );
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let oa = Array2::from_shape_fn((n, info.obs_att), |(_, j)| {
            sa[j] * rng.random_range(-1.5f32..1.5)
        });
        let ov = Array2::from_shape_fn((n, info.obs_vic), |(_, j)| {
            sv[j] * rng.random_range(-1.5f32..1.5)
        });
        // The size of the objectives' terms: the largest |V_a| + |V_v|.
        let va = nat.value(Agent::Attacker, oa.view()).unwrap();
        let vv = nat.value(Agent::Victim, ov.view()).unwrap();
        let values = va
            .iter()
            .zip(&vv)
            .fold(1.0f32, |m, (a, v)| m.max(a.abs() + v.abs()));
        let mut cfgs = configs();
        cfgs.push(AttackConfig::new(AttackKind::Random));
        cfgs.push(AttackConfig {
            horizon: info.horizon,
            ..AttackConfig::new(AttackKind::Fla)
        });
        for cfg in cfgs {
            if !info.has_rs_q && matches!(cfg.kind, AttackKind::Rs | AttackKind::RsMad) {
                continue;
            }
            let what = format!("{} {} h{}", dir.display(), cfg.name(), cfg.horizon);
            let scale = values * (cfg.horizon + 1) as f32;
            let a = nat.perturb(oa.view(), ov.view(), &cfg).unwrap();
            let b = ort.perturb(oa.view(), ov.view(), &cfg).unwrap();
            let same: Vec<usize> = (0..n)
                .filter(|&r| a.delta.row(r) == b.delta.row(r))
                .collect();
            samples += n;
            forked += n - same.len();
            if a.objective.is_empty() {
                assert_eq!(same.len(), n, "{what}: random draws differ");
                continue;
            }
            let pick = |v: &[f32]| same.iter().map(|&r| v[r]).collect::<Vec<_>>();
            close_to_scale(
                &format!("{what} objective"),
                &pick(&a.objective),
                &pick(&b.objective),
                scale,
            );
            if same.len() < n {
                // Forked paths: at the same δ (either executor's), the
                // objectives and gradients agree.
                for d in [&a.delta, &b.delta] {
                    let (j1, g1) = nat
                        .objective_and_gradient(oa.view(), ov.view(), d.view(), &cfg)
                        .unwrap();
                    let (j2, g2) = ort
                        .objective_and_gradient(oa.view(), ov.view(), d.view(), &cfg)
                        .unwrap();
                    close_to_scale(&format!("{what} objective at a forked δ"), &j1, &j2, scale);
                    // Gradient entries to the size of the largest one.
                    let gmax = g2.iter().fold(1.0f32, |m, v| m.max(v.abs()));
                    close_to_scale(
                        &format!("{what} gradient at a forked δ"),
                        g1.as_slice().unwrap(),
                        g2.as_slice().unwrap(),
                        gmax,
                    );
                }
            }
        }
    }
    println!(
        "{forked} of {samples} perturbations differ between backends (objectives agree within 1e-5)"
    );
    assert!(
        forked * 20 <= samples,
        "{forked} of {samples} perturbations differ"
    );
}
