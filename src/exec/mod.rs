//! The native executor: runs the runtime's own graphs (`graph::Graph`)
//! without ONNX Runtime.
//!
//! ONNX Runtime spends a fraction of a microsecond dispatching each node,
//! which at batch 1 is most of what a perturbation costs (a few hundred
//! nodes per PGD step, each a few hundred multiply-adds). A [`Plan`] is made
//! once per graph and batch size: shapes resolved, buffers allocated,
//! constants folded, each product fused with its bias and activation, and
//! the work that does not depend on δ marked so that it runs once per call
//! rather than once per PGD step. Matrix products go through the `gemm`
//! crate, with constant operands laid out so that a row's result does not
//! depend on the batch it is in.

mod executor;
mod kernels;
mod plan;
mod row;

pub use executor::{Executor, MIN_ROWS_PER_THREAD};
pub use plan::Plan;
