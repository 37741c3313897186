//! Which executor a run's rollouts run on. The runtime's two executors
//! (its own and ONNX Runtime) agree to float rounding but not bit for bit,
//! so a run records the one it started on and keeps it when resumed: its
//! committed log then replays exactly.
//!
//! A run records a *concrete* executor, never `auto`, and opens every
//! rollout runtime on it. `Backend::Auto` chooses per call by batch size,
//! and a rollout's batch shrinks as its episodes end (16 games start, the
//! last one plays alone), so under `auto` one rollout of more than
//! [`dmat::NATIVE_MAX_BATCH`] episodes would run on both executors, and
//! where it switches depends on that tuning constant. Resolved once, at
//! the run's largest rollout batch, and then fixed, the record alone says
//! what every call ran on, whatever the constant becomes later.

use std::path::Path;

use dmat::Backend;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};

/// The executor of every rollout of a run (`backend` in its `state.json`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunBackend {
    /// The runtime's own executor.
    Native,
    /// ONNX Runtime.
    Ort,
}

impl RunBackend {
    /// What a state written before the field existed ran on: every run
    /// before the native executor was on ONNX Runtime. The serde default of
    /// every run state's `backend`.
    pub fn legacy() -> RunBackend {
        RunBackend::Ort
    }

    pub fn name(self) -> &'static str {
        self.runtime().name()
    }

    /// The runtime's option that runs every call on this executor.
    pub fn runtime(self) -> Backend {
        match self {
            RunBackend::Native => Backend::Native,
            RunBackend::Ort => Backend::Ort,
        }
    }

    /// What `asked` resolves to for a run whose largest rollout batch is `batch`.
    pub fn resolve(asked: Backend, batch: usize) -> RunBackend {
        match asked.resolve(batch.max(1)) {
            Backend::Native => RunBackend::Native,
            _ => RunBackend::Ort,
        }
    }

    /// The executor a run plays on: a new run (`recorded` is `None`) the
    /// one `asked` resolves to at its largest rollout batch `batch`; a
    /// resumed run the one its checkpoint in `ckpt` recorded. `auto` asks
    /// for no executor in particular and never contradicts a record; an
    /// explicit `native` or `ort` that differs from it is refused.
    pub fn choose(
        asked: Backend,
        recorded: Option<RunBackend>,
        batch: usize,
        ckpt: &Path,
    ) -> Result<RunBackend> {
        match recorded {
            None => Ok(RunBackend::resolve(asked, batch)),
            Some(r) if asked == Backend::Auto || asked == r.runtime() => Ok(r),
            Some(r) => Err(TrainError::invalid(
                "--backend",
                format!(
                    "the run in {} rolled out on `{r}` (its checkpoint's `backend`; a \
                     checkpoint without one is from before the native executor, on `ort`), \
                     and resumed on `{asked}` it would no longer replay its log: give \
                     --backend {r} or auto, or start a new run in another --out",
                    ckpt.parent().unwrap_or(ckpt).display()
                ),
            )),
        }
    }
}

impl std::fmt::Display for RunBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_runs_resolve_resumed_runs_keep_their_record() {
        let p = Path::new("run/checkpoint");
        let big = dmat::NATIVE_MAX_BATCH + 1;
        assert_eq!(
            RunBackend::choose(Backend::Auto, None, 4, p).unwrap(),
            RunBackend::Native
        );
        assert_eq!(
            RunBackend::choose(Backend::Auto, None, big, p).unwrap(),
            RunBackend::Ort
        );
        assert_eq!(
            RunBackend::choose(Backend::Native, None, big, p).unwrap(),
            RunBackend::Native
        );
        assert_eq!(
            RunBackend::choose(Backend::Ort, None, 1, p).unwrap(),
            RunBackend::Ort
        );
        for r in [RunBackend::Native, RunBackend::Ort] {
            assert_eq!(RunBackend::choose(Backend::Auto, Some(r), 1, p).unwrap(), r);
            assert_eq!(
                RunBackend::choose(Backend::Auto, Some(r), big, p).unwrap(),
                r
            );
            assert_eq!(RunBackend::choose(r.runtime(), Some(r), 1, p).unwrap(), r);
        }
        let err = RunBackend::choose(Backend::Native, Some(RunBackend::Ort), 1, p).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.starts_with("--backend:") && msg.contains("`ort`"),
            "{msg}"
        );
        assert_eq!(
            serde_json::to_string(&RunBackend::Native).unwrap(),
            "\"native\""
        );
    }
}
