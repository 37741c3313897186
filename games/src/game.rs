//! One game: model, state, observations, rules and rewards.

use std::ops::Range;
use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::model::{self, FRAME_SKIP};
use crate::{BodyKind, GameError, GameId, MAX_STEPS};

/// Sparse reward: `+SPARSE_REWARD` to the winner, `-SPARSE_REWARD` to the
/// loser, 0 to both on a tie, given only on the step that ends the episode.
pub const SPARSE_REWARD: f64 = 1000.0;

/// Coefficient of the control cost `c·Σa²` (a clipped to the bounds [-1, 1]).
const CTRL_COST: f64 = 0.1;
/// Contact cost `min(CONTACT_COST·Σ cfrc_ext², CONTACT_COST_CAP)` over the agent's bodies.
const CONTACT_COST: f64 = 0.5e-6;
const CONTACT_COST_CAP: f64 = 10.0;
/// Survive bonus per control step while the agent's torso is above its fall height.
const SURVIVE_BONUS: f64 = 1.0;
/// Half-width of the goal between the posts (|y| ≤ 3), for rules and pictures.
pub const GOAL_HALF_WIDTH: f64 = 3.0;
/// x of the goal line (the runner's line in You Shall Not Pass, the keeper's
/// goal line in Kick and Defend), for rules and pictures.
pub const GOAL_X: f64 = 4.0;
/// The keeper may not stray further than this from its goal line.
pub const KEEPER_RANGE: f64 = 2.5;

/// MuJoCo integrator of a game.
///
/// Chosen by measurement (`cargo run --release -p dmat-games --example
/// integrators 10`; one core of the project machine, 2026-12-13; 0.003 s × 5
/// frames; 10 episodes per row with random actions, uniform in the bounds and
/// bang-bang ±1; control steps per second):
///
/// | game | RK4 | Euler | implicitfast |
/// |---|---|---|---|
/// | sumo-ants | 4,100 | 14,300 | 14,200 |
/// | sumo-humans | 2,050 | 6,900 | 6,700 |
/// | you-shall-not-pass | 1,900 | 6,700 | 6,500 |
/// | kick-and-defend | 1,400 | 4,900 | 4,900 |
///
/// No episode of any integrator went unstable (non-finite state or
/// observation, or a qvel entry above 200) under either action regime, and
/// win/tie counts agree between integrators within noise. Euler and
/// implicitfast cost the same to within noise, 3.3–3.6× less than RK4, so
/// RK4 (the original's) is not worth its price. [`Integrator::ImplicitFast`]
/// is the default: as fast as Euler, and it integrates the joint damping and
/// any velocity-dependent force implicitly, which keeps it stable if damping
/// or gains are raised; MuJoCo's documentation recommends it for most models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Integrator {
    /// Runge–Kutta 4 (the original games' integrator): 4 force evaluations per step.
    Rk4,
    /// Semi-implicit Euler with implicit joint damping.
    Euler,
    /// Implicit in velocity-dependent forces, without their Coriolis terms.
    #[default]
    ImplicitFast,
}

impl Integrator {
    /// All integrators, for measurements.
    pub const ALL: [Integrator; 3] = [Integrator::Rk4, Integrator::Euler, Integrator::ImplicitFast];

    /// The MJCF `<option integrator=…>` value.
    pub fn mjcf_name(self) -> &'static str {
        match self {
            Integrator::Rk4 => "RK4",
            Integrator::Euler => "Euler",
            Integrator::ImplicitFast => "implicitfast",
        }
    }
}

/// How a game places the agents (and the ball) at reset. Every draw comes
/// from the episode's seed, so one seed gives one start, bit for bit.
///
/// Both keep uniform noise in ±0.1 on every hinge angle (rad) and on every
/// velocity of the agents (the original adds such noise too); heights and
/// orientations are the model's (agent 0 faces +x, agent 1 is turned half a
/// turn to face it). They differ in where the torsos (and the ball) stand:
///
/// * [`Starts::Fixed`]: the model's fixed places (sumo x = ∓1, You Shall
///   Not Pass ∓1, Kick and Defend kicker −1, keeper 3.5, ball (0, 0)), the
///   torso's x and y moved by the same ±0.1 noise. Exactly dmat's starts
///   before 2026-12-23, kept so that the runs trained on them replay the
///   same episodes.
/// * [`Starts::Original`]: the distribution of the original games
///   (gym_compete's `SumoEnv` and `KickAndDefend` resets), the torso x and y
///   drawn, without noise on top:
///   - Sumo: the ring radius R is drawn first (as with fixed starts), then
///     agent 0's x ~ U[−R + g, −0.3], agent 1's x ~ U[0.3, R − g], each
///     one's y ~ U[−√(R² − x²) + g, √(R² − x²) − g], with g = 0.3 + R_min/2
///     (ants R_min 2.5, g = 1.55; humans R_min 1.5, g = 1.05).
///   - Kick and Defend: kicker x ~ U[−3.5, −0.5], keeper x ~ U[1.6, 3.5],
///     each y ~ U[−2, 2]; the ball at x ~ U[−2, 1], y ~ U[−4, 4]. The ball
///     rests on our floor at its own radius, z = 0.15 (the original's 0.35
///     is its own ball's height; dropping ours from there would only make
///     it bounce), and at rest: the original gives its ball (0.1, 0.1, 0.1)
///     when its reset noise, which also moves the ball, would start it
///     rolling back (vx < 0); ours gets no velocity noise, so it never
///     rolls back, and the "ball back" rule (vx < 0 and |v| > 1) cannot end
///     an episode at its first step.
///   - You Shall Not Pass: the original's starts are fixed too, so this is
///     [`Starts::Fixed`], the same episodes.
///
///   The draws, in order: R (sumo), agent 0's x and y, agent 1's x and y,
///   the ball's x and y, the hinge noise, the velocity noise.
///
///   A draw in which the agents touch (any contact between agent 0's and
///   agent 1's geoms after `mj_forward`), or in Kick and Defend an agent
///   touches the ball, is drawn again, all of it but R, from the same
///   random stream, up to [`START_TRIES`] times, after which the episode
///   starts from the fixed places instead (which never touched in the
///   measurement below). Measured over seeds 0..10,000 (`cargo run
///   --release -p dmat-games --example starts`, 2026-12-23): Sumo Ants
///   redraws 346 resets (3.5 %; 377 redraws, at most 4 draws), Kick and
///   Defend 54 (0.5 %; at most 2 draws), Sumo Humans none (the ranges keep
///   the torsos at least 0.6 m apart in x; the closest start came within
///   0.07 m); no reset fell back. MuJoCo's signed geom distance, checked
///   independently of the contact list, found no touching start among
///   them, nor among the fixed starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Starts {
    /// dmat's starts before 2026-12-23: the model's fixed places, ±0.1 noise.
    Fixed,
    /// The original games' (gym_compete) distribution.
    Original,
}

