//! How well a Robust Sarsa run's critic fits held-out play, over its last
//! iterations. One iteration's held-out R² is a poor figure for a victim
//! that wins nearly every episode: the Monte Carlo return's variance then
//! comes from the few episodes it loses, and one batch of 16 holds one or
//! none. The mean over a window of the last iterations is the figure to
//! read, with its lowest and highest beside it to show the swing.

use std::path::Path;

use crate::error::{Result, TrainError};
use crate::plot::log_columns;

/// A critic run's fit over its last iterations (from its `log.csv`).
#[derive(Clone, Debug, PartialEq)]
pub struct CriticFit {
    pub iterations: usize,
    pub env_steps: f64,
    /// The iterations the means below are over (the window, or every
    /// iteration of a shorter run).
    pub window: usize,
    /// Mean held-out TD loss over the window.
    pub heldout_td: f64,
    /// Held-out R² of the critic against the Monte Carlo return: the
    /// window's mean, lowest and highest.
    pub r2_mean: f64,
    pub r2_min: f64,
    pub r2_max: f64,
}

/// The fit of the Robust Sarsa run folder `run` over its last `last`
/// iterations.
pub fn critic_fit(run: &Path, last: usize) -> Result<CriticFit> {
    if last == 0 {
        return Err(TrainError::invalid("--last", "must be at least 1"));
    }
    let [it, steps, td, r2] = log_columns(
        &run.join("log.csv"),
        ["iteration", "env_steps", "heldout_td", "heldout_mc_r2"],
        "a Robust Sarsa run",
    )?;
    let n = it.len();
    let a = n.saturating_sub(last);
    let w = (n - a) as f64;
    let r2 = &r2[a..];
    Ok(CriticFit {
        iterations: it[n - 1] as usize,
        env_steps: steps[n - 1],
        window: n - a,
        heldout_td: td[a..].iter().sum::<f64>() / w,
        r2_mean: r2.iter().sum::<f64>() / w,
        r2_min: r2.iter().copied().fold(f64::INFINITY, f64::min),
        r2_max: r2.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(log: &str) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("log.csv"), log).unwrap();
        d
    }

    const HEAD: &str =
        "iteration,env_steps,td_loss,robust_loss,mean_q,mean_target,heldout_td,heldout_mc_r2\n";

    /// Four iterations, the last three: TD (0.3 + 0.2 + 0.1) / 3 = 0.2,
    /// R² (−0.5 + 0.8 + 0.6) / 3 = 0.3, from −0.5 to 0.8; counted by hand.
    #[test]
    fn the_window_is_the_last_iterations() {
        let d = run(&format!(
            "{HEAD}1,100,0,0,0,0,0.9,-3\n2,200,0,0,0,0,0.3,-0.5\n\
             3,300,0,0,0,0,0.2,0.8\n4,410,0,0,0,0,0.1,0.6\n"
        ));
        let f = critic_fit(d.path(), 3).unwrap();
        assert_eq!((f.iterations, f.env_steps, f.window), (4, 410.0, 3));
        assert!((f.heldout_td - 0.2).abs() < 1e-12, "{f:?}");
        assert!((f.r2_mean - 0.3).abs() < 1e-12, "{f:?}");
        assert_eq!((f.r2_min, f.r2_max), (-0.5, 0.8));
        // A window longer than the run is the whole run.
        let f = critic_fit(d.path(), 30).unwrap();
        assert_eq!(f.window, 4);
        assert!((f.r2_mean - (-3.0 - 0.5 + 0.8 + 0.6) / 4.0).abs() < 1e-12);
    }

    #[test]
    fn a_log_of_another_kind_or_a_bad_window_is_refused() {
        let d = run("iteration,env_steps,eps,wins,losses,ties\n1,100,1.5,3,1,0\n");
        let e = critic_fit(d.path(), 30).unwrap_err().to_string();
        assert!(e.contains("no column `heldout_td`"), "{e}");
        let d = run(&format!("{HEAD}1,100,0,0,0,0,x,0.5\n"));
        let e = critic_fit(d.path(), 30).unwrap_err().to_string();
        assert!(e.contains("unreadable"), "{e}");
        let e = critic_fit(d.path(), 0).unwrap_err().to_string();
        assert!(e.contains("--last"), "{e}");
    }
}
