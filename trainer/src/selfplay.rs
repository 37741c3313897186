//! `selfplay`: PPO for both clean agents of a game at once. Each iteration
//! plays two batches of episodes: the current attacker against a victim
//! drawn from the victim's earlier snapshots (or the current one), and the
//! current victim against a drawn attacker; each current agent then trains
//! on its own batch. The dense shaping reward is annealed linearly to the
//! sparse outcome. Checkpointed after every iteration; resumable.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use dmat_games::{Game, GameId, episode_seed};

use crate::adam::Adam;
use crate::agent::AgentNets;
use crate::backend::RunBackend;
use crate::checkpoint::{self, append_log, replace_dir, truncate_log};
use crate::error::{Result, TrainError};
use crate::export::{rollout_runtime, still_dynamics};
use crate::ppo::{self, PpoConfig, UpdateStats};
use crate::rollout::{self, Rollout, RolloutConfig};

/// Everything that fixes a self-play run's numbers (a resumed run must
/// have the same; only the number of iterations may grow).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelfplaySettings {
    pub game: String,
    pub seed: u64,
    /// Episodes per agent per iteration.
    pub episodes: usize,
    pub max_steps: usize,
    /// Iterations over which the dense reward's weight falls from 1 to 0.
    pub anneal_iterations: usize,
    pub sparse_scale: f64,
    /// How the dense reward is composed (see [`crate::rollout::Shaping`]).
    pub shaping: crate::rollout::Shaping,
    /// A snapshot of each agent every this many iterations (opponent pool).
    pub snapshot_every: usize,
    /// Probability that a learner's batch plays a do-nothing opponent
    /// instead of one from the pool: a sumo agent must learn to push a
    /// standing body out, which an opponent that dodges never teaches.
    #[serde(default)]
    pub still_opponents: f64,
    /// The dense weight of batches against a do-nothing opponent (default:
    /// the annealed one). Against a standing body decisive outcomes are
    /// rare, so with the sparse outcome alone a tie is the learner's best
    /// and a topple is never found; kept shaping keeps it worth looking for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub still_dense_weight: Option<f64>,
    /// A self-play run whose final agents (weights and statistics, not the
    /// optimiser) start this one: new incentives on agents that can
    /// already walk. Its env steps and wall time count as this run's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
    pub ppo: PpoConfig,
}

impl SelfplaySettings {
    /// The defaults for `game`.
    pub fn new(game: GameId, seed: u64) -> SelfplaySettings {
        SelfplaySettings {
            game: game.name().into(),
            seed,
            episodes: 16,
            max_steps: dmat_games::MAX_STEPS,
            anneal_iterations: 200,
            sparse_scale: 0.01,
            shaping: crate::rollout::Shaping {
                survive: 2.0,
                ..crate::rollout::Shaping::GAME
            },
            snapshot_every: 10,
            still_opponents: 0.0,
            still_dense_weight: None,
            init_from: None,
            ppo: PpoConfig::default(),
        }
    }

    pub fn validate(&self) -> Result<GameId> {
        let id: GameId = self.game.parse().map_err(|_| {
            let known: Vec<&str> = GameId::ALL.iter().map(|g| g.name()).collect();
            TrainError::invalid(
                "--game",
                format!("unknown game `{}` (known: {})", self.game, known.join(", ")),
            )
        })?;
        for (what, v) in [
            ("--episodes", self.episodes),
            ("--max-steps", self.max_steps),
            ("--snapshot-every", self.snapshot_every),
            ("--epochs", self.ppo.epochs),
            ("--minibatch", self.ppo.minibatch),
        ] {
            if v == 0 {
                return Err(TrainError::invalid(what, "must be at least 1"));
            }
        }
        if !(self.ppo.lr.is_finite() && self.ppo.lr > 0.0) {
            return Err(TrainError::invalid("--lr", "must be a finite number > 0"));
        }
        if !(0.0..=1.0).contains(&self.still_opponents) {
            return Err(TrainError::invalid(
                "--still-opponents",
                "must be a probability in [0, 1]",
            ));
        }
        if self
            .still_dense_weight
            .is_some_and(|w| !(w.is_finite() && w >= 0.0))
        {
            return Err(TrainError::invalid(
                "--still-dense-weight",
                "must be a finite number >= 0",
            ));
        }
        if !(self.shaping.loss_weight.is_finite() && self.shaping.loss_weight >= 0.0) {
            return Err(TrainError::invalid(
                "--loss-weight",
                "must be a finite number >= 0",
            ));
        }
        if !(self.sparse_scale.is_finite() && self.sparse_scale >= 0.0) {
            return Err(TrainError::invalid(
                "--sparse-scale",
                "must be a finite number >= 0",
            ));
        }
        Ok(id)
    }

