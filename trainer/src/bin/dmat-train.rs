//! `dmat-train`: the offline trainer. Every subcommand is resumable from its
//! last checkpoint in `--out`, shows a progress bar and writes a CSV log.
//!
//! Exit codes: 0 done, 2 bad input (refused before anything is written),
//! 1 a failure while training.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};

use dmat_games::{GameId, Starts};
use dmat_trainer::TrainError;
use dmat_trainer::dynamics::{self, DynamicsSettings, LoggedPlay};
use dmat_trainer::export::{self, ExportOptions};
use dmat_trainer::harden::{self, Budget, HardenMethod, HardenSettings};
use dmat_trainer::import;
use dmat_trainer::ppo::PpoConfig;
use dmat_trainer::rollout::Shaping;
use dmat_trainer::rs::{self, RsSettings};
use dmat_trainer::selfplay::{self, RunOptions, SelfplaySettings};

#[derive(Debug, Parser)]
#[command(
    name = "dmat-train",
    version,
    about = "Train agents, dynamics models and hardened victims; export dmat bundles"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// PPO self-play for a game's two clean agents (attacker = agent 0, victim = agent 1).
    Selfplay(SelfplayArgs),
    /// The dynamics model (paper eq. 2) on clean rollouts of a self-play run's
    /// agents: held-out error vs predict-no-change, and Figure 5.
    Dynamics(DynamicsArgs),
    /// Fine-tunes the self-play victim against the fixed attacker:
    /// ppo (no perturbation), sappo, radial, dmat --horizon h.
    Harden(HardenArgs),
    /// The Robust Sarsa critic rs_q of a fixed victim (for the RS attacks).
    Rs(RsArgs),
    /// Writes a complete bundle (networks, manifest, provenance, calibrated detector).
    Export(ExportArgs),
    /// Makes a self-play run folder from a bundle's attacker and victim, so
    /// dynamics, harden and rs can start from committed agents.
    Import(ImportArgs),
    /// Assembles a bundle from your own files: ONNX policies and values,
    /// and a dynamics model (and critic) trained on your logged play,
    /// whose held-out episodes calibrate the detector.
    Bundle(BundleArgs),
    /// Every run behind a self-play run's agents (a staged recipe's
    /// stages), each with the iterations, env steps and wall time it spent
    /// itself, and their totals.
    Lineage(LineageArgs),
    /// The victim's win rate over each hardening run's training, per window
    /// of iterations: whether the step budget was enough (a table, and
    /// with --png one panel per method, its seeds as lines).
    Curves(CurvesArgs),
    /// How well each Robust Sarsa run's critic fits held-out play over its
    /// last iterations (held-out TD loss, and R² against the Monte Carlo
    /// return with its swing): one iteration's R² says little when the
    /// victim seldom loses.
    Critics(CriticsArgs),
    /// Validates a transitions file logged from a simulator of your own
    /// (.npz, or a folder of .npy; docs/transitions.md) and summarises it.
    CheckTransitions(CheckTransitionsArgs),
}

#[derive(Debug, Args)]
struct BundleArgs {
    /// Your simulator's name (the manifest's game id).
    #[arg(long)]
    game: String,
    /// How the victim was trained (the manifest's method name).
    #[arg(long, default_value = "user")]
    method: String,
    /// The attacker's policy (ONNX: [N, obs_att] → its mean [N, act_att],
    /// optionally a second output, its log-std).
    #[arg(long)]
    attacker_policy: PathBuf,
    /// The attacker's value (ONNX: [N, obs_att] → [N, 1]).
    #[arg(long)]
    attacker_value: PathBuf,
    /// The victim's policy (ONNX: [N, obs_vic] → [N, act_vic], optionally its log-std).
    #[arg(long)]
    victim_policy: PathBuf,
    /// The victim's value (ONNX: [N, obs_vic] → [N, 1]).
    #[arg(long)]
    victim_value: PathBuf,
    /// The dynamics run (`dmat-train dynamics --transitions`).
    #[arg(long)]
    dynamics: PathBuf,
    /// The Robust Sarsa run of the victim policy (`dmat-train rs --transitions`).
    #[arg(long)]
    rs: Option<PathBuf>,
    /// The transitions file the dynamics run trained on.
    #[arg(long)]
    transitions: PathBuf,
    /// The victim's opponent block: `start:end` ranges of its observation.
    #[arg(long)]
    opponent_block: String,
    /// The same quantities' ranges in the attacker's own observation.
    #[arg(long)]
    attacker_self_block: Option<String>,
    /// JSON {"attacker": [...], "victim": [...]}: the per-dimension scales
    /// ε is measured in (default: the transitions' standard deviations).
    #[arg(long)]
    obs_scale: Option<PathBuf>,
    /// The attacker policy's log-std: one value or one per action
    /// (default: the policy's second output, if any).
    #[arg(long, allow_hyphen_values = true)]
    attacker_log_std: Option<String>,
    /// The victim policy's log-std (as --attacker-log-std).
    #[arg(long, allow_hyphen_values = true)]
    victim_log_std: Option<String>,
    /// The attacker's action bounds: `low:high` for every dimension, or one per dimension.
    #[arg(long, default_value = "-1:1", allow_hyphen_values = true)]
    attacker_act_bounds: String,
    /// The victim's action bounds.
    #[arg(long, default_value = "-1:1", allow_hyphen_values = true)]
    victim_act_bounds: String,
    /// The detector threshold is this quantile of the held-out clean residuals.
    #[arg(long, default_value_t = 0.99)]
    quantile: f64,
    /// The bundle folder (replaced if it holds a bundle; refused if it holds anything else).
    #[arg(long)]
    out: PathBuf,
}

fn floats(text: &str, what: &str) -> Result<Vec<f32>, TrainError> {
    text.split(',')
        .map(|v| {
            v.trim()
                .parse::<f32>()
                .map_err(|_| TrainError::invalid(what, format!("`{v}` is not a number")))
        })
        .collect()
}

