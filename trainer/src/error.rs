//! The trainer's errors: each says what was wrong and where (file, field,
//! argument), so a bad run stops before it overwrites anything.

use std::path::{Path, PathBuf};

/// Everything the trainer's library can fail with.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The runtime (bundle, ONNX Runtime, attack) refused or failed.
    #[error(transparent)]
    Runtime(#[from] dmat::Error),
    /// The game refused an action or could not be built.
    #[error("game: {0}")]
    Game(#[from] dmat_games::GameError),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// Reading or writing a file.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A checkpoint that cannot be resumed (missing, corrupt, from another run).
    #[error("checkpoint {}: {msg}", path.display())]
    Checkpoint { path: PathBuf, msg: String },
    /// A transitions file that cannot be used: which file, which array, what.
    #[error("{}: {array}: {msg}", path.display())]
    Transitions {
        path: PathBuf,
        array: String,
        msg: String,
    },
    /// A setting or an input that cannot be used.
    #[error("{what}: {msg}")]
    Invalid { what: String, msg: String },
}

/// The trainer's result type.
pub type Result<T> = std::result::Result<T, TrainError>;

impl TrainError {
    pub fn io(path: &Path, source: std::io::Error) -> TrainError {
        TrainError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub fn invalid(what: impl Into<String>, msg: impl Into<String>) -> TrainError {
        TrainError::Invalid {
            what: what.into(),
            msg: msg.into(),
        }
    }

    pub fn checkpoint(path: &Path, msg: impl Into<String>) -> TrainError {
        TrainError::Checkpoint {
            path: path.to_path_buf(),
            msg: msg.into(),
        }
    }
}