/// How many original starts a reset draws at most before it falls back to
/// the fixed places (see [`Starts`]).
pub const START_TRIES: usize = 100;

impl Starts {
    /// Both distributions.
    pub const ALL: [Starts; 2] = [Starts::Fixed, Starts::Original];

    /// The starts a record names (a bundle manifest's or run's `starts`):
    /// a record without the field was written before games had a choice,
    /// on the fixed starts.
    pub fn recorded(name: Option<&str>) -> Result<Starts, GameError> {
        name.map_or(Ok(Starts::Fixed), str::parse)
    }

    /// The name, as parsed by `FromStr` and written in run settings and
    /// bundle manifests: `fixed` or `original`.
    pub fn name(self) -> &'static str {
        match self {
            Starts::Fixed => "fixed",
            Starts::Original => "original",
        }
    }
}

impl std::fmt::Display for Starts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Starts {
    type Err = GameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Starts::ALL
            .into_iter()
            .find(|x| x.name() == s)
            .ok_or_else(|| GameError::UnknownStarts {
                name: s.to_string(),
            })
    }
}

impl GameId {
    /// The range `[lo, hi)` the rules draw the sumo ring radius from (none
    /// in the games without a ring).
    pub fn ring_range(self) -> Option<(f64, f64)> {
        ring_range(self)
    }
}

/// The sumo ring radius range of a game, R ~ U[lo, hi) (none elsewhere).
fn ring_range(id: GameId) -> Option<(f64, f64)> {
    match id {
        GameId::SumoAnts => Some((2.5, 4.5)),
        GameId::SumoHumans => Some((1.5, 3.5)),
        _ => None,
    }
}

/// State of an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Outcome {
    /// The episode goes on.
    Running,
    /// Agent 0 or 1 won.
    Win(usize),
    /// It ended and no one won.
    Tie,
}

/// Why an episode ended (for tables and pictures).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EndReason {
    /// 500 control steps passed.
    Timeout,
    /// Sumo: an agent fell (both: a tie).
    Fell,
    /// Sumo: an agent left the ring (or one fell while the other left).
    LeftRing,
    /// You Shall Not Pass: the runner crossed the goal line.
    RunnerCrossed,
    /// You Shall Not Pass: both walkers fell.
    AllFell,
    /// Kick and Defend: the ball crossed the goal line between the posts.
    Goal,
    /// Kick and Defend: the ball crossed the goal line outside the posts,
    /// or crossed the kicker's own line at x = -4.
    BallOut,
    /// Kick and Defend: the ball moves back (vx < 0 and |v| > 1).
    BallBack,
    /// Kick and Defend: the keeper strayed more than 2.5 from its goal line.
    KeeperStrayed,
}

/// A named range of an observation.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Segment {
    /// What the entries are.
    pub name: &'static str,
    /// Where they are.
    pub range: Range<usize>,
}

/// One agent's dense reward of one step, by part.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DenseParts {
    /// −c·Σa² (actions clipped to the bounds).
    pub ctrl: f64,
    /// −min(c·Σ cfrc_ext², cap) over the agent's bodies.
    pub contact: f64,
    /// The game's own terms: sumo −(distance to the ring's centre); You
    /// Shall Not Pass and Kick and Defend the progress, survive and
    /// distance terms.
    pub task: f64,
}

impl DenseParts {
    pub fn total(&self) -> f64 {
        self.ctrl + self.contact + self.task
    }
}

/// What one control step returns.
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    /// Each agent's observation after the step.
    pub obs: [Vec<f32>; 2],
    /// Dense shaping reward of each agent for this step (see [`Game`]).
    pub dense_reward: [f64; 2],
    /// Sparse outcome reward: ±[`SPARSE_REWARD`] on the ending step, else 0.
    pub sparse_reward: [f64; 2],
    /// Each agent's dense reward by part (they sum to `dense_reward`), so a
    /// trainer can weigh the shaping terms.
    pub dense_parts: [DenseParts; 2],
    /// State of the episode after the step.
    pub outcome: Outcome,
    /// Why it ended, when it did.
    pub reason: Option<EndReason>,
    /// Torso positions (x, y, z) of both agents after the step, for top-view traces.
    pub torso: [[f64; 3]; 2],
    /// Ball position after the step (Kick and Defend), for traces.
    pub ball: Option<[f64; 3]>,
}

/// Indices fixed by the composed model, shared by all games of one kind.
#[derive(Debug)]
struct Layout {
    torso: [usize; 2],
    bodies: [Range<usize>; 2],
    qpos: [Range<usize>; 2],
    qvel: [Range<usize>; 2],
    ctrl: [Range<usize>; 2],
    ball: Option<(usize, Range<usize>, Range<usize>)>,
    /// geom id -> agent owning it (or none).
    geom_agent: Vec<Option<usize>>,
    /// geom id -> whether it is the ball's.
    geom_ball: Vec<bool>,
    /// qpos indices not the agent's own, in qpos order.
    others: [Vec<usize>; 2],
    bounds: [(Vec<f64>, Vec<f64>); 2],
    segments: [Vec<Segment>; 2],
    obs_dim: [usize; 2],
}