fn ranges(text: &str, what: &str) -> Result<Vec<[f32; 2]>, TrainError> {
    text.split(',')
        .map(|part| {
            let (a, b) = part
                .trim()
                .split_once(':')
                .ok_or_else(|| TrainError::invalid(what, format!("`{part}`: expected low:high")))?;
            Ok([floats(a, what)?[0], floats(b, what)?[0]])
        })
        .collect()
}

fn bundle(a: &BundleArgs) -> Result<()> {
    use dmat_trainer::transitions::parse_ranges;
    let opts = dmat_trainer::assemble::AssembleOptions {
        game: a.game.clone(),
        method: a.method.clone(),
        attacker_policy: a.attacker_policy.clone(),
        attacker_value: a.attacker_value.clone(),
        victim_policy: a.victim_policy.clone(),
        victim_value: a.victim_value.clone(),
        dynamics: a.dynamics.clone(),
        rs: a.rs.clone(),
        transitions: a.transitions.clone(),
        opponent_block: parse_ranges(&a.opponent_block, "--opponent-block")?,
        attacker_self_block: a
            .attacker_self_block
            .as_deref()
            .map(|b| parse_ranges(b, "--attacker-self-block"))
            .transpose()?,
        obs_scale: a.obs_scale.clone(),
        log_std: [
            a.attacker_log_std
                .as_deref()
                .map(|v| floats(v, "--attacker-log-std"))
                .transpose()?,
            a.victim_log_std
                .as_deref()
                .map(|v| floats(v, "--victim-log-std"))
                .transpose()?,
        ],
        act_bounds: [
            ranges(&a.attacker_act_bounds, "--attacker-act-bounds")?,
            ranges(&a.victim_act_bounds, "--victim-act-bounds")?,
        ],
        quantile: a.quantile,
        out: a.out.clone(),
        commit: export::current_commit(),
    };
    let r = dmat_trainer::assemble::assemble(&opts)?;
    let m = &r.manifest;
    eprintln!(
        "dmat-train: bundle {} for {}: victim {} → {}, attacker {} → {}, opponent block {:?}; \
         detector threshold {:.4} (quantile {}: {} of {} held-out clean steps above it, {:.2} %){}; wrote {}",
        m.method.name,
        m.game,
        m.agents.victim.obs_dim,
        m.agents.victim.act_dim,
        m.agents.attacker.obs_dim,
        m.agents.attacker.act_dim,
        m.opponent_block,
        m.detector.residual_threshold,
        a.quantile,
        r.flagged,
        r.residuals,
        100.0 * r.flagged as f64 / r.residuals.max(1) as f64,
        if m.networks.get(dmat::bundle::NetworkId::RsQ).is_some() {
            "; with rs_q"
        } else {
            ""
        },
        a.out.display()
    );
    Ok(())
}

#[derive(Debug, Args)]
struct CheckTransitionsArgs {
    /// The .npz file or the folder of .npy files.
    file: PathBuf,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["bundle", "run"])))]
struct ImportArgs {
    /// The bundle folder.
    #[arg(long)]
    bundle: Option<PathBuf>,
    /// A self-play run whose snapshots to take (with --attacker-iteration
    /// and --victim-iteration).
    #[arg(long, requires_all = ["attacker_iteration", "victim_iteration"])]
    run: Option<PathBuf>,
    /// The attacker snapshot taken after this iteration.
    #[arg(long, requires = "run")]
    attacker_iteration: Option<usize>,
    /// The victim snapshot taken after this iteration.
    #[arg(long, requires = "run")]
    victim_iteration: Option<usize>,
    /// Take the victim from the run's *attacker* snapshot after
    /// --victim-iteration, carried to the victim's seat by the game's half
    /// turn (sumo games only: their two seats are mirror images).
    #[arg(long, requires = "run")]
    mirror_victim: bool,
    /// The new run folder (must not hold a run).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
struct CurvesArgs {
    /// Hardening run folders; `<method>-s<k>` is seed k of `<method>`,
    /// whose folder is its seed 1.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Iterations per window.
    #[arg(long, default_value_t = 40)]
    window: usize,
    /// The last stretch of each run, in env steps, whose lowest and highest
    /// window the table shows (how flat the curve ends).
    #[arg(long, default_value_t = 2_000_000)]
    tail: u64,
    /// The stretch, in env steps, over which the table shows how much each
    /// curve still gained at its end (its last window against the window
    /// this far before it).
    #[arg(long, default_value_t = 1_000_000)]
    gain: u64,
    /// Also draws the curves here.
    #[arg(long)]
    png: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct CriticsArgs {
    /// Robust Sarsa run folders (`dmat-train rs --out`).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Iterations at the end of each run the figures are over.
    #[arg(long, default_value_t = 30)]
    last: usize,
}

#[derive(Debug, Args)]
struct LineageArgs {
    /// The self-play run folder.
    #[arg(long)]
    run: PathBuf,
}

/// How the episodes of each iteration are played.
#[derive(Debug, Args)]
struct PlayArgs {
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episodes per learning agent per iteration.
    #[arg(long, default_value_t = 16)]
    episodes: usize,
    /// Cut episodes after this many steps (the rules' limit is 500).
    #[arg(long, default_value_t = dmat_games::MAX_STEPS)]
    max_steps: usize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    backend: BackendArg,
}

/// The executor of the rollouts.
#[derive(Debug, Args)]
struct BackendArg {
    /// Executor of the rollouts' networks and attacks: auto, native or ort.
    /// A new run records what it resolves to at its rollout batch (auto:
    /// native up to dmat::NATIVE_MAX_BATCH episodes, ort above) and a
    /// resumed run keeps the recorded one (ort for runs recorded before the
    /// option existed); native or ort contradicting the record is refused.
    #[arg(long, default_value_t = dmat::Backend::Auto)]
    backend: dmat::Backend,
}

/// The dense shaping (see `dmat_trainer::rollout::Shaping`).
#[derive(Debug, Args)]
struct ShapingArgs {
    /// Per-step bonus in the dense shaping (annealed with it): the sumo
    /// shaping is all costs, which a learner escapes by falling at once.
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true)]
    survive_bonus: f64,
    /// Weight of the game's contact cost in the shaping.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    contact_weight: f64,
    /// Weight of minus the opponent's task term (sumo: its distance from the centre).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    push_weight: f64,
    /// Weight of the step's fall of the opponent's task term (sumo: how
    /// far the opponent was moved out), a potential-based term.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    push_gain: f64,
    /// Weight of the step's fall of the distance between the torsos, a
    /// potential-based term.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    approach_weight: f64,
    /// Weight of the step's fall of the opponent's torso height, a
    /// potential-based term.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    topple: f64,
    /// Pay the winner the survive bonus of the steps left to the limit.
    #[arg(long)]
    survive_win: bool,
    /// Factor on the sparse outcome of a lost episode (a win keeps 1).
    #[arg(long, default_value_t = 1.0)]
    loss_weight: f64,
    /// Weight of the agent's own task term of the game's shaping.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    task_weight: f64,
    /// Weight of the torso's velocity along the way the agent faces at the start.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    forward: f64,
    /// Training rule: a learner whose torso drops below this height has lost.
    #[arg(long)]
    fall_z: Option<f64>,
}

