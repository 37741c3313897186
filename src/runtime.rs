//! The runtime: one opened bundle, its ONNX Runtime sessions, and the
//! calls a simulator makes each step (act, value, perturb, check).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView2};

use crate::attack::{self, AttackConfig, AttackKind, Perturbation};
use crate::bundle::{Bundle, MANIFEST_FILE, NetworkId, Networks};
use crate::chain::{ChainState, Detection, Step};
use crate::check::{CheckConfig, CheckReport, Previous, Residuals};
use crate::error::{Error, Result};
use crate::exec::Executor;
use crate::graph::{Graph, import};
use crate::objective::{self, NetGraphs, ObjectiveKind};
use crate::onnx::proto::ModelProto;
use crate::ort_library::init_runtime_library;
use crate::session::Net;

/// Which executor runs the networks and attacks of a call.
///
/// Both run the same graphs and agree to within float rounding; the native
/// one avoids ONNX Runtime's per-node dispatch, which dominates small
/// batches. A training run records the backend it started with so that a
/// resumed run replays the same numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Backend {
    /// Native up to [`NATIVE_MAX_BATCH`] rows, ONNX Runtime above.
    #[default]
    Auto,
    /// The runtime's own executor (`exec`) at every batch size.
    Native,
    /// ONNX Runtime at every batch size.
    Ort,
}

/// The largest batch `Backend::Auto` gives the native executor. Up to it the
/// native executor was the faster of the two for every call measured
/// (`act`, `perturb` with fla and mad; `cargo bench --bench runtime` on the
/// 2-core reference machine, `docs/performance.md`, "Benchmarks"); at 64 rows `act` ties,
/// at 256 ONNX Runtime's `act` is 12 % faster while the native `perturb`
/// stays faster (fla 15 %, mad 45 %). 16 rows also covers the trainer's
/// rollouts and `dmat-run`'s play; large batches of perturbations are best
/// asked of `Backend::Native` explicitly.
pub const NATIVE_MAX_BATCH: usize = 16;

impl Backend {
    pub const ALL: [Backend; 3] = [Backend::Auto, Backend::Native, Backend::Ort];

    pub fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Native => "native",
            Backend::Ort => "ort",
        }
    }

    /// The executor a call of `batch` rows runs on: `Native` or `Ort`.
    pub fn resolve(self, batch: usize) -> Backend {
        match self {
            Backend::Auto if batch <= NATIVE_MAX_BATCH => Backend::Native,
            Backend::Auto => Backend::Ort,
            other => other,
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Backend {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Backend::ALL
            .into_iter()
            .find(|b| b.name() == s)
            .ok_or_else(|| {
                Error::invalid(
                    "backend",
                    format!("unknown backend `{s}` (known: auto, native, ort)"),
                )
            })
    }
}

/// How to open a runtime.
#[derive(Clone, Debug)]
pub struct RuntimeOptions {
    /// ONNX Runtime shared library; `None`: `ORT_DYLIB_PATH`, then beside libdmat.
    pub ort_library: Option<PathBuf>,
    /// Threads one call may use: ONNX Runtime's intra-op threads, and on the
    /// native side the number of row chunks of a batch of at least
    /// [`crate::exec::MIN_ROWS_PER_THREAD`] rows per thread. 1 suits batch-1
    /// control loops.
    pub intra_threads: usize,
    /// Which executor runs calls.
    pub backend: Backend,
}

impl Default for RuntimeOptions {
    fn default() -> Self {
        RuntimeOptions {
            ort_library: None,
            intra_threads: 1,
            backend: Backend::Auto,
        }
    }
}

/// One of the two players.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Agent {
    Attacker,
    Victim,
}

impl Agent {
    pub fn name(self) -> &'static str {
        match self {
            Agent::Attacker => "attacker",
            Agent::Victim => "victim",
        }
    }
}

/// Sizes and blocks of an opened bundle.
#[derive(Clone, Debug, PartialEq)]
pub struct RuntimeInfo {
    pub obs_att: usize,
    pub obs_vic: usize,
    pub act_att: usize,
    pub act_vic: usize,
    /// Indices of the victim observation any attack may change.
    pub opponent_block: Vec<usize>,
    pub has_rs_q: bool,
    /// The horizon the bundle was trained with (1 when it does not say).
    pub horizon: usize,
}

