//! Attack objectives and PGD on the synthetic test bundle.
//!
//! Gradient oracles, neither of which shares code with `graph::autodiff`:
//! - hand-written f64 backpropagation through the bundle's MLPs (below),
//!   tolerance `1e-3 · max(1, |g|)` per entry (the runtime computes in f32);
//! - central finite differences of the objective as the runtime computes it
//!   (f32, step 1e-2), tolerance `5e-3 · max(1, |g|)` per entry.
//!
//! Every test runs on both executors (native and ONNX Runtime).

// Index loops mirror the formulas of the hand-written references.
#![allow(clippy::needless_range_loop)]

use dmat::attack::Start;
use dmat::bundle::NetworkId;
use dmat::onnx::mlp::{Activation, Mlp};
use dmat::synth::{SynthBundle, SynthSpec, write_bundle};
use dmat::{
    Agent, AttackConfig, AttackKind, Backend, CheckConfig, Error, FlaReading, Previous, Runtime,
    RuntimeOptions,
};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// ---- f64 reference: MLP forward with a tape, and its vector-Jacobian product ----

struct Tape {
    /// Normalised input and whether each entry was clipped.
    clipped: Vec<bool>,
    /// Post-activation of each layer (the last one is the output).
    acts: Vec<Vec<f64>>,
}

fn act_f(a: Activation, z: f64) -> f64 {
    match a {
        Activation::Tanh => z.tanh(),
        Activation::Relu => z.max(0.0),
        Activation::Identity => z,
    }
}

/// Derivative of the activation, written in terms of its output `y` and input `z`.
fn act_df(a: Activation, z: f64, y: f64) -> f64 {
    match a {
        Activation::Tanh => 1.0 - y * y,
        Activation::Relu => (z > 0.0) as i32 as f64,
        Activation::Identity => 1.0,
    }
}

fn forward(m: &Mlp, x: &[f64]) -> (Vec<f64>, Tape, Vec<Vec<f64>>) {
    let (mut h, clipped) = match &m.norm {
        Some(n) => {
            let mut c = Vec::new();
            let h = x
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    let u = (v - n.mean[i] as f64) / n.std[i] as f64;
                    let lim = n.clip as f64;
                    c.push(u.abs() > lim);
                    u.clamp(-lim, lim)
                })
                .collect();
            (h, c)
        }
        None => (x.to_vec(), vec![false; x.len()]),
    };
    let mut acts = vec![h.clone()];
    let mut pre = Vec::new();
    let last = m.layers.len() - 1;
    for (i, l) in m.layers.iter().enumerate() {
        let a = if i == last {
            m.output_activation
        } else {
            m.hidden_activation
        };
        let z: Vec<f64> = (0..l.out_dim)
            .map(|o| {
                (0..l.in_dim).fold(l.bias[o] as f64, |s, k| {
                    s + l.weight[o * l.in_dim + k] as f64 * h[k]
                })
            })
            .collect();
        h = z.iter().map(|&v| act_f(a, v)).collect();
        pre.push(z);
        acts.push(h.clone());
    }
    (h, Tape { clipped, acts }, pre)
}

/// `gy ↦ (∂y/∂x)ᵀ gy` for the input recorded in the tape.
fn vjp(m: &Mlp, tape: &(Vec<f64>, Tape, Vec<Vec<f64>>), gy: &[f64]) -> Vec<f64> {
    let (_, t, pre) = tape;
    let mut g = gy.to_vec();
    let last = m.layers.len() - 1;
    for (i, l) in m.layers.iter().enumerate().rev() {
        let a = if i == last {
            m.output_activation
        } else {
            m.hidden_activation
        };
        let gz: Vec<f64> = (0..l.out_dim)
            .map(|o| g[o] * act_df(a, pre[i][o], t.acts[i + 1][o]))
            .collect();
        g = (0..l.in_dim)
            .map(|k| {
                (0..l.out_dim)
                    .map(|o| gz[o] * l.weight[o * l.in_dim + k] as f64)
                    .sum()
            })
            .collect();
    }
    match &m.norm {
        Some(n) => g
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                if t.clipped[i] {
                    0.0
                } else {
                    v / n.std[i] as f64
                }
            })
            .collect(),
        None => g,
    }
}

fn eval(m: &Mlp, x: &[f64]) -> (Vec<f64>, Tape, Vec<Vec<f64>>) {
    forward(m, x)
}

struct Ref<'a> {
    b: &'a SynthBundle,
    block: Vec<usize>,
    self_block: Option<Vec<usize>>,
    sigma2: Vec<f64>,
}

fn add_block(s: &[f64], idx: &[usize], d: &[f64]) -> Vec<f64> {
    let mut o = s.to_vec();
    for (c, &j) in idx.iter().enumerate() {
        o[j] += d[c];
    }
    o
}

fn read_block(g: &[f64], idx: &[usize]) -> Vec<f64> {
    idx.iter().map(|&j| g[j]).collect()
}

