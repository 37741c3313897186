//! What every command reports from played episodes: win rates with Wilson
//! intervals, the rows of a table, and their Markdown, CSV, JSON and PNG outputs.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::play::{self, Episode, VictimOutcome};
use crate::setup::{BLIND, BLIND_ATTACKER, Plan};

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

/// A paired difference of two win rates measured on the same episodes
/// (the same starts), with its 95 % interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PairedDiff {
    /// Win rate of the first play minus that of the second.
    pub diff: f64,
    pub lo95: f64,
    pub hi95: f64,
    /// Episodes won by the first play only, and by the second only.
    pub first_only: usize,
    pub second_only: usize,
    pub episodes: usize,
}

impl PairedDiff {
    /// Whether the whole interval lies above zero.
    pub fn above_zero(&self) -> bool {
        self.lo95 > 0.0
    }

    /// `+12.4 [+7.0, +17.8]`, in points.
    pub fn text(&self) -> String {
        format!(
            "{:+.1} [{:+.1}, {:+.1}]",
            100.0 * self.diff,
            100.0 * self.lo95,
            100.0 * self.hi95
        )
    }
}

/// Newcombe's hybrid score interval (his method 10, 1998, with his
/// correction of φ) for the
/// difference of two proportions measured on the same `n` pairs: `both`
/// pairs where both won, `first` where only the first did, `second` where
/// only the second did. Unlike the Wald interval it stays inside [−1, 1]
/// and is not degenerate when no pair disagrees.
pub fn paired_diff(both: usize, first: usize, second: usize, n: usize) -> PairedDiff {
    let neither = n - both - first - second;
    let (p1, p2) = (
        (both + first) as f64 / n as f64,
        (both + second) as f64 / n as f64,
    );
    let (l1, u1) = wilson(both + first, n);
    let (l2, u2) = wilson(both + second, n);
    let (a, b, c, d) = (both as f64, first as f64, second as f64, neither as f64);
    let den = ((a + b) * (c + d) * (a + c) * (b + d)).sqrt();
    // φ with Newcombe's correction where the pairs agree more than chance
    // (ad > bc): uncorrected, perfect agreement (no discordant pair) gives
    // φ = 1 and an interval of zero width.
    let cross = a * d - b * c;
    let phi = match (den > 0.0, cross > 0.0) {
        (false, _) => 0.0,
        (true, true) => (cross - n as f64 / 2.0).max(0.0) / den,
        (true, false) => cross / den,
    };
    let diff = p1 - p2;
    let lo = diff
        - ((p1 - l1).powi(2) - 2.0 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2).powi(2))
            .max(0.0)
            .sqrt();
    let hi = diff
        + ((u1 - p1).powi(2) - 2.0 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2).powi(2))
            .max(0.0)
            .sqrt();
    PairedDiff {
        diff,
        lo95: lo.max(-1.0),
        hi95: hi.min(1.0),
        first_only: first,
        second_only: second,
        episodes: n,
    }
}

/// Seeing worth: clean win rate minus blind win rate, paired episode for
/// episode (the same seeds, so the same starts).
pub fn seeing_worth(clean: &[Episode], blind: &[Episode]) -> PairedDiff {
    seeing_worth_of(clean, blind, VictimOutcome::Win)
}

/// The attacker's seeing worth: its win rate (the victim's loss rate) in
/// clean play minus under its own blind control, paired likewise.
pub fn attacker_seeing_worth(clean: &[Episode], blind: &[Episode]) -> PairedDiff {
    seeing_worth_of(clean, blind, VictimOutcome::Loss)
}

