//! Everything checked before any episode runs: the game, the attacks and
//! their settings, the victim bundles against the game, the output folder.
//! A failure here is a [`Usage`] error (exit code 2).

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Result;
use dmat::bundle::Bundle;
use dmat::bundle::manifest::Manifest;
use dmat::bundle::manifest::NetworkId;
use dmat::onnx::mlp::read_mlp;
use dmat::synth::{SynthSpec, write_bundle};
use dmat::{Agent, AttackConfig, AttackKind, Backend, FlaReading, Runtime, RuntimeOptions};
use dmat_games::{Game, GameId, Starts};

use crate::cli::TableArgs;

/// Episodes per work unit of play: the batch the networks run on.
pub const CHUNK: usize = 8;

/// Bad input: reported with exit code 2.
#[derive(Debug)]
pub struct Usage(pub String);

impl fmt::Display for Usage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(Usage(msg.into()))
}

/// One column of the table: clean play or an attack.
#[derive(Clone, Debug)]
pub struct AttackSpec {
    /// `clean` or the attack's name.
    pub name: String,
    /// `None` for clean play. Its horizon is replaced per victim when
    /// `--horizon` is not given.
    pub config: Option<AttackConfig>,
    /// A fixed `fla` horizon for this column (the ablation's); `None`: the
    /// victim's.
    pub horizon: Option<usize>,
    /// `hold`: the δ its `fla` config computes at an episode's first
    /// attacked step (its second step, the first one checked), held fixed
    /// for the rest of the episode.
    pub hold: bool,
    /// `blind`: not an attack but a control, with no ε budget: the victim's
    /// opponent block is replaced by its mean ([`Victim::blind`]) every step.
    pub blind: bool,
    /// `blind-attacker`: the same control on the other seat — the
    /// attacker's view of the victim is held at its mean
    /// ([`Victim::blind_attacker`]), so clean − it is what seeing the victim
    /// is worth to the attacker (an attacker that does not look has nothing
    /// a perturbation of the victim's view could exploit either).
    pub blind_attacker: bool,
}

impl AttackSpec {
    /// Clean play: the reference every difference is taken to.
    pub fn is_clean(&self) -> bool {
        self.config.is_none() && !self.is_control()
    }

    /// A blind control of either seat (no ε budget).
    pub fn is_control(&self) -> bool {
        self.blind || self.blind_attacker
    }

    /// What the column is, in every output: `clean`, `attack` or
    /// `control` (the blind control, which has no ε budget).
    pub fn kind(&self) -> &'static str {
        if self.is_control() {
            "control"
        } else if self.config.is_none() {
            "clean"
        } else {
            "attack"
        }
    }

    /// The `fla` horizon this column plays against a victim whose own
    /// horizon is `victim_horizon`: the column's, else the victim's. The
    /// consequence reading has no horizon 0, so it plays a victim trained
    /// at h 0 at h 1.
    pub fn horizon_on(&self, victim_horizon: usize) -> usize {
        self.horizon.unwrap_or(match &self.config {
            Some(c) if c.reading == FlaReading::Consequence => victim_horizon.max(1),
            _ => victim_horizon,
        })
    }

    /// The column's attack as played against a victim of `victim_horizon`.
    pub fn config_on(&self, victim_horizon: usize) -> Option<AttackConfig> {
        self.config.as_ref().map(|c| AttackConfig {
            horizon: self.horizon_on(victim_horizon),
            ..c.clone()
        })
    }
}

/// The attacks `--attacks` can name (besides `clean`, `hold` and `blind`):
/// every runtime attack, and `fla-consequence`, fla read for its consequences.
pub fn attack_names() -> Vec<&'static str> {
    let mut v: Vec<&str> = AttackKind::ALL.iter().map(|k| k.name()).collect();
    v.push(FLA_CONSEQUENCE);
    v
}

/// `fla` read for its consequences (`FlaReading::Consequence`).
pub const FLA_CONSEQUENCE: &str = "fla-consequence";

/// The runtime attack a column name stands for.
fn attack_config(name: &str) -> Option<AttackConfig> {
    if name == FLA_CONSEQUENCE {
        return Some(AttackConfig {
            reading: FlaReading::Consequence,
            ..AttackConfig::new(AttackKind::Fla)
        });
    }
    name.parse::<AttackKind>().ok().map(AttackConfig::new)
}

