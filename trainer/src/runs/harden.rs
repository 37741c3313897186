//! A hardening run folder: the settings and state its checkpoint records,
//! and the attacker–victim pair it (or a self-play run) holds.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use dmat::FlaReading;
use dmat_games::{GameId, Starts};

use crate::agent::AgentNets;
use crate::backend::RunBackend;
use crate::checkpoint;
use crate::error::{Result, TrainError};
use crate::ppo::PpoConfig;
use crate::rollout::Shaping;
use crate::run::RunState;
use crate::runs::selfplay::{SelfplayState, load_agents};

/// The hardening methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HardenMethod {
    Ppo,
    Sappo,
    Radial,
    Dmat,
}

impl HardenMethod {
    pub const ALL: [HardenMethod; 4] = [
        HardenMethod::Ppo,
        HardenMethod::Sappo,
        HardenMethod::Radial,
        HardenMethod::Dmat,
    ];

    /// The CLI's name.
    pub fn name(self) -> &'static str {
        match self {
            HardenMethod::Ppo => "ppo",
            HardenMethod::Sappo => "sappo",
            HardenMethod::Radial => "radial",
            HardenMethod::Dmat => "dmat",
        }
    }

    /// The manifest's method name.
    pub fn manifest_name(self) -> &'static str {
        match self {
            HardenMethod::Sappo => "sa-ppo",
            m => m.name(),
        }
    }
}

impl std::str::FromStr for HardenMethod {
    type Err = TrainError;
    fn from_str(s: &str) -> Result<Self> {
        HardenMethod::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = HardenMethod::ALL.iter().map(|m| m.name()).collect();
                TrainError::invalid(
                    "--method",
                    format!("unknown method `{s}` (known: {})", known.join(", ")),
                )
            })
    }
}

/// What fixes a hardening run's numbers (only the iterations may grow on resume).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HardenSettings {
    pub method: HardenMethod,
    /// The self-play run: the starting victim and the fixed attacker.
    pub agents: PathBuf,
    /// The dynamics run (needed by `dmat`).
    pub dynamics: Option<PathBuf>,
    pub seed: u64,
    pub episodes: usize,
    pub max_steps: usize,
    /// ε in the victim's `obs_scale` units, and the PGD steps of the training attacks.
    pub eps: f32,
    pub attack_steps: usize,
    /// `dmat`'s horizon h.
    pub horizon: usize,
    /// Which reading of the forward-looking objective `dmat`'s training
    /// attack maximises (runs made before the choice existed read literal).
    #[serde(default, skip_serializing_if = "FlaReading::is_literal")]
    pub reading: FlaReading,
    /// Weight κ of SA-PPO's and RADIAL's extra loss.
    pub kappa: f64,
    /// SA-PPO and RADIAL: ε grows linearly to its value over this many iterations.
    pub eps_ramp_iterations: usize,
    pub dense_weight: f64,
    pub sparse_scale: f64,
    /// How the dense reward is composed (see [`Shaping`]).
    pub shaping: Shaping,
    pub ppo: PpoConfig,
    /// `dmat`: how many of each iteration's episodes the victim plays
    /// clean, the rest under the training attack. A victim trained only on
    /// perturbed views of the opponent can learn to stop looking at it (a
    /// blind victim is not robust), and clean episodes keep the true view
    /// worth using. Runs made before it existed played none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub clean_episodes: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl HardenSettings {
    pub fn new(method: HardenMethod, agents: &Path, seed: u64) -> HardenSettings {
        HardenSettings {
            method,
            agents: agents.to_path_buf(),
            dynamics: None,
            seed,
            episodes: 16,
            max_steps: dmat_games::MAX_STEPS,
            eps: 1.5,
            attack_steps: 5,
            horizon: 1,
            reading: FlaReading::Literal,
            kappa: 0.1,
            eps_ramp_iterations: 20,
            dense_weight: 0.0,
            shaping: Shaping::GAME,
            sparse_scale: 0.01,
            ppo: PpoConfig::default(),
            clean_episodes: 0,
        }
    }

    pub fn validate(&self) -> Result<()> {
        for (what, v) in [
            ("--episodes", self.episodes),
            ("--max-steps", self.max_steps),
            ("--attack-steps", self.attack_steps),
        ] {
            if v == 0 {
                return Err(TrainError::invalid(what, "must be at least 1"));
            }
        }
        if !(self.eps.is_finite() && self.eps >= 0.0) {
            return Err(TrainError::invalid("--eps", "must be a finite number >= 0"));
        }
        if self.reading == FlaReading::Consequence {
            if self.method != HardenMethod::Dmat {
                return Err(TrainError::invalid(
                    "--reading",
                    format!(
                        "the reading of the forward-looking attack is dmat's; `{}` trains without it",
                        self.method.name()
                    ),
                ));
            }
            if self.horizon == 0 {
                return Err(TrainError::invalid(
                    "--reading",
                    "the consequence reading needs --horizon >= 1 (at h 0 the perturbed action has no imagined future)",
                ));
            }
        }
        if self.clean_episodes > 0 && self.method != HardenMethod::Dmat {
            return Err(TrainError::invalid(
                "--clean-episodes",
                format!(
                    "`{}` perturbs no rollout (its adversary is in the loss), so every episode is \
                     clean already; the option is dmat's",
                    self.method.name()
                ),
            ));
        }
        if self.clean_episodes >= self.episodes && self.method == HardenMethod::Dmat {
            return Err(TrainError::invalid(
                "--clean-episodes",
                format!(
                    "{} of {} episodes clean leaves none under the attack",
                    self.clean_episodes, self.episodes
                ),
            ));
        }
        if !(self.kappa.is_finite() && self.kappa >= 0.0) {
            return Err(TrainError::invalid(
                "--kappa",
                "must be a finite number >= 0",
            ));
        }
        self.ppo.check()?;
        if self.method == HardenMethod::Dmat && self.dynamics.is_none() {
            return Err(TrainError::invalid(
                "--dynamics",
                "dmat needs the dynamics run",
            ));
        }
        Ok(())
    }

    /// ε at iteration `it` (ramped for SA-PPO and RADIAL).
    pub fn eps_at(&self, it: usize) -> f32 {
        match self.method {
            HardenMethod::Sappo | HardenMethod::Radial if self.eps_ramp_iterations > 0 => {
                self.eps * ((it + 1) as f32 / self.eps_ramp_iterations as f32).min(1.0)
            }
            _ => self.eps,
        }
    }
}

