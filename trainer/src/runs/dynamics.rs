//! A dynamics run folder: the settings and state its checkpoint records,
//! the model it trains, and reading the model back.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::{Device, Tensor};

use dmat::onnx::mlp::{Mlp, ObsNorm};

use crate::backend::RunBackend;
use crate::checkpoint;
use crate::error::{Result, TrainError};
use crate::mlp::TorchMlp;
use crate::norm::CLIP;
use crate::run::RunState;
use crate::runs::selfplay::read_state;

/// What fixes a dynamics run's numbers (only `epochs` may grow on resume).
/// The data is either play of a self-play run's agents in our game
/// (`agents`) or a transitions file logged from the user's own simulator
/// (`transitions`): exactly one of the two.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DynamicsSettings {
    /// The self-play run whose agents play the data episodes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agents: Option<PathBuf>,
    /// Logged play instead of our game's (no game needed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transitions: Option<LoggedPlay>,
    pub seed: u64,
    pub train_episodes: usize,
    pub heldout_episodes: usize,
    pub max_steps: usize,
    pub hidden: usize,
    pub lr: f64,
    pub minibatch: usize,
}

/// A transitions file as a dynamics run's data, with what a game would
/// otherwise say: the victim's opponent block (the errors reported on it),
/// and the victim's value network and discount (Figure 5). The files are
/// named with their sha256, so a resumed run refuses a changed file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoggedPlay {
    pub file: PathBuf,
    pub sha256: String,
    /// Share of the episodes held out (drawn by the run's seed).
    pub heldout_fraction: f64,
    /// `[start, end)` ranges of the victim's observation.
    pub opponent_block: Vec<[usize; 2]>,
    pub victim_value: PathBuf,
    pub victim_value_sha256: String,
    pub gamma: f64,
}

impl LoggedPlay {
    /// The transitions `file` and the victim's value network `victim_value`,
    /// each named by its sha256 (read now).
    pub fn new(
        file: &Path,
        victim_value: &Path,
        opponent_block: Vec<[usize; 2]>,
        heldout_fraction: f64,
        gamma: f64,
    ) -> Result<LoggedPlay> {
        Ok(LoggedPlay {
            file: file.to_path_buf(),
            sha256: crate::transitions::file_sha256(file)?,
            heldout_fraction,
            opponent_block,
            victim_value: victim_value.to_path_buf(),
            victim_value_sha256: crate::transitions::file_sha256(victim_value)?,
            gamma,
        })
    }
}

impl DynamicsSettings {
    pub fn new(agents: &Path, seed: u64) -> DynamicsSettings {
        DynamicsSettings {
            agents: Some(agents.to_path_buf()),
            transitions: None,
            seed,
            train_episodes: 200,
            heldout_episodes: 50,
            max_steps: dmat_games::MAX_STEPS,
            hidden: 128,
            lr: 1e-3,
            minibatch: 256,
        }
    }

    /// The settings of a run on logged play (`--transitions`).
    pub fn logged(play: LoggedPlay, seed: u64) -> DynamicsSettings {
        DynamicsSettings {
            agents: None,
            transitions: Some(play),
            ..DynamicsSettings::new(Path::new(""), seed)
        }
    }

