//! dmat-trainer: trains the agents of a dmat-games game with PPO in
//! libtorch (through `tch`), and writes the bundles the runtime loads. Every
//! rollout acts (and attacks) through the runtime, on a bundle written from
//! the current networks, so training sees exactly what deployment computes;
//! libtorch does only the updates.
//!
//! Determinism: libtorch runs on one intra-op thread ([`init`]) and every
//! random draw comes from a seed derived from the run's seed and the
//! iteration, so a resumed run ends where an uninterrupted one does.
//!
//! The modules form a chain, each using only those before it: networks and
//! their updates (`mlp`, `norm`, `agent`, `adam`, `ppo`), the bundle writer
//! (`bundle`), rollouts (`rollout`), the resumable-run driver (`run`, with
//! `checkpoint`, `progress`, `plot`), run folders and reading them back
//! (`runs`), and the commands (`selfplay`, `dynamics`, `harden`, `rs`,
//! `import`, `export`, `assemble`), none of which uses another.

pub mod adam;
pub mod agent;
pub mod assemble;
pub mod backend;
pub mod bundle;
pub mod calibrate;
pub mod checkpoint;
pub mod dynamics;
pub mod error;
pub mod export;
pub mod harden;
pub mod import;
pub mod mlp;
pub mod norm;
pub mod plot;
pub mod ppo;
pub mod progress;
pub mod rollout;
pub mod rs;
pub mod run;
pub mod runs;
pub mod selfplay;
pub mod transitions;

pub use backend::RunBackend;
pub use error::{Result, TrainError};

/// Sets libtorch to one intra- and inter-op thread: rollouts already use
/// both cores, and one thread keeps reductions in a fixed order.
/// Only the first call in a process has an effect (libtorch refuses to
/// change its inter-op pool once it exists).
pub fn init() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        tch::set_num_threads(1);
        tch::set_num_interop_threads(1);
    });
}