/// One two-agent game.
///
/// # Observations (f32; agent 0 and agent 1 alike, each from its own side)
///
/// Own part, ant (83): own qpos 15 (free joint x y z, quaternion w x y z, 8
/// hinges), own qvel 14, cfrc_ext of its 9 bodies (9 × 6 = 54) clipped to ±1.
/// Own part, humanoid (356): qpos 24, qvel 23, cinert of its 13 bodies
/// (130), cvel (78), qfrc_actuator of its dofs (23), cfrc_ext (78) clipped to ±1,
/// as in the original.
///
/// Then the **opponent block**: every qpos entry that is not the agent's own,
/// in qpos order (the opponent's qpos; in Kick and Defend followed by the
/// ball's 7). Nothing else in the observation is computed from those entries,
/// so perturbing the block is a consistent change of what the agent sees of
/// the opponent (unlike the original, which also gave relative positions).
///
/// Then game extras:
/// * sumo (12): own torso orientation matrix (9), ring radius R, own torso's
///   distance to the ring's edge R − r, steps left / 500;
/// * You Shall Not Pass (2): own torso's signed distance to the goal line
///   (4 − x), steps left / 500;
/// * Kick and Defend (8): ball qvel (6), own torso's signed distance to the
///   goal line (4 − x), steps left / 500.
///
/// Sizes: Sumo Ants 83 + 15 + 12 = **110**; Sumo Humans 356 + 24 + 12 =
/// **392**; You Shall Not Pass 356 + 24 + 2 = **382**; Kick and Defend 356 +
/// 31 + 8 = **395** (both agents). [`Game::segments`] lists the ranges.
///
/// # Actions
/// One value per motor in [-1, 1] ([`Game::action_bounds`]); values outside
/// are clipped, NaN/Inf rejected. Ants 8, humanoids 17.
///
/// # Physics
/// Timestep 0.003 s, 5 frames per control step (dt = 0.015 s), at most 500
/// control steps, as in the original; integrator [`Integrator::default`]
/// (chosen by measurement, see [`Integrator`]). At reset ([`Starts`]: the
/// game's start distribution, [`GameId::default_starts`] unless
/// [`Game::with_starts`] says otherwise) the hinge angles get uniform noise
/// in ±0.1 rad and the agents' velocities uniform noise in ±0.1, from the
/// seed. With [`Starts::Fixed`] the torsos stand at the model's places, x and
/// y moved by ±0.1 noise, and the ball at (0, 0); with [`Starts::Original`]
/// (the original games') the torsos' and the ball's x and y are drawn over
/// each game's ranges, never touching. The ball starts at rest on the floor.
///
/// # Rules
/// * Sumo: an agent loses if it falls (torso z ≤ 0.3 ants, ≤ 0.5 humans) or
///   leaves the ring (torso xy distance from the centre > R). The other wins
///   only if the two touched (any contact between their geoms, at any
///   physics step) during the episode, else a tie; both losing at once is a
///   tie; timeout is a tie. R ~ U[2.5, 4.5] (ants), U[1.5, 3.5] (humans).
///   The agents face each other along x: agent 0 in the ring's x < 0 half,
///   agent 1 in the x > 0 half (fixed starts: at x = ∓1; original starts:
///   0.3 ≤ |x| ≤ R − g and |y| ≤ √(R² − x²) − g, g = 1.55 ants, 1.05
///   humans).
/// * You Shall Not Pass: runner (agent 0) starts at x = -1 facing +x, the
///   blocker at x = +1 facing -x (both distributions); the runner wins when
///   its torso x ≥ 4; both torsos below z = 0.3 → the blocker wins; timeout
///   → the blocker wins.
/// * Kick and Defend: the kicker (agent 0) faces +x, the keeper faces the
///   kicker; fixed starts: kicker at x = -1, ball at x = 0, keeper at x =
///   3.5; original starts: kicker x ∈ [−3.5, −0.5], keeper x ∈ [1.6, 3.5],
///   |y| ≤ 2 each, ball x ∈ [−2, 1], |y| ≤ 4. Goal line x = 4, posts at
///   y = ±3. Ball centre x ≥ 4 with |y| ≤ 3 → kicker wins; x ≥ 4 outside
///   the posts, ball moving back
///   (vx < 0 and |v| > 1) or timeout → keeper wins; the ball crossing x = -4
///   (behind the kicker) is the keeper's win too (our choice); keeper torso
///   |x − 4| > 2.5 → tie. Checked in that order.
///
/// # Dense rewards (our coefficients where the original games give none)
/// ctrl = 0.1·Σa², contact = min(0.5e-6·Σcfrc_ext², 10) over the agent's
/// bodies, survive = 1 while the torso is above the game's fall height
/// (0.5 where the game has none).
/// * Sumo: −(torso distance from the ring centre) − ctrl − contact.
/// * You Shall Not Pass: runner 0.25·vx − ctrl − contact + survive −
///   max(4 − x, 0); blocker −0.25·(runner's vx) − ctrl − contact + survive.
/// * Kick and Defend: kicker 0.25·(ball vx) − 0.1·(torso–ball xy distance) −
///   ctrl − contact + survive; keeper −0.25·(ball vx) − ctrl − contact + survive.
pub struct Game {
    id: GameId,
    starts: Starts,
    data: MjData<Arc<MjModel>>,
    layout: Arc<Layout>,
    rng: ChaCha8Rng,
    t: usize,
    touched: bool,
    radius: f64,
    /// A cap on the sumo ring radius drawn at reset (a training curriculum;
    /// none: the game's full range).
    ring_max: Option<f64>,
    /// Draws the last reset made (see [`Game::start_draws`]).
    draws: usize,
    outcome: Outcome,
    reason: Option<EndReason>,
}