    /// Weight of the dense reward at iteration `it`.
    pub fn dense_weight(&self, it: usize) -> f64 {
        if self.anneal_iterations == 0 {
            0.0
        } else {
            (1.0 - it as f64 / self.anneal_iterations as f64).max(0.0)
        }
    }
}

/// What the checkpoint remembers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelfplayState {
    #[serde(default = "selfplay_kind")]
    pub kind: String,
    pub settings: SelfplaySettings,
    /// Iterations done.
    pub iteration: usize,
    pub env_steps: u64,
    pub seconds: f64,
    /// Iterations after which snapshots were taken (both agents).
    pub snapshots: Vec<usize>,
    /// The bundle this run was imported from ([`import_bundle`]), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imported_from: Option<PathBuf>,
    /// The snapshot iterations (attacker, victim) of the self-play run this
    /// run was imported from ([`import_snapshots`]), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imported_snapshots: Option<[usize; 2]>,
    /// Whether the imported victim is the source's attacker carried to seat
    /// 1 by the game's seat mirror ([`import_snapshots`]).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub victim_seat_mirrored: bool,
    /// The executor every rollout of this run ran on ([`RunBackend`]);
    /// absent (ONNX Runtime) in states written before it was recorded.
    #[serde(default = "RunBackend::legacy")]
    pub backend: RunBackend,
}

fn selfplay_kind() -> String {
    "selfplay".into()
}

/// One CSV row per iteration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IterationLog {
    pub iteration: usize,
    pub env_steps: u64,
    pub dense_weight: f64,
    /// The current attacker's batch: its wins, losses, ties.
    pub att_wins: usize,
    pub att_losses: usize,
    pub att_ties: usize,
    pub att_return: f64,
    pub att_dense_return: f64,
    /// The current victim's batch.
    pub vic_wins: usize,
    pub vic_losses: usize,
    pub vic_ties: usize,
    pub vic_return: f64,
    pub vic_dense_return: f64,
    pub att_kl: f64,
    pub vic_kl: f64,
    pub att_value_loss: f64,
    pub vic_value_loss: f64,
    pub steps_per_s: f64,
}

/// The CSV header of [`IterationLog`].
pub const LOG_HEADER: &str = "iteration,env_steps,dense_weight,att_wins,att_losses,att_ties,att_return,att_dense_return,vic_wins,vic_losses,vic_ties,vic_return,vic_dense_return,att_kl,vic_kl,att_value_loss,vic_value_loss,steps_per_s";

impl IterationLog {
    fn csv(&self) -> String {
        format!(
            "{},{},{:.4},{},{},{},{:.4},{:.4},{},{},{},{:.4},{:.4},{:.6},{:.6},{:.4},{:.4},{:.1}",
            self.iteration,
            self.env_steps,
            self.dense_weight,
            self.att_wins,
            self.att_losses,
            self.att_ties,
            self.att_return,
            self.att_dense_return,
            self.vic_wins,
            self.vic_losses,
            self.vic_ties,
            self.vic_return,
            self.vic_dense_return,
            self.att_kl,
            self.vic_kl,
            self.att_value_loss,
            self.vic_value_loss,
            self.steps_per_s
        )
    }
}

/// The files of a self-play run folder.
pub struct RunPaths {
    pub root: PathBuf,
}