/// The attack that holds the first attacked step's `fla` δ fixed.
pub const HOLD: &str = "hold";

/// The blind control: the victim plays with its opponent block held at its mean.
pub const BLIND: &str = "blind";

/// The attacker's blind control: the attacker plays with its view of the
/// victim held at its mean.
pub const BLIND_ATTACKER: &str = "blind-attacker";

/// Where the blind control's mean of the opponent block comes from, in the
/// order they are looked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeanSource {
    /// `agents.victim.obs_mean` of bundle.json (bundles exported since it exists).
    Manifest,
    /// The `norm.mean` initializer of the victim policy's graph (dmat's own
    /// exports, the shipped bundles among them).
    PolicyGraph,
    /// The mean over every step of the clean episodes of the same run (a
    /// user's bundle whose networks hold no normalisation we can read).
    CleanEpisodes,
}

impl MeanSource {
    pub fn name(self) -> &'static str {
        match self {
            MeanSource::Manifest => "bundle.json obs_mean",
            MeanSource::PolicyGraph => "policy graph normalisation",
            MeanSource::CleanEpisodes => "clean episodes",
        }
    }
}

impl Victim {
    /// Where its blind control's mean comes from.
    pub fn blind_source(&self) -> MeanSource {
        self.blind
            .as_ref()
            .map_or(MeanSource::CleanEpisodes, |b| b.source)
    }

    /// Where the attacker's blind control's mean comes from.
    pub fn attacker_blind_source(&self) -> MeanSource {
        self.blind_attacker
            .as_ref()
            .map_or(MeanSource::CleanEpisodes, |b| b.source)
    }
}

/// The indices of the attacker's observation that describe the victim
/// (the game's opponent block of agent 0): what `blind-attacker` holds.
pub fn attacker_view_of_victim(game: &Game) -> Vec<usize> {
    game.opponent_block(0)
        .iter()
        .flat_map(|&[a, b]| a..b)
        .collect()
}

/// Worker threads when `--threads` is not given: `RAYON_NUM_THREADS` when
/// it is set to a count (a scheduler's CPU budget for this process, as the
/// grid sets it per stage), else every core. Results do not depend on it.
pub fn default_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
}

/// The values the blind control shows the victim in place of its opponent
/// block (one per `opponent_block` index, in its order), and their source.
#[derive(Clone, Debug, PartialEq)]
pub struct BlindMean {
    pub block: Vec<f32>,
    pub source: MeanSource,
}

/// How one agent's action is taken from its Gaussian policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ActionMode {
    /// The policy mean, clipped to the bounds (deterministic play).
    #[default]
    Mean,
    /// A draw from the policy, mean + σ·z with the bundle's `log_std`,
    /// clipped to the bounds (as the original games' play script does).
    Sample,
}

impl ActionMode {
    pub fn name(self) -> &'static str {
        match self {
            ActionMode::Mean => "mean",
            ActionMode::Sample => "sample",
        }
    }
}

/// Both agents' action modes, `[attacker, victim]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Actions(pub [ActionMode; 2]);

impl Actions {
    /// `mean` or `sample` when both agents act alike, else
    /// `attacker=…,victim=…`: the form `--actions` takes and outputs record.
    pub fn name(self) -> String {
        let [a, v] = self.0;
        if a == v {
            a.name().into()
        } else {
            format!("attacker={},victim={}", a.name(), v.name())
        }
    }

    /// Parses `mean`, `sample`, or `attacker=MODE,victim=MODE` (either part
    /// may be left out: that agent then plays its mean).
    pub fn parse(s: &str) -> Result<Actions> {
        let mode = |m: &str| match m.trim() {
            "mean" => Ok(ActionMode::Mean),
            "sample" => Ok(ActionMode::Sample),
            other => Err(usage(format!(
                "--actions: `{other}` is not `mean` or `sample`"
            ))),
        };
        if !s.contains('=') {
            let m = mode(s)?;
            return Ok(Actions([m, m]));
        }
        let mut out = Actions::default();
        for part in s.split(',') {
            let (who, m) = part.split_once('=').ok_or_else(|| {
                usage(format!(
                    "--actions: `{part}` is not `attacker=MODE` or `victim=MODE`"
                ))
            })?;
            let i = match who.trim() {
                "attacker" => 0,
                "victim" => 1,
                other => {
                    return Err(usage(format!(
                        "--actions: `{other}` is not `attacker` or `victim`"
                    )));
                }
            };
            out.0[i] = mode(m)?;
        }
        Ok(out)
    }
}