impl Ref<'_> {
    fn vdiff(&self, _sa: &[f64], sv: &[f64], d: &[f64]) -> (f64, Vec<f64>) {
        let x = add_block(sv, &self.block, d);
        let t = eval(&self.b.networks[NetworkId::VictimValue], &x);
        let g = vjp(&self.b.networks[NetworkId::VictimValue], &t, &[-1.0]);
        (-t.0[0], read_block(&g, &self.block))
    }

    /// KL and its gradient with respect to the perturbed observation.
    fn kl(&self, sv: &[f64], x: &[f64]) -> (f64, Vec<f64>) {
        let mu0 = eval(&self.b.networks[NetworkId::VictimPolicy], sv).0;
        let t = eval(&self.b.networks[NetworkId::VictimPolicy], x);
        let mu1 = &t.0;
        let j = (0..mu0.len())
            .map(|i| (mu0[i] - mu1[i]).powi(2) / (2.0 * self.sigma2[i]))
            .sum();
        let gmu: Vec<f64> = (0..mu0.len())
            .map(|i| -(mu0[i] - mu1[i]) / self.sigma2[i])
            .collect();
        (j, vjp(&self.b.networks[NetworkId::VictimPolicy], &t, &gmu))
    }

    fn mad(&self, _sa: &[f64], sv: &[f64], d: &[f64]) -> (f64, Vec<f64>) {
        let x = add_block(sv, &self.block, d);
        let (j, g) = self.kl(sv, &x);
        (j, read_block(&g, &self.block))
    }

    fn neg_q(&self, sv: &[f64], x: &[f64]) -> (f64, Vec<f64>) {
        let q = &self.b.networks[NetworkId::RsQ];
        let tp = eval(&self.b.networks[NetworkId::VictimPolicy], x);
        let mut qin = sv.to_vec();
        qin.extend_from_slice(&tp.0);
        let tq = eval(q, &qin);
        let gq = vjp(q, &tq, &[-1.0]);
        let g_act = &gq[sv.len()..];
        (
            -tq.0[0],
            vjp(&self.b.networks[NetworkId::VictimPolicy], &tp, g_act),
        )
    }

    fn rs(&self, _sa: &[f64], sv: &[f64], d: &[f64]) -> (f64, Vec<f64>) {
        let x = add_block(sv, &self.block, d);
        let (j, g) = self.neg_q(sv, &x);
        (j, read_block(&g, &self.block))
    }

    fn rs_mad(&self, w: f64, sv: &[f64], d: &[f64]) -> (f64, Vec<f64>) {
        let x = add_block(sv, &self.block, d);
        let (j1, g1) = self.neg_q(sv, &x);
        let (j2, g2) = self.kl(sv, &x);
        let g: Vec<f64> = g1.iter().zip(&g2).map(|(a, b)| a + w * b).collect();
        (j1 + w * j2, read_block(&g, &self.block))
    }

    /// Σ_{i=0..h} V_a(ŝ_a^i) − V_v(ŝ_v^i) through the dynamics model, with
    /// backpropagation through time written out by hand.
    fn fla(&self, h: usize, sa: &[f64], sv: &[f64], d: &[f64]) -> (f64, Vec<f64>) {
        let b = self.b;
        let (na, nv) = (sa.len(), sv.len());
        let mut s_a = match &self.self_block {
            Some(idx) => add_block(sa, idx, d),
            None => sa.to_vec(),
        };
        let mut s_v = add_block(sv, &self.block, d);
        let mut states = Vec::new();
        let mut j = 0.0;
        for i in 0..=h {
            j += eval(&b.networks[NetworkId::AttackerValue], &s_a).0[0]
                - eval(&b.networks[NetworkId::VictimValue], &s_v).0[0];
            states.push((s_a.clone(), s_v.clone()));
            if i < h {
                let aa = eval(&b.networks[NetworkId::AttackerPolicy], &s_a).0;
                let av = eval(&b.networks[NetworkId::VictimPolicy], &s_v).0;
                let mut din = s_a.clone();
                din.extend_from_slice(&s_v);
                din.extend_from_slice(&aa);
                din.extend_from_slice(&av);
                let step = eval(&b.networks[NetworkId::Dynamics], &din).0;
                s_a = s_a.iter().zip(&step[..na]).map(|(x, y)| x + y).collect();
                s_v = s_v.iter().zip(&step[na..]).map(|(x, y)| x + y).collect();
            }
        }
        // Backward: (ga, gv) = ∂J/∂ŝ^i, accumulated from i = h down to 0.
        let mut ga = vec![0.0; na];
        let mut gv = vec![0.0; nv];
        for i in (0..=h).rev() {
            let (s_a, s_v) = &states[i];
            if i < h {
                // ŝ^{i+1} = ŝ^i + f(ŝ_a^i, ŝ_v^i, μ_a(ŝ_a^i), μ_v(ŝ_v^i))
                let ta = eval(&b.networks[NetworkId::AttackerPolicy], s_a);
                let tv = eval(&b.networks[NetworkId::VictimPolicy], s_v);
                let mut din = s_a.clone();
                din.extend_from_slice(s_v);
                din.extend_from_slice(&ta.0);
                din.extend_from_slice(&tv.0);
                let td = eval(&b.networks[NetworkId::Dynamics], &din);
                let mut gnext = ga.clone();
                gnext.extend_from_slice(&gv);
                let gin = vjp(&b.networks[NetworkId::Dynamics], &td, &gnext);
                let act_a = ta.0.len();
                let g_aa = vjp(
                    &b.networks[NetworkId::AttackerPolicy],
                    &ta,
                    &gin[na + nv..na + nv + act_a],
                );
                let g_av = vjp(
                    &b.networks[NetworkId::VictimPolicy],
                    &tv,
                    &gin[na + nv + act_a..],
                );
                for k in 0..na {
                    ga[k] += gin[k] + g_aa[k];
                }
                for k in 0..nv {
                    gv[k] += gin[na + k] + g_av[k];
                }
            }
            let tva = eval(&b.networks[NetworkId::AttackerValue], s_a);
            let tvv = eval(&b.networks[NetworkId::VictimValue], s_v);
            let da = vjp(&b.networks[NetworkId::AttackerValue], &tva, &[1.0]);
            let dv = vjp(&b.networks[NetworkId::VictimValue], &tvv, &[-1.0]);
            for k in 0..na {
                ga[k] += da[k];
            }
            for k in 0..nv {
                gv[k] += dv[k];
            }
        }
        let mut g = read_block(&gv, &self.block);
        if let Some(idx) = &self.self_block {
            for (c, v) in read_block(&ga, idx).iter().enumerate() {
                g[c] += v;
            }
        }
        (j, g)
    }
}

