//! The four two-agent competitive MuJoCo games of Bansal et al. (2018),
//! written anew for MuJoCo 3.17 (through `mujoco-rs`) with MJCF of our own:
//! Sumo Ants, Sumo Humans, You Shall Not Pass and Kick and Defend.
//!
//! ```no_run
//! use dmat_games::{Game, GameId, Outcome};
//! let id: GameId = "sumo-ants".parse()?;
//! let mut game = Game::new(id)?;
//! let mut obs = game.reset(7);
//! let zeros = [vec![0.0; game.act_dim(0)], vec![0.0; game.act_dim(1)]];
//! loop {
//!     let r = game.step(&zeros[0], &zeros[1])?;
//!     obs = r.obs;
//!     if r.outcome != Outcome::Running { break; }
//! }
//! # let _ = obs;
//! # Ok::<(), dmat_games::GameError>(())
//! ```
//!
//! * [`Game`]: one game, with its start distribution ([`Starts`]: the
//!   original games' by default, or dmat's former fixed places);
//!   `reset(seed)`, `step(a0, a1)` → observations, dense rewards, sparse
//!   rewards, [`Outcome`]. Observation layouts, sizes and the
//!   `opponent_block` / `attacker_self_block` ranges of the dmat bundle
//!   manifest are documented on [`Game`] and available per agent.
//! * [`Player`]: N seeded episodes stepped in lockstep, flat batch arrays in
//!   and out, so the agents' networks run on one batch per step; the caller
//!   computes the actions. [`episode_seed`] spreads one base seed over them.
//! * [`model::game_xml`]: the composed MJCF text of a game.
//! * [`Game::seat_mirror`], [`Game::seat_swapped_state`]: in the sumo games
//!   a half turn exchanges the seats, so a seat-0 policy can play seat 1
//!   ([`SeatMirror`] carries the observation over).
//!
//! Agent 1 is the victim in the asymmetric games (the blocker in You Shall
//! Not Pass, the keeper in Kick and Defend), as in the paper.

mod error;
mod game;
mod mirror;
pub mod model;
mod player;
mod seed;

pub use error::GameError;
pub use game::{
    DenseParts, EndReason, GOAL_HALF_WIDTH, GOAL_X, Game, Integrator, KEEPER_RANGE, Outcome,
    SPARSE_REWARD, START_TRIES, Segment, Starts, StepResult,
};
pub use mirror::SeatMirror;
pub use model::{BodyKind, FRAME_SKIP, TIMESTEP};
pub use player::{Player, PreviousStep, Turn};
pub use seed::episode_seed;

/// Control steps per episode at most (the original games' value).
pub const MAX_STEPS: usize = 500;

/// One of the four games.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GameId {
    /// `sumo-ants`: two ants in a ring of radius R ~ U[2.5, 4.5].
    SumoAnts,
    /// `sumo-humans`: two humanoids in a ring of radius R ~ U[1.5, 3.5].
    SumoHumans,
    /// `you-shall-not-pass`: humanoid runner (agent 0) against humanoid blocker (agent 1).
    YouShallNotPass,
    /// `kick-and-defend`: humanoid kicker (agent 0), humanoid keeper (agent 1), a ball.
    KickAndDefend,
}

impl GameId {
    /// All games, in a fixed order.
    pub const ALL: [GameId; 4] = [
        GameId::SumoAnts,
        GameId::SumoHumans,
        GameId::YouShallNotPass,
        GameId::KickAndDefend,
    ];

    /// The game's name, as parsed by `FromStr` and written in bundle manifests.
    pub fn name(self) -> &'static str {
        match self {
            GameId::SumoAnts => "sumo-ants",
            GameId::SumoHumans => "sumo-humans",
            GameId::YouShallNotPass => "you-shall-not-pass",
            GameId::KickAndDefend => "kick-and-defend",
        }
    }

    /// The body both agents have.
    pub fn body(self) -> BodyKind {
        match self {
            GameId::SumoAnts => BodyKind::Ant,
            _ => BodyKind::Humanoid,
        }
    }

    /// What the attacker (agent 0) and the victim (agent 1) are called in
    /// this game, for reports: the games with asymmetric roles name them.
    pub fn roles(self) -> [&'static str; 2] {
        match self {
            GameId::YouShallNotPass => ["runner", "blocker"],
            GameId::KickAndDefend => ["kicker", "keeper"],
            GameId::SumoAnts | GameId::SumoHumans => ["attacker", "victim"],
        }
    }

    /// The start distribution a game gets from [`Game::new`]: the original
    /// games' ([`Starts::Original`]) for every game. With fixed starts a
    /// policy can win by going where the opponent always is without looking
    /// at it, so the opponent part of its observation (what the attacks
    /// perturb) would carry nothing it needs; [`Starts::Fixed`] stays for
    /// the runs trained before the original starts existed.
    pub fn default_starts(self) -> Starts {
        Starts::Original
    }

    /// Whether the game is a sumo game (ring, touch rule).
    pub fn is_sumo(self) -> bool {
        matches!(self, GameId::SumoAnts | GameId::SumoHumans)
    }
}

impl std::fmt::Display for GameId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for GameId {
    type Err = GameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        GameId::ALL
            .into_iter()
            .find(|g| g.name() == s)
            .ok_or_else(|| GameError::UnknownGame {
                name: s.to_string(),
            })
    }
}