impl ShapingArgs {
    fn shaping(&self) -> Shaping {
        Shaping {
            survive: self.survive_bonus,
            contact: self.contact_weight,
            push: self.push_weight,
            push_gain: self.push_gain,
            approach: self.approach_weight,
            topple: self.topple,
            survive_win: self.survive_win,
            loss_weight: self.loss_weight,
            task: self.task_weight,
            forward: self.forward,
            fall_z: self.fall_z,
        }
    }
}

/// PPO's update (defaults: [`PpoConfig::default`]).
#[derive(Debug, Args)]
struct PpoArgs {
    #[arg(long, default_value_t = PpoConfig::default().lr, allow_hyphen_values = true)]
    lr: f64,
    /// Discount of the returns. At 0.99 a reward 300 steps (4.5 s) ahead
    /// counts 5 %: a sumo win that takes walking up to the opponent and
    /// carrying it out is then worth less than the shaping paid on the way.
    #[arg(long, default_value_t = PpoConfig::default().gamma)]
    gamma: f64,
    #[arg(long, default_value_t = PpoConfig::default().epochs)]
    epochs: usize,
    #[arg(long, default_value_t = PpoConfig::default().minibatch)]
    minibatch: usize,
    /// Weight of the policy's entropy bonus: with none, a state-independent
    /// log-std falls while the return rises, and a humanoid's exploration
    /// dies before it walks.
    #[arg(long, default_value_t = PpoConfig::default().ent_coef, allow_hyphen_values = true)]
    ent_coef: f64,
    /// Ends an update's epochs at the first minibatch whose approximate KL
    /// to the policy that played is above 1.5 × this (default: none).
    #[arg(long)]
    target_kl: Option<f64>,
    /// Clip the policy's and the value network's gradient norms each on
    /// its own (default: their joint norm, which the value's sets on
    /// unscaled returns).
    #[arg(long)]
    clip_per_network: bool,
}

impl PpoArgs {
    fn config(&self) -> PpoConfig {
        PpoConfig {
            lr: self.lr,
            gamma: self.gamma,
            epochs: self.epochs,
            minibatch: self.minibatch,
            ent_coef: self.ent_coef,
            target_kl: self.target_kl,
            clip_per_network: self.clip_per_network,
            ..PpoConfig::default()
        }
    }
}

#[derive(Debug, Args)]
struct SelfplayArgs {
    /// sumo-ants, sumo-humans, you-shall-not-pass, kick-and-defend.
    #[arg(long)]
    game: String,
    /// Run folder: checkpoint, snapshots, log.csv, curves.png (resumed when it holds a checkpoint).
    #[arg(long)]
    out: PathBuf,
    /// Train until this many iterations are done (a resumed run continues to it).
    #[arg(long, default_value_t = 100)]
    iterations: usize,
    /// Where the bodies start: `original` (the original games'
    /// distribution) or `fixed` (dmat's fixed places of before). Default:
    /// the game's (`original`) for a new run; a resumed run keeps its own
    /// and refuses other starts.
    #[arg(long, value_parser = ["fixed", "original"])]
    starts: Option<String>,
    #[command(flatten)]
    play: PlayArgs,
    #[command(flatten)]
    ppo: PpoArgs,
    /// Iterations over which the dense reward's weight falls from 1 to 0.
    #[arg(long, default_value_t = 200)]
    anneal_iterations: usize,
    /// Factor on the sparse ±1000 outcome reward.
    #[arg(long, default_value_t = 0.01)]
    sparse_scale: f64,
    #[command(flatten)]
    shaping: ShapingArgs,
    /// A snapshot of both agents every this many iterations (the opponent pool).
    #[arg(long, default_value_t = 10)]
    snapshot_every: usize,
    /// Draw opponents from the last K snapshots only (and the current
    /// networks), deleting the files of those that leave the pool: the run
    /// folder then holds what a resume needs at a bounded size. Default:
    /// every snapshot, all kept.
    #[arg(long, value_name = "K")]
    pool_recent: Option<usize>,
    /// Probability that a learner's batch plays a do-nothing opponent.
    #[arg(long, default_value_t = 0.0)]
    still_opponents: f64,
    /// Dense weight of the batches against a do-nothing opponent (default: the annealed one).
    #[arg(long)]
    still_dense_weight: Option<f64>,
    /// Start from this self-play run's final agents (not its optimiser).
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// With --init-from: the victim comes from this self-play run's final
    /// agents instead (each body's skill trained in a run of its own).
    #[arg(long)]
    init_victim_from: Option<PathBuf>,
    /// Which sides learn: both, attacker (agent 0) or victim (agent 1); a
    /// side that does not learn plays fixed and its own batch is skipped.
    #[arg(long, default_value = "both", value_parser = ["both", "attacker", "victim"])]
    learners: String,
    /// Initial log-std of fresh policies (default -0.5).
    #[arg(long, allow_hyphen_values = true)]
    init_log_std: Option<f64>,
    /// Sumo ring curriculum, as the original games' training: at iteration
    /// k the largest ring drawn is min(R_max, R_min + 0.1·e^{G·k})
    /// (gym_compete's G is 0.001; 0.003 reaches Sumo Ants' 4.5 at about
    /// iteration 1000). Default: the full range from the first iteration.
    #[arg(long, value_name = "G")]
    ring_growth: Option<f64>,
    /// Sumo ring curriculum by competence: the largest ring starts at
    /// R_min + 0.1 and grows by --ring-adapt-step whenever every learner has
    /// won at least this share of its episodes against do-nothing opponents
    /// over the last --ring-adapt-window iterations (needs
    /// --still-opponents > 0; not with --ring-growth).
    #[arg(long, value_name = "SHARE")]
    ring_adapt: Option<f64>,
    /// Metres the largest ring grows by under --ring-adapt.
    #[arg(long, default_value_t = 0.25)]
    ring_adapt_step: f64,
    /// Iterations over which --ring-adapt's share is reckoned.
    #[arg(long, default_value_t = 20)]
    ring_adapt_window: usize,
    /// Hidden widths of both agents' policies and values, comma-separated
    /// (default: the --init-from run's, or 64,64 for fresh agents). With
    /// --init-from, wider than its networks widens them keeping what they
    /// compute: new units start with zero weight on what they feed.
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    hidden: Option<Vec<usize>>,
    /// The victim's own shaping, as changes to the shared one:
    /// comma-separated `flag=value` of the shaping flags without their
    /// `--` (e.g. `task-weight=1,forward=0,survive-bonus=2,fall-z=0.8`;
    /// `fall-z=none` drops the rule, `survive-win=true|false`).
    #[arg(long, allow_hyphen_values = true)]
    victim_shaping: Option<String>,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("data").required(true).args(["agents", "transitions"])))]
