//! A synthetic bundle generated from a seed: random MLPs written exactly as
//! the trainer's exporter writes its networks, with a manifest that exercises
//! every field (non-trivial `obs_scale`, a multi-range opponent block, an
//! attacker self block, `log_std`, an `rs_q` critic).
//!
//! It exists so the runtime, the C ABI and the Python binding can be tested
//! without a trained model or a physics engine: [`write_bundle`] returns the
//! [`Mlp`]s it wrote, whose [`Mlp::forward_f64`] is the independent oracle
//! for what ONNX Runtime computes. The same seed always gives byte-identical
//! files, so test failures reproduce.
//!
//! Only with the cargo feature `synth`: it is a test fixture, not part of
//! the library's surface.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use crate::bundle::file_name;
use crate::bundle::manifest::{
    AgentSpec, Agents, Detector, MANIFEST_FILE, Manifest, Method, MethodSettings, NetworkId,
    NetworkSpec, Networks, SCHEMA_VERSION,
};
use crate::onnx::mlp::{self, Activation, Mlp, ObsNorm};
use crate::{Error, Result};

/// What to generate.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SynthSpec {
    pub obs_att: usize,
    pub obs_vic: usize,
    pub act_att: usize,
    pub act_vic: usize,
    /// Width of the two hidden layers of policies, values and `rs_q`.
    pub hidden: usize,
    /// Width of the dynamics model's two hidden layers.
    pub dyn_hidden: usize,
    /// `opponent_block`: ranges of the victim's observation.
    pub block: Vec<[usize; 2]>,
    /// `attacker_self_block`: ranges of the attacker's observation.
    pub self_block: Option<Vec<[usize; 2]>>,
    pub with_rs_q: bool,
    pub seed: u64,
}

impl SynthSpec {
    /// Small enough for exhaustive tests (finite differences over every
    /// entry): observations 12 / 14, actions 3 / 4, hidden 16, dynamics 32,
    /// a two-range opponent block of 6 entries, self block and `rs_q` present.
    pub fn small(seed: u64) -> SynthSpec {
        SynthSpec {
            obs_att: 12,
            obs_vic: 14,
            act_att: 3,
            act_vic: 4,
            hidden: 16,
            dyn_hidden: 32,
            block: vec![[2, 5], [9, 12]],
            self_block: Some(vec![[0, 3], [6, 9]]),
            with_rs_q: true,
            seed,
        }
    }

    /// Realistic sizes, for benchmarks (Sumo Ants' observation size): observations 137,
    /// actions 8, 64×64 policies and values, a 256×256 dynamics model, an
    /// opponent block of 15 entries in two ranges.
    pub fn realistic(seed: u64) -> SynthSpec {
        SynthSpec {
            obs_att: 137,
            obs_vic: 137,
            act_att: 8,
            act_vic: 8,
            hidden: 64,
            dyn_hidden: 256,
            block: vec![[30, 37], [90, 98]],
            self_block: Some(vec![[0, 7], [20, 28]]),
            with_rs_q: true,
            seed,
        }
    }
}

/// What [`write_bundle`] wrote: the folder, the manifest and every network.
///
/// The dynamics model's input is `[obs_att, obs_vic, act_att, act_vic]` and
/// its output `[dobs_att, dobs_vic]`; `rs_q`'s input is `[obs_vic, act_vic]`.
#[derive(Clone, Debug)]
pub struct SynthBundle {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub networks: Networks<Mlp>,
}

impl SynthBundle {
    /// The network behind `id`.
    pub fn mlp(&self, id: NetworkId) -> Option<&Mlp> {
        self.networks.get(id)
    }
}

/// The detector threshold written to every synthetic manifest.
pub const RESIDUAL_THRESHOLD: f32 = 3.0;

/// The chained thresholds [`set_chained_thresholds`] gives the test bundles
/// that need the chained check: chain lengths 2, 3 and 4 (and longer).
pub const CHAINED_THRESHOLDS: [f32; 3] = [3.5, 4.0, 4.5];

/// Sets (or, with `None`, removes) the bundle's
/// `detector.chained_residual_thresholds`: synthetic bundles are written
/// without them, as bundles exported before the chained check were.
pub fn set_chained_thresholds(dir: &Path, thresholds: Option<Vec<f32>>) -> Result<()> {
    let mut m = Manifest::read(dir)?;
    m.detector.chained_residual_thresholds = thresholds;
    m.write(dir)?;
    Ok(())
}

