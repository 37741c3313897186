//! A self-play run folder: the settings and state its checkpoint records,
//! its files, its agents with their optimisers, and reading it back.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use dmat_games::{Game, GameId, Starts, episode_seed};

use crate::adam::Adam;
use crate::agent::AgentNets;
use crate::backend::RunBackend;
use crate::checkpoint;
use crate::error::{Result, TrainError};
use crate::ppo::PpoConfig;
use crate::rollout::Shaping;
use crate::run::RunState;

/// Everything that fixes a self-play run's numbers (a resumed run must
/// have the same; only the number of iterations may grow).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelfplaySettings {
    pub game: String,
    /// Where the bodies start in every episode of the run (the game's
    /// [`Starts`], written as its name). Every run that builds on this one
    /// (dynamics, hardening, Robust Sarsa, export) plays these starts too.
    /// Absent in the states of runs made before the choice existed: they
    /// trained on the fixed starts, which is what they resume and replay.
    #[serde(default = "fixed_starts", with = "starts_name")]
    pub starts: Starts,
    pub seed: u64,
    /// Episodes per agent per iteration.
    pub episodes: usize,
    pub max_steps: usize,
    /// Iterations over which the dense reward's weight falls from 1 to 0.
    pub anneal_iterations: usize,
    pub sparse_scale: f64,
    /// How the dense reward is composed (see [`Shaping`]): both seats',
    /// or the attacker's where `victim_shaping` is set.
    pub shaping: Shaping,
    /// The victim's own shaping, where the two seats are paid for
    /// different things (the runner for going, the blocker for stopping
    /// it, in You Shall Not Pass's self-play).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub victim_shaping: Option<Shaping>,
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
    /// A self-play run whose final victim replaces `init_from`'s: the
    /// staged humanoid games train each body its skill in a run of its own
    /// (the runner's walk, the blocker's stand) and bring the two together
    /// for the next stage. Its history's env steps and wall time count
    /// too; a run both sources grew from counts once
    /// ([`crate::runs::lineage`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_victim_from: Option<PathBuf>,
    /// Which sides learn (agent 0, agent 1): a staged humanoid run trains
    /// one body a skill (the runner's walk, the blocker's stand) against a
    /// fixed other side, whose batch is then not played at all.
    #[serde(default = "both", skip_serializing_if = "is_both")]
    pub learners: [bool; 2],
    /// The fresh policies' log-std (default [`crate::agent::INIT_LOG_STD`]):
    /// humanoids need a small initial action noise (σ ≈ 0.14 in published
    /// Humanoid PPO settings), or every early episode is a flailing fall.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_log_std: Option<f64>,
    /// The sumo ring curriculum of the original games' training: at
    /// iteration k the largest ring drawn is `min(R_max, R_min + 0.1·e^{g·k})`
    /// ([`SelfplaySettings::ring_max`]). A small ring is one a learner can
    /// push a standing opponent out of; in the game's full range it has to
    /// find the opponent and walk it metres first. None: the full range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ring_growth: Option<f64>,
    /// The sumo ring curriculum by competence instead of by the clock: the
    /// largest ring starts at `R_min + 0.1` and grows by a step whenever
    /// every learner has beaten its do-nothing opponents in a share of
    /// their episodes over a window of iterations
    /// ([`RingAdapt::next`]). The clock's schedule grows the ring at the
    /// same pace whether the learners keep up or not; against standing
    /// opponents they won half their episodes in the smallest ring and a
    /// fifth in the one the clock had reached by then.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ring_adapt: Option<RingAdapt>,
    /// Hidden widths of both agents' policies and values. None: the start
    /// point's (`init_from`), or [`crate::agent::HIDDEN`] for fresh agents.
    /// Wider than the start point's, its agents are widened keeping what
    /// they compute ([`AgentNets::widened`]): the paper's 64 × 64 must turn
    /// where the opponent is, seen from the ant's own heading, into a gait,
    /// a product of the orientation and the positions (the originals' sumo
    /// policies were 128 × 128 LSTMs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hidden: Option<Vec<usize>>,
    /// Opponents are drawn from the last this-many snapshots only (and the
    /// current networks), and snapshot files that leave that pool are
    /// deleted. None: every snapshot ever taken, all kept. An unbounded
    /// pool grows with the run, so a contest of thousands of iterations
    /// cannot commit what its resume needs; a bounded one can, whole.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pool_recent: Option<usize>,
    pub ppo: PpoConfig,
}