/// An opened bundle ready for inference. Calls take `&mut self`: ONNX
/// Runtime sessions are run one call at a time; the C ABI wraps a runtime
/// in a lock.
pub struct Runtime {
    bundle: Bundle,
    nets: NetGraphs,
    info: RuntimeInfo,
    threads: usize,
    sessions: Networks<Net>,
    /// Gradient graphs and their sessions, keyed by the objective's `Debug` form.
    attack_models: HashMap<String, ModelProto>,
    attack_nets: HashMap<String, (Net, Net)>,
    backend: Backend,
    /// Native executors of the networks and of the attack gradient graphs
    /// (inputs `obs_att`, `obs_vic`, `delta`; δ varies within a call).
    native_nets: Networks<Executor>,
    native_attacks: HashMap<String, Executor>,
    /// `obs_scale` of the victim on the opponent block.
    block_scale: Vec<f32>,
}

fn input_dims(bundle: &Bundle, id: NetworkId) -> Vec<usize> {
    let a = &bundle.manifest.agents;
    match id {
        NetworkId::VictimPolicy | NetworkId::VictimValue => vec![a.victim.obs_dim],
        NetworkId::AttackerPolicy | NetworkId::AttackerValue => vec![a.attacker.obs_dim],
        NetworkId::Dynamics => vec![
            a.attacker.obs_dim,
            a.victim.obs_dim,
            a.attacker.act_dim,
            a.victim.act_dim,
        ],
        NetworkId::RsQ => vec![a.victim.obs_dim, a.victim.act_dim],
    }
}

fn ensure_rows(what: &str, x: &ArrayView2<'_, f32>, dim: usize, n: Option<usize>) -> Result<()> {
    if x.ncols() != dim {
        return Err(Error::invalid(
            what,
            format!("has {} columns, the bundle needs {dim}", x.ncols()),
        ));
    }
    if x.nrows() == 0 {
        return Err(Error::invalid(what, "is an empty batch"));
    }
    if let Some(n) = n
        && x.nrows() != n
    {
        return Err(Error::invalid(
            what,
            format!("has {} rows, the other inputs {n}", x.nrows()),
        ));
    }
    if let Some((i, &v)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(Error::NonFinite {
            what: what.into(),
            index: i,
            value: v,
        });
    }
    Ok(())
}

/// A native plan or run that failed, named by the bundle and the graph.
fn native_error(dir: &Path, what: &str, msg: String) -> Error {
    Error::Graph {
        file: dir.join(MANIFEST_FILE),
        node: what.into(),
        op: "native executor".into(),
        msg,
    }
}

fn ensure_finite_output(what: &str, x: &[f32]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(Error::NonFinite {
            what: format!("{what} (network output)"),
            index: i,
            value: x[i],
        }),
        None => Ok(()),
    }
}

fn to_2d(a: ndarray::ArrayD<f32>, n: usize, what: &str) -> Result<Array2<f32>> {
    let len = a.len();
    if n == 0 || !len.is_multiple_of(n) {
        return Err(Error::invalid(
            what,
            format!("output of {len} values for a batch of {n}"),
        ));
    }
    a.into_shape_with_order((n, len / n))
        .map_err(|e| Error::invalid(what, e.to_string()))
}