/// Generates the bundle of `spec` into `dir` (created if needed): the six
/// (or five) ONNX files, then `bundle.json`.
pub fn write_bundle(dir: &Path, spec: &SynthSpec) -> Result<SynthBundle> {
    for (what, v) in [
        ("obs_att", spec.obs_att),
        ("obs_vic", spec.obs_vic),
        ("act_att", spec.act_att),
        ("act_vic", spec.act_vic),
        ("hidden", spec.hidden),
        ("dyn_hidden", spec.dyn_hidden),
    ] {
        if v == 0 {
            return Err(Error::invalid(
                format!("synth spec {what}"),
                "must be positive",
            ));
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    // Draw order is part of the format: changing it changes every file.
    let scale_att = positive_scales(spec.obs_att, &mut rng);
    let scale_vic = positive_scales(spec.obs_vic, &mut rng);
    let mean_att = means(&scale_att, &mut rng);
    let mean_vic = means(&scale_vic, &mut rng);
    let log_std_att = log_stds(spec.act_att, &mut rng);
    let log_std_vic = log_stds(spec.act_vic, &mut rng);

    let agent = |obs: usize, act: usize, scale: &[f32], log_std: Vec<f32>| AgentSpec {
        obs_dim: obs,
        act_dim: act,
        act_low: vec![-1.0; act],
        act_high: vec![1.0; act],
        obs_scale: scale.to_vec(),
        log_std: Some(log_std),
        obs_mean: None,
    };
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION,
        game: "synthetic".into(),
        method: Method {
            name: "synthetic".into(),
            settings: MethodSettings {
                seed: Some(spec.seed),
                ..Default::default()
            },
        },
        agents: Agents {
            attacker: agent(spec.obs_att, spec.act_att, &scale_att, log_std_att),
            victim: agent(spec.obs_vic, spec.act_vic, &scale_vic, log_std_vic),
        },
        opponent_block: spec.block.clone(),
        attacker_self_block: spec.self_block.clone(),
        starts: None,
        networks: Networks::default(),
        detector: Detector {
            residual_threshold: RESIDUAL_THRESHOLD,
            chained_residual_thresholds: None,
            latch_steps: None,
        },
    };
    // Refuse a bad spec (a block out of range, ...) before writing anything:
    // validate with placeholder network entries.
    let manifest_path = dir.join(MANIFEST_FILE);
    {
        let mut probe = manifest.clone();
        for id in NetworkId::ALL {
            if id != NetworkId::RsQ || spec.with_rs_q {
                let ports = id.ports(&probe.agents);
                probe.networks.set(
                    id,
                    Some(NetworkSpec {
                        file: file_name(id),
                        sha256: "0".repeat(64),
                        inputs: ports.inputs.iter().map(|p| p.role.to_string()).collect(),
                        outputs: ports.outputs.iter().map(|p| p.role.to_string()).collect(),
                    }),
                );
            }
        }
        probe.validate(&manifest_path)?;
    }

    let (h, dh) = (spec.hidden, spec.dyn_hidden);
    let normed = |mut net: Mlp, mean: Vec<f32>, std: Vec<f32>| {
        net.norm = Some(ObsNorm {
            mean,
            std,
            clip: 5.0,
        });
        net
    };
    let policy = |obs: usize, act: usize, mean: &[f32], std: &[f32], rng: &mut ChaCha8Rng| {
        normed(
            Mlp::random(&[obs, h, h, act], Activation::Tanh, rng),
            mean.to_vec(),
            std.to_vec(),
        )
    };
    let victim_policy = policy(spec.obs_vic, spec.act_vic, &mean_vic, &scale_vic, &mut rng);
    let victim_value = policy(spec.obs_vic, 1, &mean_vic, &scale_vic, &mut rng);
    let attacker_policy = policy(spec.obs_att, spec.act_att, &mean_att, &scale_att, &mut rng);
    let attacker_value = policy(spec.obs_att, 1, &mean_att, &scale_att, &mut rng);

    // Dynamics: raw-unit observations are normalised like the policies'
    // (actions are already O(1)); the predicted Δobs is about a tenth of each
    // dimension's scale, so an h-step imagined rollout stays plausible.
    let (oa, ov, aa, av) = (spec.obs_att, spec.obs_vic, spec.act_att, spec.act_vic);
    let mut dynamics = normed(
        Mlp::random(
            &[oa + ov + aa + av, dh, dh, oa + ov],
            Activation::Tanh,
            &mut rng,
        ),
        [&mean_att[..], &mean_vic, &vec![0.0; aa + av]].concat(),
        [&scale_att[..], &scale_vic, &vec![1.0; aa + av]].concat(),
    );
    let out_scale: Vec<f32> = scale_att
        .iter()
        .chain(&scale_vic)
        .map(|s| 0.1 * s)
        .collect();
    let last = dynamics.layers.last_mut().expect("dynamics has layers");
    for (o, s) in out_scale.iter().enumerate() {
        last.weight[o * last.in_dim..(o + 1) * last.in_dim]
            .iter_mut()
            .for_each(|w| *w *= s);
        last.bias[o] *= s;
    }
    let rs_q = spec.with_rs_q.then(|| {
        normed(
            Mlp::random(&[ov + av, h, h, 1], Activation::Tanh, &mut rng),
            [&mean_vic[..], &vec![0.0; av]].concat(),
            [&scale_vic[..], &vec![1.0; av]].concat(),
        )
    });

    let mut networks: Networks<Mlp> = [
        (NetworkId::VictimPolicy, victim_policy),
        (NetworkId::VictimValue, victim_value),
        (NetworkId::AttackerPolicy, attacker_policy),
        (NetworkId::AttackerValue, attacker_value),
        (NetworkId::Dynamics, dynamics),
    ]
    .into_iter()
    .collect();
    networks.set(NetworkId::RsQ, rs_q);
    let models = networks.map(|id, net| match id {
        NetworkId::VictimPolicy | NetworkId::AttackerPolicy => mlp::policy_model(net),
        NetworkId::VictimValue | NetworkId::AttackerValue => mlp::value_model(net),
        NetworkId::Dynamics => mlp::dynamics_model(net, oa, ov, aa, av),
        NetworkId::RsQ => mlp::q_model(net, ov, av),
    });
    let manifest = crate::bundle::write(dir, &manifest, &models)?;
    Ok(SynthBundle {
        dir: dir.to_path_buf(),
        manifest,
        networks,
    })
}

/// Per-dimension scales spread over an order of magnitude, so a test that
/// confuses raw and scaled units fails.
fn positive_scales(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(0.25f32..2.5)).collect()
}

