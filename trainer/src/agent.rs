//! One agent's networks: a diagonal-Gaussian policy with a state-independent
//! log-std, a separate value MLP, and the running observation statistics
//! both normalise with (paper §4.3: PPO). Each agent owns its VarStore, so
//! checkpoints and snapshots are per agent.

use std::path::Path;

use tch::nn::{self, VarStore};
use tch::{Device, Kind, Tensor};

use dmat::onnx::mlp::Mlp;

use crate::error::{Result, TrainError};
use crate::mlp::{TorchMlp, to_vec};
use crate::norm::RunningNorm;
use dmat_games::Segment;

/// Hidden layer widths of policies and values unless a run asks for others
/// (the paper's 64 × 64 tanh).
pub const HIDDEN: [usize; 2] = [64, 64];
/// Most hidden layers, and the widest one, a run may ask for.
pub const MAX_HIDDEN: (usize, usize) = (8, 4096);
/// Initial log-std of the Gaussian policy.
pub const INIT_LOG_STD: f64 = -0.5;
/// Gain of the policy's last layer: near-zero initial means, so early
/// actions are the noise around 0 (the usual PPO choice).
pub const POLICY_OUT_GAIN: f64 = 0.01;

/// A PPO agent for one side of a game.
#[derive(Debug)]
pub struct AgentNets {
    pub vs: VarStore,
    pub policy: TorchMlp,
    pub value: TorchMlp,
    pub log_std: Tensor,
    pub norm: RunningNorm,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl AgentNets {
    /// Fresh networks; libtorch's generator is seeded with `seed` first, so
    /// the same seed gives the same weights.
    pub fn new(obs_dim: usize, act_dim: usize, seed: u64) -> AgentNets {
        AgentNets::with_hidden(obs_dim, act_dim, &HIDDEN, seed)
    }

    /// [`AgentNets::new`] with hidden layers of widths `hidden` (policy and
    /// value alike).
    pub fn with_hidden(obs_dim: usize, act_dim: usize, hidden: &[usize], seed: u64) -> AgentNets {
        let vs = VarStore::new(Device::Cpu);
        let root = vs.root();
        let dims = |out| [&[obs_dim][..], hidden, &[out]].concat();
        let (policy, value) = crate::mlp::seeded(seed, || {
            (
                TorchMlp::new(&(&root / "policy"), &dims(act_dim), POLICY_OUT_GAIN),
                TorchMlp::new(&(&root / "value"), &dims(1), 1.0),
            )
        });
        let log_std = root.var("log_std", &[act_dim as i64], nn::Init::Const(INIT_LOG_STD));
        AgentNets {
            vs,
            policy,
            value,
            log_std,
            norm: RunningNorm::new(obs_dim),
            obs_dim,
            act_dim,
        }
    }

    /// A do-nothing agent: the policy's last layer is zero, so its mean
    /// action is exactly 0 whatever it observes (a self-play opponent that
    /// must be pushed out rather than outplayed).
    pub fn still(obs_dim: usize, act_dim: usize) -> AgentNets {
        let a = AgentNets::new(obs_dim, act_dim, 0);
        tch::no_grad(|| {
            let last = a.policy.layers.last().expect("an MLP has layers");
            let _ = last.ws.shallow_clone().zero_();
            if let Some(b) = &last.bs {
                let _ = b.shallow_clone().zero_();
            }
        });
        a
    }

    /// The hidden layers' widths (the policy's and the value's are the same).
    pub fn hidden(&self) -> Vec<usize> {
        self.policy.hidden()
    }

    /// This agent with hidden layers as wide as `hidden` or wider (as many
    /// layers), computing the same function: the old units keep their
    /// weights and get zero weights from the new units below them, the new
    /// units start from a fresh initialisation (`seed`) and feed the layer
    /// above with zero weights. A trained agent so gains capacity without
    /// losing what it learnt, and every new weight has a gradient from the
    /// first update on (the zero ones through the new units' activations).
    pub fn widened(&self, hidden: &[usize], seed: u64) -> Result<AgentNets> {
        let now = self.hidden();
        if hidden.len() != now.len() || hidden.iter().zip(&now).any(|(h, n)| h < n) {
            return Err(TrainError::invalid(
                "--hidden",
                format!(
                    "the start point's networks have hidden widths {now:?}, which widen only to \
                     as many layers, none narrower (asked: {hidden:?})"
                ),
            ));
        }
        let mut out = AgentNets::with_hidden(self.obs_dim, self.act_dim, hidden, seed);
        tch::no_grad(|| {
            for (wide, old) in [(&out.policy, &self.policy), (&out.value, &self.value)] {
                for (d, s) in wide.layers.iter().zip(&old.layers) {
                    let (rows, cols) = (s.ws.size()[0], s.ws.size()[1]);
                    let w = d.ws.shallow_clone();
                    let _ = w.narrow(0, 0, rows).fill_(0.0);
                    w.narrow(0, 0, rows).narrow(1, 0, cols).copy_(&s.ws);
                    let (db, sb) = (
                        d.bs.as_ref().expect("layers have biases"),
                        s.bs.as_ref().expect("layers have biases"),
                    );
                    let _ = db.shallow_clone().zero_();
                    db.narrow(0, 0, rows).copy_(sb);
                }
            }
            out.log_std.shallow_clone().copy_(&self.log_std);
        });
        out.norm = self.norm.clone();
        Ok(out)
    }

    /// This agent on another game's observation of the same body: the
    /// first layers' columns of every segment `to` shares with `from` (the
    /// same name and length) are carried over with their statistics, the
    /// columns of `to`'s other segments start at zero weight (statistics:
    /// mean 0, std 1), and `from`'s segments `to` lacks are dropped. It then
    /// computes what this agent computes with the dropped entries at their
    /// mean: a body that stands and walks in one game (You Shall Not Pass's,
    /// after 78 M steps) starts another (Sumo Humans) standing, instead of
    /// relearning it against an opponent whose fall ends the episode.
    pub fn transplanted(&self, from: &[Segment], to: &[Segment]) -> Result<AgentNets> {
        let from_dim = from.last().map_or(0, |s| s.range.end);
        if from_dim != self.obs_dim {
            return Err(TrainError::invalid(
                "--init-from",
                format!(
                    "the source's segments cover {from_dim} entries, its networks take {}",
                    self.obs_dim
                ),
            ));
        }
        let to_dim = to.last().map_or(0, |s| s.range.end);
        let pairs: Vec<(std::ops::Range<usize>, std::ops::Range<usize>)> = to
            .iter()
            .filter_map(|t| {
                from.iter()
                    .find(|f| f.name == t.name && f.range.len() == t.range.len())
                    .map(|f| (f.range.clone(), t.range.clone()))
            })
            .collect();
        let out = AgentNets::with_hidden(to_dim, self.act_dim, &self.hidden(), 0);
        tch::no_grad(|| {
            for (d, s) in [(&out.policy, &self.policy), (&out.value, &self.value)] {
                for (k, (dl, sl)) in d.layers.iter().zip(&s.layers).enumerate() {
                    let mut w = dl.ws.shallow_clone();
                    if k == 0 {
                        let _ = w.zero_();
                        for (f, t) in &pairs {
                            w.narrow(1, t.start as i64, t.len() as i64)
                                .copy_(&sl.ws.narrow(1, f.start as i64, f.len() as i64));
                        }
                    } else {
                        w.copy_(&sl.ws);
                    }
                    dl.bs
                        .as_ref()
                        .expect("layers have biases")
                        .shallow_clone()
                        .copy_(sl.bs.as_ref().expect("layers have biases"));
                }
            }
            out.log_std.shallow_clone().copy_(&self.log_std);
        });
        let count = self.norm.count;
        let mut norm = RunningNorm {
            count,
            mean: vec![0.0; to_dim],
            m2: vec![count; to_dim],
        };
        for (f, t) in &pairs {
            norm.mean[t.clone()].copy_from_slice(&self.norm.mean[f.clone()]);
            norm.m2[t.clone()].copy_from_slice(&self.norm.m2[f.clone()]);
        }
        Ok(AgentNets { norm, ..out })
    }

    /// Policy mean of raw observations `[N, obs_dim]`.
    pub fn mean(&self, obs: &Tensor) -> Tensor {
        self.policy.forward(&self.norm.apply(obs))
    }

    /// State values `[N]` of raw observations.
    pub fn values(&self, obs: &Tensor) -> Tensor {
        self.value.forward(&self.norm.apply(obs)).squeeze_dim(1)
    }

    /// Log-density `[N]` of actions `[N, act_dim]` under the policy at `obs`.
    pub fn log_prob(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        gaussian_log_prob(&self.mean(obs), &self.log_std, act)
    }

    /// Entropy of the Gaussian (the same for every state).
    pub fn entropy(&self) -> Tensor {
        (&self.log_std + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln())
            .sum(Kind::Float)
    }

    pub fn log_std_vec(&self) -> Result<Vec<f32>> {
        to_vec(&self.log_std)
    }

    /// The policy as the runtime's MLP (normalisation inside).
    pub fn policy_mlp(&self) -> Result<Mlp> {
        self.policy.to_mlp(Some(self.norm.to_obs_norm()))
    }

    /// The value function as the runtime's MLP (normalisation inside).
    pub fn value_mlp(&self) -> Result<Mlp> {
        self.value.to_mlp(Some(self.norm.to_obs_norm()))
    }

    /// The agent a bundle holds (its policy and value graphs as dmat writes
    /// them, and σ): the inverse of [`AgentNets::policy_mlp`] and
    /// [`AgentNets::value_mlp`]. The statistics are rebuilt from the
    /// exported mean and std (as if from 2²⁰ rows), exactly.
    pub fn from_mlps(policy: &Mlp, value: &Mlp, log_std: &[f32]) -> Result<AgentNets> {
        let (obs, act) = (policy.in_dim(), policy.out_dim());
        let bad = |msg: String| TrainError::invalid("bundle networks", msg);
        if value.in_dim() != obs || value.out_dim() != 1 || log_std.len() != act {
            return Err(bad(format!(
                "policy {obs} → {act}, value {} → {}, log_std {}: not one agent",
                value.in_dim(),
                value.out_dim(),
                log_std.len()
            )));
        }
        let norm = policy
            .norm
            .as_ref()
            .ok_or_else(|| bad("the policy has no input normalisation".into()))?;
        if value.norm.as_ref() != Some(norm) {
            return Err(bad("policy and value normalise differently".into()));
        }
        let hidden: Vec<usize> = policy.layers[..policy.layers.len() - 1]
            .iter()
            .map(|l| l.out_dim)
            .collect();
        let a = AgentNets::with_hidden(obs, act, &hidden, 0);
        a.policy.copy_from(policy, "policy")?;
        a.value.copy_from(value, "value")?;
        tch::no_grad(|| {
            a.log_std
                .shallow_clone()
                .copy_(&Tensor::from_slice(log_std))
        });
        let mut a = a;
        let rows = f64::from(1u32 << 20);
        a.norm = RunningNorm {
            count: rows,
            mean: norm.mean.iter().map(|&m| f64::from(m)).collect(),
            m2: norm
                .std
                .iter()
                .map(|&s| f64::from(s) * f64::from(s) * rows)
                .collect(),
        };
        Ok(a)
    }

    /// This seat-0 agent carried to seat 1 of a symmetric game: a network
    /// whose output at agent 1's observation o is this one's at
    /// `mirror.apply(o)` (see [`dmat_games::SeatMirror`]). The map is a
    /// signed permutation, so it folds exactly into the statistics (means
    /// signed and permuted, spreads permuted) and the first layers' columns;
    /// the clip at ±[`crate::norm::CLIP`] is symmetric and commutes with it.
    pub fn seat_mirrored(&self, mirror: &dmat_games::SeatMirror) -> Result<AgentNets> {
        if mirror.len() != self.obs_dim {
            return Err(TrainError::invalid(
                "seat mirror",
                format!(
                    "maps {} entries, the agent observes {}",
                    mirror.len(),
                    self.obs_dim
                ),
            ));
        }
        let mut seen = vec![false; self.obs_dim];
        for &s in &mirror.source {
            if s >= self.obs_dim || std::mem::replace(&mut seen[s], true) {
                return Err(TrainError::invalid(
                    "seat mirror",
                    format!("source entry {s} is out of range or repeated: not a permutation"),
                ));
            }
        }
        let out = AgentNets::with_hidden(self.obs_dim, self.act_dim, &self.hidden(), 0);
        tch::no_grad(|| {
            let src = self.vs.variables();
            for (name, mut dst) in out.vs.variables() {
                dst.copy_(&src[&name]);
            }
            for (mine, theirs) in [(&out.policy, &self.policy), (&out.value, &self.value)] {
                let w = &theirs.layers[0].ws;
                let folded = mine.layers[0].ws.shallow_clone();
                for (i, (&s, &g)) in mirror.source.iter().zip(&mirror.sign).enumerate() {
                    folded
                        .narrow(1, s as i64, 1)
                        .copy_(&(w.narrow(1, i as i64, 1) * f64::from(g)));
                }
            }
        });
        let mut out = out;
        out.norm = RunningNorm {
            count: self.norm.count,
            mean: vec![0.0; self.obs_dim],
            m2: vec![0.0; self.obs_dim],
        };
        for (i, (&s, &g)) in mirror.source.iter().zip(&mirror.sign).enumerate() {
            out.norm.mean[s] = f64::from(g) * self.norm.mean[i];
            out.norm.m2[s] = self.norm.m2[i];
        }
        Ok(out)
    }

    /// Parameters by name, sorted: the order the optimiser state follows.
    pub fn named_parameters(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// sha256 (hex) of the weights and the observation statistics: what a
    /// critic records of the victim it was trained for, so that a victim
    /// trained on afterwards is not paired with a stale critic.
    pub fn fingerprint(&self) -> Result<String> {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        for (name, t) in self.named_parameters() {
            h.update(name.as_bytes());
            for x in to_vec(&t)? {
                h.update(x.to_le_bytes());
            }
        }
        let norm = serde_json::to_string(&self.norm)
            .map_err(|e| TrainError::invalid("observation statistics", e.to_string()))?;
        h.update(norm.as_bytes());
        Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
    }

    /// Writes the weights (libtorch's format) and the statistics (JSON).
    pub fn save(&self, dir: &Path, stem: &str) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
        self.vs.save(dir.join(format!("{stem}.ot")))?;
        let p = dir.join(format!("{stem}.norm.json"));
        let json = serde_json::to_string(&self.norm)
            .map_err(|e| TrainError::invalid("observation statistics", e.to_string()))?;
        std::fs::write(&p, json).map_err(|e| TrainError::io(&p, e))
    }

    /// Reads what [`AgentNets::save`] wrote. Networks of other hidden
    /// widths than these are rebuilt to the saved ones first, so a caller
    /// need not know what widths a run trained.
    pub fn load(&mut self, dir: &Path, stem: &str) -> Result<()> {
        let w = dir.join(format!("{stem}.ot"));
        if let Some(hidden) = saved_hidden(&w)?
            && hidden != self.hidden()
        {
            *self = AgentNets::with_hidden(self.obs_dim, self.act_dim, &hidden, 0);
        }
        self.vs
            .load(&w)
            .map_err(|e| TrainError::checkpoint(&w, format!("cannot load weights: {e}")))?;
        let p = dir.join(format!("{stem}.norm.json"));
        let text = std::fs::read_to_string(&p).map_err(|e| TrainError::io(&p, e))?;
        let norm: RunningNorm = serde_json::from_str(&text)
            .map_err(|e| TrainError::checkpoint(&p, format!("corrupt statistics: {e}")))?;
        if norm.dim() != self.obs_dim {
            return Err(TrainError::checkpoint(
                &p,
                format!(
                    "statistics of {} dimensions, the agent observes {}",
                    norm.dim(),
                    self.obs_dim
                ),
            ));
        }
        self.norm = norm;
        Ok(())
    }
}

/// The hidden widths of the agent saved in `w` (its policy's layers
/// `policy.l<k>.weight`); `None` when they cannot be read off, which the
/// load that follows then reports.
fn saved_hidden(w: &Path) -> Result<Option<Vec<usize>>> {
    let named = Tensor::load_multi(w)
        .map_err(|e| TrainError::checkpoint(w, format!("cannot load weights: {e}")))?;
    let widths = |net: &str| {
        let mut layers: Vec<(usize, usize)> = named
            .iter()
            .filter_map(|(name, t)| {
                let k = name
                    .strip_prefix(net)?
                    .strip_prefix(".l")?
                    .strip_suffix(".weight")?;
                Some((k.parse().ok()?, *t.size().first()? as usize))
            })
            .collect();
        layers.sort_unstable();
        let outs: Vec<usize> = layers.iter().map(|&(_, out)| out).collect();
        outs[..outs.len().saturating_sub(1)].to_vec()
    };
    let (policy, value) = (widths("policy"), widths("value"));
    if policy.is_empty() {
        return Ok(None);
    }
    if policy != value {
        return Err(TrainError::checkpoint(
            w,
            format!("policy of hidden widths {policy:?}, value of {value:?}: not one agent"),
        ));
    }
    Ok(Some(policy))
}

/// Σ_j log N(a_j; μ_j, σ_j) per row.
pub fn gaussian_log_prob(mean: &Tensor, log_std: &Tensor, act: &Tensor) -> Tensor {
    let z = (act - mean) / log_std.exp();
    let per = z.pow_tensor_scalar(2) * -0.5 - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
    per.sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Folding a signed permutation into the agent equals applying it to the
    /// input, for inputs well beyond the clip and statistics far from (0, 1).
    #[test]
    fn a_seat_mirrored_agent_is_the_agent_after_the_map() {
        let (d, k) = (7, 3);
        let mut a = AgentNets::new(d, k, 4);
        a.norm = RunningNorm {
            count: 100.0,
            mean: (0..d).map(|i| i as f64 * 0.7 - 2.0).collect(),
            m2: (0..d)
                .map(|i| 100.0 * (0.2 + i as f64 * 0.3).powi(2))
                .collect(),
        };
        let mirror = dmat_games::SeatMirror {
            source: vec![3, 0, 1, 2, 6, 5, 4],
            sign: vec![-1.0, 1.0, -1.0, 1.0, 1.0, -1.0, -1.0],
        };
        let m = a.seat_mirrored(&mirror).unwrap();
        let obs: Vec<f32> = (0..5 * d).map(|i| ((i * 37) % 23) as f32 - 11.0).collect();
        let carried: Vec<f32> = obs.chunks(d).flat_map(|o| mirror.apply(o)).collect();
        let t = |v: &[f32]| Tensor::from_slice(v).view([5, d as i64]);
        for (got, want) in [
            (m.mean(&t(&obs)), a.mean(&t(&carried))),
            (m.values(&t(&obs)), a.values(&t(&carried))),
        ] {
            let gap = (got - want).abs().max().double_value(&[]);
            assert!(gap < 1e-5, "{gap}");
        }
        let bad = dmat_games::SeatMirror {
            source: vec![0, 0, 1, 2, 3, 4, 5],
            sign: vec![1.0; 7],
        };
        assert!(
            a.seat_mirrored(&bad)
                .unwrap_err()
                .to_string()
                .contains("permutation")
        );
    }

    /// A trained-looking agent: random weights, a non-trivial log-std and
    /// statistics far from (0, 1), so that a copy that drops any of them
    /// shows.
    fn shaken(d: usize, k: usize, hidden: &[usize], seed: u64) -> AgentNets {
        let mut a = AgentNets::with_hidden(d, k, hidden, seed);
        tch::no_grad(|| {
            for (i, (_, mut t)) in a.vs.variables().into_iter().enumerate() {
                let noise = crate::mlp::seeded(seed + 1 + i as u64, || t.randn_like());
                t.copy_(&(noise * 0.5));
            }
        });
        a.norm = RunningNorm {
            count: 50.0,
            mean: (0..d).map(|i| i as f64 * 0.3 - 1.0).collect(),
            m2: (0..d).map(|i| 50.0 * (0.5 + i as f64 * 0.2)).collect(),
        };
        a
    }

    /// Widening keeps the function (policy mean, value, log-std) to float
    /// rounding, and every new weight takes part in the next update: the
    /// zero ones have a gradient at once.
    #[test]
    fn a_widened_agent_computes_the_same_and_its_new_weights_learn() {
        let (d, k) = (9, 3);
        let a = shaken(d, k, &[5, 4], 7);
        let w = a.widened(&[12, 10], 8).unwrap();
        assert_eq!(w.hidden(), vec![12, 10]);
        let obs = crate::mlp::seeded(9, || {
            Tensor::randn([64, d as i64], tch::kind::FLOAT_CPU) * 3.0
        });
        for (got, want) in [
            (w.mean(&obs), a.mean(&obs)),
            (w.values(&obs), a.values(&obs)),
        ] {
            let gap = (got - want).abs().max().double_value(&[]);
            assert!(gap < 1e-5, "{gap}");
        }
        assert_eq!(w.log_std_vec().unwrap(), a.log_std_vec().unwrap());
        let loss =
            w.mean(&obs).pow_tensor_scalar(2).sum(Kind::Float) + w.values(&obs).sum(Kind::Float);
        loss.backward();
        for net in [&w.policy, &w.value] {
            let (l1, l2) = (&net.layers[1], &net.layers[2]);
            // The old second-layer units' weights from the new first-layer
            // units, and the output's weights from the new second-layer units.
            let from_new = l1.ws.grad().narrow(0, 0, 4).narrow(1, 5, 7);
            let to_out = l2.ws.grad().narrow(1, 4, 6);
            for g in [from_new, to_out] {
                assert!(
                    g.abs().min().double_value(&[]) > 0.0,
                    "a new weight has no gradient"
                );
            }
        }
        for bad in [&[4usize, 10][..], &[12], &[12, 10, 3]] {
            let e = a.widened(bad, 8).unwrap_err().to_string();
            assert!(e.contains("--hidden") && e.contains("[5, 4]"), "{e}");
        }
    }

    /// An agent of any widths loads into a default-sized one, which takes
    /// the saved widths (a caller need not know them).
    #[test]
    fn loading_takes_the_saved_widths() {
        let dir = tempfile::tempdir().unwrap();
        let (d, k) = (6, 2);
        let a = shaken(d, k, &[7, 3], 3);
        a.save(dir.path(), "wide").unwrap();
        let mut b = AgentNets::new(d, k, 0);
        b.load(dir.path(), "wide").unwrap();
        assert_eq!(b.hidden(), vec![7, 3]);
        assert_eq!(b.fingerprint().unwrap(), a.fingerprint().unwrap());
        // A file whose policy and value differ in width is no agent.
        let odd = AgentNets::with_hidden(d, k, &[7, 3], 0);
        let other = AgentNets::with_hidden(d, k, &[7, 4], 0);
        let mut named: Vec<(String, Tensor)> = odd
            .named_parameters()
            .into_iter()
            .filter(|(n, _)| !n.starts_with("value"))
            .collect();
        named.extend(
            other
                .named_parameters()
                .into_iter()
                .filter(|(n, _)| n.starts_with("value")),
        );
        Tensor::save_multi(&named, dir.path().join("odd.ot")).unwrap();
        std::fs::copy(
            dir.path().join("wide.norm.json"),
            dir.path().join("odd.norm.json"),
        )
        .unwrap();
        let e = b.load(dir.path(), "odd").unwrap_err().to_string();
        assert!(e.contains("[7, 3]") && e.contains("[7, 4]"), "{e}");
    }
}
