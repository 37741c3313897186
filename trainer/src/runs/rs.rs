//! A Robust Sarsa run folder: the settings and state its checkpoint
//! records, the critic it trains, and reading the critic back.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::{Device, Tensor};

use dmat::onnx::mlp::{Mlp, ObsNorm};

use crate::agent::{AgentNets, HIDDEN};
use crate::backend::RunBackend;
use crate::checkpoint;
use crate::error::{Result, TrainError};
use crate::mlp::TorchMlp;
use crate::norm::CLIP;
use crate::rollout::Shaping;
use crate::run::RunState;
use crate::runs::harden::load_pair;

/// What fixes a Robust Sarsa run's numbers (only the iterations may grow).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RsSettings {
    /// A self-play run (its victim) or a hardening run (its hardened victim).
    pub victim: PathBuf,
    pub seed: u64,
    pub episodes: usize,
    pub max_steps: usize,
    pub gamma: f64,
    pub lr: f64,
    pub epochs: usize,
    pub minibatch: usize,
    /// Half-width of the action box of the robustness term.
    pub action_eps: f32,
    /// Weight of the robustness term.
    pub robust_weight: f64,
    pub dense_weight: f64,
    pub sparse_scale: f64,
    /// How the dense reward is composed (see [`Shaping`]).
    pub shaping: Shaping,
    /// What the critic's reward counts ([`RsReward`]); absent (the game's
    /// outcome) in runs recorded before it was a setting.
    #[serde(default)]
    pub reward: RsReward,
    /// Stop early once the held-out TD loss stops falling ([`FlatRule`]);
    /// absent (run every iteration asked for) in older runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<FlatRule>,
}

/// The reward a Robust Sarsa critic learns the value of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RsReward {
    /// The game's outcome: a win +1, a loss −1, a tie 0 (× `sparse_scale`).
    #[default]
    Outcome,
    /// Wins only: a win +1, a tie or a loss 0 (× `sparse_scale`). Its Q is
    /// the discounted chance of winning, so the RS attack's lowest-Q action
    /// is the one that lowers the win rate, the metric the tables report;
    /// under `Outcome` a tie and a loss are far apart, and pushing the
    /// victim from ties towards losses can raise its wins with them.
    Win,
}

/// When a critic's training has stopped improving: after at least
/// `2 × window` iterations, the mean held-out TD loss of the last `window`
/// iterations is above `(1 − tol)` × the mean of the `window` before, and,
/// with `r2_gain`, the mean held-out Monte Carlo R² of the last `window`
/// has risen by at most `r2_gain` over the `window` before.
///
/// Held-out: each iteration's numbers are measured on its fresh rollouts
/// before the critic trains on them, so they are not those of data already
/// fitted. The R² condition is there because a sparse win reward's TD loss
/// flattens while Q is still near zero everywhere: on the Sumo Ants ppo
/// seed 3 victim the TD rule alone (window 20) stopped at 78 iterations
/// with R² still rising, and that critic's RS attack raised the victim's
/// wins (19 → 20 % on 200 episodes); trained to 200 iterations it lowered
/// them to 5 %.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlatRule {
    pub window: usize,
    pub tol: f64,
    /// Absent in runs recorded before the R² condition (TD loss alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r2_gain: Option<f64>,
}

impl FlatRule {
    /// Whether `losses` and `r2` (one per iteration, in order; `None` where
    /// an iteration's R² was undefined, no episode ended in a win) have
    /// stopped improving.
    pub fn flat(&self, losses: &[f64], r2: &[Option<f64>]) -> bool {
        let w = self.window;
        if w == 0 || losses.len() < 2 * w {
            return false;
        }
        let n = losses.len();
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        let td_flat = mean(&losses[n - w..]) > (1.0 - self.tol) * mean(&losses[n - 2 * w..n - w]);
        td_flat && self.r2_gain.is_none_or(|gain| r2_flat(r2, w, gain))
    }
}

