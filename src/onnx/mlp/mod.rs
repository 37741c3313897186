//! Multi-layer perceptrons written as ONNX models.
//!
//! This is the one place that knows how an MLP becomes ONNX, shared by the
//! synthetic test bundle and the trainer's exporter, so that what the trainer
//! ships and what the runtime is tested on are the same graphs. The graphs use
//! only `Sub`, `Div`, `Clip`, `Gemm` (`transB = 1`), `Tanh`, `Relu`, `Concat`
//! and `Slice` — ops the runtime's graph tools must support anyway, since a
//! `torch.onnx.export` of the same network produces them.
//!
//! Observation normalisation is part of the graph (docs/runtime.md, "Bundles":
//! graphs take raw observations), so a perturbation expressed in raw units
//! reaches the network exactly as it would in deployment.

mod init;
mod read;
mod types;
mod write;

#[cfg(test)]
pub(crate) mod eval;
#[cfg(test)]
mod tests;

pub use super::proto::{IR_VERSION, OPSET, model_from_graph};
pub use read::read_mlp;
pub use types::{Activation, Linear, Mlp, ObsNorm};
pub use write::{dynamics_model, mlp_model, policy_model, q_model, value_model};

/// Canonical tensor names of the networks dmat writes. Bundles from other
/// exporters may use other names: the manifest lists them.
pub mod names {
    pub const OBS: &str = "obs";
    pub const ACT: &str = "act";
    pub const MEAN: &str = "mean";
    pub const LOG_STD: &str = "log_std";
    pub const VALUE: &str = "value";
    pub const Q: &str = "q";
    pub const OBS_ATT: &str = "obs_att";
    pub const OBS_VIC: &str = "obs_vic";
    pub const ACT_ATT: &str = "act_att";
    pub const ACT_VIC: &str = "act_vic";
    pub const DOBS_ATT: &str = "dobs_att";
    pub const DOBS_VIC: &str = "dobs_vic";
}