struct DynamicsArgs {
    /// The self-play run whose agents play the data episodes.
    #[arg(long)]
    agents: Option<PathBuf>,
    /// Or: a transitions file logged from your own simulator (.npz or a
    /// folder of .npy; docs/transitions.md), no game needed.
    #[arg(long, requires_all = ["opponent_block", "victim_value"])]
    transitions: Option<PathBuf>,
    /// With --transitions: the victim's opponent block, `start:end` ranges
    /// of its observation (e.g. 83:98).
    #[arg(long, requires = "transitions")]
    opponent_block: Option<String>,
    /// With --transitions: the victim's value network (ONNX, [N, obs_vic]
    /// → [N, 1]), for Figure 5.
    #[arg(long, requires = "transitions")]
    victim_value: Option<PathBuf>,
    /// With --transitions: the share of episodes held out.
    #[arg(long, default_value_t = 0.2, requires = "transitions")]
    heldout_fraction: f64,
    /// With --transitions: the victim's discount (Figure 5's TD estimate).
    #[arg(long, default_value_t = 0.99, requires = "transitions")]
    gamma: f64,
    /// Run folder: checkpoint, log.csv, curves.png, figure5.csv, figure5.png.
    #[arg(long)]
    out: PathBuf,
    /// Train until this many epochs are done.
    #[arg(long, default_value_t = 50)]
    epochs: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 200)]
    train_episodes: usize,
    #[arg(long, default_value_t = 50)]
    heldout_episodes: usize,
    #[arg(long, default_value_t = dmat_games::MAX_STEPS)]
    max_steps: usize,
    /// Width of the two hidden layers.
    #[arg(long, default_value_t = 128)]
    hidden: usize,
    #[arg(long, default_value_t = 1e-3, allow_hyphen_values = true)]
    lr: f64,
    #[arg(long, default_value_t = 256)]
    minibatch: usize,
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    backend: BackendArg,
}

#[derive(Debug, Args)]
struct HardenArgs {
    /// ppo, sappo, radial, dmat.
    #[arg(long)]
    method: String,
    /// The self-play run: the starting victim and the fixed attacker.
    #[arg(long)]
    agents: PathBuf,
    /// The dynamics run (dmat's forward-looking attack).
    #[arg(long)]
    dynamics: Option<PathBuf>,
    /// Run folder: checkpoint, log.csv, curves.png.
    #[arg(long)]
    out: PathBuf,
    /// Train until this many iterations are done (a resumed run continues to it).
    #[arg(long, default_value_t = 50, conflicts_with = "env_steps")]
    iterations: usize,
    /// Train instead until the victim has played this many env steps: the
    /// same experience for every method, whose episodes end when decided
    /// (the last iteration overshoots by less than one batch).
    #[arg(long)]
    env_steps: Option<u64>,
    #[command(flatten)]
    play: PlayArgs,
    #[command(flatten)]
    ppo: PpoArgs,
    /// Perturbation budget ε (victim obs_scale units) of the training attacks.
    #[arg(long, default_value_t = 1.5, allow_hyphen_values = true)]
    eps: f32,
    /// PGD steps of the training attacks.
    #[arg(long, default_value_t = 5)]
    attack_steps: usize,
    /// dmat's horizon h.
    #[arg(long, default_value_t = 1)]
    horizon: usize,
    /// dmat's reading of the forward-looking attack: literal (δ moves the
    /// imagined state, steps 0..h scored) or consequence (δ acts through
    /// the victim's action, steps 1..h scored; h >= 1).
    #[arg(long, default_value = "literal")]
    reading: String,
    /// Weight κ of SA-PPO's KL regulariser and RADIAL's adversarial loss.
    #[arg(long, default_value_t = 0.1, allow_hyphen_values = true)]
    kappa: f64,
    /// SA-PPO and RADIAL ramp ε up over this many iterations.
    #[arg(long, default_value_t = 20)]
    eps_ramp_iterations: usize,
    /// Weight of the dense shaping (0: the sparse outcome only, where self-play's annealing ended).
    #[arg(long, default_value_t = 0.0)]
    dense_weight: f64,
    /// Per-step bonus in the dense shaping.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    survive_bonus: f64,
    #[arg(long, default_value_t = 0.01)]
    sparse_scale: f64,
    /// dmat: episodes of each iteration's batch the victim plays clean (the
    /// rest under the training attack), so that seeing the opponent stays
    /// worth something to it.
    #[arg(long, default_value_t = 0)]
    clean_episodes: usize,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("data").required(true).args(["victim", "transitions"])))]
