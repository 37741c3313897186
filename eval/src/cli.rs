//! Command line.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use dmat::Backend;

/// Evaluate the robustness of two-agent policies: play victim bundles
/// against their attackers in a dmat game, under observation attacks.
#[derive(Debug, Parser)]
#[command(name = "dmat-run", version)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Executor of the networks and attacks: auto (native for batches up
    /// to dmat::NATIVE_MAX_BATCH rows, ONNX Runtime above; play's batches
    /// are at most 8 games), native or ort. Recorded in the JSON and
    /// Markdown outputs.
    #[arg(long, global = true, default_value_t = Backend::Auto)]
    pub backend: Backend,
}

impl Command {
    /// Hands the global `--backend` to the subcommand's arguments.
    pub fn with_backend(mut self, backend: Backend) -> Command {
        match &mut self {
            Command::Bench(a) | Command::Detect(a) => a.backend = backend,
            Command::Table(a) => a.table.backend = backend,
            Command::Ablate(a) => a.table.backend = backend,
            Command::Trace(a) => a.backend = backend,
            Command::Results(a) => a.backend = backend,
        }
        self
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Win, tie and loss rates of each victim under each attack (the
    /// paper's Table 1): Markdown on stdout, CSV, JSON and a PNG in --out.
    /// With --cells, each cell is kept in a cell cache; with --range, only
    /// those episodes of every cell are played into it (no table).
    Table(TableCmd),
    /// Environment steps per second of clean play and under each attack
    /// (every victim, both agents' networks, the attack and the physics;
    /// one runtime open per thread included): Markdown on stdout, bench.csv
    /// in --out. Takes the same options as `table`; use a small --episodes.
    Bench(TableArgs),
    /// Horizon ablation (the paper's Table 2 shape): one row per attack,
    /// with `fla` once per horizon of --horizons, one column per victim:
    /// Markdown on stdout, ablate.md, ablate.csv, ablate.json, ablate.png in --out.
    Ablate(AblateArgs),
    /// The dynamics-residual check as a detector and a defence: per attack,
    /// the share of perturbed steps it flags (true positives) and of clean
    /// steps (false positives), and the victim's win rate when it acts on
    /// the filtered observation, next to its undefended win rate: Markdown on
    /// stdout, detect.md, detect.csv, detect.json in --out.
    Detect(TableArgs),
    /// A top view of both agents' torso paths in one seeded episode, clean
    /// and attacked side by side: trace.png and trace.csv in --out.
    Trace(TraceArgs),
    /// Everything a published table needs, from a folder of trained
    /// bundles: competence, Tables 1 and 2 over training seeds, the paper's
    /// claims decided on seed means, the detector, attack strength over ε,
    /// a blind control, each bundle's training cost and sha256 —
    /// RESULTS.md, with results/ beside it (table cells kept in
    /// results/cells/, so a stopped run resumes).
    Results(ResultsArgs),
}

#[derive(Debug, Args)]
#[command(args_override_self = true)]
pub struct ResultsArgs {
    /// The game: sumo-ants, sumo-humans, you-shall-not-pass, kick-and-defend.
    #[arg(long)]
    pub game: String,
    /// The folder of bundles (e.g. onnx/sumo-ants): per name, its training
    /// seeds `<name>-s1`, `<name>-s2`, … or one bundle `<name>`.
    #[arg(long)]
    pub dir: PathBuf,
    /// Table 1's methods: the undefended one first, DMAT last. Each cell is
    /// the mean ± sd over the method's seeds.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "ppo,sappo,radial,dmat-h1"
    )]
    pub table1: Vec<String>,
    /// Table 2's victims, one per DMAT horizon.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "dmat-h0,dmat-h1,dmat-h3,dmat-h5"
    )]
    pub table2: Vec<String>,
    /// The clean self-play victim (before fine-tuning): the competence
    /// checks, and a reference row of Table 1.
    #[arg(long, default_value = "selfplay")]
    pub reference: String,
    /// The tables' columns (the paper's five attacks are required).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "clean,random,mad,rs,rs+mad,vdiff,fla,fla-consequence"
    )]
    pub attacks: Vec<String>,
    /// Episodes per cell of the tables, the competence checks and the detector.
    #[arg(long, default_value_t = 500)]
    pub episodes: usize,
    #[command(flatten)]
    pub budget: Budget,
    /// Horizon h of the `fla` column (the same for every victim).
    #[arg(long, default_value_t = 1)]
    pub fla_horizon: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: RAYON_NUM_THREADS when set, else all
    /// cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Methods played with the dynamics-residual filter defence (each
    /// method's first seed).
    #[arg(long, value_delimiter = ',', default_value = "ppo,dmat-h1")]
    pub detect: Vec<String>,
    /// The ε values of the attack-strength sweep.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.5,1.5,3,6",
        allow_hyphen_values = true
    )]
    pub sweep_eps: Vec<f32>,
    /// The sweep's attacks.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "random,mad,rs+mad,fla,fla-consequence"
    )]
    pub sweep_attacks: Vec<String>,
    /// The sweep's method (its first seed; also the blind control's source).
    #[arg(long, default_value = "ppo")]
    pub sweep_victim: String,
    /// Episodes per point of the sweep and of the blind control.
    #[arg(long, default_value_t = 100)]
    pub sweep_episodes: usize,
    /// A Markdown file included as the Notes section (what was checked and why).
    #[arg(long)]
    pub notes: Option<PathBuf>,
    /// Plays only these cells of the main table (Tables 1 and 2, the
    /// blind control among them) into results/cells/ and exits, writing
    /// nothing else: `LABEL:ATTACK`, comma-separated, LABEL a bundle
    /// folder (e.g. `ppo-s1`), ATTACK a column (e.g. `mad`, `blind`). A
    /// later `results` merges the parts and reuses the cells.
    #[arg(long, value_delimiter = ',', value_name = "LABEL:ATTACK")]
    pub only_cells: Vec<String>,
    /// With --only-cells: only episodes A..B of those cells, as part files
    /// (A a multiple of 8; B one too, or --episodes).
    #[arg(long, value_name = "A..B")]
    pub range: Option<String>,
    /// Where RESULTS.md and results/ go (default: --dir).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub play: PlayArgs,
    /// The global `--backend`.
    #[arg(skip)]
    pub backend: Backend,
}

