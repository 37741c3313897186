//! A Robust Sarsa run on a transitions file (`rs --transitions`): its
//! settings and state, and reading its critic back.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::backend::RunBackend;
use crate::checkpoint;
use crate::error::{Result, TrainError};
use crate::run::RunState;
use crate::runs::rs::{FlatRule, RsCritic};
use crate::transitions::file_sha256;

/// What fixes a logged Robust Sarsa run's numbers (only the iterations
/// may grow, and the stopping rule may change).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoggedRsSettings {
    pub transitions: PathBuf,
    pub sha256: String,
    /// The victim's policy (ONNX, `[N, obs_vic]` → `[N, act_vic]` mean).
    pub victim_policy: PathBuf,
    pub victim_policy_sha256: String,
    pub seed: u64,
    /// Share of the episodes held out.
    pub heldout_fraction: f64,
    pub gamma: f64,
    pub lr: f64,
    /// Passes over the training episodes per iteration.
    pub epochs: usize,
    pub minibatch: usize,
    pub action_eps: f32,
    pub robust_weight: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<FlatRule>,
}

impl LoggedRsSettings {
    /// The defaults of `dmat-train rs` for the log `file` and the policy
    /// `victim_policy`, both named by their sha256 (read now).
    pub fn new(file: &Path, victim_policy: &Path, seed: u64) -> Result<LoggedRsSettings> {
        Ok(LoggedRsSettings {
            transitions: file.to_path_buf(),
            sha256: file_sha256(file)?,
            victim_policy: victim_policy.to_path_buf(),
            victim_policy_sha256: file_sha256(victim_policy)?,
            seed,
            heldout_fraction: 0.2,
            gamma: 0.99,
            lr: 3e-4,
            epochs: 4,
            minibatch: 256,
            action_eps: 0.05,
            robust_weight: 0.1,
            stop: None,
        })
    }

    pub fn validate(&self) -> Result<()> {
        for (what, v) in [("--epochs", self.epochs), ("--minibatch", self.minibatch)] {
            if v == 0 {
                return Err(TrainError::invalid(what, "must be at least 1"));
            }
        }
        if !(self.heldout_fraction > 0.0 && self.heldout_fraction < 1.0) {
            return Err(TrainError::invalid(
                "--heldout-fraction",
                "must be a share strictly between 0 and 1",
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(TrainError::invalid("--lr", "must be a finite number > 0"));
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(TrainError::invalid("--gamma", "must lie in (0, 1)"));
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

/// What the checkpoint remembers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoggedRsState {
    pub kind: String,
    pub settings: LoggedRsSettings,
    pub iteration: usize,
    /// Logged steps trained on, over all iterations.
    pub env_steps: u64,
    pub seconds: f64,
    /// (obs_vic, act_vic).
    pub sizes: [usize; 2],
    /// The critic's observation statistics (the training episodes').
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
    /// Mean over logged steps of mean_j (act_vic_j − μ_j(obs_vic))²: the
    /// policy's own sampling noise for its on-policy play (σ² per action
    /// dimension), far more for someone else's.
    pub policy_gap: f64,
    pub heldout_td: Vec<f64>,
    pub heldout_mc_r2: Vec<Option<f64>>,
}

impl RunState for LoggedRsState {
    const KIND: &'static str = "rs-transitions";
    type Settings = LoggedRsSettings;
    fn settings(&self) -> &LoggedRsSettings {
        &self.settings
    }
    fn backend(&self) -> RunBackend {
        RunBackend::Native
    }
    fn resumable(&self, asked: &LoggedRsSettings) -> bool {
        LoggedRsSettings {
            stop: asked.stop,
            ..self.settings.clone()
        } == *asked
    }
}

impl LoggedRsState {
    pub(crate) fn flat(&self) -> bool {
        self.settings
            .stop
            .is_some_and(|r| r.flat(&self.heldout_td, &self.heldout_mc_r2))
    }
}

/// The trained critic of a logged Robust Sarsa run, with its state.
pub fn load(out: &Path) -> Result<(LoggedRsState, RsCritic)> {
    let ckpt = out.join("checkpoint");
    let state: LoggedRsState =
        checkpoint::read_state(&ckpt, LoggedRsState::KIND)?.ok_or_else(|| {
            TrainError::checkpoint(&ckpt, "no Robust Sarsa checkpoint of logged play here")
        })?;
    let mut critic = RsCritic::from_stats(&state.obs_mean, &state.obs_std, state.sizes[1], 0);
    critic
        .vs
        .load(ckpt.join("rs_q.ot"))
        .map_err(|e| TrainError::checkpoint(&ckpt, format!("cannot load weights: {e}")))?;
    Ok((state, critic))
}
