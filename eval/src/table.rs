//! The `table` command: every victim under every attack (the paper's Table 1
//! shape), as Markdown on stdout and table.md, table.csv, table.json, table.png.

use anyhow::Result;

use crate::chart::write_chart;
use crate::cli::TableArgs;
use crate::report::{markdown, play_timed, rows, write_rows};
use crate::setup;

/// `dmat-run table`.
pub fn table(args: &TableArgs) -> Result<()> {
    let plan = setup::plan(args)?;
    let (results, total, elapsed) = play_timed(&plan)?;
    let rows = rows(&plan, &results);
    let md = markdown(&plan, &rows);
    print!("{md}");
    let report = write_rows(&plan, "table", &md, rows)?;
    write_chart(&plan, "table", &report.rows)?;
    eprintln!(
        "dmat-run: {total} episodes in {elapsed:.1} s on {} threads; wrote table.md, table.csv, table.json, table.png in {}",
        plan.threads,
        plan.out.display()
    );
    Ok(())
}