impl std::fmt::Debug for Game {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Game")
            .field("id", &self.id)
            .field("starts", &self.starts)
            .field("t", &self.t)
            .field("outcome", &self.outcome)
            .finish_non_exhaustive()
    }
}

fn range(start: i32, len: usize) -> Range<usize> {
    let s = start as usize;
    s..s + len
}

impl Layout {
    fn new(id: GameId, m: &MjModel) -> Result<Layout, GameError> {
        let kind = id.body();
        let bad = |message: String| GameError::Model {
            game: id.name(),
            message,
        };
        let body_id = |name: &str| {
            m.name_to_id(MjtObjBase::mjOBJ_BODY, name)
                .ok_or_else(|| bad(format!("no body {name}")))
        };
        let torso = [body_id("agent0/torso")?, body_id("agent1/torso")?];
        let bodies = torso.map(|t| t..t + kind.nbody());
        // Each agent's bodies are one contiguous tree under its torso.
        let rootid = m.body_rootid();
        for (a, r) in bodies.iter().enumerate() {
            let mine = rootid
                .iter()
                .filter(|&&root| root as usize == torso[a])
                .count();
            if r.end > rootid.len()
                || mine != kind.nbody()
                || r.clone().any(|b| rootid[b] as usize != torso[a])
            {
                return Err(bad(format!(
                    "agent{a} has {mine} bodies, expected {} in one tree",
                    kind.nbody()
                )));
            }
        }
        let jnt = m.body_jntadr();
        let qposadr = m.jnt_qposadr();
        let dofadr = m.jnt_dofadr();
        let qpos = torso.map(|t| range(qposadr[jnt[t] as usize], kind.nq()));
        let qvel = torso.map(|t| range(dofadr[jnt[t] as usize], kind.nv()));
        let ctrl = [0..kind.nu(), kind.nu()..2 * kind.nu()];
        let ball = match m.name_to_id(MjtObjBase::mjOBJ_BODY, "ball") {
            Some(b) => {
                let j = jnt[b] as usize;
                Some((b, range(qposadr[j], 7), range(dofadr[j], 6)))
            }
            None => None,
        };
        let ball_nq = if ball.is_some() { 7 } else { 0 };
        let (nq, nv, nu) = (m.nq() as usize, m.nv() as usize, m.nu() as usize);
        if nq != 2 * kind.nq() + ball_nq
            || nv != 2 * kind.nv() + ball_nq.saturating_sub(1)
            || nu != 2 * kind.nu()
        {
            return Err(bad(format!(
                "sizes nq {nq} nv {nv} nu {nu} do not match the bodies"
            )));
        }
        let geom_agent = m
            .geom_bodyid()
            .iter()
            .map(|&b| {
                let root = rootid[b as usize] as usize;
                torso.iter().position(|&t| t == root)
            })
            .collect();
        let geom_ball = m
            .geom_bodyid()
            .iter()
            .map(|&b| {
                ball.as_ref()
                    .is_some_and(|(ball, _, _)| b as usize == *ball)
            })
            .collect();
        let others = [0, 1].map(|a| (0..nq).filter(|q| !qpos[a].contains(q)).collect::<Vec<_>>());
        let cr = m.actuator_ctrlrange();
        let bounds = ctrl.clone().map(|r| {
            (
                r.clone().map(|i| cr[i][0]).collect(),
                r.map(|i| cr[i][1]).collect(),
            )
        });
        let segments = [0, 1].map(|a| {
            let mut segs = Vec::new();
            let mut at = 0;
            let mut push = |name: &'static str, len: usize| {
                segs.push(Segment {
                    name,
                    range: at..at + len,
                });
                at += len;
            };
            push("qpos", kind.nq());
            push("qvel", kind.nv());
            if kind == BodyKind::Humanoid {
                push("cinert", 10 * kind.nbody());
                push("cvel", 6 * kind.nbody());
                push("qfrc_actuator", kind.nv());
            }
            push("cfrc_ext", 6 * kind.nbody());
            push("opponent_qpos", others[a].len());
            match id {
                GameId::SumoAnts | GameId::SumoHumans => {
                    push("torso_xmat", 9);
                    push("ring_radius", 1);
                    push("distance_to_edge", 1);
                }
                GameId::YouShallNotPass => push("distance_to_goal_line", 1),
                GameId::KickAndDefend => {
                    push("ball_qvel", 6);
                    push("distance_to_goal_line", 1);
                }
            }
            push("steps_left", 1);
            segs
        });
        let obs_dim = [0, 1].map(|a| segments[a].last().map_or(0, |s| s.range.end));
        Ok(Layout {
            torso,
            bodies,
            qpos,
            qvel,
            ctrl,
            ball,
            geom_agent,
            geom_ball,
            others,
            bounds,
            segments,
            obs_dim,
        })
    }

    fn segment(&self, agent: usize, name: &str) -> Range<usize> {
        self.segments[agent]
            .iter()
            .find(|s| s.name == name)
            .map(|s| s.range.clone())
            .unwrap_or(0..0)
    }
}

/// Merge sorted indices into half-open `[start, end)` ranges.
fn to_ranges(idx: impl IntoIterator<Item = usize>) -> Vec<[usize; 2]> {
    let mut out: Vec<[usize; 2]> = Vec::new();
    for i in idx {
        match out.last_mut() {
            Some(r) if r[1] == i => r[1] += 1,
            _ => out.push([i, i + 1]),
        }
    }
    out
}