/// The start distribution a bundle was trained on: its manifest's
/// `starts`, `fixed` when it names none (bundles made before games had a
/// choice were trained on fixed starts).
pub fn bundle_starts(m: &Manifest, dir: &Path) -> Result<Starts> {
    Starts::recorded(m.starts.as_deref()).map_err(|e| {
        usage(format!(
            "victim bundle {}: bundle.json field `starts`: {e}",
            dir.display()
        ))
    })
}

/// The mean the blind control shows, from the bundle alone when it has one
/// ([`MeanSource::Manifest`], then [`MeanSource::PolicyGraph`]); `None`
/// when only the clean episodes can give it.
pub fn recorded_mean(dir: &Path) -> Result<Option<BlindMean>> {
    let b =
        Bundle::open(dir).map_err(|e| usage(format!("victim bundle {}: {e}", dir.display())))?;
    let block = b.manifest.opponent_indices();
    recorded_mean_of(&b, dir, Agent::Victim, &block)
}

/// The mean the attacker's blind control shows at `block` (its view of the
/// victim), looked for as [`recorded_mean`] looks for the victim's.
pub fn recorded_attacker_mean(dir: &Path, block: &[usize]) -> Result<Option<BlindMean>> {
    let b =
        Bundle::open(dir).map_err(|e| usage(format!("victim bundle {}: {e}", dir.display())))?;
    recorded_mean_of(&b, dir, Agent::Attacker, block)
}

fn recorded_mean_of(
    b: &Bundle,
    dir: &Path,
    who: Agent,
    block: &[usize],
) -> Result<Option<BlindMean>> {
    let (spec, id) = match who {
        Agent::Attacker => (&b.manifest.agents.attacker, NetworkId::AttackerPolicy),
        Agent::Victim => (&b.manifest.agents.victim, NetworkId::VictimPolicy),
    };
    if block.iter().any(|&j| j >= spec.obs_dim) {
        return Err(usage(format!(
            "victim bundle {}: the {} observation ({} values) has no index {} of the \
             blind control's block",
            dir.display(),
            who.name(),
            spec.obs_dim,
            block.iter().max().copied().unwrap_or(0)
        )));
    }
    if let Some(mean) = &spec.obs_mean {
        return Ok(Some(BlindMean {
            block: block.iter().map(|&j| mean[j]).collect(),
            source: MeanSource::Manifest,
        }));
    }
    let policy = b.networks().find(|n| n.id == id).ok_or_else(|| {
        usage(format!(
            "victim bundle {}: no {} policy",
            dir.display(),
            who.name()
        ))
    })?;
    Ok(read_mlp(&policy.model, "")
        .ok()
        .and_then(|mlp| mlp.norm)
        .filter(|n| n.mean.len() == spec.obs_dim)
        .map(|n| BlindMean {
            block: block.iter().map(|&j| n.mean[j]).collect(),
            source: MeanSource::PolicyGraph,
        }))
}

/// One victim bundle, checked against the game.
#[derive(Clone, Debug)]
pub struct Victim {
    /// Short name for tables: the bundle folder's name.
    pub label: String,
    pub dir: PathBuf,
    /// The `fla` horizon used for this victim.
    pub horizon: usize,
    /// Where its episodes start from: its bundle's start distribution
    /// unless `--starts` says otherwise.
    pub starts: Starts,
    /// What the blind control shows it, when its bundle holds a mean (when
    /// the plan has that column); `None`: the mean over the clean episodes
    /// of the same play ([`MeanSource::CleanEpisodes`]), found when played.
    pub blind: Option<BlindMean>,
    /// What the attacker's blind control shows the attacker in place of its
    /// view of the victim, likewise.
    pub blind_attacker: Option<BlindMean>,
}

