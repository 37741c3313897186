//! The games' error type.

use thiserror::Error;

/// What went wrong in a game call. Every variant says where.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GameError {
    /// The game name is none of [`crate::GameId::ALL`].
    #[error(
        "unknown game {name:?}: expected one of sumo-ants, sumo-humans, you-shall-not-pass, kick-and-defend"
    )]
    UnknownGame {
        /// The name given.
        name: String,
    },
    /// The start distribution's name is none of [`crate::Starts::ALL`].
    #[error("unknown start distribution {name:?}: expected one of fixed, original")]
    UnknownStarts {
        /// The name given.
        name: String,
    },
    /// An action (or a batch of actions) has the wrong length.
    #[error("action of agent {agent}: expected {expected} values, got {got}")]
    ActionLength {
        /// Agent id (0 or 1).
        agent: usize,
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// An action holds NaN or ±Inf; the game was left unchanged.
    #[error(
        "action of agent {agent}: entry {index} is {value}, not finite; the game was not stepped"
    )]
    NonFiniteAction {
        /// Agent id (0 or 1).
        agent: usize,
        /// Index into the flat action (the batch array of a [`crate::Player`] step).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// `step` was called after the episode ended; call `reset` first.
    #[error("the episode has ended ({outcome:?}); call reset before stepping again")]
    EpisodeOver {
        /// How it ended.
        outcome: crate::Outcome,
    },
    /// A state given through `set_qpos`/`set_qvel` has the wrong length or is not finite.
    #[error("{what}: {message}")]
    BadState {
        /// Which array.
        what: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// MuJoCo refused the composed model (a bug in our MJCF).
    #[error("MuJoCo could not compile the model of {game}: {message}")]
    Model {
        /// Game name.
        game: &'static str,
        /// MuJoCo's message.
        message: String,
    },
}
