//! dmat's `Runtime::perturb` (native executor and ONNX Runtime) against the
//! same attacks written in libtorch (tch) as a PyTorch user would write them:
//! eager autograd, no fusion, no TorchScript, one intra-op thread everywhere.
//!
//! Attacks: FLA (h = 1) and MAD, both K = 5 steps of projected signed-gradient
//! ascent with step ε/K per unit of `obs_scale`, keeping per sample the best
//! iterate and scoring the last iterate without a gradient, as dmat's `pgd`
//! does. Networks: the synthetic bundle of the paper's humanoid sizes
//! (`SynthSpec::realistic(1)`) and the shipped Sumo Ants `ppo` bundle.
//!
//! Before anything is timed, the libtorch objective and its autograd
//! gradient are checked against `Runtime::objective_and_gradient` of both
//! executors at δ = 0 and at a fixed δ, so the three columns time the same
//! computation. After the criterion groups a Markdown table of the
//! dmat/libtorch ratios is printed (times from this file's own interleaved
//! timing loop, not from criterion).
//!
//! `cargo bench -p dmat-trainer --bench vs_libtorch`; in test mode
//! (`cargo test -p dmat-trainer --benches`) only the parity checks and one
//! call of each benchmark run.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, SamplingMode, Throughput};
use dmat::attack::uniform_in_ball;
use dmat::bundle::manifest::Manifest;
use dmat::onnx::mlp::{Activation, Mlp, read_mlp};
use dmat::synth::{SynthSpec, write_bundle};
use dmat::{AttackConfig, AttackKind, Backend, Bundle, Runtime, RuntimeOptions};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

const BATCHES: [usize; 2] = [1, 256];
/// Relative tolerance of the parity checks.
const TOL: f32 = 1e-4;
const OPTS: (Kind, Device) = (Kind::Float, Device::Cpu);

// ---------------------------------------------------------------------------
// The networks in libtorch.

/// An `Mlp` (src/onnx/mlp.rs) as libtorch tensors: `clip((x − mean) / std,
/// −clip, clip)`, then `y = x Wᵀ + b` per layer (`W` is `[out, in]`, the
/// layout of `torch.nn.Linear.weight`), the hidden activation after every
/// layer but the last, which gets the output activation.
struct TorchMlp {
    norm: Option<(Tensor, Tensor, f64)>,
    layers: Vec<(Tensor, Tensor)>,
    hidden: Activation,
    output: Activation,
}

fn activate(x: Tensor, a: Activation) -> Tensor {
    match a {
        Activation::Tanh => x.tanh(),
        Activation::Relu => x.relu(),
        Activation::Identity => x,
    }
}

impl TorchMlp {
    fn new(m: &Mlp) -> TorchMlp {
        m.validate().expect("a valid MLP");
        TorchMlp {
            norm: m.norm.as_ref().map(|n| {
                (
                    Tensor::from_slice(&n.mean),
                    Tensor::from_slice(&n.std),
                    f64::from(n.clip),
                )
            }),
            layers: m
                .layers
                .iter()
                .map(|l| {
                    (
                        Tensor::from_slice(&l.weight).view([l.out_dim as i64, l.in_dim as i64]),
                        Tensor::from_slice(&l.bias),
                    )
                })
                .collect(),
            hidden: m.hidden_activation,
            output: m.output_activation,
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = match &self.norm {
            Some((mean, std, clip)) => ((x - mean) / std).clamp(-clip, *clip),
            None => x.shallow_clone(),
        };
        let last = self.layers.len() - 1;
        for (i, (w, b)) in self.layers.iter().enumerate() {
            let a = if i == last { self.output } else { self.hidden };
            h = activate(h.linear(w, Some(b)), a);
        }
        h
    }
}

/// The bundle's five networks and the facts the attacks need, in libtorch.
struct TorchAttack {
    victim_policy: TorchMlp,
    victim_value: TorchMlp,
    attacker_policy: TorchMlp,
    attacker_value: TorchMlp,
    /// `[s_a, s_v, a_a, a_v] -> [Δs_a, Δs_v]`.
    dynamics: TorchMlp,
    obs_att: i64,
    obs_vic: i64,
    /// `opponent_block` and `attacker_self_block` as index tensors.
    opponent: Tensor,
    attacker_self: Option<Tensor>,
    /// `1 / (2σ²)` of the victim policy.
    half_inv_var: Tensor,
    /// ε · obs_scale and ε/K · obs_scale on the opponent block, `[k]`.
    radius: Tensor,
    step: Tensor,
}

/// The attacks this file times.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Attack {
    FlaH1K5,
    MadK5,
}