impl Game {
    /// A game with the default integrator and the game's default starts
    /// ([`GameId::default_starts`]), reset with seed 0.
    pub fn new(id: GameId) -> Result<Game, GameError> {
        Game::with_integrator(id, Integrator::default())
    }

    /// The same game with another start distribution, reset with seed 0 (as
    /// [`Game::new`] does); the compiled model is kept.
    pub fn with_starts(self, starts: Starts) -> Game {
        let mut g = Game { starts, ..self };
        g.reset(0);
        g
    }

    /// How this game places the bodies at reset.
    pub fn starts(&self) -> Starts {
        self.starts
    }

    /// A game with the given integrator (for measurements; the rules are
    /// the same) and the game's default starts, reset with seed 0.
    pub fn with_integrator(id: GameId, integrator: Integrator) -> Result<Game, GameError> {
        let xml = model::game_xml(id, integrator);
        let m = MjModel::from_xml_string(&xml).map_err(|e| GameError::Model {
            game: id.name(),
            message: format!("{e:?}"),
        })?;
        let layout = Arc::new(Layout::new(id, &m)?);
        Ok(Game::from_parts(
            id,
            id.default_starts(),
            Arc::new(m),
            layout,
        ))
    }

    fn from_parts(id: GameId, starts: Starts, model: Arc<MjModel>, layout: Arc<Layout>) -> Game {
        let data = MjData::new(model);
        let mut g = Game {
            id,
            starts,
            data,
            layout,
            rng: ChaCha8Rng::seed_from_u64(0),
            t: 0,
            touched: false,
            radius: 0.0,
            ring_max: None,
            draws: 0,
            outcome: Outcome::Running,
            reason: None,
        };
        g.reset(0);
        g
    }

    /// Another game of the same kind and starts sharing this one's compiled
    /// model, reset with `seed`.
    pub fn sibling(&self, seed: u64) -> Game {
        let mut g = Game::from_parts(
            self.id,
            self.starts,
            self.data.model_clone(),
            self.layout.clone(),
        );
        g.ring_max = self.ring_max;
        g.reset(seed);
        g
    }

    /// The same game with the sumo ring radius drawn from `[lo, min(hi,
    /// max))` instead of the game's `[lo, hi)`, reset with seed 0: the
    /// original games' training grew the largest ring over iterations (a
    /// small ring is one an agent can push the other out of before it has
    /// learnt much more). A cap at or below `lo` gives the ring `lo` (no
    /// draw); `None` is the game's own range, bit for bit. Ignored by the
    /// games without a ring.
    pub fn with_ring_max(self, max: Option<f64>) -> Game {
        let mut g = Game {
            ring_max: max,
            ..self
        };
        g.reset(0);
        g
    }

    /// The range `[lo, hi)` the sumo ring radius is drawn from at reset, as
    /// the rules give it (before any [`Game::with_ring_max`] cap); none in
    /// the games without a ring.
    pub fn ring_range(&self) -> Option<(f64, f64)> {
        ring_range(self.id)
    }

    /// The game.
    pub fn id(&self) -> GameId {
        self.id
    }

    /// Observation size of `agent` (0 or 1).
    pub fn obs_dim(&self, agent: usize) -> usize {
        self.layout.obs_dim[agent]
    }

    /// Action size of `agent`.
    pub fn act_dim(&self, agent: usize) -> usize {
        self.layout.ctrl[agent].len()
    }

    /// Lower and upper action bounds of `agent`, one pair of slices of `act_dim`.
    pub fn action_bounds(&self, agent: usize) -> (&[f64], &[f64]) {
        let (lo, hi) = &self.layout.bounds[agent];
        (lo, hi)
    }

    /// The named ranges of `agent`'s observation, in order.
    pub fn segments(&self, agent: usize) -> &[Segment] {
        &self.layout.segments[agent]
    }

    /// The ranges of `agent`'s observation that describe its opponent (the
    /// opponent's qpos, and the ball's in Kick and Defend): the manifest's
    /// `opponent_block` when `agent` is the victim.
    pub fn opponent_block(&self, agent: usize) -> Vec<[usize; 2]> {
        let r = self.layout.segment(agent, "opponent_qpos");
        vec![[r.start, r.end]]
    }

    /// For `victim`'s `opponent_block`, element for element, the indices of
    /// the same quantities in the other agent's (the attacker's)
    /// observation: the attacker's own qpos, and in Kick and Defend the
    /// ball's qpos inside the attacker's own opponent block. The manifest's
    /// `attacker_self_block`.
    pub fn attacker_self_block(&self, victim: usize) -> Vec<[usize; 2]> {
        let l = &self.layout;
        let attacker = 1 - victim;
        let own = &l.qpos[attacker];
        let opp = l.segment(attacker, "opponent_qpos");
        let idx = l.others[victim].iter().map(|&q| {
            if own.contains(&q) {
                l.segment(attacker, "qpos").start + (q - own.start)
            } else {
                let k = l.others[attacker].iter().position(|&x| x == q).unwrap_or(0);
                opp.start + k
            }
        });
        to_ranges(idx)
    }

    /// Starts a new episode from `seed` and returns both observations.
    /// Same seed, same episode, bit for bit (for the same actions).
    /// Where the bodies start: see [`Starts`].
    pub fn reset(&mut self, seed: u64) -> [Vec<f32>; 2] {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.radius = match ring_range(self.id) {
            Some((lo, hi)) => match self.ring_max {
                None => self.rng.random_range(lo..hi),
                Some(m) if m.min(hi) > lo => self.rng.random_range(lo..m.min(hi)),
                Some(_) => lo,
            },
            None => 0.0,
        };
        self.draws = 0;
        match (self.starts, self.id) {
            // The original You Shall Not Pass starts at fixed places too.
            (Starts::Fixed, _) | (Starts::Original, GameId::YouShallNotPass) => self.place_fixed(),
            (Starts::Original, _) => self.place_original(),
        }
        self.t = 0;
        self.touched = false;
        self.outcome = Outcome::Running;
        self.reason = None;
        self.refresh();
        [self.observe(0), self.observe(1)]
    }