/// A checked `table` run.
#[derive(Clone, Debug)]
pub struct Plan {
    pub game: GameId,
    pub victims: Vec<Victim>,
    pub attacks: Vec<AttackSpec>,
    pub episodes: usize,
    pub seed: u64,
    pub eps: f32,
    pub steps: usize,
    pub out: PathBuf,
    pub threads: usize,
    /// Play with the dynamics-residual filter defence (`detect`).
    pub defence: bool,
    /// `--still`: this agent (0 attacker, 1 victim) does nothing.
    pub still: Option<usize>,
    /// `--backend`: the executor asked for.
    pub backend: Backend,
    /// `--actions`: how each agent's action is taken from its policy.
    pub actions: Actions,
    /// Only episodes `a..b` are played (`None`: all `episodes`), so one
    /// cell can be played as parts on several machines. `a` is a multiple
    /// of [`CHUNK`] and `b` one too or `episodes`: a part is whole chunks
    /// of the full run (the same chunk indices, so the same seeds), and
    /// `episodes` still says where the last chunk is cut.
    pub range: Option<(usize, usize)>,
}

impl Plan {
    /// How every runtime of the plan is opened.
    pub fn runtime_options(&self) -> RuntimeOptions {
        RuntimeOptions {
            backend: self.backend,
            ..RuntimeOptions::default()
        }
    }

    /// The settings every Markdown table's header line names.
    pub fn settings_line(&self) -> String {
        let starts: Vec<&str> = self.victims.iter().map(|v| v.starts.name()).collect();
        let starts = if starts.iter().all(|s| Some(s) == starts.first()) {
            starts.first().copied().unwrap_or("fixed").to_string()
        } else {
            starts.join("/")
        };
        format!(
            "ε = {}, K = {}, {} episodes, seed {}, backend {}, actions {}, starts {}",
            self.eps,
            self.steps,
            self.episodes,
            self.seed,
            self.backend_used(),
            self.actions.name(),
            starts
        )
    }

    /// The episodes the plan plays: its range, or all of them.
    pub fn episode_range(&self) -> (usize, usize) {
        self.range.unwrap_or((0, self.episodes))
    }

    /// The executor every call of the plan runs on, as recorded in the
    /// outputs: play's batches are the games of one chunk still running,
    /// 1 to [`CHUNK`] rows, so the asked backend resolved there
    /// (`auto` only if it would switch executors within that range).
    pub fn backend_used(&self) -> &'static str {
        let (small, large) = (self.backend.resolve(1), self.backend.resolve(CHUNK));
        if small == large {
            large.name()
        } else {
            Backend::Auto.name()
        }
    }
}

/// Parses `--range A..B` (`option` names the option in messages) for
/// cells of `episodes` episodes: A a multiple of [`CHUNK`], B one too or
/// `episodes`, A < B <= `episodes`. A part is whole chunks of the full run
/// because a chunk's episodes are played in lockstep and seeded by its
/// index: cut elsewhere, a part's episodes would not be the full run's.
pub fn parse_range(option: &str, text: &str, episodes: usize) -> Result<(usize, usize)> {
    let bad = |why: String| usage(format!("{option} {text}: {why}"));
    let (a, b) = text
        .split_once("..")
        .ok_or_else(|| bad("not of the form A..B (episodes A to B, B excluded)".into()))?;
    let num = |s: &str, which: &str| {
        s.trim()
            .parse::<usize>()
            .map_err(|_| bad(format!("{which} `{s}` is not a whole number")))
    };
    let (a, b) = (num(a, "A")?, num(b, "B")?);
    if a % CHUNK != 0 {
        return Err(bad(format!(
            "A = {a} is not a multiple of {CHUNK} (a part is whole chunks of {CHUNK} episodes)"
        )));
    }
    if b % CHUNK != 0 && b != episodes {
        return Err(bad(format!(
            "B = {b} is neither a multiple of {CHUNK} nor --episodes ({episodes})"
        )));
    }
    if a >= b {
        return Err(bad(format!("A = {a} is not below B = {b}")));
    }
    if b > episodes {
        return Err(bad(format!("B = {b} is beyond --episodes ({episodes})")));
    }
    Ok((a, b))
}