/// The mean of the defined entries of `x` (`None` when none is): a window
/// of the stopping rule.
pub fn defined_mean(x: &[Option<f64>]) -> Option<f64> {
    let v: Vec<f64> = x.iter().flatten().copied().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Whether the mean defined R² of the last `w` entries of `r2` exceeds
/// that of the `w` before by at most `gain`. Fewer than `2 w` entries (a
/// run recorded before R² was kept) is not flat; a window with no defined
/// value says nothing and counts as flat (a victim that never wins has no
/// win return to explain).
fn r2_flat(r2: &[Option<f64>], w: usize, gain: f64) -> bool {
    let n = r2.len();
    if n < 2 * w {
        return false;
    }
    match (
        defined_mean(&r2[n - w..]),
        defined_mean(&r2[n - 2 * w..n - w]),
    ) {
        (Some(last), Some(before)) => last <= before + gain,
        _ => true,
    }
}

impl RsSettings {
    pub fn new(victim: &Path, seed: u64) -> RsSettings {
        RsSettings {
            victim: victim.to_path_buf(),
            seed,
            episodes: 16,
            max_steps: dmat_games::MAX_STEPS,
            gamma: 0.99,
            lr: 3e-4,
            epochs: 4,
            minibatch: 256,
            action_eps: 0.05,
            robust_weight: 0.1,
            dense_weight: 0.0,
            shaping: Shaping::GAME,
            sparse_scale: 0.01,
            reward: RsReward::Outcome,
            stop: None,
        }
    }

    pub fn validate(&self) -> Result<()> {
        for (what, v) in [
            ("--episodes", self.episodes),
            ("--max-steps", self.max_steps),
            ("--epochs", self.epochs),
            ("--minibatch", self.minibatch),
        ] {
            if v == 0 {
                return Err(TrainError::invalid(what, "must be at least 1"));
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(TrainError::invalid("--lr", "must be a finite number > 0"));
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(TrainError::invalid("--gamma", "must lie in (0, 1)"));
        }
        if let Some(r) = self.stop {
            if r.window == 0 {
                return Err(TrainError::invalid("--flat-window", "must be at least 1"));
            }
            if !(r.tol.is_finite() && (0.0..1.0).contains(&r.tol)) {
                return Err(TrainError::invalid("--flat-tol", "must lie in [0, 1)"));
            }
            if r.r2_gain.is_some_and(|g| !(g.is_finite() && g >= 0.0)) {
                return Err(TrainError::invalid(
                    "--flat-r2-gain",
                    "must be a finite number >= 0",
                ));
            }
        }
        if !(self.action_eps.is_finite() && self.action_eps >= 0.0) {
            return Err(TrainError::invalid(
                "--action-eps",
                "must be a finite number >= 0",
            ));
        }
        Ok(())
    }
}

/// The critic with its input statistics (the victim's, then raw actions).
#[derive(Debug)]
pub struct RsCritic {
    pub vs: VarStore,
    pub net: TorchMlp,
    pub norm: ObsNorm,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl RsCritic {
    pub fn new(victim: &AgentNets, seed: u64) -> RsCritic {
        let v = victim.norm.to_obs_norm();
        RsCritic::from_stats(&v.mean, &v.std, victim.act_dim, seed)
    }

    /// A fresh critic whose observations are normalised by `mean` and
    /// `std` (a victim's statistics, or a log's) and whose `act_dim`
    /// actions enter raw.
    pub fn from_stats(mean: &[f32], std: &[f32], act_dim: usize, seed: u64) -> RsCritic {
        let vs = VarStore::new(Device::Cpu);
        let (o, a) = (mean.len(), act_dim);
        let net = crate::mlp::seeded(seed, || {
            TorchMlp::new(
                &(vs.root() / "rs_q"),
                &[o + a, HIDDEN[0], HIDDEN[1], 1],
                1.0,
            )
        });
        let norm = ObsNorm {
            mean: mean
                .iter()
                .copied()
                .chain(std::iter::repeat_n(0.0, a))
                .collect(),
            std: std
                .iter()
                .copied()
                .chain(std::iter::repeat_n(1.0, a))
                .collect(),
            clip: CLIP,
        };
        RsCritic {
            vs,
            net,
            norm,
            obs_dim: o,
            act_dim: a,
        }
    }

    fn normalise(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let x = Tensor::cat(&[obs, act], 1);
        let c = f64::from(self.norm.clip);
        ((x - Tensor::from_slice(&self.norm.mean)) / Tensor::from_slice(&self.norm.std))
            .clamp(-c, c)
    }

    /// Q `[N]` of raw observations and actions.
    pub fn q(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        self.net.forward(&self.normalise(obs, act)).squeeze_dim(1)
    }

    /// Bounds of Q over actions in `[act − eps, act + eps]`.
    pub fn q_bounds(&self, obs: &Tensor, act: &Tensor, eps: f64) -> (Tensor, Tensor) {
        let lo = self.normalise(obs, &(act - eps));
        let hi = self.normalise(obs, &(act + eps));
        let (l, h) = self.net.bounds(&lo, &hi);
        (l.squeeze_dim(1), h.squeeze_dim(1))
    }

    pub fn to_mlp(&self) -> Result<Mlp> {
        self.net.to_mlp(Some(self.norm.clone()))
    }
}

/// What the checkpoint remembers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RsState {
    pub kind: String,
    pub settings: RsSettings,
    pub iteration: usize,
    pub env_steps: u64,
    pub seconds: f64,
    /// [`AgentNets::fingerprint`] of the victim the critic was trained for
    /// (absent in checkpoints written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub victim_sha256: Option<String>,
    /// The executor every rollout of this run ran on ([`RunBackend`]);
    /// absent (ONNX Runtime) in states written before it was recorded.
    #[serde(default = "RunBackend::legacy")]
    pub backend: RunBackend,
    /// Every iteration's held-out TD loss, for the stopping rule (absent in
    /// runs recorded before it was measured).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub heldout_td: Vec<f64>,
    /// Every iteration's held-out Monte Carlo R² (`None`: undefined, JSON
    /// null), for the stopping rule (absent in runs recorded before).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub heldout_mc_r2: Vec<Option<f64>>,
}

impl RsState {
    /// Whether the run has stopped improving by its rule (never without one).
    pub fn flat(&self) -> bool {
        self.settings
            .stop
            .is_some_and(|r| r.flat(&self.heldout_td, &self.heldout_mc_r2))
    }

    /// Whether this checkpoint may go on under `asked`: every setting that
    /// fixes an iteration's numbers the same. The stopping rule only says
    /// when to stop, so a run may be resumed under another one (it then
    /// records the rule it continued under).
    pub fn resumable(&self, asked: &RsSettings) -> bool {
        RsSettings {
            stop: asked.stop,
            ..self.settings.clone()
        } == *asked
    }

    /// Refuses a critic whose victim has changed since (trained on in its
    /// run): its Q would be the value of a policy no longer there.
    pub fn check_victim(&self, victim: &AgentNets, ckpt: &Path) -> Result<()> {
        match &self.victim_sha256 {
            Some(want) if *want != victim.fingerprint()? => Err(TrainError::checkpoint(
                ckpt,
                format!(
                    "this critic was trained for an earlier state of the victim in {} \
                     (it has trained on since): train the critic again in a new folder",
                    self.settings.victim.display()
                ),
            )),
            _ => Ok(()),
        }
    }
}

/// The trained critic of a Robust Sarsa run, and the run folder of its victim.
pub fn load(out: &Path) -> Result<(RsState, RsCritic)> {
    let ckpt = out.join("checkpoint");
    let state: RsState = checkpoint::read_state(&ckpt, "rs")?
        .ok_or_else(|| TrainError::checkpoint(&ckpt, "no Robust Sarsa checkpoint here"))?;
    let victim = load_pair(&state.settings.victim)?.victim;
    state.check_victim(&victim, &ckpt)?;
    let mut critic = RsCritic::new(&victim, 0);
    critic
        .vs
        .load(ckpt.join("rs_q.ot"))
        .map_err(|e| TrainError::checkpoint(&ckpt, format!("cannot load weights: {e}")))?;
    Ok((state, critic))
}

impl RunState for RsState {
    const KIND: &'static str = "rs";
    type Settings = RsSettings;
    fn settings(&self) -> &RsSettings {
        &self.settings
    }
    fn backend(&self) -> RunBackend {
        self.backend
    }
    fn resumable(&self, asked: &RsSettings) -> bool {
        RsState::resumable(self, asked)
    }
}
