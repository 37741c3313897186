//! What every command reports from played episodes: win rates with Wilson
//! intervals, the rows of a table, and their Markdown, CSV, JSON and PNG outputs.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::play::{self, Episode, VictimOutcome};
use crate::setup::Plan;

/// z of a two-sided 95 % interval.
const Z95: f64 = 1.959_963_984_540_054;

/// Wilson score interval of `k` successes in `n` trials (95 %).
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = Z95 * Z95;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = Z95 / denom * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    // At k = 0 and k = n the bounds are exactly 0 and 1; rounding would
    // leave a 1e-18 there.
    let lo = if k == 0.0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if k == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    (lo, hi)
}

/// One (victim, attack) cell.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub game: String,
    pub victim: String,
    pub bundle: String,
    pub attack: String,
    pub eps: f32,
    pub steps: usize,
    pub horizon: usize,
    pub seed: u64,
    pub episodes: usize,
    pub wins: usize,
    pub ties: usize,
    pub losses: usize,
    pub win_rate: f64,
    pub win_lo95: f64,
    pub win_hi95: f64,
    pub tie_rate: f64,
    pub loss_rate: f64,
    /// Attack win rate minus clean win rate.
    pub win_diff: f64,
    /// |win_diff|: the paper's metric.
    pub abs_win_diff: f64,
    pub mean_steps: f64,
    /// Episodes per end reason.
    pub reasons: BTreeMap<String, usize>,
}

/// The whole JSON file.
#[derive(Debug, Serialize)]
pub struct Report {
    pub game: String,
    pub episodes: usize,
    pub seed: u64,
    pub eps: f32,
    pub steps: usize,
    /// The executor that ran the networks and attacks ([`Plan::backend_used`]).
    pub backend: String,
    pub rows: Vec<Row>,
}

fn reason_name(r: Option<dmat_games::EndReason>) -> String {
    match r {
        Some(r) => format!("{r:?}"),
        None => "None".into(),
    }
}

/// Rows in victim-major order; clean is each victim's first row.
pub fn rows(plan: &Plan, results: &[Vec<Vec<Episode>>]) -> Vec<Row> {
    let mut rows = Vec::new();
    for (v, per_attack) in plan.victims.iter().zip(results) {
        let mut clean_rate = 0.0;
        for (a, eps) in plan.attacks.iter().zip(per_attack) {
            let n = eps.len();
            let count = |o| eps.iter().filter(|e| e.outcome == o).count();
            let (wins, ties, losses) = (
                count(VictimOutcome::Win),
                count(VictimOutcome::Tie),
                count(VictimOutcome::Loss),
            );
            let rate = |k: usize| k as f64 / n as f64;
            let win_rate = rate(wins);
            if a.config.is_none() {
                clean_rate = win_rate;
            }
            let (lo, hi) = wilson(wins, n);
            let mut reasons = BTreeMap::new();
            for e in eps {
                *reasons.entry(reason_name(e.reason)).or_insert(0) += 1;
            }
            rows.push(Row {
                game: plan.game.name().into(),
                victim: v.label.clone(),
                bundle: v.dir.display().to_string(),
                attack: a.name.clone(),
                eps: if a.config.is_some() { plan.eps } else { 0.0 },
                steps: match &a.config {
                    Some(c) if c.kind != dmat::AttackKind::Random => plan.steps,
                    _ => 0,
                },
                horizon: match &a.config {
                    Some(c) if c.kind == dmat::AttackKind::Fla => a.horizon.unwrap_or(v.horizon),
                    _ => 0,
                },
                seed: plan.seed,
                episodes: n,
                wins,
                ties,
                losses,
                win_rate,
                win_lo95: lo,
                win_hi95: hi,
                tie_rate: rate(ties),
                loss_rate: rate(losses),
                win_diff: win_rate - clean_rate,
                abs_win_diff: (win_rate - clean_rate).abs(),
                mean_steps: eps.iter().map(|e| e.steps as f64).sum::<f64>() / n as f64,
                reasons,
            });
        }
    }
    rows
}

pub fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// A compact table cell: the win rate, and for an attack `(|Δ| to clean)`.
pub fn cell(r: &Row) -> String {
    if r.attack == "clean" {
        pct(r.win_rate)
    } else {
        format!("{} ({})", pct(r.win_rate), pct(r.abs_win_diff))
    }
}