/// [`SelfplaySettings::ring_adapt`]'s rule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RingAdapt {
    /// The win share against do-nothing opponents each learner must reach.
    pub threshold: f64,
    /// How much the largest ring grows (metres) when they do.
    pub step: f64,
    /// Over this many iterations (a window starts afresh after each growth).
    pub window: usize,
}

impl RingAdapt {
    /// The cap after an iteration: `cap`, grown by `step` up to `hi` when
    /// the last `window` iterations of `history` hold at least one
    /// do-nothing episode of every learner and each learner won at least
    /// `threshold` of its own; then the history restarts. Each history
    /// entry is one iteration's `[(wins, episodes) of agent 0, of agent 1]`
    /// against do-nothing opponents (learners that do not learn have none
    /// and are not asked).
    pub fn next(&self, cap: f64, hi: f64, history: &mut Vec<[[usize; 2]; 2]>) -> f64 {
        if history.len() > self.window {
            history.drain(..history.len() - self.window);
        }
        if history.len() < self.window || cap >= hi {
            return cap;
        }
        let mut asked = 0;
        for a in 0..2 {
            let (w, n) = history
                .iter()
                .fold((0, 0), |(w, n), h| (w + h[a][0], n + h[a][1]));
            if n > 0 {
                asked += 1;
                if (w as f64) < self.threshold * n as f64 {
                    return cap;
                }
            }
        }
        if asked == 0 {
            return cap;
        }
        history.clear();
        (cap + self.step).min(hi)
    }
}

fn fixed_starts() -> Starts {
    Starts::Fixed
}

/// [`Starts`] as its name in `state.json` (`"fixed"`, `"original"`).
mod starts_name {
    use super::*;