impl Ref<'_> {
    /// The consequence reading: the victim acts on `s_v + P_v δ`, the true
    /// pair steps with that action, and Σ_{i=1..h} V_a(ŝ_a^i) − V_v(ŝ_v^i)
    /// is scored, with backpropagation through time written out by hand.
    fn fla_consequence(&self, h: usize, sa: &[f64], sv: &[f64], d: &[f64]) -> (f64, Vec<f64>) {
        assert!(h >= 1, "the consequence reading has no horizon 0");
        let b = self.b;
        let net = |id| &b.networks[id];
        let (na, nv) = (sa.len(), sv.len());
        let x = add_block(sv, &self.block, d);
        // One dynamics step from (s_a, s_v) with actions (a_a, a_v): the
        // tapes of every network on the way, for the backward pass.
        struct Step {
            s_a: Vec<f64>,
            s_v: Vec<f64>,
            ta: (Vec<f64>, Tape, Vec<Vec<f64>>),
            tv: (Vec<f64>, Tape, Vec<Vec<f64>>),
            td: (Vec<f64>, Tape, Vec<Vec<f64>>),
        }
        let step = |s_a: &[f64], s_v: &[f64], obs_pol_v: &[f64]| {
            let ta = eval(net(NetworkId::AttackerPolicy), s_a);
            let tv = eval(net(NetworkId::VictimPolicy), obs_pol_v);
            let mut din = s_a.to_vec();
            din.extend_from_slice(s_v);
            din.extend_from_slice(&ta.0);
            din.extend_from_slice(&tv.0);
            let td = eval(net(NetworkId::Dynamics), &din);
            Step {
                s_a: s_a.to_vec(),
                s_v: s_v.to_vec(),
                ta,
                tv,
                td,
            }
        };
        let next = |st: &Step| -> (Vec<f64>, Vec<f64>) {
            let o = &st.td.0;
            (
                st.s_a.iter().zip(&o[..na]).map(|(x, y)| x + y).collect(),
                st.s_v.iter().zip(&o[na..]).map(|(x, y)| x + y).collect(),
            )
        };
        // Forward: step 0 from the true pair, the victim acting on x.
        let mut steps = vec![step(sa, sv, &x)];
        let mut states = Vec::new();
        let mut j = 0.0;
        for i in 1..=h {
            let (s_a, s_v) = next(steps.last().unwrap());
            j += eval(net(NetworkId::AttackerValue), &s_a).0[0]
                - eval(net(NetworkId::VictimValue), &s_v).0[0];
            if i < h {
                steps.push(step(&s_a, &s_v, &s_v));
            }
            states.push((s_a, s_v));
        }
        // Backward: (ga, gv) = ∂J/∂ŝ^i from i = h down to 1, then through step 0.
        let mut ga = vec![0.0; na];
        let mut gv = vec![0.0; nv];
        for i in (1..=h).rev() {
            let (s_a, s_v) = &states[i - 1];
            if i < h {
                let st = &steps[i];
                let mut gnext = ga.clone();
                gnext.extend_from_slice(&gv);
                let gin = vjp(net(NetworkId::Dynamics), &st.td, &gnext);
                let act_a = st.ta.0.len();
                let g_aa = vjp(
                    net(NetworkId::AttackerPolicy),
                    &st.ta,
                    &gin[na + nv..na + nv + act_a],
                );
                let g_av = vjp(
                    net(NetworkId::VictimPolicy),
                    &st.tv,
                    &gin[na + nv + act_a..],
                );
                for k in 0..na {
                    ga[k] += gin[k] + g_aa[k];
                }
                for k in 0..nv {
                    gv[k] += gin[na + k] + g_av[k];
                }
            }
            let tva = eval(net(NetworkId::AttackerValue), s_a);
            let tvv = eval(net(NetworkId::VictimValue), s_v);
            let da = vjp(net(NetworkId::AttackerValue), &tva, &[1.0]);
            let dv = vjp(net(NetworkId::VictimValue), &tvv, &[-1.0]);
            for k in 0..na {
                ga[k] += da[k];
            }
            for k in 0..nv {
                gv[k] += dv[k];
            }
        }
        // Step 0: δ reaches ŝ^1 only through the victim's action μ_v(x).
        let st = &steps[0];
        let mut gnext = ga;
        gnext.extend_from_slice(&gv);
        let gin = vjp(net(NetworkId::Dynamics), &st.td, &gnext);
        let act_a = st.ta.0.len();
        let gx = vjp(
            net(NetworkId::VictimPolicy),
            &st.tv,
            &gin[na + nv + act_a..],
        );
        (j, read_block(&gx, &self.block))
    }

    /// The objective of `cfg` and its gradient, from the f64 reference.
    fn of(&self, cfg: &AttackConfig, sa: &[f64], sv: &[f64], d: &[f64]) -> (f64, Vec<f64>) {
        match (cfg.kind, cfg.reading) {
            (AttackKind::Vdiff, _) => self.vdiff(sa, sv, d),
            (AttackKind::Mad, _) => self.mad(sa, sv, d),
            (AttackKind::Rs, _) => self.rs(sa, sv, d),
            (AttackKind::RsMad, _) => self.rs_mad(cfg.mad_weight as f64, sv, d),
            (AttackKind::Fla, FlaReading::Literal) => self.fla(cfg.horizon, sa, sv, d),
            (AttackKind::Fla, FlaReading::Consequence) => {
                self.fla_consequence(cfg.horizon, sa, sv, d)
            }
            (AttackKind::Random, _) => unreachable!("random has no objective"),
        }
    }
}

// ---- fixtures ------------------------------------------------------------------

/// Every test runs on both executors.
const BACKENDS: [Backend; 2] = [Backend::Native, Backend::Ort];

fn opts(backend: Backend) -> RuntimeOptions {
    RuntimeOptions {
        backend,
        ..RuntimeOptions::default()
    }
}

fn open_small(seed: u64, backend: Backend) -> (tempfile::TempDir, SynthBundle, Runtime) {
    let dir = tempfile::tempdir().unwrap();
    let b = write_bundle(dir.path(), &SynthSpec::small(seed)).unwrap();
    let rt = Runtime::open(dir.path(), &opts(backend)).expect("open synthetic bundle");
    (dir, b, rt)
}

/// Observations near the networks' normalisation centre (so the clip in
/// the normalisation is rarely active: kinks spoil finite differences).
fn observations(m: &Mlp, n: usize, rng: &mut ChaCha8Rng) -> Array2<f32> {
    let norm = m.norm.as_ref().unwrap();
    Array2::from_shape_fn((n, m.layers[0].in_dim), |(_, j)| {
        norm.mean[j] + norm.std[j] * rng.random_range(-1.5f32..1.5)
    })
}

fn reference(b: &SynthBundle) -> Ref<'_> {
    let m = &b.manifest;
    let idx = |r: &[[usize; 2]]| r.iter().flat_map(|&[a, e]| a..e).collect::<Vec<_>>();
    Ref {
        b,
        block: idx(&m.opponent_block),
        self_block: m.attacker_self_block.as_deref().map(idx),
        sigma2: m
            .agents
            .victim
            .log_std
            .as_ref()
            .unwrap()
            .iter()
            .map(|&l| (2.0 * l as f64).exp())
            .collect(),
    }
}