impl RunPaths {
    pub fn checkpoint(&self) -> PathBuf {
        self.root.join("checkpoint")
    }
    pub fn snapshots(&self) -> PathBuf {
        self.root.join("snapshots")
    }
    pub fn log(&self) -> PathBuf {
        self.root.join("log.csv")
    }
    fn rollout(&self, k: usize) -> PathBuf {
        self.root.join("rollout").join(format!("pair{k}"))
    }
}

/// A run's agents and optimisers, as loaded or created.
pub struct Trainee {
    pub agents: [AgentNets; 2],
    pub adams: [Adam; 2],
}

impl Trainee {
    pub fn new(game: &Game, seed: u64, lr: f64) -> Trainee {
        let agents = [0, 1]
            .map(|a| AgentNets::new(game.obs_dim(a), game.act_dim(a), episode_seed(seed, a, 11)));
        let adams = [0, 1].map(|a| Adam::new(&agents[a].named_parameters(), lr));
        Trainee { agents, adams }
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        for (a, stem) in ["att", "vic"].iter().enumerate() {
            self.agents[a].save(dir, stem)?;
            self.adams[a].save(&dir.join(format!("{stem}.adam")))?;
        }
        Ok(())
    }

    pub fn load(&mut self, dir: &Path) -> Result<()> {
        for (a, stem) in ["att", "vic"].iter().enumerate() {
            self.agents[a].load(dir, stem)?;
            self.adams[a].load(&dir.join(format!("{stem}.adam")))?;
        }
        Ok(())
    }
}

/// Options that do not change the numbers.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// No progress bar (tests).
    pub quiet: bool,
}

/// Who a learner's batch plays.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Opponent {
    /// The other side's current networks.
    Current,
    /// The other side's snapshot taken after this iteration.
    Snapshot(usize),
    /// A do-nothing agent ([`AgentNets::still`]).
    Still,
}

/// The opponent of a learner's batch: with probability `still` a
/// do-nothing one, else uniformly one of the other side's snapshots or its
/// current networks. (No extra draw when `still` is 0, so runs made before
/// the option existed replay exactly.)
fn draw_opponent(rng: &mut ChaCha8Rng, snapshots: &[usize], still: f64) -> Opponent {
    if still > 0.0 && rng.random_bool(still) {
        return Opponent::Still;
    }
    let k = rng.random_range(0..=snapshots.len());
    snapshots
        .get(k)
        .map_or(Opponent::Current, |&s| Opponent::Snapshot(s))
}

fn snapshot_stem(side: usize, it: usize) -> String {
    format!("{}_{it:06}", ["att", "vic"][side])
}

/// Runs (or resumes) self-play in `out` up to `iterations` iterations; the
/// log of every iteration done in this call is returned. Rollouts on
/// `Backend::Auto` ([`run_on`]).
pub fn run(
    settings: &SelfplaySettings,
    iterations: usize,
    out: &Path,
    opts: &RunOptions,
) -> Result<Vec<IterationLog>> {
    run_on(settings, iterations, out, opts, dmat::Backend::Auto)
}

