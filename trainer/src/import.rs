//! `import`: a self-play run folder made from agents trained elsewhere (a
//! bundle's pair, or two snapshots of a self-play run), so that `dynamics`,
//! `harden` and `rs` can start from them.

use std::path::Path;

use dmat::bundle::manifest::NetworkId;
use dmat_games::{GameId, Starts};

use crate::adam::Adam;
use crate::agent::AgentNets;
use crate::backend::RunBackend;
use crate::error::{Result, TrainError};
use crate::ppo::PpoConfig;
use crate::runs::lineage::starting_totals;
use crate::runs::selfplay::{
    RunPaths, SelfplaySettings, SelfplayState, Trainee, read_state, selfplay_kind, snapshot_stem,
};

/// Refuses an import into a folder that already holds a run.
fn refuse_existing_run(out: &Path) -> Result<()> {
    if out.join("checkpoint").exists() || out.join("log.csv").exists() {
        return Err(TrainError::invalid(
            "--out",
            format!("{} already holds a run: not overwriting it", out.display()),
        ));
    }
    Ok(())
}

/// Writes an imported run's checkpoint.
fn write_imported(out: &Path, trainee: &Trainee, state: SelfplayState) -> Result<SelfplayState> {
    crate::run::write_checkpoint(out, &state, |dir| trainee.save(dir))?;
    Ok(state)
}

/// The PPO settings an imported bundle's run records: no update of it ran,
/// and these (the library's defaults when imports were first written) keep
/// a re-import writing the same state as before.
const IMPORTED_PPO: PpoConfig = PpoConfig {
    gamma: 0.99,
    lambda: 0.95,
    clip: 0.2,
    epochs: 4,
    minibatch: 512,
    lr: 3e-4,
    vf_coef: 0.5,
    ent_coef: 0.0,
    max_grad_norm: 0.5,
    target_kl: None,
    clip_per_network: false,
};

/// Makes a self-play run folder `out` from a bundle's attacker and victim
/// (their policy and value graphs, σ and statistics), so that `dynamics`,
/// `harden` and `rs` can start from agents trained and committed elsewhere.
/// The optimiser starts afresh and the opponent pool is empty: continuing
/// self-play from an import is a new run, not a resumed one.
pub fn import_bundle(bundle: &Path, out: &Path) -> Result<SelfplayState> {
    refuse_existing_run(out)?;
    let b = dmat::bundle::Bundle::open(bundle)?;
    let m = &b.manifest;
    let id: GameId = m.game.parse().map_err(|_| {
        TrainError::invalid("--bundle", format!("`{}` is not a dmat-games game", m.game))
    })?;
    let read = |id: NetworkId| -> Result<dmat::onnx::mlp::Mlp> {
        let net = b.network(id).expect("required networks are present");
        Ok(dmat::onnx::mlp::read_mlp(&net.model, "")?)
    };
    let sigma = |spec: &dmat::bundle::manifest::AgentSpec, who: &str| {
        spec.log_std.clone().ok_or_else(|| {
            TrainError::invalid(
                "--bundle",
                format!("agents.{who}.log_std is missing (σ is not in the manifest)"),
            )
        })
    };
    let att = AgentNets::from_mlps(
        &read(NetworkId::AttackerPolicy)?,
        &read(NetworkId::AttackerValue)?,
        &sigma(&m.agents.attacker, "attacker")?,
    )?;
    let vic = AgentNets::from_mlps(
        &read(NetworkId::VictimPolicy)?,
        &read(NetworkId::VictimValue)?,
        &sigma(&m.agents.victim, "victim")?,
    )?;
    // The starts the bundle's agents were trained on.
    let starts = Starts::recorded(m.starts.as_deref())
        .map_err(|e| TrainError::invalid("--bundle", format!("the manifest's `starts`: {e}")))?;
    let seed = m.method.settings.seed.unwrap_or(0);
    let mut settings = SelfplaySettings::new(id, seed);
    settings.ppo = IMPORTED_PPO;
    settings.starts = starts;
    let game = settings.new_game()?;
    let mut trainee = Trainee::new(&game, seed, settings.ppo.lr);
    trainee.agents = [att, vic];
    trainee.adams =
        [0, 1].map(|a| Adam::new(&trainee.agents[a].named_parameters(), settings.ppo.lr));
    // Nothing has rolled out yet: what a new run of these settings would take.
    let backend = RunBackend::resolve(dmat::Backend::Auto, settings.episodes);
    let state = SelfplayState {
        kind: selfplay_kind(),
        settings,
        iteration: 0,
        env_steps: m.method.settings.steps.unwrap_or(0),
        seconds: 0.0,
        snapshots: Vec::new(),
        imported_from: Some(bundle.to_path_buf()),
        imported_snapshots: None,
        victim_seat_mirrored: false,
        backend,
        ring: None,
        init_iterations: None,
    };
    write_imported(out, &trainee, state)
}