fn means(scale: &[f32], rng: &mut ChaCha8Rng) -> Vec<f32> {
    scale
        .iter()
        .map(|s| s * rng.random_range(-0.5f32..0.5))
        .collect()
}

fn log_stds(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.2f32..-0.3)).collect()
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    /// A fresh small bundle in its own temporary folder.
    fn fresh() -> (tempfile::TempDir, SynthBundle) {
        let tmp = tempfile::tempdir().unwrap();
        let sb = write_bundle(tmp.path(), &SynthSpec::small(42)).unwrap();
        (tmp, sb)
    }

    fn read_all(dir: &Path) -> BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (
                    e.file_name().into_string().unwrap(),
                    std::fs::read(e.path()).unwrap(),
                )
            })
            .collect()
    }

    fn manifest_field(e: &Error) -> &str {
        match e {
            Error::Manifest { field, .. } => field,
            other => panic!("expected a manifest error, got {other:?}"),
        }
    }

    #[test]
    fn same_seed_same_bytes() {
        let (a, b, c) = (
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
        );
        write_bundle(a.path(), &SynthSpec::small(5)).unwrap();
        write_bundle(b.path(), &SynthSpec::small(5)).unwrap();
        write_bundle(c.path(), &SynthSpec::small(6)).unwrap();
        let (fa, fb, fc) = (read_all(a.path()), read_all(b.path()), read_all(c.path()));
        let names: Vec<&str> = fa.keys().map(String::as_str).collect();
        assert_eq!(
            names,
            [
                "attacker_policy.onnx",
                "attacker_value.onnx",
                "bundle.json",
                "dynamics.onnx",
                "rs_q.onnx",
                "victim_policy.onnx",
                "victim_value.onnx"
            ]
        );
        assert_eq!(fa, fb);
        for (name, bytes) in &fa {
            assert_ne!(
                Some(bytes),
                fc.get(name),
                "{name} does not depend on the seed"
            );
        }
    }

    #[test]
    fn victim_reads_the_opponent_block() {
        let (_tmp, sb) = fresh();
        let s = vec![0.1; 14];
        let base_pi = sb.networks[NetworkId::VictimPolicy].forward_f64(&s);
        let base_v = sb.networks[NetworkId::VictimValue].forward_f64(&s);
        for i in sb.manifest.opponent_indices() {
            let mut t = s.clone();
            t[i] += sb.manifest.agents.victim.obs_scale[i] as f64;
            let dpi: f64 = sb.networks[NetworkId::VictimPolicy]
                .forward_f64(&t)
                .iter()
                .zip(&base_pi)
                .map(|(a, b)| (a - b).abs())
                .sum();
            let dv = (sb.networks[NetworkId::VictimValue].forward_f64(&t)[0] - base_v[0]).abs();
            assert!(
                dpi > 1e-3 && dv > 1e-4,
                "index {i}: policy moved {dpi}, value {dv}"
            );
        }
    }

    #[test]
    fn bad_spec_writes_nothing() {
        let tmp = tempfile::tempdir().unwrap();
        let spec = SynthSpec {
            block: vec![[10, 20]],
            ..SynthSpec::small(1)
        };
        let e = write_bundle(tmp.path(), &spec).unwrap_err();
        assert_eq!(manifest_field(&e), "opponent_block[0]");
        assert!(read_all(tmp.path()).is_empty());
    }
}