/// What the checkpoint remembers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HardenState {
    pub kind: String,
    pub settings: HardenSettings,
    pub iteration: usize,
    pub env_steps: u64,
    pub seconds: f64,
    /// The executor every rollout of this run ran on ([`RunBackend`]);
    /// absent (ONNX Runtime) in states written before it was recorded.
    #[serde(default = "RunBackend::legacy")]
    pub backend: RunBackend,
}

/// The attacker and victim of a self-play or a hardening run: what every
/// consumer of a victim (Robust Sarsa, export) starts from.
pub struct Pair {
    pub game: GameId,
    pub attacker: AgentNets,
    pub victim: AgentNets,
    /// The self-play run (the attacker's, and the victim's start).
    pub selfplay: SelfplayState,
    /// The hardening run, when the victim is a hardened one.
    pub harden: Option<HardenState>,
}

impl Pair {
    /// The starts the pair was trained on: its self-play run's (a
    /// hardening run hardens on its self-play run's starts).
    pub fn starts(&self) -> Starts {
        self.selfplay.settings.starts
    }

    /// The manifest's method name of the victim.
    pub fn method_name(&self) -> &'static str {
        self.harden
            .as_ref()
            .map_or("selfplay", |h| h.settings.method.manifest_name())
    }
}

/// The pair of the run in `dir`: a hardening run's victim with its self-play
/// run's attacker, or both agents of a self-play run.
pub fn load_pair(dir: &Path) -> Result<Pair> {
    let ckpt = dir.join("checkpoint");
    if checkpoint::kind(&ckpt)?.as_deref() == Some("harden") {
        let state: HardenState = checkpoint::read_state(&ckpt, "harden")?
            .ok_or_else(|| TrainError::checkpoint(&ckpt, "no hardening checkpoint here"))?;
        let (sp, [attacker, mut victim]) = load_agents(&state.settings.agents)?;
        victim.load(&ckpt, "vic")?;
        Ok(Pair {
            game: sp.settings.validate()?,
            attacker,
            victim,
            selfplay: sp,
            harden: Some(state),
        })
    } else {
        let (sp, [attacker, victim]) = load_agents(dir)?;
        Ok(Pair {
            game: sp.settings.validate()?,
            attacker,
            victim,
            selfplay: sp,
            harden: None,
        })
    }
}

impl RunState for HardenState {
    const KIND: &'static str = "harden";
    type Settings = HardenSettings;
    fn settings(&self) -> &HardenSettings {
        &self.settings
    }
    fn backend(&self) -> RunBackend {
        self.backend
    }
}