/// Makes a self-play run folder `out` from the snapshots a self-play run
/// took of its attacker after `iterations[0]` and of its victim after
/// `iterations[1]`: the pair the later stages start from need not be the
/// run's last one (a contest can be decisive halfway and drift to ties).
/// The settings are the source run's; its env steps and wall time are
/// those the source run had spent at the later snapshot (the time summed
/// from the log's per-iteration rates). Optimiser afresh, empty pool.
///
/// With `mirror_victim` the victim is the source's *attacker* snapshot after
/// `iterations[1]`, carried to seat 1 by the game's seat mirror
/// ([`AgentNets::seat_mirrored`]): in a symmetric game one seat's learner
/// may reach a competence the other seat's never does, and the mirrored
/// copy plays seat 1 exactly as the original plays seat 0.
pub fn import_snapshots(
    run: &Path,
    iterations: [usize; 2],
    mirror_victim: bool,
    out: &Path,
) -> Result<SelfplayState> {
    refuse_existing_run(out)?;
    let source = read_state(run)?;
    let game = source.settings.new_game()?;
    let src = RunPaths {
        root: run.to_path_buf(),
    };
    let mut agents = [0, 1].map(|a| AgentNets::new(game.obs_dim(a), game.act_dim(a), 0));
    for a in 0..2 {
        let who = ["--attacker-iteration", "--victim-iteration"][a];
        if !source.snapshots.contains(&iterations[a]) {
            return Err(TrainError::invalid(
                who,
                format!(
                    "{} has no snapshot after iteration {} ({})",
                    run.display(),
                    iterations[a],
                    match source.settings.pool_recent {
                        Some(k) => format!("its pool keeps the last {k}: {:?}", source.snapshots),
                        None => format!(
                            "snapshots every {} iterations, up to {}",
                            source.settings.snapshot_every,
                            source.snapshots.last().copied().unwrap_or(0)
                        ),
                    }
                ),
            ));
        }
        let seat = if mirror_victim { 0 } else { a };
        agents[a].load(&src.snapshots(), &snapshot_stem(seat, iterations[a]))?;
    }
    if mirror_victim {
        let mirror = game.seat_mirror().ok_or_else(|| {
            TrainError::invalid(
                "--mirror-victim",
                format!(
                    "{} has no seat swap: its sides play different roles",
                    game.id()
                ),
            )
        })?;
        agents[1] = agents[1].seat_mirrored(&mirror)?;
    }
    let last = iterations[0].max(iterations[1]);
    // A run started from another's agents counts that run's steps and time
    // first; its log's first row starts from them.
    let base = starting_totals(&source.settings, source.init_iterations)?;
    let (env_steps, seconds) = crate::runs::lineage::log_totals(&src.log(), last, base)?;
    let settings = source.settings.clone();
    let adams = [0, 1].map(|a| Adam::new(&agents[a].named_parameters(), settings.ppo.lr));
    let trainee = Trainee { agents, adams };
    let state = SelfplayState {
        kind: selfplay_kind(),
        settings,
        iteration: 0,
        env_steps,
        seconds,
        snapshots: Vec::new(),
        imported_from: Some(run.to_path_buf()),
        imported_snapshots: Some(iterations),
        victim_seat_mirrored: mirror_victim,
        // The agents were trained on the source run's executor.
        backend: source.backend,
        ring: None,
        init_iterations: None,
    };
    write_imported(out, &trainee, state)
}