struct RsArgs {
    /// A self-play run (its victim) or a hardening run (its hardened victim).
    #[arg(long)]
    victim: Option<PathBuf>,
    /// Or: a transitions file of the victim's own play logged from your
    /// simulator (.npz or a folder of .npy; docs/transitions.md): the
    /// critic learns the value of its reward_vic.
    #[arg(long, requires = "victim_policy")]
    transitions: Option<PathBuf>,
    /// With --transitions: the victim's policy (ONNX, [N, obs_vic] → the
    /// [N, act_vic] mean) whose play the log is.
    #[arg(long, requires = "transitions")]
    victim_policy: Option<PathBuf>,
    /// With --transitions: the share of episodes held out (the stopping
    /// rule's numbers).
    #[arg(long, default_value_t = 0.2, requires = "transitions")]
    heldout_fraction: f64,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 30)]
    iterations: usize,
    #[command(flatten)]
    play: PlayArgs,
    #[arg(long, default_value_t = 3e-4, allow_hyphen_values = true)]
    lr: f64,
    /// Half-width of the action box of the robustness term.
    #[arg(long, default_value_t = 0.05, allow_hyphen_values = true)]
    action_eps: f32,
    #[arg(long, default_value_t = 0.1)]
    robust_weight: f64,
    /// What the critic's reward counts: outcome (win +1, loss −1) or win
    /// (win +1, else 0: Q is the discounted chance of winning).
    #[arg(long, value_enum, default_value_t = rs::RsReward::Outcome)]
    reward: rs::RsReward,
    #[arg(long, default_value_t = 0.99)]
    gamma: f64,
    /// Stop before --iterations once the held-out TD loss stops falling: the
    /// mean of the last WINDOW iterations above (1 − --flat-tol) × the mean
    /// of the WINDOW before.
    #[arg(long)]
    flat_window: Option<usize>,
    #[arg(long, default_value_t = 0.02, requires = "flat_window")]
    flat_tol: f64,
    /// With --flat-window, also wait until the held-out Monte Carlo R² has
    /// stopped rising: the mean of the last WINDOW iterations at most this
    /// much above the mean of the WINDOW before.
    #[arg(long, requires = "flat_window")]
    flat_r2_gain: Option<f64>,
}

#[derive(Debug, Args)]
struct ExportArgs {
    /// A self-play run (its victim) or a hardening run (its hardened victim);
    /// the attacker is always the self-play run's.
    #[arg(long)]
    victim: PathBuf,
    /// The dynamics run.
    #[arg(long)]
    dynamics: PathBuf,
    /// The Robust Sarsa run of this victim (rs_q, for the RS attacks).
    #[arg(long)]
    rs: Option<PathBuf>,
    /// The bundle folder (replaced if it holds a bundle; refused if it holds anything else).
    #[arg(long)]
    out: PathBuf,
    /// Clean episodes that calibrate the detector's thresholds (the chained
    /// check's come from the chains clean play starts, about 1 % of its
    /// steps, so they take more episodes than the first threshold).
    #[arg(long, default_value_t = 128)]
    calibration_episodes: usize,
    /// The threshold is this quantile of clean residuals (false-positive rate 1 − q).
    #[arg(long, default_value_t = 0.99)]
    quantile: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Source revision for the provenance (default: `git rev-parse HEAD`).
    #[arg(long)]
    commit: Option<String>,
    /// Executor of the calibration episodes: auto (the victim run's
    /// recorded one, so a re-export reproduces the threshold), native or
    /// ort; recorded in provenance.json.
    #[arg(long, default_value_t = dmat::Backend::Auto)]
    backend: dmat::Backend,
}

fn parse_game(name: &str) -> Result<GameId, TrainError> {
    name.parse().map_err(|_| {
        let known: Vec<&str> = GameId::ALL.iter().map(|g| g.name()).collect();
        TrainError::invalid(
            "--game",
            format!("unknown game `{name}` (known: {})", known.join(", ")),
        )
    })
}

/// `base` with the changes of a `--victim-shaping` list.
fn shaping_changes(base: Shaping, list: &str) -> Result<Shaping, TrainError> {
    let bad = |msg: String| TrainError::invalid("--victim-shaping", msg);
    let mut sh = base;
    for item in list.split(',').map(str::trim).filter(|i| !i.is_empty()) {
        let (key, value) = item
            .split_once('=')
            .ok_or_else(|| bad(format!("`{item}` is not flag=value")))?;
        let (key, value) = (key.trim(), value.trim());
        let num = || {
            value
                .parse::<f64>()
                .map_err(|_| bad(format!("{key}: `{value}` is not a number")))
        };
        match key {
            "fall-z" if value == "none" => sh.fall_z = None,
            "fall-z" => sh.fall_z = Some(num()?),
            "survive-win" => {
                sh.survive_win = match value {
                    "true" => true,
                    "false" => false,
                    v => return Err(bad(format!("survive-win: `{v}` is not true or false"))),
                }
            }
            k => match sh.weights_mut().into_iter().find(|(name, _)| *name == k) {
                Some((_, w)) => *w = num()?,
                None => {
                    let known: Vec<&str> = base.weights().iter().map(|(name, _)| *name).collect();
                    return Err(bad(format!(
                        "unknown flag `{k}` (known: {}, survive-win, fall-z)",
                        known.join(", ")
                    )));
                }
            },
        }
    }
    Ok(sh)
}

