//! dmat: forward-looking adversarial perturbations and online robustness
//! checks for two-agent competitive RL policies, computed on ONNX Runtime.

pub mod error;
pub mod graph;
pub mod onnx;
pub mod session;

pub use error::{Error, Result};
