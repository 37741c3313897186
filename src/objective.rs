//! Attack objectives as graphs (docs/runtime.md, "Perturbations").
//!
//! Each gradient attack maximises a per-sample objective `J(δ)` over the
//! opponent-block perturbation `δ: [N, k]`. Here the bundle's networks are
//! inlined into one graph computing `J` from `(obs_att, obs_vic, δ)`, which
//! is then differentiated, so a PGD step is one ONNX Runtime call returning
//! `(J, ∂J/∂δ)` for the whole batch.

use std::collections::HashMap;

use ndarray::{ArrayD, IxDyn};

use crate::bundle::{NetworkId, Networks};
use crate::graph::{Dim, Graph, Op, ValueId, autodiff, export};
use crate::onnx::proto::ModelProto;

/// The imported networks of a bundle, with the facts objectives need.
/// Policy graphs have `mean` as output 0 and, optionally, `log_std` as output 1;
/// the dynamics graph outputs `(Δobs_att, Δobs_vic)`.
#[derive(Clone, Debug)]
pub struct NetGraphs {
    /// Every network of the bundle (all but `rs_q` are always present).
    pub graphs: Networks<Graph>,
    /// State-independent σ of the victim policy, as log σ (used by MAD when
    /// the policy graph has no `log_std` output).
    pub victim_log_std: Option<Vec<f32>>,
    pub obs_att: usize,
    pub obs_vic: usize,
    /// Indices of the victim observation that δ moves (`opponent_block`).
    pub opponent: Vec<usize>,
    /// Indices of the attacker observation that δ moves too (`attacker_self_block`).
    pub attacker_self: Option<Vec<usize>>,
}

/// The gradient attacks' objectives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ObjectiveKind {
    /// −V_v(s_v + δ)
    Vdiff,
    /// KL(π_v(s_v) ‖ π_v(s_v + δ))
    Mad,
    /// −Q_rs(s_v, μ_v(s_v + δ))
    Rs,
    /// −Q_rs(s_v, μ_v(s_v + δ)) + w · KL(π_v(s_v) ‖ π_v(s_v + δ))
    RsMad { mad_weight: f32 },
    /// Σ_{i=0..h} V_a(ŝ_a^i) − V_v(ŝ_v^i) through the dynamics model, the
    /// rollout starting from the perturbed pair (the literal reading).
    Fla { horizon: usize },
    /// Σ_{i=1..h} V_a(ŝ_a^i) − V_v(ŝ_v^i), the rollout starting from the
    /// true pair stepped with the victim's perturbed action (the
    /// consequence reading); `horizon ≥ 1`.
    FlaConsequence { horizon: usize },
}

impl ObjectiveKind {
    pub fn label(&self) -> String {
        match self {
            ObjectiveKind::Vdiff => "vdiff".into(),
            ObjectiveKind::Mad => "mad".into(),
            ObjectiveKind::Rs => "rs".into(),
            ObjectiveKind::RsMad { .. } => "rs+mad".into(),
            ObjectiveKind::Fla { horizon } => format!("fla({horizon})"),
            ObjectiveKind::FlaConsequence { horizon } => format!("fla-consequence({horizon})"),
        }
    }
}

/// Input names of every objective graph, in this order.
pub const INPUTS: [&str; 3] = ["obs_att", "obs_vic", "delta"];
/// Output names: the per-sample objective `[N]` and its gradient `[N, k]`.
pub const OUTPUTS: [&str; 2] = ["objective", "grad"];

struct Builder<'a> {
    nets: &'a NetGraphs,
    g: Graph,
    /// One constant cache per network, so repeated inlining shares weights.
    caches: HashMap<NetworkId, HashMap<ValueId, ValueId>>,
}