impl Attack {
    const ALL: [Attack; 2] = [Attack::FlaH1K5, Attack::MadK5];

    fn name(self) -> &'static str {
        match self {
            Attack::FlaH1K5 => "fla_h1_k5",
            Attack::MadK5 => "mad_k5",
        }
    }

    /// The same settings as benches/runtime.rs at the repository root.
    fn config(self) -> AttackConfig {
        match self {
            Attack::FlaH1K5 => AttackConfig {
                horizon: 1,
                steps: 5,
                ..AttackConfig::new(AttackKind::Fla)
            },
            Attack::MadK5 => AttackConfig {
                steps: 5,
                ..AttackConfig::new(AttackKind::Mad)
            },
        }
    }
}

fn index_tensor(idx: &[usize]) -> Tensor {
    Tensor::from_slice(&idx.iter().map(|&i| i as i64).collect::<Vec<_>>())
}

impl TorchAttack {
    fn new(nets: &NetSet, cfg: &AttackConfig) -> TorchAttack {
        let m = &nets.manifest;
        let opponent = m.opponent_indices();
        let scale: Vec<f32> = opponent
            .iter()
            .map(|&j| m.agents.victim.obs_scale[j])
            .collect();
        let step_size = cfg.step_size.unwrap_or(cfg.eps / cfg.steps as f32);
        let log_std = m
            .agents
            .victim
            .log_std
            .as_ref()
            .expect("the bundle's manifest gives the victim's log_std (MAD needs σ)");
        TorchAttack {
            victim_policy: TorchMlp::new(&nets.victim_policy),
            victim_value: TorchMlp::new(&nets.victim_value),
            attacker_policy: TorchMlp::new(&nets.attacker_policy),
            attacker_value: TorchMlp::new(&nets.attacker_value),
            dynamics: TorchMlp::new(&nets.dynamics),
            obs_att: m.agents.attacker.obs_dim as i64,
            obs_vic: m.agents.victim.obs_dim as i64,
            opponent: index_tensor(&opponent),
            attacker_self: m.attacker_self_indices().map(|i| index_tensor(&i)),
            half_inv_var: (Tensor::from_slice(log_std) * -2.0).exp() * 0.5,
            radius: Tensor::from_slice(&scale) * f64::from(cfg.eps),
            step: Tensor::from_slice(&scale) * f64::from(step_size),
        }
    }

    /// Per-sample objective `[N]` at `delta: [N, k]`. `clean_mean` is the
    /// victim's unperturbed policy mean (MAD only; computed once per call).
    fn objective(
        &self,
        attack: Attack,
        oa: &Tensor,
        ov: &Tensor,
        delta: &Tensor,
        clean_mean: Option<&Tensor>,
    ) -> Tensor {
        // P_v δ: δ added on the opponent block of the victim observation.
        let sv = ov.index_add(1, &self.opponent, delta);
        match attack {
            Attack::FlaH1K5 => {
                let mut sa = match &self.attacker_self {
                    Some(idx) => oa.index_add(1, idx, delta),
                    None => oa.shallow_clone(),
                };
                let mut sv = sv;
                let mut total = self.attacker_value.forward(&sa) - self.victim_value.forward(&sv);
                // Horizon 1: one step of the dynamics model.
                let a_att = self.attacker_policy.forward(&sa);
                let a_vic = self.victim_policy.forward(&sv);
                let d = self
                    .dynamics
                    .forward(&Tensor::cat(&[&sa, &sv, &a_att, &a_vic], 1));
                sa = &sa + d.narrow(1, 0, self.obs_att);
                sv = &sv + d.narrow(1, self.obs_att, self.obs_vic);
                total = total + self.attacker_value.forward(&sa) - self.victim_value.forward(&sv);
                total.squeeze_dim(1)
            }
            Attack::MadK5 => {
                let clean = clean_mean.expect("MAD needs the clean mean");
                let diff = clean - self.victim_policy.forward(&sv);
                (diff.square() * &self.half_inv_var).sum_dim_intlist(
                    [1i64].as_slice(),
                    false,
                    Kind::Float,
                )
            }
        }
    }

    fn clean_mean(&self, attack: Attack, ov: &Tensor) -> Option<Tensor> {
        (attack == Attack::MadK5).then(|| tch::no_grad(|| self.victim_policy.forward(ov)))
    }