    pub fn serialize<S: Serializer>(s: &Starts, ser: S) -> std::result::Result<S::Ok, S::Error> {
        ser.serialize_str(s.name())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Starts, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

fn both() -> [bool; 2] {
    [true, true]
}

fn is_both(l: &[bool; 2]) -> bool {
    *l == [true, true]
}

impl SelfplaySettings {
    /// The cap on the sumo ring radius of iteration `k` (0-based) under
    /// [`SelfplaySettings::ring_growth`], none without a curriculum or a
    /// ring. gym_compete: `R_MIN + 0.1·exp(0.001·k)`, capped at `R_MAX`.
    pub fn ring_max(&self, k: usize) -> Option<f64> {
        let g = self.ring_growth?;
        let id: GameId = self.game.parse().ok()?;
        let (lo, hi) = id.ring_range()?;
        Some((lo + 0.1 * (g * k as f64).exp()).min(hi))
    }

    /// The defaults for `game` (its default starts, [`GameId::default_starts`]).
    pub fn new(game: GameId, seed: u64) -> SelfplaySettings {
        SelfplaySettings {
            game: game.name().into(),
            starts: game.default_starts(),
            seed,
            episodes: 16,
            max_steps: dmat_games::MAX_STEPS,
            anneal_iterations: 200,
            sparse_scale: 0.01,
            shaping: Shaping {
                survive: 2.0,
                ..Shaping::GAME
            },
            victim_shaping: None,
            snapshot_every: 10,
            still_opponents: 0.0,
            still_dense_weight: None,
            init_from: None,
            init_victim_from: None,
            learners: both(),
            init_log_std: None,
            ring_growth: None,
            ring_adapt: None,
            hidden: None,
            pool_recent: None,
            ppo: PpoConfig::default(),
        }
    }

    /// The first cap of [`SelfplaySettings::ring_adapt`] (`R_min + 0.1`,
    /// where the clock's schedule starts too), and the game's `R_max`.
    pub fn ring_adapt_range(&self) -> Option<(f64, f64)> {
        self.ring_adapt?;
        let id: GameId = self.game.parse().ok()?;
        let (lo, hi) = id.ring_range()?;
        Some(((lo + 0.1).min(hi), hi))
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
        if self.init_victim_from.is_some() && self.init_from.is_none() {
            return Err(TrainError::invalid(
                "--init-victim-from",
                "needs --init-from (the run whose attacker starts this one)",
            ));
        }
        if self.pool_recent == Some(0) {
            return Err(TrainError::invalid(
                "--pool-recent",
                "must be at least 1 (a pool of no snapshots is the current opponent only)",
            ));
        }
        if self.learners == [false, false] {
            return Err(TrainError::invalid(
                "--learners",
                "at least one side must learn",
            ));
        }
        if let Some(h) = &self.hidden {
            let (layers, width) = crate::agent::MAX_HIDDEN;
            if h.is_empty() || h.len() > layers || h.iter().any(|&w| w == 0 || w > width) {
                return Err(TrainError::invalid(
                    "--hidden",
                    format!("{h:?}: 1 to {layers} layers of 1 to {width} units"),
                ));
            }
        }
        if let Some(a) = self.ring_adapt {
            if self.ring_growth.is_some() {
                return Err(TrainError::invalid(
                    "--ring-adapt",
                    "the ring grows by competence or by --ring-growth's clock, not both",
                ));
            }
            if !(0.0..=1.0).contains(&a.threshold) {
                return Err(TrainError::invalid(
                    "--ring-adapt",
                    format!("{}: must be a win share in [0, 1]", a.threshold),
                ));
            }
            if !(a.step.is_finite() && a.step > 0.0) {
                return Err(TrainError::invalid(
                    "--ring-adapt-step",
                    format!("{}: must be a finite number > 0", a.step),
                ));
            }
            if a.window == 0 {
                return Err(TrainError::invalid(
                    "--ring-adapt-window",
                    "must be at least 1",
                ));
            }
            if self.still_opponents == 0.0 {
                return Err(TrainError::invalid(
                    "--ring-adapt",
                    "grows on the wins against do-nothing opponents: needs --still-opponents > 0",
                ));
            }
            if id.ring_range().is_none() {
                return Err(TrainError::invalid(
                    "--ring-adapt",
                    format!("{} has no ring (only the sumo games do)", id.name()),
                ));
            }
        }
        if let Some(g) = self.ring_growth {
            if !(g.is_finite() && g >= 0.0) {
                return Err(TrainError::invalid(
                    "--ring-growth",
                    format!("{g}: must be a finite number >= 0"),
                ));
            }
            if id.ring_range().is_none() {
                return Err(TrainError::invalid(
                    "--ring-growth",
                    format!("{} has no ring (only the sumo games do)", id.name()),
                ));
            }
        }
        if self
            .init_log_std
            .is_some_and(|l| !(l.is_finite() && (-10.0..=2.0).contains(&l)))
        {
            return Err(TrainError::invalid(
                "--init-log-std",
                "must be a finite number in [-10, 2]",
            ));
        }
        check_shaping(&self.shaping, "--")?;
        if let Some(v) = &self.victim_shaping {
            check_shaping(v, "--victim-shaping ")?;
        }
        self.ppo.check()?;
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
        if !(self.sparse_scale.is_finite() && self.sparse_scale >= 0.0) {
            return Err(TrainError::invalid(
                "--sparse-scale",
                "must be a finite number >= 0",
            ));
        }
        Ok(id)
    }

    /// A game of this run: its game with its starts (validated first).
    pub fn new_game(&self) -> Result<Game> {
        Ok(Game::new(self.validate()?)?.with_starts(self.starts))
    }

    /// Each seat's shaping.
    pub fn shapings(&self) -> [Shaping; 2] {
        [self.shaping, self.victim_shaping.unwrap_or(self.shaping)]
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
    /// The bundle this run was imported from (`dmat-train import --bundle`),
    /// if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imported_from: Option<PathBuf>,
    /// The snapshot iterations (attacker, victim) of the self-play run this
    /// run was imported from (`dmat-train import --run`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imported_snapshots: Option<[usize; 2]>,
    /// Whether the imported victim is the source's attacker carried to seat
    /// 1 by the game's seat mirror (`dmat-train import --mirror-victim`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub victim_seat_mirrored: bool,
    /// The executor every rollout of this run ran on ([`RunBackend`]);
    /// absent (ONNX Runtime) in states written before it was recorded.
    #[serde(default = "RunBackend::legacy")]
    pub backend: RunBackend,
    /// Under [`SelfplaySettings::ring_adapt`]: the largest ring now, the
    /// iterations since it last grew (their do-nothing wins and episodes
    /// per learner), and each growth as (iteration, new cap).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ring: Option<RingState>,
    /// The iterations `init_from`'s and `init_victim_from`'s runs were at
    /// when this run took their agents (0 without a victim source): a start
    /// point may train on afterwards, and this run's history counts it only
    /// up to there. Absent in runs made before it was recorded (their
    /// start points as they are).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_iterations: Option<[usize; 2]>,
}

/// Where [`SelfplaySettings::ring_adapt`]'s curriculum stands.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RingState {
    pub cap: f64,
    pub history: Vec<[[usize; 2]; 2]>,
    pub grown: Vec<(usize, f64)>,
}

pub(crate) fn selfplay_kind() -> String {
    "selfplay".into()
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
    pub(crate) fn rollout(&self, k: usize) -> PathBuf {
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
        Trainee::with_log_std(game, seed, lr, None)
    }

    /// [`Trainee::new`] with the policies' initial log-std set (`None`:
    /// the default).
    pub fn with_log_std(game: &Game, seed: u64, lr: f64, log_std: Option<f64>) -> Trainee {
        Trainee::fresh(game, seed, lr, log_std, &crate::agent::HIDDEN)
    }

    /// [`Trainee::with_log_std`] with hidden layers of widths `hidden`.
    pub fn fresh(
        game: &Game,
        seed: u64,
        lr: f64,
        log_std: Option<f64>,
        hidden: &[usize],
    ) -> Trainee {
        let agents = [0, 1].map(|a| {
            let n = AgentNets::with_hidden(
                game.obs_dim(a),
                game.act_dim(a),
                hidden,
                episode_seed(seed, a, 11),
            );
            if let Some(l) = log_std {
                tch::no_grad(|| {
                    let _ = n.log_std.shallow_clone().fill_(l);
                });
            }
            n
        });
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

    /// Reads what [`Trainee::save`] wrote, of whatever widths it has.
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        for (a, stem) in ["att", "vic"].iter().enumerate() {
            self.agents[a].load(dir, stem)?;
            self.adams[a] = Adam::new(&self.agents[a].named_parameters(), self.adams[a].lr);
            self.adams[a].load(&dir.join(format!("{stem}.adam")))?;
        }
        Ok(())
    }
}

/// The file stem of `side`'s snapshot taken after iteration `it`.
pub(crate) fn snapshot_stem(side: usize, it: usize) -> String {
    format!("{}_{it:06}", ["att", "vic"][side])
}

/// The iteration of a snapshot file named from [`snapshot_stem`] (any
/// extension); None for any other name.
pub(crate) fn snapshot_iteration(file_name: &str) -> Option<usize> {
    let stem = file_name.split('.').next()?;
    let digits = stem
        .strip_prefix("att_")
        .or_else(|| stem.strip_prefix("vic_"))?;
    digits.parse().ok()
}

/// The starts of a self-play run in `out`: `asked` (`--starts`) or, when
/// none is asked, the starts of the run already in `out` (a resumed run
/// keeps the ones it trained on; a run from before the choice has the fixed
/// ones) or `game`'s default for a new run. An `asked` that differs from
/// the recorded one is refused: resumed on other starts the run would no
/// longer replay its log.
pub fn choose_starts(out: &Path, game: GameId, asked: Option<Starts>) -> Result<Starts> {
    let ckpt = out.join("checkpoint");
    let recorded =
        checkpoint::read_state::<SelfplayState>(&ckpt, "selfplay")?.map(|s| s.settings.starts);
    match (asked, recorded) {
        (Some(a), Some(r)) if a != r => Err(TrainError::invalid(
            "--starts",
            format!(
                "the run in {} trained on `{r}` starts (its checkpoint's `starts`; a \
                 checkpoint without one is from before the choice, on `fixed`), and \
                 resumed on `{a}` it would no longer replay its log: give --starts {r} \
                 or leave it out, or start a new run in another --out",
                out.display()
            ),
        )),
        (Some(a), _) => Ok(a),
        (None, Some(r)) => Ok(r),
        (None, None) => Ok(game.default_starts()),
    }
}

/// The state of the self-play run in `out` (no weights read).
pub fn read_state(out: &Path) -> Result<SelfplayState> {
    let ckpt = out.join("checkpoint");
    checkpoint::read_state(&ckpt, "selfplay")?
        .ok_or_else(|| TrainError::checkpoint(&ckpt, "no self-play checkpoint here"))
}

/// Refuses a shaping whose numbers are not finite (or a loss weight below
/// 0); `prefix` + the flag's name says where (`--` for the shared flags,
/// `--victim-shaping ` for the victim's).
fn check_shaping(sh: &Shaping, prefix: &str) -> Result<()> {
    if sh.fall_z.is_some_and(|z| !z.is_finite()) {
        return Err(TrainError::invalid(
            format!("{prefix}fall-z"),
            "must be a finite height",
        ));
    }
    for (what, v) in sh.weights() {
        // A loss weighs `loss_weight` times a win's 1: below 0 a learner
        // would be paid to lose.
        let (ok, must) = if what == "loss-weight" {
            (v.is_finite() && v >= 0.0, "must be a finite number >= 0")
        } else {
            (v.is_finite(), "must be a finite number")
        };
        if !ok {
            return Err(TrainError::invalid(format!("{prefix}{what}"), must));
        }
    }
    Ok(())
}

/// Loads the agents of a finished (or interrupted) self-play run (not its
/// optimiser state, which only resuming the run needs).
pub fn load_agents(out: &Path) -> Result<(SelfplayState, [AgentNets; 2])> {
    let state = read_state(out)?;
    let game = state.settings.new_game()?;
    let ckpt = out.join("checkpoint");
    let mut agents = [0, 1].map(|a| AgentNets::new(game.obs_dim(a), game.act_dim(a), 0));
    for (a, stem) in ["att", "vic"].iter().enumerate() {
        agents[a].load(&ckpt, stem)?;
    }
    Ok((state, agents))
}

impl RunState for SelfplayState {
    const KIND: &'static str = "selfplay";
    type Settings = SelfplaySettings;
    fn settings(&self) -> &SelfplaySettings {
        &self.settings
    }
    fn backend(&self) -> RunBackend {
        self.backend
    }
}

#[cfg(test)]
mod ring_tests {
    use super::*;

    #[test]
    fn the_ring_curriculum_grows_as_gym_competes_and_stops_at_the_rules_largest() {
        let mut s = SelfplaySettings::new(GameId::SumoAnts, 0);
        assert_eq!(s.ring_max(0), None);
        s.ring_growth = Some(0.003);
        // Hand-computed: 2.5 + 0.1·e^{0.003·k}.
        assert!((s.ring_max(0).unwrap() - 2.6).abs() < 1e-12);
        assert!((s.ring_max(500).unwrap() - (2.5 + 0.1 * 1.5f64.exp())).abs() < 1e-12);
        assert_eq!(s.ring_max(1000), Some(4.5));
        assert_eq!(s.ring_max(100_000), Some(4.5));
        s.ring_growth = Some(0.0);
        assert_eq!(s.ring_max(7_000), s.ring_max(0));
        let mut h = SelfplaySettings::new(GameId::SumoHumans, 0);
        h.ring_growth = Some(0.001);
        assert!((h.ring_max(0).unwrap() - 1.6).abs() < 1e-12);
        assert!(h.validate().is_ok());
    }

    #[test]
    fn a_ring_curriculum_is_refused_off_the_ring_and_for_a_bad_rate() {
        let mut y = SelfplaySettings::new(GameId::YouShallNotPass, 0);
        y.ring_growth = Some(0.001);
        let e = y.validate().unwrap_err().to_string();
        assert!(e.contains("--ring-growth") && e.contains("no ring"), "{e}");
        for bad in [-0.001, f64::NAN, f64::INFINITY] {
            let mut s = SelfplaySettings::new(GameId::SumoAnts, 0);
            s.ring_growth = Some(bad);
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains("--ring-growth"), "{e}");
        }
        // A state written before the field existed reads as no curriculum.
        let s = SelfplaySettings::new(GameId::SumoAnts, 0);
        let mut v = serde_json::to_value(&s).unwrap();
        assert!(v.get("ring_growth").is_none());
        v.as_object_mut().unwrap().remove("ring_growth");
        let back: SelfplaySettings = serde_json::from_value(v).unwrap();
        assert_eq!(back.ring_growth, None);
    }
}

#[cfg(test)]
mod ring_adapt_tests {
    use super::*;