fn selfplay(a: &SelfplayArgs) -> Result<()> {
    let game = parse_game(&a.game)?;
    let mut s = SelfplaySettings::new(game, a.play.seed);
    let asked = match &a.starts {
        Some(name) => Some(
            name.parse::<Starts>()
                .map_err(|e| TrainError::invalid("--starts", e.to_string()))?,
        ),
        None => None,
    };
    s.starts = selfplay::choose_starts(&a.out, game, asked)?;
    s.episodes = a.play.episodes;
    s.max_steps = a.play.max_steps;
    s.anneal_iterations = a.anneal_iterations;
    s.sparse_scale = a.sparse_scale;
    s.shaping = a.shaping.shaping();
    s.victim_shaping = match &a.victim_shaping {
        Some(list) => Some(shaping_changes(s.shaping, list)?),
        None => None,
    };
    s.snapshot_every = a.snapshot_every;
    s.pool_recent = a.pool_recent;
    s.still_opponents = a.still_opponents;
    s.init_from = a.init_from.clone();
    s.init_victim_from = a.init_victim_from.clone();
    s.still_dense_weight = a.still_dense_weight;
    s.learners = match a.learners.as_str() {
        "attacker" => [true, false],
        "victim" => [false, true],
        _ => [true, true],
    };
    s.init_log_std = a.init_log_std;
    s.ring_growth = a.ring_growth;
    s.hidden = a.hidden.clone();
    s.ring_adapt = a
        .ring_adapt
        .map(|threshold| dmat_trainer::selfplay::RingAdapt {
            threshold,
            step: a.ring_adapt_step,
            window: a.ring_adapt_window,
        });
    s.ppo = a.ppo.config();
    s.validate()?;
    let opts = RunOptions {
        quiet: a.play.quiet,
    };
    match selfplay::run_on(&s, a.iterations, &a.out, &opts, a.play.backend.backend)?.last() {
        Some(l) => eprintln!(
            "dmat-train: selfplay {} iterations done ({} env steps); victim W/L/T {}/{}/{} in the last; wrote {}",
            l.iteration,
            l.env_steps,
            l.vic_wins,
            l.vic_losses,
            l.vic_ties,
            a.out.display()
        ),
        None => eprintln!(
            "dmat-train: selfplay already at {} iterations",
            a.iterations
        ),
    }
    Ok(())
}

fn dynamics(a: &DynamicsArgs) -> Result<()> {
    let mut s = match (&a.agents, &a.transitions) {
        (Some(agents), _) => DynamicsSettings::new(agents, a.seed),
        (None, Some(file)) => {
            let block = a.opponent_block.as_deref().unwrap_or_default();
            let play = LoggedPlay::new(
                file,
                a.victim_value
                    .as_deref()
                    .unwrap_or(std::path::Path::new("")),
                dmat_trainer::transitions::parse_ranges(block, "--opponent-block")?,
                a.heldout_fraction,
                a.gamma,
            )?;
            DynamicsSettings::logged(play, a.seed)
        }
        (None, None) => unreachable!("clap requires --agents or --transitions"),
    };
    s.train_episodes = a.train_episodes;
    s.heldout_episodes = a.heldout_episodes;
    s.max_steps = a.max_steps;
    s.hidden = a.hidden;
    s.lr = a.lr;
    s.minibatch = a.minibatch;
    if let Some(l) = dynamics::run_on(&s, a.epochs, &a.out, a.quiet, a.backend.backend)?.last() {
        eprintln!(
            "dmat-train: dynamics {} epochs; held-out loss {:.4} (predict-no-change {:.4}), opponent block MSE {:.5} (no change {:.5}) in obs_scale units; wrote {}",
            l.epoch,
            l.heldout_loss,
            l.baseline_loss,
            l.block_mse,
            l.block_baseline_mse,
            a.out.display()
        );
    }
    Ok(())
}

fn harden(a: &HardenArgs) -> Result<()> {
    let method: HardenMethod = a.method.parse()?;
    let mut s = HardenSettings::new(method, &a.agents, a.play.seed);
    s.dynamics = a.dynamics.clone();
    s.episodes = a.play.episodes;
    s.max_steps = a.play.max_steps;
    s.eps = a.eps;
    s.attack_steps = a.attack_steps;
    s.horizon = a.horizon;
    s.reading = a
        .reading
        .parse()
        .map_err(|e: dmat::Error| anyhow::anyhow!("--reading: {e}"))?;
    s.kappa = a.kappa;
    s.eps_ramp_iterations = a.eps_ramp_iterations;
    s.dense_weight = a.dense_weight;
    s.shaping = Shaping {
        survive: a.survive_bonus,
        ..Shaping::GAME
    };
    s.sparse_scale = a.sparse_scale;
    s.clean_episodes = a.clean_episodes;
    s.ppo = a.ppo.config();
    let budget = a
        .env_steps
        .map_or(Budget::Iterations(a.iterations), Budget::EnvSteps);
    if let Some(l) =
        harden::run_on(&s, budget, &a.out, a.play.quiet, a.play.backend.backend)?.last()
    {
        eprintln!(
            "dmat-train: harden {} {} iterations ({} env steps); victim W/L/T {}/{}/{} in the last; wrote {}",
            method.name(),
            l.iteration,
            l.env_steps,
            l.wins,
            l.losses,
            l.ties,
            a.out.display()
        );
    }
    Ok(())
}

