//! A hardening run's victim win rate over its training, in windows of
//! iterations: the curves that say whether a step budget was enough. One
//! iteration's batch is too few episodes to read a trend from (32 in You
//! Shall Not Pass), a window of tens of them is not; a curve still rising
//! at the budget says the budget stopped the method before it had learnt
//! what it would.

use std::path::Path;

use crate::error::{Result, TrainError};
use crate::plot::log_columns;

/// One window of consecutive iterations.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    /// The window's last iteration, and the run's env steps at its end.
    pub last_iteration: usize,
    pub env_steps: f64,
    /// The victim's wins and all its episodes in the window's batches
    /// (played under the method's training attack, for the adversarial
    /// methods).
    pub wins: f64,
    pub episodes: f64,
}

impl Window {
    pub fn win_percent(&self) -> f64 {
        100.0 * self.wins / self.episodes
    }
}

/// The windows of `size` iterations of the hardening run folder `run`
/// (its `log.csv`), from its first iteration; the last holds what remains.
pub fn windows(run: &Path, size: usize) -> Result<Vec<Window>> {
    if size == 0 {
        return Err(TrainError::invalid("--window", "must be at least 1"));
    }
    let [it, steps, w, l, t] = log_columns(
        &run.join("log.csv"),
        ["iteration", "env_steps", "wins", "losses", "ties"],
        "a hardening run",
    )?;
    let n = it.len();
    Ok((0..n)
        .step_by(size)
        .map(|a| {
            let b = (a + size).min(n);
            let sum = |c: &[f64]| c[a..b].iter().sum::<f64>();
            Window {
                last_iteration: it[b - 1] as usize,
                env_steps: steps[b - 1],
                wins: sum(&w),
                episodes: sum(&w) + sum(&l) + sum(&t),
            }
        })
        .filter(|w| w.episodes > 0.0)
        .collect())
}

/// The first window ending at or after `env_steps`.
pub fn at(windows: &[Window], env_steps: f64) -> Option<&Window> {
    windows.iter().find(|w| w.env_steps >= env_steps)
}

/// The lowest and highest win rate of the windows ending in the run's last
/// `tail` env steps (past its last window's end minus `tail`).
pub fn tail_range(windows: &[Window], tail: f64) -> Option<(f64, f64)> {
    let end = windows.last()?.env_steps;
    windows
        .iter()
        .filter(|w| w.env_steps > end - tail)
        .map(Window::win_percent)
        .fold(None, |r, p| match r {
            None => Some((p, p)),
            Some((lo, hi)) => Some((lo.min(p), hi.max(p))),
        })
}

/// How much the last window's win rate exceeds that of the first window
/// ending at or past `span` env steps before it: whether the curve still
/// rose at the end (None for a run shorter than `span`).
pub fn gain(windows: &[Window], span: f64) -> Option<f64> {
    let end = windows.last()?;
    if end.env_steps - span < windows[0].env_steps {
        return None;
    }
    let from = at(windows, end.env_steps - span)?;
    Some(end.win_percent() - from.win_percent())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(log: &str) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("log.csv"), log).unwrap();
        d
    }

    /// Five iterations in windows of two: (3+1)/(4+4), 2/4 and the last
    /// iteration alone, 4/4; counted by hand.
    #[test]
    fn windows_sum_their_iterations() {
        let d = run("iteration,env_steps,eps,wins,losses,ties,return\n\
             1,100,1.5,3,1,0,0\n2,210,1.5,1,2,1,0\n3,300,1.5,2,2,0,0\n\
             4,420,1.5,0,3,1,0\n5,500,1.5,4,0,0,0\n");
        let w = windows(d.path(), 2).unwrap();
        let got: Vec<(usize, f64, f64)> = w
            .iter()
            .map(|w| (w.last_iteration, w.env_steps, w.win_percent()))
            .collect();
        assert_eq!(got, [(2, 210.0, 50.0), (4, 420.0, 25.0), (5, 500.0, 100.0)]);
        assert_eq!(at(&w, 211.0).map(|w| w.last_iteration), Some(4));
        assert_eq!(at(&w, 501.0), None);
        // The last 100 steps: the windows ending after 400.
        assert_eq!(tail_range(&w, 100.0), Some((25.0, 100.0)));
        // From the window ending at or past 500 - 200 = 300 (iteration 4's,
        // 25 %) to the last (100 %); a span longer than the run has none.
        assert_eq!(gain(&w, 200.0), Some(75.0));
        assert_eq!(gain(&w, 400.0), None);
    }

    #[test]
    fn a_log_of_another_kind_or_no_window_is_refused() {
        let d = run("iteration,env_steps,att_wins\n1,100,3\n");
        let e = windows(d.path(), 40).unwrap_err().to_string();
        assert!(e.contains("no column `wins`"), "{e}");
        let d = run("iteration,env_steps,eps,wins,losses,ties\n1,100,1.5,x,1,0\n");
        let e = windows(d.path(), 40).unwrap_err().to_string();
        assert!(e.contains("unreadable"), "{e}");
        let e = windows(d.path(), 0).unwrap_err().to_string();
        assert!(e.contains("--window"), "{e}");
    }
}