impl Runtime {
    /// Opens and validates the bundle in `dir`, imports every network into
    /// the graph IR (refusing unsupported ops), builds each applicable
    /// attack's gradient graph, and starts one session per network.
    /// Attack sessions start on first use.
    pub fn open(dir: &Path, opts: &RuntimeOptions) -> Result<Runtime> {
        if opts.intra_threads == 0 {
            return Err(Error::invalid("intra_threads", "must be at least 1"));
        }
        let bundle = Bundle::open(dir)?;
        init_runtime_library(opts.ort_library.as_deref())?;
        let m = &bundle.manifest;
        let mut graphs: Networks<Graph> = Networks::new();
        let mut sessions = Networks::new();
        for net in bundle.networks() {
            let g = import::import_model(&net.model, &net.path, &input_dims(&bundle, net.id))?;
            graphs.insert(net.id, g);
            let ctx = net.path.display().to_string();
            sessions.insert(
                net.id,
                Net::from_model(&net.model, &ctx, opts.intra_threads)?,
            );
        }
        let nets = NetGraphs {
            graphs,
            victim_log_std: m.agents.victim.log_std.clone(),
            obs_att: m.agents.attacker.obs_dim,
            obs_vic: m.agents.victim.obs_dim,
            opponent: bundle.opponent_indices(),
            attacker_self: bundle.attacker_self_indices(),
        };
        let info = RuntimeInfo {
            obs_att: m.agents.attacker.obs_dim,
            obs_vic: m.agents.victim.obs_dim,
            act_att: m.agents.attacker.act_dim,
            act_vic: m.agents.victim.act_dim,
            opponent_block: nets.opponent.clone(),
            has_rs_q: nets.graphs.contains(NetworkId::RsQ),
            horizon: m.method.settings.horizon.unwrap_or(1) as usize,
        };
        let block_scale = nets
            .opponent
            .iter()
            .map(|&j| m.agents.victim.obs_scale[j])
            .collect();
        let mut rt = Runtime {
            nets,
            info,
            threads: opts.intra_threads,
            sessions,
            attack_models: HashMap::new(),
            attack_nets: HashMap::new(),
            backend: opts.backend,
            native_nets: Networks::new(),
            native_attacks: HashMap::new(),
            block_scale,
            bundle,
        };
        // Compose and differentiate every applicable objective now, so a
        // bundle that cannot be attacked fails at open, not mid-episode.
        let mut kinds = vec![
            ObjectiveKind::Vdiff,
            ObjectiveKind::Fla {
                horizon: rt.info.horizon,
            },
        ];
        // fla's consequence reading inlines the networks literal fla at
        // h ≥ 1 does, in the same roles, so it composes wherever that one
        // does and is built on first use. Literal fla at h 0 inlines no
        // dynamics model: there the consequence reading (h 1) checks it.
        if rt.info.horizon == 0 {
            kinds.push(ObjectiveKind::FlaConsequence { horizon: 1 });
        }
        if rt.mad_available() {
            kinds.push(ObjectiveKind::Mad);
        }
        if rt.info.has_rs_q {
            kinds.push(ObjectiveKind::Rs);
            if rt.mad_available() {
                kinds.push(ObjectiveKind::RsMad { mad_weight: 1.0 });
            }
        }
        for k in kinds {
            rt.attack_model(k)?;
        }
        Ok(rt)
    }