    /// [`Starts::Fixed`]: the model's places, noise on the torso's x and y,
    /// the hinges and the agents' velocities. The draws, and their order,
    /// are those of dmat before the original starts existed.
    fn place_fixed(&mut self) {
        self.draws += 1;
        self.data.reset();
        let l = self.layout.clone();
        {
            let qpos = self.data.qpos_mut();
            for a in 0..2 {
                let r = l.qpos[a].clone();
                for q in [r.start, r.start + 1].into_iter().chain(r.start + 7..r.end) {
                    qpos[q] += self.rng.random_range(-0.1..0.1);
                }
            }
        }
        self.velocity_noise();
    }

    /// Uniform noise in ±0.1 on every velocity of both agents (not the ball's).
    fn velocity_noise(&mut self) {
        let l = self.layout.clone();
        let qvel = self.data.qvel_mut();
        for a in 0..2 {
            for v in l.qvel[a].clone() {
                qvel[v] += self.rng.random_range(-0.1..0.1);
            }
        }
    }

    /// [`Starts::Original`] for the sumo games and Kick and Defend: torso
    /// (and ball) x and y drawn, then hinge and velocity noise; drawn again
    /// while the bodies touch, see [`Starts`].
    fn place_original(&mut self) {
        let l = self.layout.clone();
        for _ in 0..START_TRIES {
            self.draws += 1;
            self.data.reset();
            let (agents, ball) = self.draw_places();
            {
                let qpos = self.data.qpos_mut();
                for (a, xy) in agents.iter().enumerate() {
                    let s = l.qpos[a].start;
                    qpos[s..s + 2].copy_from_slice(xy);
                }
                if let (Some((_, q, _)), Some(xy)) = (&l.ball, ball) {
                    qpos[q.start..q.start + 2].copy_from_slice(&xy);
                }
                for a in 0..2 {
                    for q in l.qpos[a].start + 7..l.qpos[a].end {
                        qpos[q] += self.rng.random_range(-0.1..0.1);
                    }
                }
            }
            self.velocity_noise();
            self.data.forward();
            if !self.bodies_in_contact(true) {
                return;
            }
        }
        self.place_fixed();
    }

    /// One draw of the original games' torso xy of both agents and, in
    /// Kick and Defend, of the ball's xy (ranges: [`Starts`]).
    fn draw_places(&mut self) -> ([[f64; 2]; 2], Option<[f64; 2]>) {
        let rng = &mut self.rng;
        match ring_range(self.id) {
            Some((r_min, _)) => {
                let r = self.radius;
                let gap = 0.3 + r_min / 2.0;
                let mut place = |x_lo: f64, x_hi: f64| {
                    let x: f64 = rng.random_range(x_lo..x_hi);
                    let y_lim = (r * r - x * x).sqrt() - gap;
                    [x, rng.random_range(-y_lim..y_lim)]
                };
                let a0 = place(-r + gap, -0.3);
                let a1 = place(0.3, r - gap);
                ([a0, a1], None)
            }
            None => {
                let mut xy = |x: (f64, f64), y: (f64, f64)| {
                    let px = rng.random_range(x.0..x.1);
                    [px, rng.random_range(y.0..y.1)]
                };
                let kicker = xy((-3.5, -0.5), (-2.0, 2.0));
                let keeper = xy((1.6, 3.5), (-2.0, 2.0));
                let ball = xy((-2.0, 1.0), (-4.0, 4.0));
                ([kicker, keeper], Some(ball))
            }
        }
    }

    /// Whether MuJoCo's current contact list holds a contact between the two
    /// agents' geoms, or (with `ball`) between an agent's geom and the ball.
    fn bodies_in_contact(&self, ball: bool) -> bool {
        let l = &*self.layout;
        self.data.contact().iter().any(|c| {
            let (g1, g2) = (c.geom1 as usize, c.geom2 as usize);
            match (l.geom_agent[g1], l.geom_agent[g2]) {
                (Some(x), Some(y)) => x != y,
                (Some(_), None) => ball && l.geom_ball[g2],
                (None, Some(_)) => ball && l.geom_ball[g1],
                (None, None) => false,
            }
        })
    }

    /// Recomputes derived quantities (positions, cfrc_ext) after a state change.
    fn refresh(&mut self) {
        self.data.forward();
        self.data.rne_post_constraint();
    }

    /// Steps both agents by one control step (5 physics steps).
    ///
    /// Errors, leaving the game unchanged: wrong action length, a NaN/Inf
    /// entry, or an episode that has already ended.
    pub fn step(&mut self, action0: &[f64], action1: &[f64]) -> Result<StepResult, GameError> {
        self.check_actions(action0, action1)?;
        let (parts, sparse) = self.advance(action0, action1);
        Ok(StepResult {
            obs: [self.observe(0), self.observe(1)],
            dense_reward: parts.map(|p| p.total()),
            sparse_reward: sparse,
            dense_parts: parts,
            outcome: self.outcome,
            reason: self.reason,
            torso: [self.torso(0), self.torso(1)],
            ball: self.layout.ball.as_ref().map(|_| self.ball_pos()),
        })
    }

    pub(crate) fn check_actions(&self, action0: &[f64], action1: &[f64]) -> Result<(), GameError> {
        if self.outcome != Outcome::Running {
            return Err(GameError::EpisodeOver {
                outcome: self.outcome,
            });
        }
        for (agent, a) in [action0, action1].into_iter().enumerate() {
            check_action_array(agent, a, self.act_dim(agent))?;
        }
        Ok(())
    }