    fn rule() -> RingAdapt {
        RingAdapt {
            threshold: 0.6,
            step: 0.25,
            window: 3,
        }
    }

    #[test]
    fn the_ring_grows_when_every_learner_passes_over_a_full_window() {
        let r = rule();
        let mut h = vec![[[10, 16], [10, 16]], [[10, 16], [10, 16]]];
        // Two iterations are not a window yet.
        assert_eq!(r.next(2.6, 4.5, &mut h), 2.6);
        // 30 of 48 = 62.5 % each: grows, and the window starts afresh.
        h.push([[10, 16], [10, 16]]);
        assert_eq!(r.next(2.6, 4.5, &mut h), 2.85);
        assert!(h.is_empty());
        // One learner at 28 of 48 = 58.3 %: no growth; the oldest entry
        // leaves the window as a new one comes.
        let mut h = vec![
            [[10, 16], [9, 16]],
            [[10, 16], [9, 16]],
            [[10, 16], [10, 16]],
        ];
        assert_eq!(r.next(2.6, 4.5, &mut h), 2.6);
        h.push([[10, 16], [11, 16]]);
        assert_eq!(r.next(2.6, 4.5, &mut h), 2.85, "9, 10, 11 of 16: 62.5 %");
        // A learner with no do-nothing episodes in the window is not
        // asked; none at all is no growth.
        let mut h = vec![[[10, 16], [0, 0]]; 3];
        assert_eq!(r.next(2.6, 4.5, &mut h), 2.85);
        let mut h = vec![[[0, 0], [0, 0]]; 3];
        assert_eq!(r.next(2.6, 4.5, &mut h), 2.6);
        // Capped at the rules' largest ring, and no growth past it.
        let mut h = vec![[[16, 16], [16, 16]]; 3];
        assert_eq!(r.next(4.4, 4.5, &mut h), 4.5);
        let mut h = vec![[[16, 16], [16, 16]]; 3];
        assert_eq!(r.next(4.5, 4.5, &mut h), 4.5);
    }

