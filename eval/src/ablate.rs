//! The `ablate` command (the paper's Table 2 shape: `fla` at several
//! horizons next to the other attacks), played through the `table` machinery.

use std::fmt::Write as _;

use anyhow::Result;

use crate::chart;
use crate::cli::AblateArgs;
use crate::report::{self, Row};
use crate::setup::{self, Plan};

/// The Table-2-shaped Markdown: one row per attack (clean first, then the
/// other attacks, then `fla` per horizon), one column per victim, cells
/// `win % (|Δ| to clean)`; then every count.
pub fn ablate_markdown(plan: &Plan, rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "### {}: horizon ablation, victim win rate % (|Δ| to clean), {}\n",
        plan.game,
        plan.settings_line()
    );
    let per_victim: Vec<&[Row]> = rows.chunks(plan.attacks.len()).collect();
    let names: Vec<&str> = plan.victims.iter().map(|v| v.label.as_str()).collect();
    let _ = writeln!(s, "| attack | h | {} |", names.join(" | "));
    let _ = writeln!(s, "|---|---:|{}", "---:|".repeat(names.len()));
    for (a, spec) in plan.attacks.iter().enumerate() {
        let h = match spec.horizon {
            Some(h) => h.to_string(),
            None => "–".into(),
        };
        let cells: Vec<String> = per_victim.iter().map(|rs| report::cell(&rs[a])).collect();
        let _ = writeln!(s, "| {} | {h} | {} |", spec.name, cells.join(" | "));
    }
    s.push('\n');
    s.push_str(&report::details(rows));
    s
}

/// `dmat-run ablate`.
pub fn ablate(args: &AblateArgs) -> Result<()> {
    let plan = setup::plan_with(&args.table, &args.horizons)?;
    let (results, total, elapsed) = report::play_timed(&plan)?;
    let rows = report::rows(&plan, &results);
    let md = ablate_markdown(&plan, &rows);
    print!("{md}");
    let report = report::write_rows(&plan, "ablate", &md, rows)?;
    chart::write_chart(&plan, "ablate", &report.rows)?;
    eprintln!(
        "dmat-run: {total} episodes in {elapsed:.1} s on {} threads; wrote ablate.md, ablate.csv, ablate.json, ablate.png in {}",
        plan.threads,
        plan.out.display()
    );
    Ok(())
}