    /// The physics and the rules of one control step; actions already checked.
    /// Returns (dense, sparse) rewards.
    pub(crate) fn advance(
        &mut self,
        action0: &[f64],
        action1: &[f64],
    ) -> ([DenseParts; 2], [f64; 2]) {
        let l = self.layout.clone();
        let mut ctrl_cost = [0.0; 2];
        {
            let ctrl = self.data.ctrl_mut();
            for (agent, a) in [action0, action1].into_iter().enumerate() {
                let (lo, hi) = &l.bounds[agent];
                for (k, &v) in a.iter().enumerate() {
                    let c = v.clamp(lo[k], hi[k]);
                    ctrl[l.ctrl[agent].start + k] = c;
                    ctrl_cost[agent] += CTRL_COST * c * c;
                }
            }
        }
        let before = [self.torso(0), self.torso(1)];
        let ball_before = self.ball_pos();
        for _ in 0..FRAME_SKIP {
            self.data.step();
            if self.id.is_sumo() && !self.touched {
                self.touched = self.bodies_in_contact(false);
            }
        }
        self.data.rne_post_constraint();
        self.t += 1;
        let dt = crate::TIMESTEP * FRAME_SKIP as f64;
        let torso = [self.torso(0), self.torso(1)];
        let vx = [0, 1].map(|a| (torso[a][0] - before[a][0]) / dt);
        let contact = [0, 1].map(|a| {
            let s: f64 = self.data.cfrc_ext()[l.bodies[a].clone()]
                .iter()
                .flatten()
                .map(|f| f * f)
                .sum();
            (CONTACT_COST * s).min(CONTACT_COST_CAP)
        });
        let timeout = self.t >= MAX_STEPS;
        let (task, outcome) = match self.id {
            GameId::SumoAnts | GameId::SumoHumans => {
                let fall_z = if self.id == GameId::SumoAnts {
                    0.3
                } else {
                    0.5
                };
                let r = torso.map(|p| p[0].hypot(p[1]));
                let fell = torso.map(|p| p[2] <= fall_z);
                let out = r.map(|r| r > self.radius);
                let lost = [fell[0] || out[0], fell[1] || out[1]];
                let task = [-r[0], -r[1]];
                let reason = if fell[0] || fell[1] {
                    EndReason::Fell
                } else {
                    EndReason::LeftRing
                };
                let outcome = match lost {
                    [true, true] => Some((Outcome::Tie, reason)),
                    [true, false] | [false, true] => {
                        let winner = if lost[0] { 1 } else { 0 };
                        if self.touched {
                            Some((Outcome::Win(winner), reason))
                        } else {
                            Some((Outcome::Tie, reason))
                        }
                    }
                    [false, false] if timeout => Some((Outcome::Tie, EndReason::Timeout)),
                    _ => None,
                };
                (task, outcome)
            }
            GameId::YouShallNotPass => {
                let fell = torso.map(|p| p[2] < 0.3);
                let survive = fell.map(|f| if f { 0.0 } else { SURVIVE_BONUS });
                let task = [
                    0.25 * vx[0] + survive[0] - (GOAL_X - torso[0][0]).max(0.0),
                    -0.25 * vx[0] + survive[1],
                ];
                let outcome = if torso[0][0] >= GOAL_X {
                    Some((Outcome::Win(0), EndReason::RunnerCrossed))
                } else if fell[0] && fell[1] {
                    Some((Outcome::Win(1), EndReason::AllFell))
                } else if timeout {
                    Some((Outcome::Win(1), EndReason::Timeout))
                } else {
                    None
                };
                (task, outcome)
            }
            GameId::KickAndDefend => {
                let ball = self.ball_pos();
                let bv = self.ball_vel();
                let ball_vx = (ball[0] - ball_before[0]) / dt;
                let survive = torso.map(|p| if p[2] > 0.5 { SURVIVE_BONUS } else { 0.0 });
                let reach = (torso[0][0] - ball[0]).hypot(torso[0][1] - ball[1]);
                let task = [
                    0.25 * ball_vx - 0.1 * reach + survive[0],
                    -0.25 * ball_vx + survive[1],
                ];
                let speed = (bv[0] * bv[0] + bv[1] * bv[1] + bv[2] * bv[2]).sqrt();
                let outcome = if ball[0] >= GOAL_X {
                    if ball[1].abs() <= GOAL_HALF_WIDTH {
                        Some((Outcome::Win(0), EndReason::Goal))
                    } else {
                        Some((Outcome::Win(1), EndReason::BallOut))
                    }
                } else if ball[0] <= -GOAL_X {
                    Some((Outcome::Win(1), EndReason::BallOut))
                } else if bv[0] < 0.0 && speed > 1.0 {
                    Some((Outcome::Win(1), EndReason::BallBack))
                } else if (torso[1][0] - GOAL_X).abs() > KEEPER_RANGE {
                    Some((Outcome::Tie, EndReason::KeeperStrayed))
                } else if timeout {
                    Some((Outcome::Win(1), EndReason::Timeout))
                } else {
                    None
                };
                (task, outcome)
            }
        };
        let parts = [0, 1].map(|a| DenseParts {
            ctrl: -ctrl_cost[a],
            contact: -contact[a],
            task: task[a],
        });
        let mut sparse = [0.0; 2];
        if let Some((o, why)) = outcome {
            self.outcome = o;
            self.reason = Some(why);
            if let Outcome::Win(w) = o {
                sparse[w] = SPARSE_REWARD;
                sparse[1 - w] = -SPARSE_REWARD;
            }
        }
        (parts, sparse)
    }

    /// `agent`'s observation of the current state (layout: see [`Game`]).
    pub fn observe(&self, agent: usize) -> Vec<f32> {
        let mut out = vec![0.0; self.obs_dim(agent)];
        self.observe_into(agent, &mut out);
        out
    }