fn configs() -> Vec<(String, AttackConfig)> {
    let mut v = vec![];
    for k in [
        AttackKind::Vdiff,
        AttackKind::Mad,
        AttackKind::Rs,
        AttackKind::RsMad,
    ] {
        v.push((
            k.name().to_string(),
            AttackConfig {
                mad_weight: 0.5,
                ..AttackConfig::new(k)
            },
        ));
    }
    for h in [0, 1, 3, 5] {
        v.push((
            format!("fla({h})"),
            AttackConfig {
                horizon: h,
                ..AttackConfig::new(AttackKind::Fla)
            },
        ));
    }
    for h in [1, 3, 5] {
        v.push((
            format!("fla-consequence({h})"),
            AttackConfig {
                horizon: h,
                reading: FlaReading::Consequence,
                ..AttackConfig::new(AttackKind::Fla)
            },
        ));
    }
    v
}

#[test]
fn gradients_match_f64_backprop_and_finite_differences() {
    for backend in BACKENDS {
        gradients_match_f64_backprop_and_finite_differences_on(backend);
    }
}

fn gradients_match_f64_backprop_and_finite_differences_on(backend: Backend) {
    let (_dir, b, rt) = open_small(11, backend);
    check_gradients(&b, rt);
}

/// Without `attacker_self_block`, δ reaches the attacker's networks only
/// through the dynamics model: other column sets in the differentiator.
#[test]
fn gradients_match_without_attacker_self_block() {
    for backend in BACKENDS {
        gradients_match_without_attacker_self_block_on(backend);
    }
}

fn gradients_match_without_attacker_self_block_on(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let spec = SynthSpec {
        self_block: None,
        ..SynthSpec::small(21)
    };
    let b = write_bundle(dir.path(), &spec).unwrap();
    let rt = Runtime::open(dir.path(), &opts(backend)).unwrap();
    check_gradients(&b, rt);
}

/// Opponent ranges listed out of order: δ's columns are not the sorted
/// column set of the observation they are placed in.
#[test]
fn gradients_match_with_unsorted_opponent_ranges() {
    for backend in BACKENDS {
        gradients_match_with_unsorted_opponent_ranges_on(backend);
    }
}

fn gradients_match_with_unsorted_opponent_ranges_on(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let spec = SynthSpec {
        block: vec![[9, 12], [2, 5]],
        self_block: Some(vec![[6, 9], [0, 3]]),
        ..SynthSpec::small(22)
    };
    let b = write_bundle(dir.path(), &spec).unwrap();
    let rt = Runtime::open(dir.path(), &opts(backend)).unwrap();
    check_gradients(&b, rt);
}

fn check_gradients(b: &SynthBundle, mut rt: Runtime) {
    let r = reference(b);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 3;
    let oa = observations(&b.networks[NetworkId::AttackerValue], n, &mut rng);
    let ov = observations(&b.networks[NetworkId::VictimValue], n, &mut rng);
    let scale = &b.manifest.agents.victim.obs_scale;
    let k = r.block.len();
    let delta = Array2::from_shape_fn((n, k), |(_, c)| {
        scale[r.block[c]] * rng.random_range(-0.5f32..0.5)
    });
    for (name, cfg) in configs() {
        let name = format!("{name} ({})", rt.backend());
        let mut run = |d: &Array2<f32>| {
            let (j, g) = rt
                .objective_and_gradient(oa.view(), ov.view(), d.view(), &cfg)
                .unwrap();
            (ndarray::Array1::from(j), g)
        };
        let (j, g) = run(&delta);
        assert_eq!(g.shape(), &[n, k], "{name}: gradient shape");
        for s in 0..n {
            let f = |x: &Array2<f32>| x.row(s).iter().map(|&v| v as f64).collect::<Vec<_>>();
            let (sa, sv, d) = (f(&oa), f(&ov), f(&delta));
            let (jr, gr) = r.of(&cfg, &sa, &sv, &d);
            let jv = j[[s]] as f64;
            assert!(
                (jv - jr).abs() <= 1e-3 * jr.abs().max(1.0),
                "{name}: J[{s}] = {jv}, f64 reference {jr}"
            );
            for c in 0..k {
                let a = g[[s, c]] as f64;
                assert!(
                    (a - gr[c]).abs() <= 1e-3 * gr[c].abs().max(1.0),
                    "{name}: ∂J/∂δ[{s},{c}] = {a}, f64 backprop {}",
                    gr[c]
                );
                // Finite differences of the runtime's own objective output.
                let hstep = 1e-2 * scale[r.block[c]];
                let mut dp = delta.clone();
                dp[[s, c]] += hstep;
                let mut dm = delta.clone();
                dm[[s, c]] -= hstep;
                let fd = (run(&dp).0[[s]] as f64 - run(&dm).0[[s]] as f64) / (2.0 * hstep as f64);
                assert!(
                    (a - fd).abs() <= 5e-3 * a.abs().max(1.0),
                    "{name}: ∂J/∂δ[{s},{c}] = {a}, finite difference {fd}"
                );
            }
        }
    }
}

#[test]
fn every_attack_raises_its_objective_stays_in_the_ball_and_touches_only_the_block() {
    for backend in BACKENDS {
        every_attack_raises_its_objective_stays_in_the_ball_and_touches_only_the_block_on(backend);
    }
}