    #[test]
    fn the_rule_is_checked() {
        let mut s = SelfplaySettings::new(GameId::SumoAnts, 0);
        s.still_opponents = 0.5;
        s.ring_adapt = Some(rule());
        assert!(s.validate().is_ok());
        assert_eq!(s.ring_adapt_range(), Some((2.6, 4.5)));
        for (change, needle) in [
            (
                (|s: &mut SelfplaySettings| s.ring_growth = Some(0.003))
                    as fn(&mut SelfplaySettings),
                "not both",
            ),
            (|s| s.still_opponents = 0.0, "--still-opponents > 0"),
            (
                |s| {
                    s.ring_adapt = Some(RingAdapt {
                        threshold: 1.5,
                        ..rule()
                    })
                },
                "win share",
            ),
            (
                |s| {
                    s.ring_adapt = Some(RingAdapt {
                        step: 0.0,
                        ..rule()
                    })
                },
                "--ring-adapt-step",
            ),
            (
                |s| {
                    s.ring_adapt = Some(RingAdapt {
                        window: 0,
                        ..rule()
                    })
                },
                "--ring-adapt-window",
            ),
            (|s| s.game = "you-shall-not-pass".into(), "has no ring"),
        ] {
            let mut bad = s.clone();
            change(&mut bad);
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(needle), "{needle}: {e}");
        }
    }
}
