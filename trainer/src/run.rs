//! The resumable run every training command is: resume its checkpoint or
//! start afresh, keep the log rows the checkpoint covers, then per
//! iteration the command's step, the checkpoint, the CSV row and the
//! progress bar, and at the end the curves. Written once so that every
//! command resumes, logs and checkpoints alike; each supplies its step
//! ([`Step`]).

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::backend::RunBackend;
use crate::checkpoint::{self, append_log, replace_dir, truncate_log};
use crate::error::Result;

/// The checkpoint folder of the run in `out`.
pub fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// The CSV log of the run in `out`.
pub fn log_path(out: &Path) -> PathBuf {
    out.join("log.csv")
}

/// What a run's checkpoint records, as far as resuming needs it.
pub trait RunState: Serialize + DeserializeOwned {
    /// The checkpoint's `kind`.
    const KIND: &'static str;
    /// What must be the same for a run to be resumed.
    type Settings: PartialEq;
    fn settings(&self) -> &Self::Settings;
    /// The executor the run's rollouts ran on.
    fn backend(&self) -> RunBackend;
    /// Whether this checkpoint may be resumed by a run asking for `asked`.
    fn resumable(&self, asked: &Self::Settings) -> bool {
        self.settings() == asked
    }
}

/// The checkpoint of the run in `out` to resume (refused when it was made
/// with other settings than `settings`) and the executor the run plays on
/// ([`RunBackend::choose`]: `asked`, resolved at the largest rollout batch
/// `batch` for a new run).
pub fn resume<S: RunState>(
    out: &Path,
    settings: &S::Settings,
    asked: dmat::Backend,
    batch: usize,
) -> Result<(Option<S>, RunBackend)> {
    let resumed = checkpoint::resume(out, S::KIND, |s: &S| s.resumable(settings))?;
    let backend = RunBackend::choose(
        asked,
        resumed.as_ref().map(S::backend),
        batch,
        &checkpoint_dir(out),
    )?;
    Ok((resumed, backend))
}

/// Keeps the header and the `done` rows of the log in `out` that the
/// checkpoint covers (later rows are replayed); creates it if missing.
pub fn start_log(out: &Path, done: usize, header: &str) -> Result<()> {
    truncate_log(&log_path(out), done, header)
}

/// Replaces the checkpoint of the run in `out` by what `save` writes and `state`.
pub fn write_checkpoint<S: Serialize>(
    out: &Path,
    state: &S,
    save: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    replace_dir(&checkpoint_dir(out), |dir| {
        save(dir)?;
        checkpoint::write_state(dir, state)
    })
}

/// One command's iterations, driven by [`drive`].
pub trait Step {
    /// The checkpoint's state.
    type State: Serialize;
    /// One CSV row.
    type Row;
    fn state(&self) -> &Self::State;
    /// Whether the run has done what was asked.
    fn finished(&self) -> bool;
    /// Runs one iteration and returns its row (the state already counts it).
    fn step(&mut self) -> Result<Self::Row>;
    /// Writes the weights and optimiser state into a checkpoint folder
    /// (the driver writes the state beside them).
    fn save(&self, dir: &Path) -> Result<()>;
    /// The row as the log writes it.
    fn csv(&self, row: &Self::Row) -> String;
    /// The progress bar's position.
    fn position(&self) -> usize;
    /// The progress bar's message after `row`.
    fn message(&self, row: &Self::Row) -> String;
}

/// The progress bar of a run.
pub struct Progress<'a> {
    /// No bar (tests).
    pub quiet: bool,
    pub label: &'a str,
    pub unit: &'a str,
    pub len: usize,
}

/// `curves.png` of a run: its title, the log column on the x axis, and
/// each series as (legend, column, factor) ([`crate::plot::log_curves`]).
pub struct Curves<'a> {
    pub title: &'a str,
    pub x: &'a str,
    pub series: &'a [(&'a str, &'a str, f64)],
}

/// Runs `job`'s iterations in `out` until it is finished, each followed by
/// its checkpoint, its log row and the bar; then draws `curves`. Returns
/// the rows of the iterations done in this call.
pub fn drive<J: Step>(
    out: &Path,
    job: &mut J,
    progress: Progress<'_>,
    curves: Option<Curves<'_>>,
) -> Result<Vec<J::Row>> {
    let bar = crate::progress::bar(
        progress.quiet,
        progress.label,
        progress.unit,
        progress.len,
        job.position(),
    );
    let mut rows = Vec::new();
    while !job.finished() {
        let row = job.step()?;
        write_checkpoint(out, job.state(), |dir| job.save(dir))?;
        append_log(&log_path(out), &job.csv(&row))?;
        bar.set_position(job.position().min(progress.len) as u64);
        bar.set_message(job.message(&row));
        rows.push(row);
    }
    bar.finish_and_clear();
    if let Some(c) = curves {
        crate::plot::log_curves(out, c.title, c.x, c.series)?;
    }
    Ok(rows)
}