fn rs(a: &RsArgs) -> Result<()> {
    let stop = a.flat_window.map(|window| rs::FlatRule {
        window,
        tol: a.flat_tol,
        r2_gain: a.flat_r2_gain,
    });
    let (Some(victim), None) = (&a.victim, &a.transitions) else {
        let file = a
            .transitions
            .as_deref()
            .expect("clap: --victim or --transitions");
        let policy = a.victim_policy.as_deref().expect("clap: --victim-policy");
        let mut s = rs::logged::LoggedRsSettings::new(file, policy, a.play.seed)?;
        s.heldout_fraction = a.heldout_fraction;
        s.lr = a.lr;
        s.action_eps = a.action_eps;
        s.robust_weight = a.robust_weight;
        s.gamma = a.gamma;
        s.stop = stop;
        let rows = rs::logged::run(&s, a.iterations, &a.out, a.play.quiet)?;
        let (st, _) = rs::logged::load(&a.out)?;
        if let Some(l) = rows.last() {
            eprintln!(
                "dmat-train: rs {} iterations on {} logged steps; held-out TD loss {:.5}, MC R² {:.3}; \
                 logged actions' mean squared gap to the policy's mean {:.4}; wrote {}",
                l.iteration,
                st.env_steps / st.iteration.max(1) as u64,
                l.heldout_td,
                l.heldout_mc_r2,
                st.policy_gap,
                a.out.display()
            );
        }
        return Ok(());
    };
    let mut s = RsSettings::new(victim, a.play.seed);
    s.episodes = a.play.episodes;
    s.max_steps = a.play.max_steps;
    s.lr = a.lr;
    s.action_eps = a.action_eps;
    s.robust_weight = a.robust_weight;
    s.reward = a.reward;
    s.gamma = a.gamma;
    s.stop = stop;
    if let Some(l) = rs::run_on(
        &s,
        a.iterations,
        &a.out,
        a.play.quiet,
        a.play.backend.backend,
    )?
    .last()
    {
        eprintln!(
            "dmat-train: rs {} iterations; held-out TD loss {:.5}, MC R² {:.3}, robust {:.5}; wrote {}",
            l.iteration,
            l.heldout_td,
            l.heldout_mc_r2,
            l.robust_loss,
            a.out.display()
        );
    }
    Ok(())
}

fn export(a: &ExportArgs) -> Result<()> {
    let m = export::export(&ExportOptions {
        victim: a.victim.clone(),
        dynamics: a.dynamics.clone(),
        rs: a.rs.clone(),
        out: a.out.clone(),
        calibration_episodes: a.calibration_episodes,
        quantile: a.quantile,
        seed: a.seed,
        commit: a.commit.clone().or_else(export::current_commit),
        backend: a.backend,
    })?;
    eprintln!(
        "dmat-train: wrote bundle {} ({} {}, residual threshold {:.4})",
        a.out.display(),
        m.game,
        m.method.name,
        m.detector.residual_threshold
    );
    Ok(())
}

fn import(a: &ImportArgs) -> Result<()> {
    let (st, from) = match (&a.bundle, &a.run, a.attacker_iteration, a.victim_iteration) {
        (Some(b), ..) => (import::import_bundle(b, &a.out)?, b.display().to_string()),
        (None, Some(r), Some(ai), Some(vi)) => (
            import::import_snapshots(r, [ai, vi], a.mirror_victim, &a.out)?,
            format!(
                "{} (attacker {ai}, victim {}{vi})",
                r.display(),
                if a.mirror_victim {
                    "the mirrored attacker "
                } else {
                    ""
                }
            ),
        ),
        _ => unreachable!("clap requires --bundle or --run with both iterations"),
    };
    eprintln!(
        "dmat-train: imported {} agents from {from} into {}",
        st.settings.game,
        a.out.display()
    );
    Ok(())
}

fn check_transitions(a: &CheckTransitionsArgs) -> Result<()> {
    let t = dmat_trainer::transitions::Transitions::read(&a.file)?;
    let [oa, ov, aa, av] = t.sizes();
    let episodes = t.episodes();
    let done = episodes.iter().filter(|r| t.done[r.end - 1]).count();
    println!(
        "{}: valid; {} steps in {} episodes ({done} end with done, {} are cut); \
         obs_att {oa}, obs_vic {ov}, act_att {aa}, act_vic {av}",
        a.file.display(),
        t.len(),
        episodes.len(),
        episodes.len() - done
    );
    Ok(())
}

fn critics(a: &CriticsArgs) -> Result<()> {
    use dmat_trainer::runs::critic_fit::critic_fit;
    let fits = a
        .runs
        .iter()
        .map(|r| Ok((r, critic_fit(r, a.last)?)))
        .collect::<Result<Vec<_>>>()?;
    let n = a.last;
    println!(
        "| critic | iterations | env steps | held-out TD loss, last {n} | \
         held-out R², last {n}: mean (min, max) |\n|---|---:|---:|---:|---|"
    );
    for (run, f) in &fits {
        let short = if f.window < n {
            format!(" (all {})", f.window)
        } else {
            String::new()
        };
        println!(
            "| {} | {} | {} | {:.4}{short} | {:.2} ({:.2}, {:.2}) |",
            run.display(),
            f.iterations,
            f.env_steps,
            f.heldout_td,
            f.r2_mean,
            f.r2_min,
            f.r2_max
        );
    }
    println!(
        "\nFrom each run's log.csv: the held-out episodes' TD loss, and the share of their \
         Monte Carlo return's variance the critic explains (R²), over the last {n} iterations."
    );
    Ok(())
}