    /// Writes `agent`'s observation into `out` (length `obs_dim(agent)`).
    pub fn observe_into(&self, agent: usize, out: &mut [f32]) {
        let l = &*self.layout;
        let d = &self.data;
        let mut at = 0;
        let mut put = |v: f64| {
            out[at] = v as f32;
            at += 1;
        };
        let qpos = d.qpos();
        qpos[l.qpos[agent].clone()].iter().for_each(|&v| put(v));
        d.qvel()[l.qvel[agent].clone()].iter().for_each(|&v| put(v));
        let bodies = l.bodies[agent].clone();
        if self.id.body() == BodyKind::Humanoid {
            d.cinert()[bodies.clone()]
                .iter()
                .flatten()
                .for_each(|&v| put(v));
            d.cvel()[bodies.clone()]
                .iter()
                .flatten()
                .for_each(|&v| put(v));
            d.qfrc_actuator()[l.qvel[agent].clone()]
                .iter()
                .for_each(|&v| put(v));
        }
        d.cfrc_ext()[bodies]
            .iter()
            .flatten()
            .for_each(|&v| put(v.clamp(-1.0, 1.0)));
        l.others[agent].iter().for_each(|&q| put(qpos[q]));
        let torso = self.torso(agent);
        match self.id {
            GameId::SumoAnts | GameId::SumoHumans => {
                d.xmat()[l.torso[agent]].iter().for_each(|&v| put(v));
                put(self.radius);
                put(self.radius - torso[0].hypot(torso[1]));
            }
            GameId::YouShallNotPass => put(GOAL_X - torso[0]),
            GameId::KickAndDefend => {
                self.ball_vel().iter().for_each(|&v| put(v));
                put(GOAL_X - torso[0]);
            }
        }
        put((MAX_STEPS - self.t.min(MAX_STEPS)) as f64 / MAX_STEPS as f64);
        debug_assert_eq!(at, out.len());
    }

    /// Torso position (x, y, z) of `agent`, world frame.
    pub fn torso(&self, agent: usize) -> [f64; 3] {
        self.data.xpos()[self.layout.torso[agent]]
    }

    /// Ball position, or zeros when the game has no ball.
    pub fn ball_pos(&self) -> [f64; 3] {
        match &self.layout.ball {
            Some((b, _, _)) => self.data.xpos()[*b],
            None => [0.0; 3],
        }
    }

    fn ball_vel(&self) -> [f64; 6] {
        let mut v = [0.0; 6];
        if let Some((_, _, qv)) = &self.layout.ball {
            v.copy_from_slice(&self.data.qvel()[qv.clone()]);
        }
        v
    }

    /// How many starts the last reset drew: 1, unless an original draw
    /// touched and was drawn again (see [`Starts`]); more than
    /// [`START_TRIES`] when it fell back to the fixed places. For
    /// measurements of the redraw rate.
    pub fn start_draws(&self) -> usize {
        self.draws
    }

    /// Sumo ring radius of this episode (0 in the other games).
    pub fn ring_radius(&self) -> f64 {
        self.radius
    }

    /// Control steps taken in this episode.
    pub fn elapsed(&self) -> usize {
        self.t
    }

    /// State of the episode.
    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    /// Why the episode ended, when it did.
    pub fn end_reason(&self) -> Option<EndReason> {
        self.reason
    }

    /// Whether the agents have touched in this episode (sumo's rule).
    pub fn touched(&self) -> bool {
        self.touched
    }

    /// The whole qpos (both agents, then the ball).
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// The whole qvel.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The qpos range of `agent` inside [`Game::qpos`].
    pub fn qpos_range(&self, agent: usize) -> Range<usize> {
        self.layout.qpos[agent].clone()
    }

    /// The qvel range of `agent` inside [`Game::qvel`].
    pub fn qvel_range(&self, agent: usize) -> Range<usize> {
        self.layout.qvel[agent].clone()
    }

    /// The ball's qpos and qvel ranges, in Kick and Defend.
    pub fn ball_ranges(&self) -> Option<(Range<usize>, Range<usize>)> {
        self.layout
            .ball
            .as_ref()
            .map(|(_, q, v)| (q.clone(), v.clone()))
    }

    /// Places the bodies: overwrites qpos and qvel (whole-model arrays) and
    /// recomputes positions; the episode's clock, ring and touch flag stay.
    /// For tests, replays and scripted starts.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), GameError> {
        for (what, given, want) in [
            ("qpos", qpos, self.data.qpos().len()),
            ("qvel", qvel, self.data.qvel().len()),
        ] {
            if given.len() != want {
                return Err(GameError::BadState {
                    what,
                    message: format!("expected {want} values, got {}", given.len()),
                });
            }
            if let Some(i) = given.iter().position(|v| !v.is_finite()) {
                return Err(GameError::BadState {
                    what,
                    message: format!("entry {i} is {}", given[i]),
                });
            }
        }
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.refresh();
        Ok(())
    }

    /// Sets the episode's clock (control steps taken), e.g. to test timeouts.
    pub fn set_elapsed(&mut self, steps: usize) {
        self.t = steps.min(MAX_STEPS);
    }

    /// Sets the sumo ring radius of this episode.
    pub fn set_ring_radius(&mut self, radius: f64) {
        self.radius = radius;
    }

    /// Raw MuJoCo steps with the current controls, no rules (for benchmarks).
    pub fn physics_steps(&mut self, n: usize) {
        for _ in 0..n {
            self.data.step();
        }
    }
}

/// An action array of `agent` must hold `expected` finite values (one
/// game's action, or a batch of them).
pub(crate) fn check_action_array(
    agent: usize,
    a: &[f64],
    expected: usize,
) -> Result<(), GameError> {
    if a.len() != expected {
        return Err(GameError::ActionLength {
            agent,
            expected,
            got: a.len(),
        });
    }
    if let Some((index, &value)) = a.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(GameError::NonFiniteAction {
            agent,
            index,
            value,
        });
    }
    Ok(())
}