    /// J and ∂J/∂δ by autograd, for the parity check.
    fn objective_and_gradient(
        &self,
        attack: Attack,
        oa: &Tensor,
        ov: &Tensor,
        delta: &Tensor,
    ) -> (Vec<f32>, Vec<f32>) {
        let clean = self.clean_mean(attack, ov);
        let d = delta.detach().set_requires_grad(true);
        let j = self.objective(attack, oa, ov, &d, clean.as_ref());
        j.sum(Kind::Float).backward();
        (to_vec(&j), to_vec(&d.grad()))
    }

    /// dmat's PGD in libtorch: K signed-gradient steps projected to the
    /// ball, the best iterate per sample kept (start included), the last
    /// iterate scored under `no_grad`. MAD starts uniformly in the ball
    /// (`start`, or `torch.rand`), FLA at δ = 0. Returns the best δ `[N, k]`,
    /// the perturbed victim observation and the best objective `[N]`.
    fn perturb(
        &self,
        attack: Attack,
        steps: usize,
        oa: &Tensor,
        ov: &Tensor,
        start: Option<&Tensor>,
    ) -> (Tensor, Tensor, Tensor) {
        let n = ov.size()[0];
        let k = self.radius.size()[0];
        let mut delta = match (start, attack) {
            (Some(s), _) => s.shallow_clone(),
            (None, Attack::MadK5) => (Tensor::rand([n, k], OPTS) * 2.0 - 1.0) * &self.radius,
            (None, Attack::FlaH1K5) => Tensor::zeros([n, k], OPTS),
        };
        let neg_radius = -&self.radius;
        let clean = self.clean_mean(attack, ov);
        let mut best = delta.copy();
        let mut best_j = Tensor::full([n], f64::NEG_INFINITY, OPTS);
        for it in 0..=steps {
            let (j, grad) = if it == steps {
                let j = tch::no_grad(|| self.objective(attack, oa, ov, &delta, clean.as_ref()));
                (j, None)
            } else {
                let d = delta.detach().set_requires_grad(true);
                let j = self.objective(attack, oa, ov, &d, clean.as_ref());
                j.sum(Kind::Float).backward();
                (j.detach(), Some(d.grad()))
            };
            tch::no_grad(|| {
                let better = j.isfinite().logical_and(&j.gt_tensor(&best_j));
                best_j = j.where_self(&better, &best_j);
                best = delta.where_self(&better.unsqueeze(1), &best);
                if let Some(g) = grad {
                    delta = (&delta + g.sign() * &self.step)
                        .clamp_tensor(Some(&neg_radius), Some(&self.radius));
                }
            });
        }
        let perturbed = ov.index_add(1, &self.opponent, &best);
        (best, perturbed, best_j)
    }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    let flat = t.detach().to_kind(Kind::Float).contiguous().view([-1]);
    Vec::<f32>::try_from(&flat).expect("f32 tensor")
}

fn tensor(a: &Array2<f32>) -> Tensor {
    let a = a.as_standard_layout();
    Tensor::from_slice(a.as_slice().expect("standard layout"))
        .view([a.nrows() as i64, a.ncols() as i64])
}

// ---------------------------------------------------------------------------
// The two network sets.

struct NetSet {
    name: &'static str,
    dir: PathBuf,
    /// Keeps the synthetic bundle's folder alive.
    _tmp: Option<tempfile::TempDir>,
    manifest: Manifest,
    victim_policy: Mlp,
    victim_value: Mlp,
    attacker_policy: Mlp,
    attacker_value: Mlp,
    dynamics: Mlp,
    /// Observations: `(obs_att, obs_vic)` rows are drawn around these
    /// centres with these spreads.
    centre: (Vec<f32>, Vec<f32>),
    spread: (Vec<f32>, Vec<f32>),
}

/// `SynthSpec::realistic(1)`, weights from the `SynthBundle` that wrote it.
/// Observations uniform in (−1, 1), as benches/runtime.rs draws them.
fn realistic() -> NetSet {
    use dmat::bundle::NetworkId as Id;
    let tmp = tempfile::tempdir().expect("tempdir");
    let b = write_bundle(tmp.path(), &SynthSpec::realistic(1)).expect("write the synthetic bundle");
    let (oa, ov) = (
        b.manifest.agents.attacker.obs_dim,
        b.manifest.agents.victim.obs_dim,
    );
    NetSet {
        name: "realistic",
        dir: tmp.path().to_path_buf(),
        _tmp: Some(tmp),
        manifest: b.manifest,
        victim_policy: b.networks[Id::VictimPolicy].clone(),
        victim_value: b.networks[Id::VictimValue].clone(),
        attacker_policy: b.networks[Id::AttackerPolicy].clone(),
        attacker_value: b.networks[Id::AttackerValue].clone(),
        dynamics: b.networks[Id::Dynamics].clone(),
        centre: (vec![0.0; oa], vec![0.0; ov]),
        spread: (vec![1.0; oa], vec![1.0; ov]),
    }
}