    pub fn info(&self) -> &RuntimeInfo {
        &self.info
    }

    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }

    /// The backend asked for at open.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The executor a call of `batch` rows runs on: `Native` or `Ort`.
    pub fn backend_for(&self, batch: usize) -> Backend {
        self.backend.resolve(batch)
    }

    /// Bytes held by the native executor's plans (buffers and packed
    /// weights), for memory accounting.
    pub fn native_bytes(&self) -> usize {
        self.native_nets
            .values()
            .chain(self.native_attacks.values())
            .map(Executor::bytes)
            .sum()
    }

    /// What the native executor does for one perturbation call of `cfg`
    /// at batch `batch`: `(kernels per PGD step, multiply-adds once per call,
    /// multiply-adds per PGD step)`.
    pub fn native_cost(
        &mut self,
        cfg: &AttackConfig,
        batch: usize,
    ) -> Result<(usize, usize, usize)> {
        cfg.validate()?;
        let kind = self.objective_for(cfg)?;
        let label = kind.label();
        let exec = self.native_attack(kind)?;
        let r = exec
            .kernels(batch)
            .and_then(|k| exec.macs(batch, 0b11).map(|(f, v)| (k, f, v)));
        r.map_err(|m| self.native_error(&label, m))
    }

    fn native_error(&self, what: &str, msg: String) -> Error {
        native_error(self.bundle.dir(), what, msg)
    }

    /// The native executor of `kind`'s gradient graph, with a call begun on
    /// these inputs (`delta` is the first δ; PGD sets each next one).
    fn native_attack_begun(
        &mut self,
        kind: ObjectiveKind,
        obs_att: ArrayView2<'_, f32>,
        obs_vic: ArrayView2<'_, f32>,
        delta: ArrayView2<'_, f32>,
    ) -> Result<&mut Executor> {
        let dir = self.bundle.dir().to_path_buf();
        let (oa, ov, d) = (
            obs_att.as_standard_layout(),
            obs_vic.as_standard_layout(),
            delta.as_standard_layout(),
        );
        let exec = self.native_attack(kind)?;
        let slices =
            [oa.as_slice(), ov.as_slice(), d.as_slice()].map(|x| x.expect("standard layout"));
        match exec.begin(obs_att.nrows(), &slices) {
            Ok(()) => Ok(exec),
            Err(msg) => Err(native_error(&dir, &kind.label(), msg)),
        }
    }

    /// The native executor of a network, made on first use.
    fn native_net(&mut self, id: NetworkId) -> &mut Executor {
        let threads = self.threads;
        let nets = &self.nets;
        self.native_nets.get_or_insert_with(id, || {
            let g = nets.graphs.get(id).expect("a network is loaded when used");
            Executor::new(g.clone(), Vec::new(), threads)
        })
    }

    /// The native executor of an objective's gradient graph, made on first use.
    fn native_attack(&mut self, kind: ObjectiveKind) -> Result<&mut Executor> {
        let key = format!("{kind:?}");
        if !self.native_attacks.contains_key(&key) {
            let g = objective::gradient_graph(&self.nets, kind)
                .map_err(|msg| self.objective_error(kind, msg))?;
            self.native_attacks
                .insert(key.clone(), Executor::new(g, vec![2], self.threads));
        }
        Ok(self.native_attacks.get_mut(&key).expect("inserted"))
    }

    fn mad_available(&self) -> bool {
        self.nets.victim_log_std.is_some()
            || self.nets.graphs[NetworkId::VictimPolicy].outputs.len() >= 2
    }

    fn objective_error(&self, kind: ObjectiveKind, msg: String) -> Error {
        Error::Graph {
            file: self.bundle.dir().join(MANIFEST_FILE),
            node: kind.label(),
            op: "objective".into(),
            msg,
        }
    }

    fn attack_model(&mut self, kind: ObjectiveKind) -> Result<&ModelProto> {
        let key = format!("{kind:?}");
        if !self.attack_models.contains_key(&key) {
            let model = objective::gradient_model(&self.nets, kind)
                .map_err(|msg| self.objective_error(kind, msg))?;
            self.attack_models.insert(key.clone(), model);
        }
        Ok(&self.attack_models[&key])
    }

    /// The (gradient, objective-only) sessions of an objective, started on first use.
    fn attack_nets(&mut self, kind: ObjectiveKind) -> Result<&mut (Net, Net)> {
        let key = format!("{kind:?}");
        if !self.attack_nets.contains_key(&key) {
            let threads = self.threads;
            let grad = self.attack_model(kind)?.clone();
            let grad =
                Net::from_model(&grad, &format!("{} gradient graph", kind.label()), threads)?;
            let obj = objective::objective_model(&self.nets, kind)
                .map_err(|msg| self.objective_error(kind, msg))?;
            let obj = Net::from_model(&obj, &format!("{} objective graph", kind.label()), threads)?;
            self.attack_nets.insert(key.clone(), (grad, obj));
        }
        Ok(self.attack_nets.get_mut(&key).expect("inserted"))
    }

    /// The serialized gradient graph of an attack (for inspection and tests).
    pub fn gradient_graph(&mut self, cfg: &AttackConfig) -> Result<ModelProto> {
        cfg.validate()?;
        let kind = self.objective_for(cfg)?;
        Ok(self.attack_model(kind)?.clone())
    }

    fn objective_for(&self, cfg: &AttackConfig) -> Result<ObjectiveKind> {
        let kind = cfg
            .objective()
            .ok_or_else(|| Error::invalid("attack", "`random` has no objective"))?;
        if matches!(kind, ObjectiveKind::Rs | ObjectiveKind::RsMad { .. }) && !self.info.has_rs_q {
            return Err(Error::MissingNetwork {
                attack: cfg.kind.name().into(),
                network: NetworkId::RsQ.name().into(),
            });
        }
        if matches!(kind, ObjectiveKind::Mad | ObjectiveKind::RsMad { .. }) && !self.mad_available()
        {
            return Err(Error::MissingNetwork {
                attack: cfg.kind.name().into(),
                network: "victim policy σ (agents.victim.log_std or a log_std output)".into(),
            });
        }
        Ok(kind)
    }

    fn run_net(
        &mut self,
        id: NetworkId,
        inputs: &[ArrayView2<'_, f32>],
    ) -> Result<Vec<ndarray::ArrayD<f32>>> {
        let n = inputs.first().map_or(0, |x| x.nrows());
        if self.backend_for(n) == Backend::Native {
            let data: Vec<_> = inputs.iter().map(|x| x.as_standard_layout()).collect();
            let slices: Vec<&[f32]> = data
                .iter()
                .map(|x| x.as_slice().expect("standard layout"))
                .collect();
            let exec = self.native_net(id);
            let outs = exec.begin(n, &slices).and_then(|()| {
                exec.run(u64::MAX)?;
                Ok((0..exec.graph().outputs.len())
                    .map(|k| {
                        // An output without a batch axis (a policy's
                        // state-independent log-std vector) is as long as it is.
                        let v = exec.output(k);
                        let len = match exec.output_width(k) {
                            0 => v.len(),
                            w => w * n,
                        };
                        ndarray::ArrayD::from_shape_vec(ndarray::IxDyn(&[len]), v)
                    })
                    .collect::<Vec<_>>())
            });
            let outs = outs.map_err(|msg| self.native_error(id.name(), msg))?;
            return outs
                .into_iter()
                .map(|o| o.map_err(|e| self.native_error(id.name(), e.to_string())))
                .collect();
        }
        let net = self
            .sessions
            .get_mut(id)
            .expect("every loaded network has a session");
        let views: Vec<_> = inputs.iter().map(|v| v.view().into_dyn()).collect();
        net.run(&views)
    }

    /// Deterministic actions: the policy mean, clipped to the manifest's bounds. `obs: [N, obs_dim]`.
    pub fn act(&mut self, agent: Agent, obs: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        let mut a = self.mean(agent, obs)?;
        let spec = match agent {
            Agent::Attacker => &self.bundle.manifest.agents.attacker,
            Agent::Victim => &self.bundle.manifest.agents.victim,
        };
        for mut row in a.rows_mut() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = v.clamp(spec.act_low[j], spec.act_high[j]);
            }
        }
        Ok(a)
    }

    /// The policy mean as the network computes it, before clipping: what a
    /// stochastic rollout (the trainer's) samples around, since the Gaussian
    /// policy is centred on it. `obs: [N, obs_dim]`.
    pub fn mean(&mut self, agent: Agent, obs: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        let (id, spec) = match agent {
            Agent::Attacker => (
                NetworkId::AttackerPolicy,
                &self.bundle.manifest.agents.attacker,
            ),
            Agent::Victim => (NetworkId::VictimPolicy, &self.bundle.manifest.agents.victim),
        };
        ensure_rows(
            &format!("{} observation", agent.name()),
            &obs,
            spec.obs_dim,
            None,
        )?;
        let n = obs.nrows();
        let out = self.run_net(id, &[obs])?.swap_remove(0);
        let a = to_2d(out, n, "policy mean")?;
        ensure_finite_output(
            &format!("{} policy", agent.name()),
            a.as_slice().unwrap_or(&[]),
        )?;
        Ok(a)
    }

    /// State values, one per row of `obs: [N, obs_dim]`.
    pub fn value(&mut self, agent: Agent, obs: ArrayView2<'_, f32>) -> Result<Vec<f32>> {
        let (id, dim) = match agent {
            Agent::Attacker => (NetworkId::AttackerValue, self.info.obs_att),
            Agent::Victim => (NetworkId::VictimValue, self.info.obs_vic),
        };
        ensure_rows(&format!("{} observation", agent.name()), &obs, dim, None)?;
        let n = obs.nrows();
        let out = self.run_net(id, &[obs])?.swap_remove(0);
        let v: Vec<f32> = out.iter().copied().collect();
        if v.len() != n {
            return Err(Error::invalid(
                "value output",
                format!("{} values for a batch of {n}", v.len()),
            ));
        }
        ensure_finite_output(&format!("{} value", agent.name()), &v)?;
        Ok(v)
    }

    /// The dynamics model's next observations `(s_att + Δ_att, s_vic + Δ_vic)`.
    pub fn predict(
        &mut self,
        obs_att: ArrayView2<'_, f32>,
        obs_vic: ArrayView2<'_, f32>,
        act_att: ArrayView2<'_, f32>,
        act_vic: ArrayView2<'_, f32>,
    ) -> Result<(Array2<f32>, Array2<f32>)> {
        let n = obs_att.nrows();
        ensure_rows("attacker observation", &obs_att, self.info.obs_att, None)?;
        ensure_rows("victim observation", &obs_vic, self.info.obs_vic, Some(n))?;
        ensure_rows("attacker action", &act_att, self.info.act_att, Some(n))?;
        ensure_rows("victim action", &act_vic, self.info.act_vic, Some(n))?;
        let mut out = self.run_net(NetworkId::Dynamics, &[obs_att, obs_vic, act_att, act_vic])?;
        let dv = to_2d(out.swap_remove(1), n, "dynamics Δobs_vic")?;
        let da = to_2d(out.swap_remove(0), n, "dynamics Δobs_att")?;
        let (na, nv) = (&obs_att + &da, &obs_vic + &dv);
        ensure_finite_output("dynamics", na.as_slice().unwrap_or(&[]))?;
        ensure_finite_output("dynamics", nv.as_slice().unwrap_or(&[]))?;
        Ok((na, nv))
    }

    /// Perturbs the victim observation (only its opponent block) with the
    /// configured attack. `obs_att: [N, obs_att]`, `obs_vic: [N, obs_vic]`.
    pub fn perturb(
        &mut self,
        obs_att: ArrayView2<'_, f32>,
        obs_vic: ArrayView2<'_, f32>,
        cfg: &AttackConfig,
    ) -> Result<Perturbation> {
        cfg.validate()?;
        let n = obs_att.nrows();
        ensure_rows("attacker observation", &obs_att, self.info.obs_att, None)?;
        ensure_rows("victim observation", &obs_vic, self.info.obs_vic, Some(n))?;
        let radius: Vec<f32> = self.block_scale.iter().map(|s| cfg.eps * s).collect();
        let step_size = cfg.step_size.unwrap_or(if cfg.steps > 0 {
            cfg.eps / cfg.steps as f32
        } else {
            0.0
        });
        let step: Vec<f32> = self.block_scale.iter().map(|s| step_size * s).collect();
        let (delta, objective, at_zero) = match cfg.objective() {
            None => (
                attack::uniform_in_ball(n, &radius, cfg.seed),
                Vec::new(),
                Vec::new(),
            ),
            Some(_) if self.backend_for(n) == Backend::Native => {
                let kind = self.objective_for(cfg)?;
                let k = self.info.opponent_block.len();
                let label = kind.label();
                let zeros = Array2::zeros((n, k));
                let exec = self.native_attack_begun(kind, obs_att, obs_vic, zeros.view())?;
                // Both closures of one PGD run drive the same executor.
                let cell = std::cell::RefCell::new(exec);
                let run = |d: ArrayView2<'_, f32>, mask: u64| -> Result<()> {
                    let mut e = cell.borrow_mut();
                    let d = d.as_standard_layout();
                    e.set(2, d.as_slice().expect("standard layout"))
                        .and_then(|()| e.run(mask))
                        .map_err(|m| Error::invalid(format!("{label} (native executor)"), m))
                };
                attack::pgd(
                    cfg,
                    &radius,
                    &step,
                    n,
                    |d| {
                        run(d, 0b11)?;
                        let e = cell.borrow();
                        let g = Array2::from_shape_vec((n, k), e.output(1))
                            .map_err(|x| Error::invalid("attack gradient", x.to_string()))?;
                        Ok((e.output(0), g))
                    },
                    |d| {
                        run(d, 0b01)?;
                        Ok(cell.borrow().output(0))
                    },
                )?
            }
            Some(_) => {
                let kind = self.objective_for(cfg)?;
                let (grad_net, obj_net) = self.attack_nets(kind)?;
                let oa = obs_att.into_dyn();
                let ov = obs_vic.into_dyn();
                attack::pgd(
                    cfg,
                    &radius,
                    &step,
                    n,
                    |d| {
                        let mut out = grad_net.run(&[oa.view(), ov.view(), d.into_dyn()])?;
                        let g = to_2d(out.swap_remove(1), n, "attack gradient")?;
                        let j: Vec<f32> = out.swap_remove(0).iter().copied().collect();
                        Ok((j, g))
                    },
                    |d| {
                        let out = obj_net.run(&[oa.view(), ov.view(), d.into_dyn()])?;
                        Ok(out[0].iter().copied().collect())
                    },
                )?
            }
        };
        let mut perturbed = obs_vic.to_owned();
        for (c, &j) in self.info.opponent_block.iter().enumerate() {
            let mut col = perturbed.column_mut(j);
            col += &delta.column(c);
        }
        Ok(Perturbation {
            delta,
            obs_vic: perturbed,
            objective,
            objective_at_zero: at_zero,
        })
    }

    /// The attack objective `J(δ)` per sample and its gradient `∂J/∂δ`
    /// (`[N, k]`) at a given δ on the opponent block, as one PGD step sees
    /// them, on the backend this batch size resolves to.
    pub fn objective_and_gradient(
        &mut self,
        obs_att: ArrayView2<'_, f32>,
        obs_vic: ArrayView2<'_, f32>,
        delta: ArrayView2<'_, f32>,
        cfg: &AttackConfig,
    ) -> Result<(Vec<f32>, Array2<f32>)> {
        cfg.validate()?;
        let n = obs_att.nrows();
        let k = self.info.opponent_block.len();
        ensure_rows("attacker observation", &obs_att, self.info.obs_att, None)?;
        ensure_rows("victim observation", &obs_vic, self.info.obs_vic, Some(n))?;
        ensure_rows("delta", &delta, k, Some(n))?;
        let kind = self.objective_for(cfg)?;
        if self.backend_for(n) == Backend::Native {
            let label = kind.label();
            let exec = self.native_attack_begun(kind, obs_att, obs_vic, delta)?;
            let ran = exec.run(0b11);
            let (j, g) = (exec.output(0), exec.output(1));
            ran.map_err(|msg| self.native_error(&label, msg))?;
            let g = Array2::from_shape_vec((n, k), g)
                .map_err(|x| Error::invalid("attack gradient", x.to_string()))?;
            return Ok((j, g));
        }
        let (grad_net, _) = self.attack_nets(kind)?;
        let mut out = grad_net.run(&[obs_att.into_dyn(), obs_vic.into_dyn(), delta.into_dyn()])?;
        let g = to_2d(out.swap_remove(1), n, "attack gradient")?;
        Ok((out.swap_remove(0).iter().copied().collect(), g))
    }

    /// Online robustness check of the current state (see [`CheckReport`]).
    pub fn check(
        &mut self,
        obs_att: ArrayView2<'_, f32>,
        obs_vic: ArrayView2<'_, f32>,
        prev: Option<Previous<'_>>,
        cfg: &CheckConfig,
    ) -> Result<CheckReport> {
        let n = obs_att.nrows();
        ensure_rows("attacker observation", &obs_att, self.info.obs_att, None)?;
        ensure_rows("victim observation", &obs_vic, self.info.obs_vic, Some(n))?;
        let mut fla = cfg.fla.clone();
        fla.kind = AttackKind::Fla;
        let mut mad = cfg.mad.clone();
        mad.kind = AttackKind::Mad;
        fla.validate()?;
        mad.validate()?;
        // Both attacks must be possible before either runs.
        self.objective_for(&fla)?;
        self.objective_for(&mad)?;
        // The residual inputs are checked before any attack runs.
        if let Some(p) = &prev {
            self.ensure_previous(p, n)?;
        }
        let start_zero = AttackConfig {
            start: attack::Start::Zero,
            ..fla
        };
        let p = self.perturb(obs_att, obs_vic, &start_zero)?;
        let fla_drop: Vec<f32> = p
            .objective
            .iter()
            .zip(&p.objective_at_zero)
            .map(|(a, b)| a - b)
            .collect();
        let pm = self.perturb(obs_att, obs_vic, &mad)?;
        let clean = self.act_mean(obs_vic)?;
        let pert = self.act_mean(pm.obs_vic.view())?;
        let mad_deviation = (&pert - &clean)
            .rows()
            .into_iter()
            .map(|r| r.iter().map(|v| v * v).sum::<f32>().sqrt())
            .collect();
        let mut report = CheckReport {
            fla_drop,
            mad_deviation,
            residual: None,
            flagged: None,
            filtered_obs_vic: None,
        };
        if let Some(p) = prev {
            let r = self.residuals(obs_vic, p, cfg.filter)?;
            report.residual = Some(r.residual);
            report.flagged = Some(r.flagged);
            report.filtered_obs_vic = r.filtered_obs_vic;
        }
        Ok(report)
    }

    /// The dynamics residual check alone: the victim observation `obs_vic`
    /// against the dynamics model's prediction from the previous step, with
    /// the flags and (with `filter`) the filtered observation, exactly as
    /// [`Runtime::check`] reports them, but without running its attacks —
    /// for callers that only calibrate or apply the detector.
    pub fn residuals(
        &mut self,
        obs_vic: ArrayView2<'_, f32>,
        prev: Previous<'_>,
        filter: bool,
    ) -> Result<Residuals> {
        let n = obs_vic.nrows();
        ensure_rows("victim observation", &obs_vic, self.info.obs_vic, None)?;
        self.ensure_previous(&prev, n)?;
        let (_, pred_vic) = self.predict(prev.obs_att, prev.obs_vic, prev.act_att, prev.act_vic)?;
        Ok(Residuals::compute(
            obs_vic,
            pred_vic.view(),
            &self.info.opponent_block,
            &self.bundle.manifest.agents.victim.obs_scale,
            self.bundle.manifest.detector.residual_threshold,
            filter,
        ))
    }

    /// Whether the bundle carries the chained check's thresholds
    /// (`detector.chained_residual_thresholds`), which [`Runtime::detect`] needs.
    pub fn has_chained_check(&self) -> bool {
        self.bundle
            .manifest
            .detector
            .chained_residual_thresholds
            .is_some()
    }

    /// Both detector checks of one step (docs/runtime.md, "Checks"): the
    /// one-step residual of [`Runtime::residuals`] and the chained residual
    /// against the prediction from each row's chain (`states`, one per row
    /// of the batch, carried from step to step; a new one at each episode
    /// start). A row is flagged when either is above its threshold; with
    /// `filter`, a flagged row's opponent block is replaced by the chained
    /// prediction. `prev` is the previous step as received, as for
    /// [`Runtime::residuals`].
    ///
    /// Refused (states unchanged) when the bundle has no chained thresholds,
    /// when `states` is not one per row or belongs to another bundle's
    /// opponent block, and on the inputs [`Runtime::residuals`] refuses.
    pub fn detect(
        &mut self,
        obs_vic: ArrayView2<'_, f32>,
        prev: Previous<'_>,
        states: &mut [ChainState],
        filter: bool,
    ) -> Result<Detection> {
        if !self.has_chained_check() {
            return Err(Error::invalid(
                "chained check",
                "the bundle has no detector.chained_residual_thresholds (exported before the \
                 chained check, or by hand without it): only the one-step check \
                 is available (Runtime::residuals, dmat_check)",
            ));
        }
        let n = obs_vic.nrows();
        ensure_rows("victim observation", &obs_vic, self.info.obs_vic, None)?;
        self.ensure_previous(&prev, n)?;
        if states.len() != n {
            return Err(Error::invalid(
                "chain states",
                format!("{} states for a batch of {n} rows", states.len()),
            ));
        }
        let k = self.info.opponent_block.len();
        if let Some((b, s)) = states
            .iter()
            .enumerate()
            .find(|(_, s)| s.estimate().is_some_and(|e| e.len() != k))
        {
            return Err(Error::invalid(
                "chain states",
                format!(
                    "row {b} holds {} opponent entries, this bundle's block has {k}: a state \
                     of another bundle",
                    s.estimate().map_or(0, <[f32]>::len)
                ),
            ));
        }
        let (_, one_step) = self.predict(prev.obs_att, prev.obs_vic, prev.act_att, prev.act_vic)?;
        // Rows whose chain is anchored at the previous step predict from it
        // as received: the one-step prediction, computed once.
        let chained = if states.iter().any(|s| s.estimate().is_some()) {
            let mut from = prev.obs_vic.to_owned();
            for (b, s) in states.iter().enumerate() {
                if let Some(e) = s.estimate() {
                    for (&j, &v) in self.info.opponent_block.iter().zip(e) {
                        from[[b, j]] = v;
                    }
                }
            }
            self.predict(prev.obs_att, from.view(), prev.act_att, prev.act_vic)?
                .1
        } else {
            one_step.clone()
        };
        let d = &self.bundle.manifest.detector;
        let step = Step {
            observed: obs_vic,
            one_step: one_step.view(),
            chained: chained.view(),
            block: &self.info.opponent_block,
            scale: &self.bundle.manifest.agents.victim.obs_scale,
            threshold: d.residual_threshold,
            latch: d.latch_steps,
        };
        Ok(step.detect(
            states,
            |l| d.chained_threshold(l).expect("checked above"),
            filter,
        ))
    }

    /// Checks the previous step of a check against the bundle's sizes and
    /// the batch of `n` rows.
    fn ensure_previous(&self, p: &Previous<'_>, n: usize) -> Result<()> {
        ensure_rows(
            "previous attacker observation",
            &p.obs_att,
            self.info.obs_att,
            Some(n),
        )?;
        ensure_rows(
            "previous victim observation",
            &p.obs_vic,
            self.info.obs_vic,
            Some(n),
        )?;
        ensure_rows(
            "previous attacker action",
            &p.act_att,
            self.info.act_att,
            Some(n),
        )?;
        ensure_rows(
            "previous victim action",
            &p.act_vic,
            self.info.act_vic,
            Some(n),
        )
    }

    /// Unclipped victim policy mean.
    fn act_mean(&mut self, obs_vic: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        let n = obs_vic.nrows();
        let out = self
            .run_net(NetworkId::VictimPolicy, &[obs_vic])?
            .swap_remove(0);
        to_2d(out, n, "victim policy mean")
    }
}