/// [`run`] with the executor asked for: a new run records what `backend`
/// resolves to at its batch of `episodes`; a resumed run keeps its
/// recorded one and refuses an explicit other ([`RunBackend::choose`]).
pub fn run_on(
    settings: &SelfplaySettings,
    iterations: usize,
    out: &Path,
    opts: &RunOptions,
    backend: dmat::Backend,
) -> Result<Vec<IterationLog>> {
    let id = settings.validate()?;
    let game = Game::new(id)?;
    let paths = RunPaths {
        root: out.to_path_buf(),
    };
    let mut trainee = Trainee::new(&game, settings.seed, settings.ppo.lr);
    let resumed = checkpoint::resume(out, "selfplay", |s: &SelfplayState| s.settings == *settings)?;
    let backend = RunBackend::choose(
        backend,
        resumed.as_ref().map(|s| s.backend),
        settings.episodes,
        &paths.checkpoint(),
    )?;
    let mut state = match resumed {
        Some(s) => {
            trainee.load(&paths.checkpoint())?;
            s
        }
        None => {
            let (env_steps, seconds) = match &settings.init_from {
                Some(src) => {
                    let (st, agents) = load_agents(src)?;
                    if st.settings.game != settings.game {
                        return Err(TrainError::invalid(
                            "--init-from",
                            format!("{} is a {} run", src.display(), st.settings.game),
                        ));
                    }
                    trainee.adams =
                        [0, 1].map(|a| Adam::new(&agents[a].named_parameters(), settings.ppo.lr));
                    trainee.agents = agents;
                    (st.env_steps, st.seconds)
                }
                None => (0, 0.0),
            };
            SelfplayState {
                kind: selfplay_kind(),
                settings: settings.clone(),
                iteration: 0,
                env_steps,
                seconds,
                snapshots: Vec::new(),
                imported_from: settings.init_from.clone(),
                imported_snapshots: None,
                victim_seat_mirrored: false,
                backend,
            }
        }
    };
    if state.iteration == 0 && settings.init_from.is_some() && !paths.checkpoint().exists() {
        // The starting point is a run of its own: `--iterations 0` makes it.
        replace_dir(&paths.checkpoint(), |dir| {
            trainee.save(dir)?;
            checkpoint::write_state(dir, &state)
        })?;
    }
    truncate_log(&paths.log(), state.iteration, LOG_HEADER)?;
    let bar = crate::progress::bar(opts.quiet, "selfplay", "it", iterations, state.iteration);
    let mut logs = Vec::new();
    while state.iteration < iterations {
        let it = state.iteration;
        let start = Instant::now();
        let it_seed = episode_seed(settings.seed, it, 7);
        let mut rng = ChaCha8Rng::seed_from_u64(it_seed);
        let weight = settings.dense_weight(it);
        let mut rollouts: Vec<Rollout> = Vec::new();
        for learner in 0..2 {
            let other = 1 - learner;
            let opponent = draw_opponent(&mut rng, &state.snapshots, settings.still_opponents);
            let loaded;
            let opp: &AgentNets = match opponent {
                Opponent::Snapshot(snap) => {
                    let mut n = AgentNets::new(game.obs_dim(other), game.act_dim(other), 0);
                    n.load(&paths.snapshots(), &snapshot_stem(other, snap))?;
                    loaded = n;
                    &loaded
                }
                Opponent::Still => {
                    loaded = AgentNets::still(game.obs_dim(other), game.act_dim(other));
                    &loaded
                }
                Opponent::Current => &trainee.agents[other],
            };
            let (att, vic) = if learner == 0 {
                (&trainee.agents[0], opp)
            } else {
                (opp, &trainee.agents[1])
            };
            let mut rt = rollout_runtime(
                &paths.rollout(learner),
                id,
                att,
                vic,
                still_dynamics(&game),
                backend,
            )?;
            let ls = [att.log_std_vec()?, vic.log_std_vec()?];
            let cfg = RolloutConfig {
                episodes: settings.episodes,
                max_steps: settings.max_steps,
                dense_weight: match (opponent, settings.still_dense_weight) {
                    (Opponent::Still, Some(w)) => w,
                    _ => weight,
                },
                shaping: settings.shaping,
                sparse_scale: settings.sparse_scale,
                seed: episode_seed(it_seed, learner, 3),
                stochastic: [0, 1].map(|a| a == learner || opponent != Opponent::Still),
                learn: [learner == 0, learner == 1],
                attack: None,
                record_transitions: false,
                record_residuals: false,
                adv_probe: None,
            };
            rollouts.push(rollout::play(id, &mut rt, [&ls[0], &ls[1]], &cfg)?);
        }
        let mut stats = [UpdateStats::default(); 2];
        for a in 0..2 {
            let segs = &rollouts[a].segments[a];
            let b = ppo::batch(&trainee.agents[a], segs, &settings.ppo)?;
            stats[a] = ppo::update(
                &trainee.agents[a],
                &mut trainee.adams[a],
                &b,
                &settings.ppo,
                &mut rng,
                &mut |_, _| Ok(None),
            )?;
            for s in segs {
                trainee.agents[a].norm.update(&s.obs);
            }
        }
        let steps: usize = rollouts.iter().map(|r| r.env_steps).sum();
        state.env_steps += steps as u64;
        state.iteration += 1;
        if state.iteration % settings.snapshot_every == 0 {
            for a in 0..2 {
                trainee.agents[a].save(&paths.snapshots(), &snapshot_stem(a, state.iteration))?;
            }
            state.snapshots.push(state.iteration);
        }
        let secs = start.elapsed().as_secs_f64();
        state.seconds += secs;
        let mean = |r: &Rollout, a: usize, dense: bool| {
            let v = if dense { &r.dense_returns } else { &r.returns };
            v.iter().map(|x| x[a]).sum::<f64>() / v.len().max(1) as f64
        };
        let log = IterationLog {
            iteration: state.iteration,
            env_steps: state.env_steps,
            dense_weight: weight,
            att_wins: rollouts[0].wins(0),
            att_losses: rollouts[0].wins(1),
            att_ties: rollouts[0].ties(),
            att_return: mean(&rollouts[0], 0, false),
            att_dense_return: mean(&rollouts[0], 0, true),
            vic_wins: rollouts[1].wins(1),
            vic_losses: rollouts[1].wins(0),
            vic_ties: rollouts[1].ties(),
            vic_return: mean(&rollouts[1], 1, false),
            vic_dense_return: mean(&rollouts[1], 1, true),
            att_kl: stats[0].approx_kl,
            vic_kl: stats[1].approx_kl,
            att_value_loss: stats[0].value_loss,
            vic_value_loss: stats[1].value_loss,
            steps_per_s: steps as f64 / secs.max(1e-9),
        };
        replace_dir(&paths.checkpoint(), |dir| {
            trainee.save(dir)?;
            checkpoint::write_state(dir, &state)
        })?;
        append_log(&paths.log(), &log.csv())?;
        bar.set_position(state.iteration as u64);
        bar.set_message(format!(
            "{} steps | {:.0} steps/s {:.1} episodes/s | victim win {:.0} % (W/L/T {}/{}/{})",
            state.env_steps,
            log.steps_per_s,
            (2 * settings.episodes) as f64 / secs.max(1e-9),
            100.0 * log.vic_wins as f64 / settings.episodes as f64,
            log.vic_wins,
            log.vic_losses,
            log.vic_ties
        ));
        logs.push(log);
    }
    bar.finish_and_clear();
    draw_curves(out)?;
    Ok(logs)
}