    pub fn validate(&self) -> Result<()> {
        match (&self.agents, &self.transitions) {
            (Some(_), None) => {}
            (None, Some(p)) => {
                if !(p.heldout_fraction > 0.0 && p.heldout_fraction < 1.0) {
                    return Err(TrainError::invalid(
                        "--heldout-fraction",
                        "must be a share strictly between 0 and 1",
                    ));
                }
                if !(p.gamma > 0.0 && p.gamma <= 1.0) {
                    return Err(TrainError::invalid("--gamma", "must be in (0, 1]"));
                }
            }
            _ => {
                return Err(TrainError::invalid(
                    "--agents / --transitions",
                    "give exactly one: a self-play run or a transitions file",
                ));
            }
        }
        for (what, v) in [
            ("--train-episodes", self.train_episodes),
            ("--heldout-episodes", self.heldout_episodes),
            ("--max-steps", self.max_steps),
            ("--hidden", self.hidden),
            ("--minibatch", self.minibatch),
        ] {
            if v == 0 {
                return Err(TrainError::invalid(what, "must be at least 1"));
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(TrainError::invalid("--lr", "must be a finite number > 0"));
        }
        Ok(())
    }
}

/// The dynamics network with its fixed input and output scales.
#[derive(Debug)]
pub struct DynamicsNet {
    pub vs: VarStore,
    pub net: TorchMlp,
    pub in_norm: ObsNorm,
    /// Std of Δs per output dimension.
    pub out_std: Vec<f32>,
    pub sizes: [usize; 4],
}

impl DynamicsNet {
    /// A fresh network for `sizes` = (obs_att, obs_vic, act_att, act_vic),
    /// with the data's scales.
    pub fn new(
        sizes: [usize; 4],
        hidden: usize,
        in_norm: ObsNorm,
        out_std: Vec<f32>,
        seed: u64,
    ) -> DynamicsNet {
        let vs = VarStore::new(Device::Cpu);
        let input: usize = sizes.iter().sum();
        let net = crate::mlp::seeded(seed, || {
            TorchMlp::new(
                &(vs.root() / "dynamics"),
                &[input, hidden, hidden, sizes[0] + sizes[1]],
                1.0,
            )
        });
        DynamicsNet {
            vs,
            net,
            in_norm,
            out_std,
            sizes,
        }
    }

    /// The network a bundle's `dynamics.onnx` holds, as [`DynamicsNet::to_mlp`]
    /// wrote it (input statistics in front, the output std folded into the
    /// last layer, so here `out_std` is 1): predicts the same Δs.
    pub fn from_mlp(m: &Mlp, sizes: [usize; 4]) -> Result<DynamicsNet> {
        let bad = |msg: String| TrainError::invalid("bundle dynamics", msg);
        let input: usize = sizes.iter().sum();
        if m.in_dim() != input || m.out_dim() != sizes[0] + sizes[1] || m.layers.len() != 3 {
            return Err(bad(format!(
                "a {}-layer {} → {} network, not the dynamics of sizes {sizes:?}",
                m.layers.len(),
                m.in_dim(),
                m.out_dim()
            )));
        }
        let norm = m
            .norm
            .clone()
            .ok_or_else(|| bad("the network has no input normalisation".into()))?;
        let hidden = m.layers[0].out_dim;
        let d = DynamicsNet::new(sizes, hidden, norm, vec![1.0; sizes[0] + sizes[1]], 0);
        d.net.copy_from(m, "dynamics")?;
        Ok(d)
    }

    /// Predicted Δs / out_std for raw inputs `[N, Σ sizes]`.
    pub fn forward_scaled(&self, x: &Tensor) -> Tensor {
        let mean = Tensor::from_slice(&self.in_norm.mean);
        let std = Tensor::from_slice(&self.in_norm.std);
        let c = f64::from(self.in_norm.clip);
        self.net.forward(&((x - mean) / std).clamp(-c, c))
    }

    /// Predicted raw Δs.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.forward_scaled(x) * Tensor::from_slice(&self.out_std)
    }

    /// The exported form: input statistics in front, output std folded
    /// into the last layer.
    pub fn to_mlp(&self) -> Result<Mlp> {
        let mut m = self.net.to_mlp(Some(self.in_norm.clone()))?;
        let last = m.layers.last_mut().expect("dynamics has layers");
        for (o, s) in self.out_std.iter().enumerate() {
            last.weight[o * last.in_dim..(o + 1) * last.in_dim]
                .iter_mut()
                .for_each(|w| *w *= s);
            last.bias[o] *= s;
        }
        Ok(m)
    }
}