impl Builder<'_> {
    fn call(&mut self, id: NetworkId, args: &[ValueId]) -> Result<Vec<ValueId>, String> {
        let sub = self
            .nets
            .graphs
            .get(id)
            .ok_or_else(|| format!("the bundle has no {id} network"))?;
        let cache = self.caches.entry(id).or_default();
        self.g
            .inline(sub, args, cache)
            .map_err(|e| format!("{id}: {e}"))
    }

    /// `[N]` or `[N, 1]` → `[N, 1]`. Terms stay columns until the end, so
    /// the sum of h + 1 value differences needs no reduction (and no
    /// reduction's backward) per term.
    fn column(&mut self, v: ValueId) -> Result<ValueId, String> {
        if self.g.shape(v).len() == 2 {
            return Ok(v);
        }
        self.g.add(
            Op::Reshape {
                shape: vec![Dim::Batch, Dim::Fixed(1)],
            },
            &[v],
        )
    }

    fn kl(&mut self, obs_vic: ValueId, obs_pert: ValueId) -> Result<ValueId, String> {
        let clean = self.call(NetworkId::VictimPolicy, &[obs_vic])?;
        let pert = self.call(NetworkId::VictimPolicy, &[obs_pert])?;
        let g = &mut self.g;
        let diff = g.add(Op::Sub, &[clean[0], pert[0]])?;
        let sq = g.add(Op::Mul, &[diff, diff])?;
        let terms = if clean.len() >= 2 {
            // Full diagonal-Gaussian KL with state-dependent log σ:
            // log σ1 − log σ0 + (σ0² + (μ0 − μ1)²) / (2 σ1²) − 1/2
            let (ls0, ls1) = (clean[1], pert[1]);
            let two = g.scalar(2.0);
            let v0 = g.add(Op::Mul, &[ls0, two])?;
            let v0 = g.add(Op::Exp, &[v0])?;
            let v1 = g.add(Op::Mul, &[ls1, two])?;
            let v1 = g.add(Op::Exp, &[v1])?;
            let num = g.add(Op::Add, &[v0, sq])?;
            let den = g.add(Op::Mul, &[v1, two])?;
            let frac = g.add(Op::Div, &[num, den])?;
            let dl = g.add(Op::Sub, &[ls1, ls0])?;
            let t = g.add(Op::Add, &[dl, frac])?;
            let half = g.scalar(0.5);
            g.add(Op::Sub, &[t, half])?
        } else {
            let log_std = self
                .nets
                .victim_log_std
                .as_ref()
                .ok_or("MAD needs σ: the victim policy has no log_std output and the manifest no victim.log_std")?;
            let inv: Vec<f32> = log_std.iter().map(|&l| 0.5 * (-2.0 * l).exp()).collect();
            let c = g.constant(ArrayD::from_shape_vec(IxDyn(&[inv.len()]), inv).expect("1-D"));
            g.add(Op::Mul, &[sq, c])?
        };
        self.g.add(
            Op::ReduceSum {
                axes: vec![1],
                keepdims: true,
            },
            &[terms],
        )
    }

    /// One dynamics step from the pair (`s_att`, `s_vic`), each agent acting
    /// on what it is shown (`seen_att`, `seen_vic`): the next imagined pair.
    fn step(
        &mut self,
        s_att: ValueId,
        s_vic: ValueId,
        seen_att: ValueId,
        seen_vic: ValueId,
    ) -> Result<(ValueId, ValueId), String> {
        let a_att = self.call(NetworkId::AttackerPolicy, &[seen_att])?[0];
        let a_vic = self.call(NetworkId::VictimPolicy, &[seen_vic])?[0];
        let d = self.call(NetworkId::Dynamics, &[s_att, s_vic, a_att, a_vic])?;
        Ok((
            self.g.add(Op::Add, &[s_att, d[0]])?,
            self.g.add(Op::Add, &[s_vic, d[1]])?,
        ))
    }

    /// Σ V_a − V_v over `terms ≥ 1` states of the imagined rollout from
    /// (`s_att`, `s_vic`): that pair, then one dynamics step per further
    /// term with both policies acting on the imagined states.
    fn value_differences(
        &mut self,
        mut s_att: ValueId,
        mut s_vic: ValueId,
        terms: usize,
    ) -> Result<ValueId, String> {
        let mut total: Option<ValueId> = None;
        for i in 0..terms {
            let va = self.call(NetworkId::AttackerValue, &[s_att])?[0];
            let vv = self.call(NetworkId::VictimValue, &[s_vic])?[0];
            let va = self.column(va)?;
            let vv = self.column(vv)?;
            let d = self.g.add(Op::Sub, &[va, vv])?;
            total = Some(match total {
                None => d,
                Some(t) => self.g.add(Op::Add, &[t, d])?,
            });
            if i + 1 < terms {
                (s_att, s_vic) = self.step(s_att, s_vic, s_att, s_vic)?;
            }
        }
        total.ok_or_else(|| "a rollout of no terms has no value".into())
    }

    fn neg_q(&mut self, obs_vic: ValueId, obs_pert: ValueId) -> Result<ValueId, String> {
        let act = self.call(NetworkId::VictimPolicy, &[obs_pert])?[0];
        let q = self.call(NetworkId::RsQ, &[obs_vic, act])?[0];
        let q = self.column(q)?;
        self.g.add(Op::Neg, &[q])
    }
}

/// Builds the objective graph of `kind` and its gradient, as an ONNX model
/// with inputs [`INPUTS`] and outputs [`OUTPUTS`].
pub fn gradient_model(nets: &NetGraphs, kind: ObjectiveKind) -> Result<ModelProto, String> {
    let g = gradient_graph(nets, kind)?;
    export::to_model(&g, &format!("dmat_{}_grad", kind.label()))
}