/// `curves.png`: both agents' returns per iteration, from the log.
pub fn draw_curves(out: &Path) -> Result<()> {
    crate::plot::log_curves(
        out,
        "self-play: mean episode return per iteration",
        "iteration",
        &[
            ("attacker return", "att_return", 1.0),
            ("victim return", "vic_return", 1.0),
            ("attacker dense return", "att_dense_return", 1.0),
            ("victim dense return", "vic_dense_return", 1.0),
        ],
    )
}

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
    let paths = RunPaths {
        root: out.to_path_buf(),
    };
    replace_dir(&paths.checkpoint(), |dir| {
        trainee.save(dir)?;
        checkpoint::write_state(dir, &state)
    })?;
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
};

/// Makes a self-play run folder `out` from a bundle's attacker and victim
/// (their policy and value graphs, σ and statistics), so that `dynamics`,
/// `harden` and `rs` can start from agents trained and committed elsewhere.
/// The optimiser starts afresh and the opponent pool is empty: continuing
/// self-play from an import is a new run, not a resumed one.
pub fn import_bundle(bundle: &Path, out: &Path) -> Result<SelfplayState> {
    use dmat::manifest::NetworkId;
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
    let sigma = |spec: &dmat::manifest::AgentSpec, who: &str| {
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
    let game = Game::new(id)?;
    let seed = m.method.settings.seed.unwrap_or(0);
    let mut settings = SelfplaySettings::new(id, seed);
    settings.ppo = IMPORTED_PPO;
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
    let game = Game::new(source.settings.validate()?)?;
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
                    "{} has no snapshot after iteration {} (snapshots every {} iterations, up to {})",
                    run.display(),
                    iterations[a],
                    source.settings.snapshot_every,
                    source.snapshots.last().copied().unwrap_or(0)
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
    let base = match &source.settings.init_from {
        Some(from) => {
            let st = read_state(from)?;
            (st.env_steps, st.seconds)
        }
        None => (0, 0.0),
    };
    let (env_steps, seconds) = log_totals(&src.log(), last, base)?;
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
    };
    write_imported(out, &trainee, state)
}