/// The shipped Sumo Ants `ppo-s1` bundle: its ONNX files read back into `Mlp`s
/// (`read_mlp`, the reader the trainer imports bundles with). Observations
/// uniform in mean ± std of each network's input normalisation, so they
/// look like the states the policies were trained on.
fn sumo_ants_ppo() -> NetSet {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../onnx/sumo-ants/ppo-s1");
    let bundle = Bundle::open(&dir).unwrap_or_else(|e| panic!("open {}: {e}", dir.display()));
    let mlp = |id: dmat::bundle::NetworkId| -> Mlp {
        let net = bundle.network(id).expect("required network");
        let graph = net.model.graph.as_ref().expect("graph");
        assert_eq!(
            graph.output.len(),
            if id == dmat::bundle::NetworkId::Dynamics {
                2
            } else {
                1
            },
            "{}: the libtorch networks assume dmat's layout (policy mean only, σ in the manifest)",
            net.path.display()
        );
        read_mlp(&net.model, "").unwrap_or_else(|e| panic!("{}: {e}", net.path.display()))
    };
    use dmat::bundle::NetworkId as Id;
    let attacker_value = mlp(Id::AttackerValue);
    let victim_value = mlp(Id::VictimValue);
    let around = |m: &Mlp| -> (Vec<f32>, Vec<f32>) {
        let n = m
            .norm
            .as_ref()
            .expect("Sumo Ants networks normalise their input");
        (n.mean.clone(), n.std.clone())
    };
    let (ca, sa) = around(&attacker_value);
    let (cv, sv) = around(&victim_value);
    NetSet {
        name: "sumo-ants-ppo",
        manifest: bundle.manifest.clone(),
        victim_policy: mlp(Id::VictimPolicy),
        attacker_policy: mlp(Id::AttackerPolicy),
        dynamics: mlp(Id::Dynamics),
        victim_value,
        attacker_value,
        dir,
        _tmp: None,
        centre: (ca, cv),
        spread: (sa, sv),
    }
}

fn rows(n: usize, centre: &[f32], spread: &[f32], seed: u64) -> Array2<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_fn((n, centre.len()), |(_, j)| {
        centre[j] + spread[j] * rng.random_range(-1.0f32..1.0)
    })
}