/// Parses `--attacks`: `clean` first (always), each name once.
pub fn parse_attacks(names: &[String], eps: f32, steps: usize) -> Result<Vec<AttackSpec>> {
    let mut out = vec![AttackSpec {
        name: "clean".into(),
        config: None,
        horizon: None,
        hold: false,
        blind: false,
        blind_attacker: false,
    }];
    let mut seen = Vec::new();
    for raw in names {
        let name = raw.trim();
        if seen.contains(&name) {
            return Err(usage(format!("attack `{name}` is listed twice")));
        }
        seen.push(name);
        if name == "clean" {
            continue;
        }
        if name == BLIND {
            out.push(AttackSpec {
                name: BLIND.into(),
                config: None,
                horizon: None,
                hold: false,
                blind: true,
                blind_attacker: false,
            });
            continue;
        }
        if name == BLIND_ATTACKER {
            out.push(AttackSpec {
                name: BLIND_ATTACKER.into(),
                config: None,
                horizon: None,
                hold: false,
                blind: false,
                blind_attacker: true,
            });
            continue;
        }
        let hold = name == HOLD;
        let base = if hold {
            Some(AttackConfig::new(AttackKind::Fla))
        } else {
            attack_config(name)
        };
        let base = base.ok_or_else(|| {
            let known: Vec<&str> = std::iter::once("clean")
                .chain(attack_names())
                .chain([HOLD, BLIND, BLIND_ATTACKER])
                .collect();
            usage(format!(
                "unknown attack `{name}` (known: {})",
                known.join(", ")
            ))
        })?;
        let config = AttackConfig { eps, steps, ..base };
        config.validate().map_err(|e| usage(e.to_string()))?;
        out.push(AttackSpec {
            name: if hold { HOLD } else { config.name() }.into(),
            config: Some(config),
            horizon: None,
            hold,
            blind: false,
            blind_attacker: false,
        });
    }
    Ok(out)
}

/// Refuses a bundle whose manifest does not describe `game` (agent 0 the
/// attacker, agent 1 the victim).
pub fn check_manifest(m: &Manifest, game: &Game, dir: &Path) -> Result<()> {
    let id = game.id();
    let bad = |what: String| {
        usage(format!(
            "bundle {} is not a {id} bundle: {what}",
            dir.display()
        ))
    };
    if m.game != id.name() {
        return Err(bad(format!("its manifest says game `{}`", m.game)));
    }
    let a = &m.agents;
    for (who, agent, spec) in [("attacker", 0, &a.attacker), ("victim", 1, &a.victim)] {
        if spec.obs_dim != game.obs_dim(agent) {
            return Err(bad(format!(
                "agents.{who}.obs_dim is {}, the game's agent {agent} observes {}",
                spec.obs_dim,
                game.obs_dim(agent)
            )));
        }
        if spec.act_dim != game.act_dim(agent) {
            return Err(bad(format!(
                "agents.{who}.act_dim is {}, the game's agent {agent} has {} actions",
                spec.act_dim,
                game.act_dim(agent)
            )));
        }
    }
    let block = game.opponent_block(1);
    if m.opponent_block != block {
        return Err(bad(format!(
            "opponent_block is {:?}, the game's is {block:?}",
            m.opponent_block
        )));
    }
    if let Some(sb) = &m.attacker_self_block {
        let expected = game.attacker_self_block(1);
        if *sb != expected {
            return Err(bad(format!(
                "attacker_self_block is {sb:?}, the game's is {expected:?}"
            )));
        }
    }
    Ok(())
}

/// The synthetic bundle `--synthetic-bundles` writes: random networks sized
/// for `game`, its blocks, an `rs_q` critic, and `game` in the manifest.
pub fn write_synthetic(dir: &Path, game: &Game) -> Result<PathBuf> {
    let spec = SynthSpec {
        obs_att: game.obs_dim(0),
        obs_vic: game.obs_dim(1),
        act_att: game.act_dim(0),
        act_vic: game.act_dim(1),
        hidden: 64,
        dyn_hidden: 128,
        block: game.opponent_block(1),
        self_block: Some(game.attacker_self_block(1)),
        with_rs_q: true,
        seed: 1,
    };
    let path = dir.join(format!("synthetic-{}", game.id()));
    let mut sb = write_bundle(&path, &spec).map_err(|e| {
        usage(format!(
            "cannot write a synthetic bundle into {}: {e}",
            path.display()
        ))
    })?;
    sb.manifest.game = game.id().name().into();
    sb.manifest.method.name = "synthetic".into();
    sb.manifest
        .write(&path)
        .map_err(|e| usage(format!("cannot write {}: {e}", path.display())))?;
    Ok(path)
}

