//! One error type for the whole runtime. Every variant names *where* the
//! problem is (file, field, node, tensor, index) because the people reading
//! these messages are integrating a bundle they did not write, often from C,
//! with nothing but `dmat_last_error()` to go on.

use std::path::PathBuf;

/// Result alias used throughout the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// `bundle.json` is malformed or one of its fields is out of range.
    #[error("{file}: field `{field}`: {msg}")]
    Manifest {
        file: PathBuf,
        field: String,
        msg: String,
    },

    /// A network file's bytes do not hash to what the manifest records.
    #[error("{file}: sha256 mismatch: manifest `{field}` says {expected}, file hashes to {actual}")]
    ShaMismatch {
        file: PathBuf,
        field: String,
        expected: String,
        actual: String,
    },

    /// A file is not a decodable ONNX model.
    #[error("{file}: not a valid ONNX model: {msg}")]
    OnnxDecode { file: PathBuf, msg: String },

    /// An ONNX model's inputs/outputs disagree with what the manifest says.
    #[error("{file}: {field}: {msg}")]
    Interface {
        file: PathBuf,
        field: String,
        msg: String,
    },

    /// An op outside the supported set: never guessed at, always refused.
    #[error("{file}: node `{node}`: unsupported op `{op}` (domain `{domain}`)")]
    UnsupportedOp {
        file: PathBuf,
        node: String,
        op: String,
        domain: String,
    },

    /// A supported op used in a way the graph tools cannot handle
    /// (non-constant shape input, a broadcast that depends on the batch size, ...).
    #[error("{file}: node `{node}` ({op}): {msg}")]
    Graph {
        file: PathBuf,
        node: String,
        op: String,
        msg: String,
    },

    /// ONNX Runtime could not be loaded.
    #[error("ONNX Runtime library: {0}")]
    Library(String),

    /// ONNX Runtime reported an error while building or running a session.
    #[error("ONNX Runtime: {context}: {msg}")]
    Ort { context: String, msg: String },

    /// A call's arguments are inconsistent (wrong length, unknown attack, ...).
    #[error("{what}: {msg}")]
    InvalidArgument { what: String, msg: String },

    /// An input array holds NaN or ±Inf; nothing was computed.
    #[error("{what}: non-finite value {value} at index {index}")]
    NonFinite {
        what: String,
        index: usize,
        value: f32,
    },

    /// An attack needs a network that this bundle does not ship.
    #[error("attack `{attack}` needs network `{network}`, which this bundle does not have")]
    MissingNetwork { attack: String, network: String },
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn invalid(what: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::InvalidArgument {
            what: what.into(),
            msg: msg.into(),
        }
    }

    pub(crate) fn ort(context: impl Into<String>, err: impl std::fmt::Display) -> Self {
        Error::Ort {
            context: context.into(),
            msg: err.to_string(),
        }
    }
}