/// The attack budget, the same options in every subcommand that attacks.
#[derive(Clone, Copy, Debug, Args)]
pub struct Budget {
    /// Attack budget ε, in units of the victim's obs_scale (l∞ ball).
    #[arg(long, default_value_t = 1.5, allow_hyphen_values = true)]
    pub eps: f32,
    /// PGD steps K of the gradient attacks.
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
}

#[derive(Debug, Args)]
#[command(args_override_self = true)]
pub struct AblateArgs {
    #[command(flatten)]
    pub table: TableArgs,
    /// The `fla` horizons h, comma-separated; each is one row.
    #[arg(long, value_delimiter = ',', default_value = "0,1,3,5")]
    pub horizons: Vec<usize>,
}

#[derive(Debug, Args)]
#[command(args_override_self = true)]
pub struct TraceArgs {
    /// The game: sumo-ants, sumo-humans, you-shall-not-pass, kick-and-defend.
    #[arg(long)]
    pub game: String,
    /// The victim bundle folder (it plays against its own bundle's attacker).
    #[arg(long)]
    pub victim: Option<PathBuf>,
    /// Writes a synthetic bundle into this folder and traces it (instead of --victim).
    #[arg(long, value_name = "DIR")]
    pub synthetic_bundles: Option<PathBuf>,
    /// The attack of the right-hand panel: random, mad, rs, rs+mad, vdiff, fla, fla-consequence.
    #[arg(long, default_value = "fla")]
    pub attack: String,
    #[command(flatten)]
    pub budget: Budget,
    /// Horizon h of `fla`; default: the bundle's trained horizon.
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Base seed: the episode is episode 0 of `table --seed S`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder for trace.png and trace.csv.
    #[arg(long, default_value = "target/dmat-run")]
    pub out: PathBuf,
    /// `attacker` or `victim`: that agent does nothing (as in `table --still`).
    #[arg(long)]
    pub still: Option<String>,
    #[command(flatten)]
    pub play: PlayArgs,
    /// The global `--backend`.
    #[arg(skip)]
    pub backend: Backend,
}

