//! Writing bundles: the manifest (sizes, bounds, `obs_scale` = the victim's
//! running std, the opponent blocks from the game, σ, provenance, the
//! detector threshold) and the ONNX files, through the runtime's own MLP
//! writer. The same function writes the short-lived rollout bundles of every
//! iteration and the final exported ones.

use std::path::Path;

use dmat::bundle::manifest::{
    AgentSpec, Agents, Detector, Manifest, Method, NetworkId, Networks, SCHEMA_VERSION,
};
use dmat::onnx::mlp::{self, Mlp};
use dmat::onnx::proto::ModelProto;
use dmat_games::{Game, GameId, Starts};

use crate::agent::AgentNets;
use crate::error::{Result, TrainError};

/// What goes into one bundle.
pub struct BundleParts<'a> {
    pub game: GameId,
    /// The starts the agents were trained on (the self-play run's), which
    /// the manifest records: an evaluator plays the bundle on them.
    pub starts: Starts,
    pub attacker: &'a AgentNets,
    pub victim: &'a AgentNets,
    pub dynamics: Mlp,
    pub rs_q: Option<Mlp>,
    pub method: Method,
    pub residual_threshold: f32,
}

fn agent_spec(game: &Game, a: usize, nets: &AgentNets) -> Result<AgentSpec> {
    let (lo, hi) = game.action_bounds(a);
    Ok(AgentSpec {
        obs_dim: game.obs_dim(a),
        act_dim: game.act_dim(a),
        act_low: lo.iter().map(|&v| v as f32).collect(),
        act_high: hi.iter().map(|&v| v as f32).collect(),
        obs_scale: nets.norm.to_obs_norm().std,
        log_std: Some(nets.log_std_vec()?),
        obs_mean: Some(nets.norm.to_obs_norm().mean),
    })
}

/// Writes the bundle into `dir` (created; files there are replaced) and
/// returns its manifest.
pub fn write_bundle(dir: &Path, parts: &BundleParts<'_>) -> Result<Manifest> {
    let game = Game::new(parts.game)?.with_starts(parts.starts);
    for (a, nets) in [(0, parts.attacker), (1, parts.victim)] {
        if nets.obs_dim != game.obs_dim(a) || nets.act_dim != game.act_dim(a) {
            return Err(TrainError::invalid(
                format!("agent {a} networks"),
                format!(
                    "sized {} → {}, {} needs {} → {}",
                    nets.obs_dim,
                    nets.act_dim,
                    parts.game.name(),
                    game.obs_dim(a),
                    game.act_dim(a)
                ),
            ));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION,
        game: parts.game.name().into(),
        method: parts.method.clone(),
        agents: Agents {
            attacker: agent_spec(&game, 0, parts.attacker)?,
            victim: agent_spec(&game, 1, parts.victim)?,
        },
        opponent_block: game.opponent_block(1),
        attacker_self_block: Some(game.attacker_self_block(1)),
        starts: Some(parts.starts.name().to_string()),
        networks: Networks::default(),
        detector: Detector {
            residual_threshold: parts.residual_threshold,
            chained_residual_thresholds: None,
            latch_steps: None,
        },
    };
    let (oa, ov, aa, av) = (
        game.obs_dim(0),
        game.obs_dim(1),
        game.act_dim(0),
        game.act_dim(1),
    );
    let mut models: Networks<ModelProto> = [
        (
            NetworkId::VictimPolicy,
            mlp::policy_model(&parts.victim.policy_mlp()?),
        ),
        (
            NetworkId::VictimValue,
            mlp::value_model(&parts.victim.value_mlp()?),
        ),
        (
            NetworkId::AttackerPolicy,
            mlp::policy_model(&parts.attacker.policy_mlp()?),
        ),
        (
            NetworkId::AttackerValue,
            mlp::value_model(&parts.attacker.value_mlp()?),
        ),
        (
            NetworkId::Dynamics,
            mlp::dynamics_model(&parts.dynamics, oa, ov, aa, av),
        ),
    ]
    .into_iter()
    .collect();
    models.set(
        NetworkId::RsQ,
        parts.rs_q.as_ref().map(|q| mlp::q_model(q, ov, av)),
    );
    Ok(dmat::bundle::write(dir, &manifest, &models)?)
}