/// The IR behind [`gradient_model`], for the native executor: output 0 is
/// the objective, output 1 its gradient, so a run that asks for output 0
/// alone is the objective-only evaluation.
pub fn gradient_graph(nets: &NetGraphs, kind: ObjectiveKind) -> Result<Graph, String> {
    let (mut g, j, delta) = objective_graph(nets, kind)?;
    // Each sample's J depends only on its own row, so the gradient of the
    // column of J's (seeded with ones) is the batch of per-sample gradients.
    let grad = autodiff::gradient(&mut g, j, &[delta])?[0];
    let j = per_sample(&mut g, j)?;
    g.output(OUTPUTS[0], j);
    g.output(OUTPUTS[1], grad);
    Ok(g)
}

/// The objective alone (inputs [`INPUTS`], output `objective`): PGD's last
/// iterate needs only its score, at about a third of a gradient call's cost.
pub fn objective_model(nets: &NetGraphs, kind: ObjectiveKind) -> Result<ModelProto, String> {
    let (mut g, j, _) = objective_graph(nets, kind)?;
    let j = per_sample(&mut g, j)?;
    g.output(OUTPUTS[0], j);
    export::to_model(&g, &format!("dmat_{}", kind.label()))
}

/// `[N, 1]` → `[N]`.
fn per_sample(g: &mut Graph, j: ValueId) -> Result<ValueId, String> {
    g.add(
        Op::Reshape {
            shape: vec![Dim::Batch],
        },
        &[j],
    )
}

/// The graph computing `J` as an `[N, 1]` column, with the ids of `J` and of the input `δ`.
fn objective_graph(
    nets: &NetGraphs,
    kind: ObjectiveKind,
) -> Result<(Graph, ValueId, ValueId), String> {
    let k = nets.opponent.len();
    let mut b = Builder {
        nets,
        g: Graph::new(),
        caches: HashMap::new(),
    };
    let obs_att =
        b.g.input(INPUTS[0], vec![Dim::Batch, Dim::Fixed(nets.obs_att)]);
    let obs_vic =
        b.g.input(INPUTS[1], vec![Dim::Batch, Dim::Fixed(nets.obs_vic)]);
    let delta = b.g.input(INPUTS[2], vec![Dim::Batch, Dim::Fixed(k)]);
    // P_v δ: δ placed on the opponent block, zero elsewhere.
    let pv = b.g.add(
        Op::ScatterAxis {
            axis: 1,
            indices: nets.opponent.clone(),
            size: nets.obs_vic,
        },
        &[delta],
    )?;
    let obs_pert = b.g.add(Op::Add, &[obs_vic, pv])?;
    let j = match kind {
        ObjectiveKind::Vdiff => {
            let v = b.call(NetworkId::VictimValue, &[obs_pert])?[0];
            let v = b.column(v)?;
            b.g.add(Op::Neg, &[v])?
        }
        ObjectiveKind::Mad => b.kl(obs_vic, obs_pert)?,
        ObjectiveKind::Rs => b.neg_q(obs_vic, obs_pert)?,
        ObjectiveKind::RsMad { mad_weight } => {
            let nq = b.neg_q(obs_vic, obs_pert)?;
            let kl = b.kl(obs_vic, obs_pert)?;
            let w = b.g.scalar(mad_weight);
            let wkl = b.g.add(Op::Mul, &[kl, w])?;
            b.g.add(Op::Add, &[nq, wkl])?
        }
        ObjectiveKind::Fla { horizon } => {
            let s_att = match &nets.attacker_self {
                Some(idx) => {
                    let pa = b.g.add(
                        Op::ScatterAxis {
                            axis: 1,
                            indices: idx.clone(),
                            size: nets.obs_att,
                        },
                        &[delta],
                    )?;
                    b.g.add(Op::Add, &[obs_att, pa])?
                }
                None => obs_att,
            };
            b.value_differences(s_att, obs_pert, horizon + 1)?
        }
        ObjectiveKind::FlaConsequence { horizon } => {
            if horizon == 0 {
                return Err("the consequence reading of fla needs horizon >= 1".into());
            }
            // Step 0: the true pair, the attacker acting on what it sees,
            // the victim on what the attacker lets it see.
            let (s_att, s_vic) = b.step(obs_att, obs_vic, obs_att, obs_pert)?;
            b.value_differences(s_att, s_vic, horizon)?
        }
    };
    let canon = b.g.merge_common_subexpressions();
    Ok((b.g, canon[j], delta))
}