/// The Markdown report: the compact table (the paper's Table 1 shape), then
/// every count.
pub fn markdown(plan: &Plan, rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "### {}: victim win rate % (|Δ| to clean), {}\n",
        plan.game,
        plan.settings_line()
    );
    let names: Vec<&str> = plan.attacks.iter().map(|a| a.name.as_str()).collect();
    let _ = writeln!(s, "| victim | {} |", names.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(names.len()));
    for chunk in rows.chunks(plan.attacks.len()) {
        let cells: Vec<String> = chunk.iter().map(cell).collect();
        let _ = writeln!(s, "| {} | {} |", chunk[0].victim, cells.join(" | "));
    }
    s.push('\n');
    s.push_str(&details(rows));
    s
}

/// Every count of every row, as a Markdown table.
pub fn details(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| victim | attack | h | win % | 95 % CI | tie % | loss % | win − clean | W/T/L | mean steps |"
    );
    let _ = writeln!(s, "|---|---|---:|---:|---|---:|---:|---:|---|---:|");
    for r in rows {
        let h = if r.attack.starts_with("fla") {
            r.horizon.to_string()
        } else {
            "–".into()
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | [{}, {}] | {} | {} | {:+.1} | {}/{}/{} | {:.1} |",
            r.victim,
            r.attack,
            h,
            pct(r.win_rate),
            pct(r.win_lo95),
            pct(r.win_hi95),
            pct(r.tie_rate),
            pct(r.loss_rate),
            100.0 * r.win_diff,
            r.wins,
            r.ties,
            r.losses,
            r.mean_steps
        );
    }
    s
}

/// A CSV field, quoted when it holds a comma, a quote or a line break.
pub fn csv_field(x: &str) -> String {
    if x.contains([',', '"', '\n']) {
        format!("\"{}\"", x.replace('"', "\"\""))
    } else {
        x.to_string()
    }
}

/// CSV, one line per row; numbers in fixed formats, so equal runs give equal bytes.
pub fn csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "game,victim,bundle,attack,eps,steps,horizon,seed,episodes,wins,ties,losses,win_rate,win_lo95,win_hi95,tie_rate,loss_rate,win_diff,abs_win_diff,mean_steps\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.3}",
            csv_field(&r.game),
            csv_field(&r.victim),
            csv_field(&r.bundle),
            csv_field(&r.attack),
            r.eps,
            r.steps,
            r.horizon,
            r.seed,
            r.episodes,
            r.wins,
            r.ties,
            r.losses,
            r.win_rate,
            r.win_lo95,
            r.win_hi95,
            r.tie_rate,
            r.loss_rate,
            r.win_diff,
            r.abs_win_diff,
            r.mean_steps
        );
    }
    s
}

/// The progress bar of a run of `total` episodes (stderr).
pub fn progress_bar(total: u64) -> ProgressBar {
    let progress = ProgressBar::new(total);
    progress.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} episodes, {per_sec}, eta {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    progress
}

/// Plays every pair of `plan` with a progress bar: the episodes
/// (`[victim][attack][episode]`), the number played and the seconds taken.
pub fn play_timed(plan: &Plan) -> Result<(play::Episodes, u64, f64)> {
    let total = (plan.victims.len() * plan.attacks.len() * plan.episodes) as u64;
    let progress = progress_bar(total);
    let start = Instant::now();
    let results = play::play_all(plan, &progress)?;
    progress.finish_and_clear();
    Ok((results, total, start.elapsed().as_secs_f64()))
}

/// Writes `text` to `name` in the output folder.
pub fn write_out(plan: &Plan, name: &str, text: &str) -> Result<()> {
    let p = plan.out.join(name);
    std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
}

/// Writes `STEM.md`, `STEM.csv` and `STEM.json` of `rows`; returns the report.
pub fn write_rows(plan: &Plan, stem: &str, md: &str, rows: Vec<Row>) -> Result<Report> {
    write_out(plan, &format!("{stem}.md"), md)?;
    write_out(plan, &format!("{stem}.csv"), &csv(&rows))?;
    let report = Report {
        game: plan.game.name().into(),
        episodes: plan.episodes,
        seed: plan.seed,
        eps: plan.eps,
        steps: plan.steps,
        backend: plan.backend_used().into(),
        rows,
    };
    let mut json = serde_json::to_string_pretty(&report).context("serialising the report")?;
    json.push('\n');
    write_out(plan, &format!("{stem}.json"), &json)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::wilson;

    #[test]
    fn wilson_known_values() {
        // 8 of 10: Wilson 95 % interval [0.4902, 0.9433] (hand-computed).
        let (lo, hi) = wilson(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-4, "{lo} {hi}");
        assert_eq!(wilson(0, 100).0, 0.0);
        assert_eq!(wilson(100, 100).1, 1.0);
        let (lo, hi) = wilson(20, 20);
        assert!(hi == 1.0 && (lo - 0.8389).abs() < 1e-4, "{lo} {hi}");
    }
}