/// Env steps after `iteration` and the wall time up to it, from a run's log
/// whose first row continues from `base` (steps, seconds).
fn log_totals(log: &Path, iteration: usize, base: (u64, f64)) -> Result<(u64, f64)> {
    let bad = |why: String| TrainError::checkpoint(log, why);
    let text = std::fs::read_to_string(log).map_err(|e| bad(format!("cannot read: {e}")))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| bad(format!("no `{name}` column")))
    };
    let (ci, cs, cr) = (col("iteration")?, col("env_steps")?, col("steps_per_s")?);
    let (mut steps, mut seconds) = base;
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> Result<f64> {
            f.get(c)
                .and_then(|v| v.parse::<f64>().ok())
                .ok_or_else(|| bad(format!("line {}: column {} is not a number", n + 2, c + 1)))
        };
        let it = num(ci)? as usize;
        if it > iteration {
            break;
        }
        let total = num(cs)? as u64;
        let rate = num(cr)?;
        if rate > 0.0 {
            seconds += (total - steps) as f64 / rate;
        }
        steps = total;
        if it == iteration {
            return Ok((steps, seconds));
        }
    }
    Err(bad(format!("no row for iteration {iteration}")))
}

/// The state of the self-play run in `out` (no weights read).
pub fn read_state(out: &Path) -> Result<SelfplayState> {
    let ckpt = out.join("checkpoint");
    checkpoint::read_state(&ckpt, "selfplay")?
        .ok_or_else(|| TrainError::checkpoint(&ckpt, "no self-play checkpoint here"))
}

/// Loads the agents of a finished (or interrupted) self-play run (not its
/// optimiser state, which only resuming the run needs).
pub fn load_agents(out: &Path) -> Result<(SelfplayState, [AgentNets; 2])> {
    let state = read_state(out)?;
    let game = Game::new(state.settings.validate()?)?;
    let ckpt = out.join("checkpoint");
    let mut agents = [0, 1].map(|a| AgentNets::new(game.obs_dim(a), game.act_dim(a), 0));
    for (a, stem) in ["att", "vic"].iter().enumerate() {
        agents[a].load(&ckpt, stem)?;
    }
    Ok((state, agents))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn still_opponents_are_drawn_at_their_rate_and_stand_still() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let snaps = [10, 20];
        let never = (0..200).all(|_| draw_opponent(&mut rng, &snaps, 0.0) != Opponent::Still);
        assert!(never);
        let always = (0..200).all(|_| draw_opponent(&mut rng, &snaps, 1.0) == Opponent::Still);
        assert!(always);
        let n = (0..4000)
            .filter(|_| draw_opponent(&mut rng, &snaps, 0.3) == Opponent::Still)
            .count();
        // Binomial(4000, 0.3): mean 1200, std 29.
        assert!((1080..1320).contains(&n), "{n} still opponents of 4000");
        // Without still opponents the draw is the one runs made before the
        // option existed: the same generator state, the same opponents.
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(5), ChaCha8Rng::seed_from_u64(5));
        for _ in 0..50 {
            let k = a.random_range(0..=snaps.len());
            let old = snaps
                .get(k)
                .map_or(Opponent::Current, |&s| Opponent::Snapshot(s));
            assert_eq!(draw_opponent(&mut b, &snaps, 0.0), old);
        }
        let still = AgentNets::still(12, 3);
        let obs = tch::Tensor::randn([7, 12], (tch::Kind::Float, tch::Device::Cpu)) * 10.0;
        let mean = still.mean(&obs);
        assert_eq!(mean.size(), [7, 3]);
        assert_eq!(mean.abs().max().double_value(&[]), 0.0);
    }
}