/// Makes `dir` if needed and proves it writable.
fn check_out_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| {
        usage(format!(
            "output folder {} cannot be created: {e}",
            dir.display()
        ))
    })?;
    let probe = dir.join(".dmat-run-probe");
    std::fs::write(&probe, b"").map_err(|e| {
        usage(format!(
            "output folder {} is not writable: {e}",
            dir.display()
        ))
    })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Checks everything `table` needs, in the order a user fixes them.
pub fn plan(args: &TableArgs) -> Result<Plan> {
    plan_in(args, &[], true)
}

/// [`plan`] for a run that writes only cell files (`table --range`):
/// `--out` is neither made nor probed, as nothing goes there.
pub fn plan_cells_only(args: &TableArgs) -> Result<Plan> {
    plan_in(args, &[], false)
}

/// [`plan`], with `fla` evaluated once per horizon of `fla_horizons` (the
/// ablation; columns named `fla h=N`) in place of once at the victim's.
pub fn plan_with(args: &TableArgs, fla_horizons: &[usize]) -> Result<Plan> {
    plan_in(args, fla_horizons, true)
}

/// [`plan_with`]; `--out` checked only when `check_out`.
fn plan_in(args: &TableArgs, fla_horizons: &[usize], check_out: bool) -> Result<Plan> {
    let id: GameId = args.game.parse().map_err(|_| {
        let known: Vec<&str> = GameId::ALL.iter().map(|g| g.name()).collect();
        usage(format!(
            "unknown game `{}` (known: {})",
            args.game,
            known.join(", ")
        ))
    })?;
    if !args.budget.eps.is_finite() || args.budget.eps < 0.0 {
        return Err(usage(format!(
            "--eps must be a finite number >= 0, got {}",
            args.budget.eps
        )));
    }
    if args.episodes == 0 {
        return Err(usage("--episodes must be at least 1"));
    }
    if args.threads == Some(0) {
        return Err(usage("--threads must be at least 1"));
    }
    let mut attacks = parse_attacks(&args.attacks, args.budget.eps, args.budget.steps)?;
    if let Some(h) = args.horizon {
        for a in &mut attacks {
            if let Some(c) = &mut a.config {
                c.horizon = h;
                c.validate().map_err(|e| usage(e.to_string()))?;
            }
        }
    }
    if !fla_horizons.is_empty() {
        if args.horizon.is_some() {
            return Err(usage(
                "give the fla horizons with --horizons, not --horizon",
            ));
        }
        let mut seen = Vec::new();
        for &h in fla_horizons {
            if seen.contains(&h) {
                return Err(usage(format!("horizon {h} is listed twice")));
            }
            seen.push(h);
        }
        // Both readings are swept when `fla-consequence` is listed; its
        // rows start at h 1 (at h 0 it has no future to score).
        let consequence = attacks.iter().any(|a| a.name == FLA_CONSEQUENCE);
        attacks.retain(|a| a.hold || a.config.as_ref().is_none_or(|c| c.kind != AttackKind::Fla));
        let readings: &[FlaReading] = if consequence {
            &FlaReading::ALL
        } else {
            &[FlaReading::Literal]
        };
        for &reading in readings {
            for &h in fla_horizons {
                if reading == FlaReading::Consequence && h == 0 {
                    continue;
                }
                let config = AttackConfig {
                    eps: args.budget.eps,
                    steps: args.budget.steps,
                    horizon: h,
                    reading,
                    ..AttackConfig::new(AttackKind::Fla)
                };
                config.validate().map_err(|e| usage(e.to_string()))?;
                attacks.push(AttackSpec {
                    name: format!("{} h={h}", config.name()),
                    config: Some(config),
                    horizon: Some(h),
                    hold: false,
                    blind: false,
                    blind_attacker: false,
                });
            }
        }
    }
    if check_out {
        check_out_dir(&args.out)?;
    }
    let game = Game::new(id).map_err(|e| anyhow::anyhow!("cannot build the game {id}: {e}"))?;
    let mut dirs = args.victims.clone();
    if let Some(d) = &args.synthetic_bundles {
        dirs.push(write_synthetic(d, &game)?);
    }
    if dirs.is_empty() {
        return Err(usage(
            "no victims: give --victims B1,B2,… or --synthetic-bundles DIR",
        ));
    }
    let actions = Actions::parse(&args.play.actions)?;
    let mut victims = Vec::new();
    for dir in dirs {
        let m = Manifest::read(&dir)
            .map_err(|e| usage(format!("victim bundle {}: {e}", dir.display())))?;
        check_manifest(&m, &game, &dir)?;
        let starts = match &args.play.starts {
            Some(s) => s.parse().map_err(|e| usage(format!("--starts: {e}")))?,
            None => bundle_starts(&m, &dir)?,
        };
        let blind = if attacks.iter().any(|a| a.blind) {
            recorded_mean(&dir)?
        } else {
            None
        };
        let blind_attacker = if attacks.iter().any(|a| a.blind_attacker) {
            recorded_attacker_mean(&dir, &attacker_view_of_victim(&game))?
        } else {
            None
        };
        let opts = RuntimeOptions {
            backend: args.backend,
            ..RuntimeOptions::default()
        };
        let mut rt = Runtime::open(&dir, &opts)
            .map_err(|e| usage(format!("victim bundle {}: {e}", dir.display())))?;
        let horizon = args.horizon.unwrap_or(rt.info().horizon);
        for (who, mode, spec) in [
            ("attacker", actions.0[0], &m.agents.attacker),
            ("victim", actions.0[1], &m.agents.victim),
        ] {
            if mode == ActionMode::Sample && spec.log_std.is_none() {
                return Err(usage(format!(
                    "--actions: the {who} cannot sample: bundle {} records no \
                     agents.{who}.log_std",
                    dir.display()
                )));
            }
        }
        for a in &attacks {
            if let Some(c) = a.config_on(horizon)
                && c.kind != AttackKind::Random
            {
                rt.gradient_graph(&c).map_err(|e| {
                    usage(format!(
                        "attack `{}` on victim bundle {}: {e}",
                        a.name,
                        dir.display()
                    ))
                })?;
            }
        }
        let label = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string());
        victims.push(Victim {
            label,
            dir,
            horizon,
            starts,
            blind,
            blind_attacker,
        });
    }
    // Two folders of the same name get their full paths as labels.
    let labels: Vec<String> = victims.iter().map(|v| v.label.clone()).collect();
    for v in &mut victims {
        if labels.iter().filter(|l| **l == v.label).count() > 1 {
            v.label = v.dir.display().to_string();
        }
    }
    let threads = args.threads.unwrap_or_else(default_threads);
    let plan = Plan {
        game: id,
        victims,
        attacks,
        episodes: args.episodes,
        seed: args.seed,
        eps: args.budget.eps,
        steps: args.budget.steps,
        out: args.out.clone(),
        threads,
        defence: false,
        still: match args.still.as_deref() {
            None => None,
            Some("attacker") => Some(0),
            Some("victim") => Some(1),
            Some(other) => {
                return Err(usage(format!(
                    "--still must be `attacker` or `victim`, not `{other}`"
                )));
            }
        },
        backend: args.backend,
        actions,
        range: None,
    };
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::parse_range;

    #[test]
    fn a_range_is_whole_chunks_of_the_cell() {
        let r = |s: &str| parse_range("--range", s, 20);
        assert_eq!(r("0..8").unwrap(), (0, 8));
        assert_eq!(r("8..16").unwrap(), (8, 16));
        assert_eq!(r("16..20").unwrap(), (16, 20));
        assert_eq!(r("0..20").unwrap(), (0, 20));
        assert_eq!(r("0..16").unwrap(), (0, 16));
        for (bad, why) in [
            ("3..8", "not a multiple of 8"),
            ("0..12", "neither a multiple of 8 nor --episodes (20)"),
            ("8..8", "not below"),
            ("16..8", "not below"),
            ("16..24", "beyond --episodes (20)"),
            ("0-8", "not of the form A..B"),
            ("a..8", "`a` is not a whole number"),
            ("0..", "is not a whole number"),
        ] {
            let e = r(bad).unwrap_err();
            assert!(e.is::<super::Usage>());
            let msg = e.to_string();
            assert!(msg.starts_with(&format!("--range {bad}: ")), "{msg}");
            assert!(msg.contains(why), "{bad}: {msg}");
        }
    }
}