/// What the checkpoint remembers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DynamicsState {
    pub kind: String,
    pub settings: DynamicsSettings,
    pub epoch: usize,
    pub seconds: f64,
    pub in_norm_mean: Vec<f32>,
    pub in_norm_std: Vec<f32>,
    pub out_std: Vec<f32>,
    /// The executor the data episodes were played on ([`RunBackend`]);
    /// absent (ONNX Runtime) in states written before it was recorded.
    /// A resumed run plays them again, so it must be the same.
    #[serde(default = "RunBackend::legacy")]
    pub backend: RunBackend,
    /// (obs_att, obs_vic, act_att, act_vic); absent in states written
    /// before it was recorded, whose sizes are their agents' game's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sizes: Option<[usize; 4]>,
}

/// The self-play run of a dynamics run on our game's play, or a clear
/// error for one on logged play (`what` names the argument).
pub fn agents_of(st: &DynamicsState, what: &str) -> Result<PathBuf> {
    st.settings.agents.clone().ok_or_else(|| {
        TrainError::invalid(
            what,
            "a dynamics model trained on a transitions file (no game's agents): \
             use it with dmat-train bundle",
        )
    })
}

/// The exported form of the dynamics run in `dir`, checked to model `game`
/// (the game a hardening run or a bundle is for), with its state.
pub fn load_for(dir: &Path, game: &str) -> Result<(DynamicsState, Mlp)> {
    let ckpt = dir.join("checkpoint");
    let st: DynamicsState = checkpoint::read_state(&ckpt, "dynamics")?
        .ok_or_else(|| TrainError::checkpoint(dir, "no dynamics checkpoint here"))?;
    let sp = read_state(&agents_of(&st, "--dynamics")?)?;
    if sp.settings.game != game {
        return Err(TrainError::invalid(
            "--dynamics",
            format!(
                "a dynamics model of {}, the agents play {game}",
                sp.settings.game
            ),
        ));
    }
    Ok((st, load(dir)?.to_mlp()?))
}

/// The state of the dynamics run in `dir` (no weights read).
pub fn read_dynamics_state(dir: &Path) -> Result<DynamicsState> {
    let ckpt = dir.join("checkpoint");
    checkpoint::read_state(&ckpt, "dynamics")?
        .ok_or_else(|| TrainError::checkpoint(dir, "no dynamics checkpoint here"))
}

/// Loads a trained dynamics model from its run folder.
pub fn load(out: &Path) -> Result<DynamicsNet> {
    let ckpt = out.join("checkpoint");
    let state: DynamicsState = checkpoint::read_state(&ckpt, "dynamics")?
        .ok_or_else(|| TrainError::checkpoint(&ckpt, "no dynamics checkpoint here"))?;
    let sizes = match state.sizes {
        Some(s) => s,
        None => {
            let sp = read_state(&agents_of(&state, "--dynamics")?)?;
            let game = sp.settings.new_game()?;
            [
                game.obs_dim(0),
                game.obs_dim(1),
                game.act_dim(0),
                game.act_dim(1),
            ]
        }
    };
    let in_norm = ObsNorm {
        mean: state.in_norm_mean.clone(),
        std: state.in_norm_std.clone(),
        clip: CLIP,
    };
    let mut net = DynamicsNet::new(
        sizes,
        state.settings.hidden,
        in_norm,
        state.out_std.clone(),
        0,
    );
    net.vs
        .load(ckpt.join("dynamics.ot"))
        .map_err(|e| TrainError::checkpoint(&ckpt, format!("cannot load weights: {e}")))?;
    Ok(net)
}

impl RunState for DynamicsState {
    const KIND: &'static str = "dynamics";
    type Settings = DynamicsSettings;
    fn settings(&self) -> &DynamicsSettings {
        &self.settings
    }
    fn backend(&self) -> RunBackend {
        self.backend
    }
}
