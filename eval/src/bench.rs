//! The `bench` command: environment steps per second of each column, played
//! and timed on its own.

use std::fmt::Write as _;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::ProgressBar;

use crate::cli::TableArgs;
use crate::play;
use crate::setup::{self, Plan};

/// `dmat-run bench`: each column played on its own, timed.
pub fn bench(args: &TableArgs) -> Result<()> {
    let plan = setup::plan(args)?;
    let backend = plan.backend_used();
    let mut md = format!(
        "### {}: env steps/s ({} episodes per victim, {} threads, ε = {}, K = {}, backend {backend})\n\n\
         | attack | episodes | env steps | seconds | env steps/s | vs clean |\n|---|---:|---:|---:|---:|---:|\n",
        plan.game, plan.episodes, plan.threads, plan.eps, plan.steps
    );
    let mut csv = String::from("game,backend,attack,episodes,env_steps,seconds,steps_per_s\n");
    let mut clean_rate = None;
    for attack in &plan.attacks {
        let sub = Plan {
            attacks: vec![attack.clone()],
            ..plan.clone()
        };
        let progress = ProgressBar::new((sub.victims.len() * sub.episodes) as u64);
        let start = Instant::now();
        let results = play::play_all(&sub, &progress)?;
        let secs = start.elapsed().as_secs_f64();
        progress.finish_and_clear();
        let steps: usize = results.iter().flatten().flatten().map(|e| e.steps).sum();
        let rate = steps as f64 / secs;
        let clean = *clean_rate.get_or_insert(rate);
        let _ = writeln!(
            md,
            "| {} | {} | {steps} | {secs:.2} | {rate:.0} | {:.2}× |",
            attack.name,
            sub.victims.len() * sub.episodes,
            rate / clean
        );
        let _ = writeln!(
            csv,
            "{},{backend},{},{},{steps},{secs:.3},{rate:.1}",
            plan.game,
            attack.name,
            sub.victims.len() * sub.episodes
        );
    }
    print!("{md}");
    let p = plan.out.join("bench.csv");
    std::fs::write(&p, csv).with_context(|| format!("writing {}", p.display()))?;
    Ok(())
}