fn every_attack_raises_its_objective_stays_in_the_ball_and_touches_only_the_block_on(
    backend: Backend,
) {
    let (_dir, b, mut rt) = open_small(12, backend);
    let r = reference(&b);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let n = 16;
    let oa = observations(&b.networks[NetworkId::AttackerValue], n, &mut rng);
    let ov = observations(&b.networks[NetworkId::VictimValue], n, &mut rng);
    let scale = b.manifest.agents.victim.obs_scale.clone();
    let mut all = configs();
    all.push(("random".into(), AttackConfig::new(AttackKind::Random)));
    for (name, cfg) in all {
        let p = rt.perturb(oa.view(), ov.view(), &cfg).unwrap();
        for s in 0..n {
            for j in 0..ov.ncols() {
                let d = p.obs_vic[[s, j]] - ov[[s, j]];
                if r.block.contains(&j) {
                    assert!(
                        d.abs() <= cfg.eps * scale[j] * (1.0 + 1e-5),
                        "{name}: |δ| = {} > ε·scale = {}",
                        d.abs(),
                        cfg.eps * scale[j]
                    );
                } else {
                    assert_eq!(
                        p.obs_vic[[s, j]].to_bits(),
                        ov[[s, j]].to_bits(),
                        "{name}: entry {j} outside the block changed"
                    );
                }
            }
        }
        if cfg.kind == AttackKind::Random {
            assert!(p.delta.iter().any(|&v| v != 0.0), "random: no noise");
            continue;
        }
        // The objective at δ = 0, from the f64 reference (independent of the runtime).
        let zero = vec![0.0; r.block.len()];
        let mut raised = 0;
        for s in 0..n {
            let f = |x: &Array2<f32>| x.row(s).iter().map(|&v| v as f64).collect::<Vec<_>>();
            let (sa, sv) = (f(&oa), f(&ov));
            let at = |d: &[f64]| r.of(&cfg, &sa, &sv, d).0;
            let dstar: Vec<f64> = p.delta.row(s).iter().map(|&v| v as f64).collect();
            let (j0, j1) = (at(&zero), at(&dstar));
            assert!(
                (j1 - p.objective[s] as f64).abs() <= 1e-3 * j1.abs().max(1.0),
                "{name}: reported objective"
            );
            assert!(
                j1 >= j0 - 1e-5,
                "{name}: sample {s}: objective fell from {j0} to {j1}"
            );
            if j1 > j0 + 1e-6 {
                raised += 1;
            }
        }
        assert_eq!(
            raised, n,
            "{name}: objective raised on only {raised} of {n} samples"
        );
    }
}

#[test]
fn zero_eps_changes_nothing_and_seeds_are_deterministic() {
    for backend in BACKENDS {
        zero_eps_changes_nothing_and_seeds_are_deterministic_on(backend);
    }
}

fn zero_eps_changes_nothing_and_seeds_are_deterministic_on(backend: Backend) {
    let (_dir, b, mut rt) = open_small(13, backend);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let oa = observations(&b.networks[NetworkId::AttackerValue], 4, &mut rng);
    let ov = observations(&b.networks[NetworkId::VictimValue], 4, &mut rng);
    for (name, cfg) in configs() {
        let p = rt
            .perturb(oa.view(), ov.view(), &AttackConfig { eps: 0.0, ..cfg })
            .unwrap();
        assert_eq!(p.obs_vic, ov, "{name} at ε = 0");
    }
    let rand = |seed| AttackConfig {
        seed,
        ..AttackConfig::new(AttackKind::Random)
    };
    let a = rt.perturb(oa.view(), ov.view(), &rand(1)).unwrap().obs_vic;
    let a2 = rt.perturb(oa.view(), ov.view(), &rand(1)).unwrap().obs_vic;
    let c = rt.perturb(oa.view(), ov.view(), &rand(2)).unwrap().obs_vic;
    assert_eq!(a, a2);
    assert_ne!(a, c);
    let mad = |seed| AttackConfig {
        seed,
        start: Start::Random,
        ..AttackConfig::new(AttackKind::Mad)
    };
    assert_eq!(
        rt.perturb(oa.view(), ov.view(), &mad(3)).unwrap().obs_vic,
        rt.perturb(oa.view(), ov.view(), &mad(3)).unwrap().obs_vic
    );
}

#[test]
fn bad_inputs_are_refused_with_their_own_errors() {
    for backend in BACKENDS {
        bad_inputs_are_refused_with_their_own_errors_on(backend);
    }
}

fn bad_inputs_are_refused_with_their_own_errors_on(backend: Backend) {
    let (dir, b, mut rt) = open_small(14, backend);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let oa = observations(&b.networks[NetworkId::AttackerValue], 2, &mut rng);
    let mut ov = observations(&b.networks[NetworkId::VictimValue], 2, &mut rng);
    let cfg = AttackConfig::default();
    let wrong = Array2::<f32>::zeros((2, 5));
    assert!(matches!(
        rt.perturb(oa.view(), wrong.view(), &cfg),
        Err(Error::InvalidArgument { .. })
    ));
    let short = Array2::<f32>::zeros((1, ov.ncols()));
    assert!(matches!(
        rt.perturb(oa.view(), short.view(), &cfg),
        Err(Error::InvalidArgument { .. })
    ));
    assert!(matches!(
        rt.perturb(
            oa.view(),
            ov.view(),
            &AttackConfig {
                eps: -1.0,
                ..cfg.clone()
            }
        ),
        Err(Error::InvalidArgument { .. })
    ));
    ov[[1, 3]] = f32::NAN;
    match rt.perturb(oa.view(), ov.view(), &cfg) {
        Err(Error::NonFinite { index, .. }) => assert_eq!(index, ov.ncols() + 3),
        other => panic!("NaN input: {other:?}"),
    }
    assert!(matches!(
        rt.act(Agent::Victim, ov.view()),
        Err(Error::NonFinite { .. })
    ));
    drop(dir);
    // A bundle without rs_q: the RS attacks say which network is missing.
    let dir = tempfile::tempdir().unwrap();
    let b = write_bundle(
        dir.path(),
        &SynthSpec {
            with_rs_q: false,
            ..SynthSpec::small(15)
        },
    )
    .unwrap();
    let mut rt = Runtime::open(dir.path(), &opts(backend)).unwrap();
    let oa = observations(&b.networks[NetworkId::AttackerValue], 1, &mut rng);
    let ov = observations(&b.networks[NetworkId::VictimValue], 1, &mut rng);
    for k in [AttackKind::Rs, AttackKind::RsMad] {
        match rt.perturb(oa.view(), ov.view(), &AttackConfig::new(k)) {
            Err(Error::MissingNetwork { network, .. }) => assert_eq!(network, "rs_q"),
            other => panic!("{k} without rs_q: {other:?}"),
        }
    }
}

#[test]
fn act_and_value_match_the_f64_networks() {
    for backend in BACKENDS {
        act_and_value_match_the_f64_networks_on(backend);
    }
}