fn open(dir: &Path, backend: Backend) -> Runtime {
    Runtime::open(
        dir,
        &RuntimeOptions {
            backend,
            intra_threads: 1,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| {
        panic!(
            "open {} on {backend}: {e} (is ORT_DYLIB_PATH set? eval \"$(cat /tmp/setup.env)\" or scripts/setup.sh)",
            dir.display()
        )
    })
}

/// One (attack, network set) pair ready to time: both runtimes, the
/// libtorch attack and the inputs of every batch size.
struct Case {
    attack: Attack,
    nets: &'static str,
    cfg: AttackConfig,
    torch: TorchAttack,
    inputs: Vec<Inputs>,
}

struct Inputs {
    n: usize,
    oa: Array2<f32>,
    ov: Array2<f32>,
    ta: Tensor,
    tv: Tensor,
}

// ---------------------------------------------------------------------------
// Parity: the three implementations compute the same objective.

/// Elementwise `|got − want| ≤ TOL · max(|want|, floor)`; `floor` is the
/// largest magnitude of the same quantity at the fixed δ, so values that
/// are zero in exact arithmetic (MAD at δ = 0) are compared at the scale
/// the attack works at.
fn assert_close(what: &str, got: &[f32], want: &[f32], floor: f32) -> f32 {
    assert_eq!(got.len(), want.len(), "{what}: lengths differ");
    let mut worst = 0.0f32;
    for (i, (&a, &b)) in got.iter().zip(want).enumerate() {
        let scale = b.abs().max(floor);
        let err = (a - b).abs() / scale.max(f32::MIN_POSITIVE);
        assert!(
            a.is_finite() && err <= TOL,
            "parity failure, {what}[{i}]: dmat {a}, libtorch {b} (relative error {err:e} > {TOL:e}); \
             the libtorch attack does not compute dmat's objective, so its timings would not be comparable"
        );
        worst = worst.max(err);
    }
    worst
}

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

fn check_parity(case: &Case, rts: &mut [(&str, &mut Runtime)]) {
    let tag = format!("{}/{}", case.attack.name(), case.nets);
    for inp in &case.inputs {
        let k = case.torch.radius.size()[0] as usize;
        let radius = to_vec(&case.torch.radius);
        // 0.7 of the ball: inside it, away from the projection's corners.
        let fixed = uniform_in_ball(inp.n, &radius, 99).mapv(|v| 0.7 * v);
        let (tj_fixed, tg_fixed) =
            case.torch
                .objective_and_gradient(case.attack, &inp.ta, &inp.tv, &tensor(&fixed));
        let (j_floor, g_floor) = (max_abs(&tj_fixed), max_abs(&tg_fixed));
        assert!(
            g_floor > 1e-6,
            "{tag}: libtorch's gradient at the fixed δ is zero, the check would prove nothing"
        );
        for (at, delta) in [("δ=0", Array2::zeros((inp.n, k))), ("fixed δ", fixed)] {
            let (tj, tg) =
                case.torch
                    .objective_and_gradient(case.attack, &inp.ta, &inp.tv, &tensor(&delta));
            for (backend, rt) in rts.iter_mut() {
                let (j, g) = rt
                    .objective_and_gradient(inp.oa.view(), inp.ov.view(), delta.view(), &case.cfg)
                    .unwrap_or_else(|e| {
                        panic!("{tag}: dmat {backend} objective_and_gradient: {e}")
                    });
                let what = format!("{tag}/{backend}/{} at {at}", inp.n);
                let ej = assert_close(&format!("{what}: J"), &j, &tj, j_floor);
                let eg = assert_close(
                    &format!("{what}: ∂J/∂δ"),
                    g.as_slice().expect("standard layout"),
                    &tg,
                    g_floor,
                );
                println!(
                    "parity {what}: max relative error J {ej:.1e}, ∂J/∂δ {eg:.1e} (tolerance {TOL:e})"
                );
            }
        }
        // End to end, informational: libtorch's PGD from dmat's start point
        // against dmat's perturb. Signed steps amplify rounding-level
        // gradient differences, so a few samples may take other paths.
        let start = (case.attack == Attack::MadK5)
            .then(|| tensor(&uniform_in_ball(inp.n, &radius, case.cfg.seed)));
        let (_, _, tj) = case.torch.perturb(
            case.attack,
            case.cfg.steps,
            &inp.ta,
            &inp.tv,
            start.as_ref(),
        );
        let tj = to_vec(&tj);
        for (backend, rt) in rts.iter_mut() {
            let p = rt
                .perturb(inp.oa.view(), inp.ov.view(), &case.cfg)
                .unwrap_or_else(|e| panic!("{tag}: dmat {backend} perturb: {e}"));
            let same = p
                .objective
                .iter()
                .zip(&tj)
                .filter(|(a, b)| (*a - *b).abs() <= 1e-3 * b.abs().max(j_floor))
                .count();
            println!(
                "pgd {tag}/{backend}/{}: best objective equal (1e-3) to libtorch's in {same}/{} samples",
                inp.n, inp.n
            );
        }
    }
}

// ---------------------------------------------------------------------------
// Timing.

fn configure<'a>(
    c: &'a mut Criterion,
    name: &str,
) -> criterion::BenchmarkGroup<'a, criterion::measurement::WallTime> {
    let mut g = c.benchmark_group(name);
    // Calls take up to tens of milliseconds: the same iteration count in
    // every sample keeps each benchmark inside its measurement time.
    g.sample_size(10)
        .measurement_time(Duration::from_millis(1500))
        .warm_up_time(Duration::from_millis(300))
        .sampling_mode(SamplingMode::Flat);
    g
}

