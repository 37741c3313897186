//! dmat: forward-looking adversarial perturbations and online robustness
//! checks for two-agent competitive RL policies, computed on ONNX Runtime.
//!
//! Open a bundle with [`Runtime::open`]; then, per step, [`Runtime::act`],
//! [`Runtime::value`], [`Runtime::perturb`] and [`Runtime::check`]. The C ABI
//! (`include/dmat.h`) exposes the same calls.
//!
//! The synthetic bundle generator, `synth`, is behind the cargo feature
//! `synth`, off by default, so the C library ships without it; this crate's
//! own tests, benches and examples turn it on.

pub mod attack;
pub mod bundle;
pub mod chain;
pub mod check;
pub mod error;
pub mod exec;
pub mod ffi;
pub mod graph;
pub mod objective;
pub mod onnx;
pub mod ort_library;
pub mod runtime;
pub mod session;
#[cfg(feature = "synth")]
pub mod synth;

pub use attack::{AttackConfig, AttackKind, FlaReading, Perturbation, Start};
pub use bundle::Bundle;
pub use chain::{ChainState, Detection};
pub use check::{CheckConfig, CheckReport, Previous, Residuals};
pub use error::{Error, Result};
pub use runtime::{Agent, Backend, NATIVE_MAX_BATCH, Runtime, RuntimeInfo, RuntimeOptions};