/// `dmat-run table`: the table's options, and the cell cache's.
#[derive(Debug, Args)]
#[command(args_override_self = true)]
pub struct TableCmd {
    #[command(flatten)]
    pub table: TableArgs,
    /// A cell cache (as `results` keeps in results/cells/): each (victim,
    /// attack) cell is read from DIR when its file there matches, else
    /// merged from part files there that tile it, else played and stored
    /// there. The table written is the same, byte for byte, as without it.
    #[arg(long, value_name = "DIR")]
    pub cells: Option<PathBuf>,
    /// Plays only episodes A..B of every cell into --cells as part files
    /// `<label>/<attack>.<A>-<B>.json` and writes no table: A a multiple
    /// of 8, B one too or --episodes, A < B <= --episodes. Parts that tile
    /// 0..--episodes are merged by a later `table --cells DIR`.
    #[arg(long, value_name = "A..B")]
    pub range: Option<String>,
}

#[derive(Debug, Args)]
#[command(args_override_self = true)]
pub struct TableArgs {
    /// The game: sumo-ants, sumo-humans, you-shall-not-pass, kick-and-defend.
    #[arg(long)]
    pub game: String,
    /// Victim bundle folders, comma-separated. Each victim (agent 1) plays
    /// against its own bundle's attacker (agent 0).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub victims: Vec<PathBuf>,
    /// Writes a synthetic bundle sized for the game (random networks) into
    /// this folder and evaluates it as one more victim: for trying the
    /// pipeline before trained bundles exist.
    #[arg(long, value_name = "DIR")]
    pub synthetic_bundles: Option<PathBuf>,
    /// Attacks, comma-separated: clean, random, mad, rs, rs+mad, vdiff, fla;
    /// and the control `blind` (not an attack: the victim plays with its
    /// opponent block held at its mean, so clean − blind is what seeing the
    /// opponent is worth), and `blind-attacker` (the same on the attacker:
    /// its view of the victim held at its mean). Clean play is always
    /// evaluated (it is the reference of the differences).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "clean,random,mad,rs,rs+mad,vdiff,fla,fla-consequence"
    )]
    pub attacks: Vec<String>,
    /// Episodes per victim and attack (the same seeded episodes for every attack).
    #[arg(long, default_value_t = 500)]
    pub episodes: usize,
    #[command(flatten)]
    pub budget: Budget,
    /// Horizon h of `fla`; default: each bundle's trained horizon (1 if it names none).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Base seed: episode k starts from a seed derived from it and k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder for table.csv, table.json, table.md and table.png.
    #[arg(long, default_value = "target/dmat-run")]
    pub out: PathBuf,
    /// Worker threads (default: RAYON_NUM_THREADS when set, else all
    /// cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// `attacker` or `victim`: that agent does nothing (zero actions), the
    /// do-nothing opponent that checks an agent is competent at all.
    #[arg(long)]
    pub still: Option<String>,
    #[command(flatten)]
    pub play: PlayArgs,
    /// The global `--backend`.
    #[arg(skip)]
    pub backend: Backend,
}

/// How the agents act and where episodes start, the same options in every
/// subcommand that plays.
#[derive(Clone, Debug, Args)]
pub struct PlayArgs {
    /// How actions are taken from the policies: `sample` (mean + σ·z with
    /// the bundle's log_std, as the original games' play script does),
    /// `mean` (deterministic; the shipped RESULTS.md were measured so), or
    /// per agent `attacker=MODE,victim=MODE`. Recorded in every output.
    #[arg(long, default_value = "sample")]
    pub actions: String,
    /// Start distribution of the episodes: `fixed` or `original`; default:
    /// each victim's bundle's own (bundle.json `starts`; `fixed` when it
    /// names none). Recorded in every output.
    #[arg(long)]
    pub starts: Option<String>,
}