fn curves(a: &CurvesArgs) -> Result<()> {
    use dmat_trainer::runs::win_curve::{self, Window};
    let runs = a
        .runs
        .iter()
        .map(|r| Ok((r, win_curve::windows(r, a.window)?)))
        .collect::<Result<Vec<(&PathBuf, Vec<Window>)>>>()?;
    // A column per whole million env steps the longest run reached.
    let last = |w: &[Window]| w.last().map_or(0.0, |w| w.env_steps);
    let millions = (runs.iter().map(|(_, w)| last(w)).fold(0.0, f64::max) / 1e6) as usize;
    let marks: String = (1..=millions).map(|m| format!(" {m} M |")).collect();
    let (tail, span) = (a.tail as f64 / 1e6, a.gain as f64 / 1e6);
    println!(
        "| run | iterations | env steps |{marks} last {tail} M: min–max | gain, last {span} M |\n\
         |---|---:|---:|{}---|---:|",
        "---:|".repeat(millions)
    );
    for (run, w) in &runs {
        let cells: String = (1..=millions)
            .map(|m| match win_curve::at(w, m as f64 * 1e6) {
                Some(x) => format!(" {:.1} |", x.win_percent()),
                None => " – |".into(),
            })
            .collect();
        let range = win_curve::tail_range(w, a.tail as f64)
            .map_or("–".into(), |(lo, hi)| format!("{lo:.1}–{hi:.1}"));
        let gain = win_curve::gain(w, a.gain as f64).map_or("–".into(), |g| format!("{g:+.1}"));
        let end = w.last().expect("windows() returns at least one");
        println!(
            "| {} | {} | {} |{cells} {range} | {gain} |",
            run.display(),
            end.last_iteration,
            end.env_steps
        );
    }
    println!(
        "\nWin % of the victim's training batches per window of {} iterations, at the \
         first window ending at or past each mark; the gain is the last window's win % minus \
         that of the first window ending at or past {span} M env steps before the run's end.",
        a.window
    );
    if let Some(png) = &a.png {
        // One panel per method, in the order first named; seed k of `m` is `m-s<k>`.
        let mut panels: Vec<dmat_trainer::plot::Panel> = Vec::new();
        for (run, w) in &runs {
            let name = run
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned());
            let (method, seed) = match name.rsplit_once("-s") {
                Some((m, k)) if !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()) => {
                    (m.to_string(), format!("seed {k}"))
                }
                _ => (name.clone(), "seed 1".to_string()),
            };
            let pts = w
                .iter()
                .map(|x| (x.env_steps / 1e6, x.win_percent()))
                .collect();
            match panels.iter_mut().find(|(m, _)| *m == method) {
                Some((_, lines)) => lines.push((seed, pts)),
                None => panels.push((method, vec![(seed, pts)])),
            }
        }
        dmat_trainer::plot::panels(png, "env steps (M)", "win % per window", &panels, 4)?;
        println!("wrote {}", png.display());
    }
    Ok(())
}

fn lineage(a: &LineageArgs) -> Result<()> {
    let stages = dmat_trainer::runs::lineage::lineage(&a.run)?;
    println!("| run | iterations | env steps | wall time |\n|---|---:|---:|---:|");
    for s in &stages {
        println!(
            "| {} | {} | {} | {:.1} min |",
            s.run.display(),
            s.iteration,
            s.env_steps,
            s.seconds / 60.0
        );
    }
    let (steps, seconds) = dmat_trainer::runs::lineage::totals(&stages);
    println!("| total | | {steps} | {:.1} min |", seconds / 60.0);
    Ok(())
}

fn main() -> ExitCode {
    dmat_trainer::init();
    let cli = Cli::parse();
    // Every command but import plays the game through ONNX Runtime: find
    // it before a run folder is written, so a missing library changes nothing.
    let ort = match cli.command {
        Command::Import(_)
        | Command::CheckTransitions(_)
        | Command::Lineage(_)
        | Command::Curves(_)
        | Command::Critics(_) => Ok(()),
        _ => dmat::ort_library::init_runtime_library(None)
            .map(drop)
            .context("ONNX Runtime (needed to play the game)"),
    };
    let result = ort.and_then(|()| match &cli.command {
        Command::Selfplay(a) => selfplay(a),
        Command::Dynamics(a) => dynamics(a),
        Command::Harden(a) => harden(a),
        Command::Rs(a) => rs(a),
        Command::Export(a) => export(a),
        Command::Import(a) => import(a),
        Command::CheckTransitions(a) => check_transitions(a),
        Command::Bundle(a) => bundle(a),
        Command::Lineage(a) => lineage(a),
        Command::Curves(a) => curves(a),
        Command::Critics(a) => critics(a),
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dmat-train: error: {e:#}");
            let usage = e.downcast_ref::<TrainError>().is_some_and(|t| {
                matches!(
                    t,
                    TrainError::Invalid { .. }
                        | TrainError::Checkpoint { .. }
                        | TrainError::Transitions { .. }
                )
            });
            ExitCode::from(if usage { 2 } else { 1 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shaping flags alone, as the subcommands take them.
    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        shaping: ShapingArgs,
    }

    fn flags(args: &[&str]) -> Shaping {
        Flags::try_parse_from(std::iter::once("dmat-train").chain(args.iter().copied()))
            .unwrap()
            .shaping
            .shaping()
    }

    /// `--victim-shaping NAME=V` sets what the flag `--NAME V` sets (clap's
    /// own parse is the oracle), for every weight, and the weights with
    /// survive-win and fall-z are all the shaping flags there are: a flag
    /// added to one list and not the other fails here.
    #[test]
    fn victim_shaping_names_the_shaping_flags() {
        let base = flags(&[]);
        for (name, _) in base.weights() {
            let by_flag = flags(&[&format!("--{name}"), "7.5"]);
            assert_ne!(by_flag, base, "--{name} changes nothing");
            assert_eq!(
                shaping_changes(base, &format!("{name}=7.5")).unwrap(),
                by_flag,
                "{name}"
            );
        }
        assert_eq!(
            shaping_changes(base, "survive-win=true, fall-z=0.8").unwrap(),
            flags(&["--survive-win", "--fall-z", "0.8"])
        );
        let mut known: Vec<String> = base.weights().iter().map(|(n, _)| n.to_string()).collect();
        known.extend(["survive-win".into(), "fall-z".into()]);
        known.sort();
        let mut declared: Vec<String> = <Flags as clap::CommandFactory>::command()
            .get_arguments()
            .filter_map(|a| a.get_long().map(str::to_string))
            .collect();
        declared.sort();
        assert_eq!(declared, known);
    }
}
