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

/// Hidden layer widths of policies and values (the paper's 64 × 64 tanh).
pub const HIDDEN: [usize; 2] = [64, 64];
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
        let vs = VarStore::new(Device::Cpu);
        let root = vs.root();
        let dims = |out| [obs_dim, HIDDEN[0], HIDDEN[1], out];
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
        let a = AgentNets::new(obs, act, 0);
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
        let out = AgentNets::new(self.obs_dim, self.act_dim, 0);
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

    /// Reads what [`AgentNets::save`] wrote into networks of the same sizes.
    pub fn load(&mut self, dir: &Path, stem: &str) -> Result<()> {
        let w = dir.join(format!("{stem}.ot"));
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
}