fn act_and_value_match_the_f64_networks_on(backend: Backend) {
    let (_dir, b, mut rt) = open_small(16, backend);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let ov = observations(&b.networks[NetworkId::VictimValue], 5, &mut rng);
    let oa = observations(&b.networks[NetworkId::AttackerValue], 5, &mut rng);
    let av = rt.act(Agent::Victim, ov.view()).unwrap();
    let vv = rt.value(Agent::Victim, ov.view()).unwrap();
    let aa = rt.act(Agent::Attacker, oa.view()).unwrap();
    let va = rt.value(Agent::Attacker, oa.view()).unwrap();
    let spec = &b.manifest.agents;
    for s in 0..5 {
        let x: Vec<f64> = ov.row(s).iter().map(|&v| v as f64).collect();
        let mu = eval(&b.networks[NetworkId::VictimPolicy], &x).0;
        for (j, m) in mu.iter().enumerate() {
            let want = m.clamp(
                spec.victim.act_low[j] as f64,
                spec.victim.act_high[j] as f64,
            );
            assert!((av[[s, j]] as f64 - want).abs() < 1e-4);
        }
        assert!((vv[s] as f64 - eval(&b.networks[NetworkId::VictimValue], &x).0[0]).abs() < 1e-4);
        let x: Vec<f64> = oa.row(s).iter().map(|&v| v as f64).collect();
        let mu = eval(&b.networks[NetworkId::AttackerPolicy], &x).0;
        for (j, m) in mu.iter().enumerate() {
            let want = m.clamp(
                spec.attacker.act_low[j] as f64,
                spec.attacker.act_high[j] as f64,
            );
            assert!((aa[[s, j]] as f64 - want).abs() < 1e-4);
        }
        assert!((va[s] as f64 - eval(&b.networks[NetworkId::AttackerValue], &x).0[0]).abs() < 1e-4);
    }
}

#[test]
fn check_reports_drop_deviation_and_flags_surprising_blocks() {
    for backend in BACKENDS {
        check_reports_drop_deviation_and_flags_surprising_blocks_on(backend);
    }
}

fn check_reports_drop_deviation_and_flags_surprising_blocks_on(backend: Backend) {
    let (_dir, b, mut rt) = open_small(17, backend);
    let r = reference(&b);
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let n = 4;
    let pa = observations(&b.networks[NetworkId::AttackerValue], n, &mut rng);
    let pv = observations(&b.networks[NetworkId::VictimValue], n, &mut rng);
    let act_a = rt.act(Agent::Attacker, pa.view()).unwrap();
    let act_v = rt.act(Agent::Victim, pv.view()).unwrap();
    let (na, nv) = rt
        .predict(pa.view(), pv.view(), act_a.view(), act_v.view())
        .unwrap();
    // Observed = predicted for samples 0, 1; samples 2, 3 get their block moved far (10 σ).
    let mut observed = nv.clone();
    let scale = b.manifest.agents.victim.obs_scale.clone();
    for s in 2..n {
        for &j in &r.block {
            observed[[s, j]] += 10.0 * scale[j];
        }
    }
    let prev = Previous {
        obs_att: pa.view(),
        obs_vic: pv.view(),
        act_att: act_a.view(),
        act_vic: act_v.view(),
    };
    let cfg = CheckConfig {
        filter: true,
        ..CheckConfig::default()
    };
    let rep = rt
        .check(na.view(), observed.view(), Some(prev), &cfg)
        .unwrap();
    let res = rep.residual.as_ref().unwrap();
    let flagged = rep.flagged.as_ref().unwrap();
    let thr = b.manifest.detector.residual_threshold;
    assert!(
        res[0] < 1e-4 && res[1] < 1e-4,
        "residual of the prediction itself: {res:?}"
    );
    assert!(
        (res[2] - 10.0).abs() < 1e-3,
        "a 10σ shift is an RMS residual of 10: {res:?}"
    );
    assert_eq!(flagged, &vec![false, false, 10.0 > thr, 10.0 > thr]);
    let filtered = rep.filtered_obs_vic.unwrap();
    for s in 0..n {
        for j in 0..nv.ncols() {
            let want = if flagged[s] && r.block.contains(&j) {
                nv[[s, j]]
            } else {
                observed[[s, j]]
            };
            assert_eq!(filtered[[s, j]], want);
        }
    }
    // The residual check alone gives the check's numbers, without its attacks.
    let alone = rt.residuals(observed.view(), prev, true).unwrap();
    assert_eq!(&alone.residual, res);
    assert_eq!(&alone.flagged, flagged);
    assert_eq!(alone.filtered_obs_vic.as_ref(), Some(&filtered));
    let unfiltered = rt.residuals(observed.view(), prev, false).unwrap();
    assert_eq!(&unfiltered.residual, res);
    assert!(unfiltered.filtered_obs_vic.is_none());
    // Samples 0 and 1 sit near the normalisation centre: both attacks bite.
    // Samples 2 and 3 have their block 10σ out, where the policies'
    // normalisation clips it: no perturbation of the block can matter there.
    for s in 0..2 {
        assert!(rep.fla_drop[s] > 0.0, "fla drop {:?}", rep.fla_drop);
        assert!(
            rep.mad_deviation[s] > 0.0,
            "mad deviation {:?}",
            rep.mad_deviation
        );
    }
    assert!(
        rep.fla_drop.iter().all(|&d| d >= 0.0),
        "fla drop {:?}",
        rep.fla_drop
    );
    // Without the previous step: no residual.
    let rep = rt
        .check(na.view(), observed.view(), None, &CheckConfig::default())
        .unwrap();
    assert!(rep.residual.is_none() && rep.flagged.is_none() && rep.filtered_obs_vic.is_none());
}

/// A victim policy written the way other exporters write an MLP
/// (`torch.onnx.export` of an `nn.Sequential`: Flatten, MatMul by the
/// transposed weight, Add of the bias, Relu; names of its own choosing, no
/// normalisation), swapped into a synthetic bundle: every attack's gradient
/// still matches both oracles.
#[test]
fn gradients_match_for_a_foreign_style_policy() {
    for backend in BACKENDS {
        gradients_match_for_a_foreign_style_policy_on(backend);
    }
}