/// Paired difference in the rate of victim outcome `won` (the seeing
/// agent's win) between clean play and a blind control.
fn seeing_worth_of(clean: &[Episode], blind: &[Episode], won: VictimOutcome) -> PairedDiff {
    let n = clean.len().min(blind.len());
    let win = |e: &Episode| e.outcome == won;
    let (mut both, mut first, mut second) = (0, 0, 0);
    for (c, b) in clean.iter().zip(blind) {
        match (win(c), win(b)) {
            (true, true) => both += 1,
            (true, false) => first += 1,
            (false, true) => second += 1,
            (false, false) => {}
        }
    }
    paired_diff(both, first, second, n)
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
    /// `clean`, `attack` or `control` (the blind control: no ε budget).
    pub kind: String,
    /// How the agents' actions were taken (`mean`, `sample`, or per agent).
    pub actions: String,
    /// The start distribution the victim was played on.
    pub starts: String,
    /// A blind control's row: where its mean of the held block came from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blind_mean: Option<String>,
    /// A blind control's row: clean − blind, paired on the same episodes —
    /// in the victim's win rate for `blind`, in the attacker's (the
    /// victim's loss rate) for `blind-attacker`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seeing_worth: Option<PairedDiff>,
    /// Every episode's outcome for the victim in episode order, `W`, `T`
    /// or `L` (JSON only): the same episodes in every row, so any two rows
    /// can be paired.
    pub outcomes: String,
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
        let clean_eps = plan
            .attacks
            .iter()
            .zip(per_attack)
            .find(|(a, _)| a.is_clean())
            .map(|(_, e)| e.as_slice());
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
            if a.is_clean() {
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
                    Some(c) if c.kind == dmat::AttackKind::Fla => a.horizon_on(v.horizon),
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
                kind: a.kind().into(),
                actions: plan.actions.name(),
                starts: v.starts.name().into(),
                blind_mean: if a.blind {
                    Some(v.blind_source().name().to_string())
                } else if a.blind_attacker {
                    Some(v.attacker_blind_source().name().to_string())
                } else {
                    None
                },
                seeing_worth: match clean_eps {
                    Some(c) if a.blind => Some(seeing_worth(c, eps)),
                    Some(c) if a.blind_attacker => Some(attacker_seeing_worth(c, eps)),
                    _ => None,
                },
                outcomes: eps
                    .iter()
                    .map(|e| match e.outcome {
                        VictimOutcome::Win => 'W',
                        VictimOutcome::Tie => 'T',
                        VictimOutcome::Loss => 'L',
                    })
                    .collect(),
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
    if r.kind == "clean" {
        pct(r.win_rate)
    } else if r.kind == "control" {
        // Not an attack: what the victim loses by not seeing, signed.
        format!("{} ({:+.1})", pct(r.win_rate), 100.0 * r.win_diff)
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
    let names: Vec<String> = plan
        .attacks
        .iter()
        .map(|a| {
            if a.is_control() {
                format!("{} (control, win − clean)", a.name)
            } else {
                a.name.clone()
            }
        })
        .collect();
    let blind = plan.attacks.iter().any(|a| a.blind);
    let blind_attacker = plan.attacks.iter().any(|a| a.blind_attacker);
    let mut extra = String::new();
    if blind {
        extra.push_str(" seeing worth [95 % CI] |");
    }
    if blind_attacker {
        extra.push_str(" attacker's seeing worth [95 % CI] |");
    }
    let _ = writeln!(s, "| victim | {} |{extra}", names.join(" | "));
    let _ = writeln!(
        s,
        "|---|{}{}",
        "---:|".repeat(names.len()),
        "---:|".repeat(usize::from(blind) + usize::from(blind_attacker))
    );
    for chunk in rows.chunks(plan.attacks.len()) {
        let cells: Vec<String> = chunk.iter().map(cell).collect();
        let worth_of = |name: &str| {
            chunk
                .iter()
                .find(|r| r.attack == name)
                .and_then(|r| r.seeing_worth)
                .map_or(" – |".to_string(), |w| format!(" {} |", w.text()))
        };
        let mut worth = String::new();
        if blind {
            worth.push_str(&worth_of(BLIND));
        }
        if blind_attacker {
            worth.push_str(&worth_of(BLIND_ATTACKER));
        }
        let _ = writeln!(s, "| {} | {} |{worth}", chunk[0].victim, cells.join(" | "));
    }
    s.push('\n');
    if blind {
        s.push_str(BLIND_NOTE);
    }
    if blind_attacker {
        s.push_str(BLIND_ATTACKER_NOTE);
    }
    if blind || blind_attacker {
        for r in rows.iter().filter(|r| r.kind == "control") {
            let which = if r.attack == BLIND {
                String::new()
            } else {
                format!(" `{}`", r.attack)
            };
            let _ = writeln!(
                s,
                "- {}{which}: mean from {}",
                r.victim,
                r.blind_mean.as_deref().unwrap_or("?")
            );
        }
        s.push('\n');
    }
    s.push_str(&details(rows));
    s
}

/// What the `blind-attacker` column is, under every table that has it.
pub const BLIND_ATTACKER_NOTE: &str = "`blind-attacker` is the same control on the other seat: \
the attacker plays with its view of the victim held at its mean, every step. The attacker's \
seeing worth = its clean win rate (the victim's loss rate) − its blind win rate, paired on the \
same episodes. An attacker that does not look at the victim has no use for what the victim \
sees of it either.\n\n";

/// What the blind column is, under every table that has it.
pub const BLIND_NOTE: &str = "`blind` is a control, not an attack (no ε budget): the victim \
plays with its opponent block held at its mean, every step. Seeing worth = clean win rate − \
blind win rate, paired on the same episodes (Newcombe's interval for paired proportions). A \
robustness number about a victim whose seeing worth is not above zero measures an input it \
does not use.\n\n";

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
        "game,victim,bundle,attack,eps,steps,horizon,seed,episodes,wins,ties,losses,win_rate,win_lo95,win_hi95,tie_rate,loss_rate,win_diff,abs_win_diff,mean_steps,kind,actions,starts,blind_mean,seeing_worth,seeing_lo95,seeing_hi95\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.3},{},{},{},{},{}",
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
            r.mean_steps,
            r.kind,
            csv_field(&r.actions),
            r.starts,
            csv_field(r.blind_mean.as_deref().unwrap_or("")),
            r.seeing_worth.map_or(",,".into(), |w| format!(
                "{:.6},{:.6},{:.6}",
                w.diff, w.lo95, w.hi95
            ))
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
    let (from, to) = plan.episode_range();
    let total = (plan.victims.len() * plan.attacks.len() * to.saturating_sub(from)) as u64;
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
    use super::{paired_diff, wilson};

    /// Newcombe's method 10 by hand for 36 / 12 / 2 / 0 of 50 pairs (both,
    /// first only, second only, neither): p1 = 0.96, p2 = 0.76, D = 0.2;
    /// Wilson 95 % of 48/50 [0.86541, 0.98897], of 38/50 [0.62589,
    /// 0.85703]; φ = (0·36 − 12·2)/√(48·2·38·12) = −0.11472;
    /// δ = √(0.09459² + 2·0.11472·0.09459·0.09703 + 0.09703²) = 0.14307,
    /// ε = √(0.02897² + 2·0.11472·0.02897·0.13411 + 0.13411²) = 0.14041:
    /// [0.0569, 0.3404].
    #[test]
    fn paired_interval_by_hand() {
        let close = |x: f64, want: f64| (x - want).abs() < 2e-4;
        let a = paired_diff(36, 12, 2, 50);
        assert!(close(a.diff, 0.2), "{a:?}");
        assert!(close(a.lo95, 0.0569) && close(a.hi95, 0.3404), "{a:?}");
        assert_eq!((a.first_only, a.second_only, a.episodes), (12, 2, 50));
        // No pair disagrees: the difference is 0 and, with φ corrected to
        // (100 − 10)/100 = 0.9, the interval is ±0.2007·√0.2 = ±0.0898
        // (Wilson of 10/20: [0.2993, 0.7007]), not [0, 0] as Wald's.
        let c = paired_diff(10, 0, 0, 20);
        assert_eq!(c.diff, 0.0);
        assert!(close(c.lo95, -0.0898) && close(c.hi95, 0.0898), "{c:?}");
        // All first: +1, the interval stays inside [-1, 1].
        let d = paired_diff(0, 20, 0, 20);
        assert_eq!(d.diff, 1.0);
        assert!(d.hi95 <= 1.0 && d.lo95 > 0.5 && d.above_zero(), "{d:?}");
    }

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
