//! Where a self-play or hardening run's training time goes: a few more
//! iterations of the run, on a scratch copy (the run itself is not
//! touched), with the wall time spent stepping the games (`Player::step`:
//! physics, rules and observations, on all cores) counted apart from the
//! rest (both agents' networks through the runtime, the attacks a
//! hardening method plays, the PPO update, snapshots).
//!
//! `cargo run --release -p dmat-trainer --example physics_share -- RUN [ITERATIONS]`
//! (RUN a self-play or a hardening run folder)
//!
//! Prints env steps/s of training, the stepping rate the same games reach
//! inside it, and the physics' share of the training time. Measure on an
//! otherwise idle machine: the two cores are the resource being split.

use std::path::{Path, PathBuf};

use dmat_trainer::harden::{self, Budget, load_pair};
use dmat_trainer::rollout::stepping_seconds;
use dmat_trainer::selfplay::{self, RunOptions};

fn copy_run(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let name = e.file_name();
        // The bundles each iteration plays are rewritten by the copy.
        if name == "rollout" {
            continue;
        }
        let (src, dst) = (e.path(), to.join(&name));
        if e.file_type()?.is_dir() {
            copy_run(&src, &dst)?;
        } else {
            std::fs::copy(&src, &dst)?;
        }
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let run = PathBuf::from(args.next().ok_or("usage: physics_share RUN [ITERATIONS]")?);
    let iterations: usize = match args.next() {
        Some(n) => n
            .parse()
            .map_err(|_| format!("ITERATIONS: `{n}` is not a count"))?,
        None => 10,
    };
    dmat_trainer::init();
    let scratch = tempfile::tempdir()?;
    let copy = scratch.path().join("run");
    copy_run(&run, &copy)?;
    let before = stepping_seconds();
    // Each iteration's (env steps so far, steps/s), from the run's own logs.
    let (start_iteration, start_steps, rows): (usize, u64, Vec<(u64, f64)>) =
        match load_pair(&run)?.harden {
            Some(state) => {
                let logs = harden::run(
                    &state.settings,
                    Budget::Iterations(state.iteration + iterations),
                    &copy,
                    true,
                )?;
                let rows = logs.iter().map(|l| (l.env_steps, l.steps_per_s)).collect();
                (state.iteration, state.env_steps, rows)
            }
            None => {
                let state = selfplay::read_state(&run)?;
                let logs = selfplay::run(
                    &state.settings,
                    state.iteration + iterations,
                    &copy,
                    &RunOptions { quiet: true },
                )?;
                let rows = logs.iter().map(|l| (l.env_steps, l.steps_per_s)).collect();
                (state.iteration, state.env_steps, rows)
            }
        };
    let stepping = stepping_seconds() - before;
    let (mut steps, mut secs) = (0u64, 0.0);
    let mut last = start_steps;
    for &(env_steps, per_s) in &rows {
        steps += env_steps - last;
        secs += (env_steps - last) as f64 / per_s;
        last = env_steps;
    }
    println!(
        "{}: {} iterations after {}, {} env steps in {:.1} s",
        run.display(),
        rows.len(),
        start_iteration,
        steps,
        secs
    );
    println!(
        "| training env steps/s | stepping inside it (env steps/s) | physics share of training time |"
    );
    println!("|---:|---:|---:|");
    println!(
        "| {:.0} | {:.0} | {:.0} % |",
        steps as f64 / secs,
        steps as f64 / stepping,
        100.0 * stepping / secs
    );
    Ok(())
}