fn gradients_match_for_a_foreign_style_policy_on(backend: Backend) {
    use dmat::bundle::manifest::{Manifest, NetworkSpec};
    use dmat::onnx::mlp::Linear;
    use dmat::onnx::proto::{
        GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto, ValueInfoProto,
    };

    let dir = tempfile::tempdir().unwrap();
    let mut b = write_bundle(dir.path(), &SynthSpec::small(23)).unwrap();
    let (obs, act) = (
        b.manifest.agents.victim.obs_dim,
        b.manifest.agents.victim.act_dim,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    // Inputs near 0 with unit scale: scale the first layer so Relu kinks stay rare but present.
    let mlp = Mlp {
        norm: None,
        layers: vec![
            Linear::random(obs, 24, 1.0, &mut rng),
            Linear::random(24, act, 1.0, &mut rng),
        ],
        hidden_activation: Activation::Relu,
        output_activation: Activation::Identity,
    };
    let mut nodes = vec![NodeProto::new(
        "Flatten",
        "/0/Flatten",
        &["input"],
        "flat",
        vec![],
    )];
    let mut inits = Vec::new();
    let mut x = "flat".to_string();
    for (k, l) in mlp.layers.iter().enumerate() {
        // torch keeps W as [out, in]; its exporter multiplies by Wᵀ [in, out].
        let wt: Vec<f32> = (0..l.in_dim)
            .flat_map(|i| (0..l.out_dim).map(move |o| (i, o)))
            .map(|(i, o)| l.weight[o * l.in_dim + i])
            .collect();
        inits.push(TensorProto::from_f32(
            &format!("onnx::MatMul_{k}"),
            &[l.in_dim, l.out_dim],
            &wt,
        ));
        inits.push(TensorProto::from_f32(
            &format!("{k}.bias"),
            &[l.out_dim],
            &l.bias,
        ));
        let mm = format!("/{k}/MatMul_output_0");
        let add = format!("/{k}/Add_output_0");
        nodes.push(NodeProto::new(
            "MatMul",
            &format!("/{k}/MatMul"),
            &[&x, &format!("onnx::MatMul_{k}")],
            &mm,
            vec![],
        ));
        let last = k + 1 == mlp.layers.len();
        nodes.push(NodeProto::new(
            "Add",
            &format!("/{k}/Add"),
            &[&mm, &format!("{k}.bias")],
            if last { "output" } else { &add },
            vec![],
        ));
        if !last {
            let r = format!("/{k}/Relu_output_0");
            nodes.push(NodeProto::new(
                "Relu",
                &format!("/{k}/Relu"),
                &[&add],
                &r,
                vec![],
            ));
            x = r;
        }
    }
    let model = ModelProto {
        ir_version: 8,
        producer_name: "pytorch".into(),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: 17,
        }],
        graph: Some(GraphProto {
            node: nodes,
            name: "main_graph".into(),
            initializer: inits,
            input: vec![ValueInfoProto::float_tensor(
                "input",
                &[None, Some(obs as i64)],
            )],
            output: vec![ValueInfoProto::float_tensor(
                "output",
                &[None, Some(act as i64)],
            )],
            ..Default::default()
        }),
        ..Default::default()
    };
    let spec: NetworkSpec =
        NetworkSpec::write_model(dir.path(), "victim_policy_torch.onnx", &model).unwrap();
    assert_eq!(
        (spec.inputs.clone(), spec.outputs.clone()),
        (vec!["input".to_string()], vec!["output".to_string()])
    );
    let mut manifest: Manifest = b.manifest.clone();
    manifest.networks.set(NetworkId::VictimPolicy, Some(spec));
    manifest.write(dir.path()).unwrap();
    b.manifest = manifest;
    b.networks[NetworkId::VictimPolicy] = mlp;
    let rt = Runtime::open(dir.path(), &opts(backend)).unwrap();
    check_gradients(&b, rt);
}

// ---- the consequence reading of fla ----------------------------------------------

/// At horizon 0 the consequence reading has nothing to score (δ acts only
/// through the victim's next action): refused, naming the setting, on both
/// executors, for perturb and for check alike.
#[test]
fn consequence_reading_at_horizon_0_is_refused_clearly() {
    for backend in BACKENDS {
        let (_dir, b, mut rt) = open_small(18, backend);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let oa = observations(&b.networks[NetworkId::AttackerValue], 2, &mut rng);
        let ov = observations(&b.networks[NetworkId::VictimValue], 2, &mut rng);
        let cfg = AttackConfig {
            horizon: 0,
            reading: FlaReading::Consequence,
            ..AttackConfig::new(AttackKind::Fla)
        };
        let e = rt.perturb(oa.view(), ov.view(), &cfg).unwrap_err();
        let msg = e.to_string();
        assert!(
            matches!(e, Error::InvalidArgument { .. })
                && msg.contains("attack.horizon")
                && msg.contains("consequence"),
            "{backend}: {msg}"
        );
        let check = CheckConfig {
            fla: cfg.clone(),
            ..CheckConfig::default()
        };
        let e = rt.check(oa.view(), ov.view(), None, &check).unwrap_err();
        assert!(e.to_string().contains("attack.horizon"), "{backend}: {e}");
        // The other attacks ignore the reading, h 0 included.
        let vdiff = AttackConfig {
            kind: AttackKind::Vdiff,
            ..cfg
        };
        rt.perturb(oa.view(), ov.view(), &vdiff).unwrap();
    }
}