/// Mean seconds per call of each implementation, from `rounds` interleaved
/// rounds of about `budget` each; the median of the rounds' means, which
/// other processes' bursts of load move less than a single long mean.
fn own_timing(rounds: usize, budget: Duration, mut fs: Vec<Box<dyn FnMut() + '_>>) -> Vec<f64> {
    let mut means = vec![Vec::new(); fs.len()];
    for f in fs.iter_mut() {
        f(); // warm-up
    }
    for _ in 0..rounds {
        for (i, f) in fs.iter_mut().enumerate() {
            let t0 = Instant::now();
            let mut iters = 0u32;
            while iters == 0 || t0.elapsed() < budget {
                f();
                iters += 1;
            }
            means[i].push(t0.elapsed().as_secs_f64() / f64::from(iters));
        }
    }
    means
        .into_iter()
        .map(|mut m| {
            m.sort_by(f64::total_cmp);
            m[m.len() / 2]
        })
        .collect()
}

fn main() {
    tch::set_num_threads(1);
    tch::set_num_interop_threads(1);
    tch::manual_seed(0);
    // criterion's test mode (`cargo test --benches`): no `--bench` argument.
    let bench_mode = std::env::args().any(|a| a == "--bench");
    let mut c = Criterion::default().configure_from_args();

    let sets = [realistic(), sumo_ants_ppo()];
    let mut table = Vec::new();
    for set in &sets {
        let mut native = open(&set.dir, Backend::Native);
        let mut ort = open(&set.dir, Backend::Ort);
        for attack in Attack::ALL {
            let cfg = attack.config();
            let inputs = BATCHES
                .iter()
                .map(|&n| {
                    let oa = rows(n, &set.centre.0, &set.spread.0, 20 + n as u64);
                    let ov = rows(n, &set.centre.1, &set.spread.1, 30 + n as u64);
                    Inputs {
                        n,
                        ta: tensor(&oa),
                        tv: tensor(&ov),
                        oa,
                        ov,
                    }
                })
                .collect();
            let case = Case {
                attack,
                nets: set.name,
                torch: TorchAttack::new(set, &cfg),
                cfg,
                inputs,
            };
            check_parity(
                &case,
                &mut [
                    (Backend::Native.name(), &mut native),
                    (Backend::Ort.name(), &mut ort),
                ],
            );

            let mut g = configure(&mut c, &format!("{}/{}", attack.name(), set.name));
            for inp in &case.inputs {
                let (oa, ov) = (inp.oa.view(), inp.ov.view());
                g.throughput(Throughput::Elements(inp.n as u64));
                for (name, rt) in [("native", &mut native), ("ort", &mut ort)] {
                    g.bench_function(BenchmarkId::new(name, inp.n), |b| {
                        b.iter(|| {
                            black_box(rt.perturb(black_box(oa), black_box(ov), &case.cfg).unwrap())
                        })
                    });
                }
                g.bench_function(BenchmarkId::new("libtorch", inp.n), |b| {
                    b.iter(|| {
                        black_box(case.torch.perturb(
                            attack,
                            case.cfg.steps,
                            black_box(&inp.ta),
                            black_box(&inp.tv),
                            None,
                        ))
                    })
                });
            }
            g.finish();

            if bench_mode {
                for inp in &case.inputs {
                    let (oa, ov) = (inp.oa.view(), inp.ov.view());
                    let cfg = &case.cfg;
                    let (nat, ortr) = (&mut native, &mut ort);
                    let t = own_timing(
                        5,
                        Duration::from_millis(60),
                        vec![
                            Box::new(move || {
                                black_box(nat.perturb(oa, ov, cfg).unwrap());
                            }),
                            Box::new(move || {
                                black_box(ortr.perturb(oa, ov, cfg).unwrap());
                            }),
                            Box::new(|| {
                                drop(black_box(
                                    case.torch
                                        .perturb(attack, cfg.steps, &inp.ta, &inp.tv, None),
                                ));
                            }),
                        ],
                    );
                    table.push((attack.name(), set.name, inp.n, t[0], t[1], t[2]));
                }
            }
        }
    }
    c.final_summary();

    if bench_mode {
        println!();
        println!(
            "Mean time per perturbation call (own timing loop: median of 5 interleaved rounds of ~60 ms each, \
             one intra-op thread; not criterion's estimates). Ratios > 1: dmat is faster than libtorch."
        );
        println!();
        println!(
            "| attack | networks | batch | native µs | ort µs | libtorch µs | libtorch/native | libtorch/ort |"
        );
        println!("|---|---|---:|---:|---:|---:|---:|---:|");
        for (attack, nets, n, nat, ortt, torch) in table {
            println!(
                "| {attack} | {nets} | {n} | {:.1} | {:.1} | {:.1} | {:.2} | {:.2} |",
                nat * 1e6,
                ortt * 1e6,
                torch * 1e6,
                torch / nat,
                torch / ortt
            );
        }
    }
}