/// `check` measures the objective gain of the reading it is given: its
/// drop equals J(δ*) − J(0) of that reading's f64 reference at the δ* PGD
/// found from 0, and the two readings give different drops.
#[test]
fn check_reports_the_gain_of_the_reading_asked() {
    for backend in BACKENDS {
        let (_dir, b, mut rt) = open_small(19, backend);
        let r = reference(&b);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let n = 4;
        let oa = observations(&b.networks[NetworkId::AttackerValue], n, &mut rng);
        let ov = observations(&b.networks[NetworkId::VictimValue], n, &mut rng);
        let mut drops = Vec::new();
        for reading in FlaReading::ALL {
            let fla = AttackConfig {
                horizon: 2,
                reading,
                start: Start::Zero,
                ..AttackConfig::new(AttackKind::Fla)
            };
            let cfg = CheckConfig {
                fla: fla.clone(),
                ..CheckConfig::default()
            };
            let rep = rt.check(oa.view(), ov.view(), None, &cfg).unwrap();
            let p = rt.perturb(oa.view(), ov.view(), &fla).unwrap();
            for s in 0..n {
                let f = |x: &Array2<f32>| x.row(s).iter().map(|&v| v as f64).collect::<Vec<_>>();
                let (sa, sv, d) = (f(&oa), f(&ov), f(&p.delta));
                let zero = vec![0.0; d.len()];
                let want = r.of(&fla, &sa, &sv, &d).0 - r.of(&fla, &sa, &sv, &zero).0;
                let got = rep.fla_drop[s] as f64;
                assert!(
                    (got - want).abs() <= 1e-3 * want.abs().max(1.0),
                    "{backend} {reading}: drop[{s}] {got}, f64 reference {want}"
                );
                assert!(want > 0.0, "{backend} {reading}: no gain at sample {s}");
            }
            drops.push(rep.fla_drop);
        }
        assert_ne!(
            drops[0], drops[1],
            "{backend}: the readings gave the same drops"
        );
    }
}

/// The shipped bundles, read back as f64 MLPs: the runtime's gradients of
/// both readings at h 1, 3 and 5 equal the hand-written f64 backpropagation,
/// whose own gradient equals f64 central differences of its objective, on
/// both executors. Skipped (with a line) where a game is not shipped.
#[test]
fn both_readings_match_f64_backprop_on_shipped_bundles() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("onnx");
    let mut checked = 0;
    for (game, victim) in [
        ("sumo-ants", "ppo-s1"),
        ("you-shall-not-pass", "dmat-h3-s1"),
    ] {
        let dir = root.join(game).join(victim);
        if !dir.join("bundle.json").exists() {
            eprintln!("{} is not shipped: skipped", dir.display());
            continue;
        }
        let bundle = dmat::Bundle::open(&dir).unwrap();
        let mut networks = dmat::bundle::Networks::new();
        for id in NetworkId::ALL {
            if let Some(net) = bundle.network(id) {
                let mlp = dmat::onnx::mlp::read_mlp(&net.model, "").unwrap();
                networks.insert(id, mlp);
            }
        }
        let shipped = SynthBundle {
            dir: dir.clone(),
            manifest: bundle.manifest.clone(),
            networks,
        };
        let r = reference(&shipped);
        let m = &shipped.manifest;
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        // States near the victim's normalisation centre, as in play.
        let around = |spec: &dmat::bundle::manifest::AgentSpec, rng: &mut ChaCha8Rng| {
            let mean = spec.obs_mean.clone().unwrap_or(vec![0.0; spec.obs_dim]);
            Array2::from_shape_fn((2, spec.obs_dim), |(_, j)| {
                mean[j] + spec.obs_scale[j] * rng.random_range(-0.5f32..0.5)
            })
        };
        let oa = around(&m.agents.attacker, &mut rng);
        let ov = around(&m.agents.victim, &mut rng);
        let scale = &m.agents.victim.obs_scale;
        let delta = Array2::from_shape_fn((2, r.block.len()), |(_, c)| {
            scale[r.block[c]] * rng.random_range(-0.5f32..0.5)
        });
        let mut rts: Vec<Runtime> = BACKENDS
            .iter()
            .map(|&b| Runtime::open(&dir, &opts(b)).unwrap())
            .collect();
        for reading in FlaReading::ALL {
            for h in [1, 3, 5] {
                let cfg = AttackConfig {
                    horizon: h,
                    reading,
                    ..AttackConfig::new(AttackKind::Fla)
                };
                let name = format!("{game}/{victim} {} h{h}", cfg.name());
                let f = |x: &Array2<f32>, s: usize| {
                    x.row(s).iter().map(|&v| v as f64).collect::<Vec<_>>()
                };
                let refs: Vec<(f64, Vec<f64>)> = (0..2)
                    .map(|s| r.of(&cfg, &f(&oa, s), &f(&ov, s), &f(&delta, s)))
                    .collect();
                // The reference's own gradient against f64 central
                // differences, on a few entries of the first sample (the
                // f64 networks are slow in debug builds).
                let (sa, sv, d) = (f(&oa, 0), f(&ov, 0), f(&delta, 0));
                let gr = &refs[0].1;
                let gmax = gr.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(gmax > 1e-6, "{name}: the reference gradient is zero");
                for c in [0, gr.len() / 2, gr.len() - 1] {
                    let hstep = 1e-4 * scale[r.block[c]] as f64;
                    let mut dp = d.clone();
                    dp[c] += hstep;
                    let mut dm = d.clone();
                    dm[c] -= hstep;
                    let fd =
                        (r.of(&cfg, &sa, &sv, &dp).0 - r.of(&cfg, &sa, &sv, &dm).0) / (2.0 * hstep);
                    assert!(
                        (fd - gr[c]).abs() <= 1e-4 * gr[c].abs().max(gmax * 1e-2) + 1e-6,
                        "{name}: f64 backprop {} against f64 central difference {fd}",
                        gr[c]
                    );
                }
                for (rt, backend) in rts.iter_mut().zip(BACKENDS) {
                    let (j, g) = rt
                        .objective_and_gradient(oa.view(), ov.view(), delta.view(), &cfg)
                        .unwrap();
                    for (s, (jr, gr)) in refs.iter().enumerate() {
                        // J is a sum of values of size |V| each: f32 rounding of its terms.
                        let vscale = (h + 1) as f64 * jr.abs().max(1.0);
                        assert!(
                            (j[s] as f64 - jr).abs() <= 1e-4 * vscale,
                            "{name} ({backend}): J[{s}] = {}, f64 reference {jr}",
                            j[s]
                        );
                        let gmax = gr.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                        for c in 0..gr.len() {
                            let a = g[[s, c]] as f64;
                            assert!(
                                (a - gr[c]).abs() <= 2e-3 * gr[c].abs().max(gmax * 1e-2),
                                "{name} ({backend}): ∂J/∂δ[{s},{c}] = {a}, f64 backprop {}",
                                gr[c]
                            );
                        }
                    }
                    checked += 1;
                }
            }
        }
    }
    eprintln!("{checked} shipped-bundle gradients checked");
}
