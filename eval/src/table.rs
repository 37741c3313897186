//! The `table` command: every victim under every attack (the paper's Table 1
//! shape), as Markdown on stdout and table.md, table.csv, table.json, table.png.
//! With `--cells DIR` each cell is kept in (or merged from) the cell cache
//! DIR; with `--range A..B` only those episodes of every cell are played
//! into DIR, for a scheduler that spreads a table over machines.

use std::time::Instant;

use anyhow::Result;

use crate::cells;
use crate::chart::write_chart;
use crate::cli::TableCmd;
use crate::report::{markdown, play_timed, rows, write_rows};
use crate::setup::{self, usage};

/// `dmat-run table`.
pub fn table(cmd: &TableCmd) -> Result<()> {
    let args = &cmd.table;
    // The range is checked before anything is planned, so a bad one
    // writes nothing (not even a synthetic bundle).
    if let Some(r) = &cmd.range {
        let Some(dir) = &cmd.cells else {
            return Err(usage(format!(
                "--range {r} needs --cells DIR (the folder its part files go into)"
            )));
        };
        if args.episodes == 0 {
            return Err(usage("--episodes must be at least 1"));
        }
        let range = setup::parse_range("--range", r, args.episodes)?;
        // Nothing goes to --out: the parts are all this run writes.
        let plan = setup::plan_cells_only(args)?;
        let all: Vec<(usize, usize)> = (0..plan.victims.len())
            .flat_map(|v| (0..plan.attacks.len()).map(move |a| (v, a)))
            .collect();
        let start = Instant::now();
        let reuse = cells::play_cells(&plan, dir, &all, range)?;
        eprintln!(
            "dmat-run: episodes {}..{} of {} cells ({} already there) in {:.1} s into {}",
            range.0,
            range.1,
            reuse.cells,
            reuse.reused,
            start.elapsed().as_secs_f64(),
            dir.display()
        );
        return Ok(());
    }
    let plan = setup::plan(args)?;
    let (results, total, elapsed) = match &cmd.cells {
        None => play_timed(&plan)?,
        Some(dir) => {
            let start = Instant::now();
            let (eps, reuse) = cells::play(&plan, dir)?;
            eprintln!(
                "dmat-run: {} of {} cells reused from {} ({} merged from parts)",
                reuse.reused,
                reuse.cells,
                dir.display(),
                reuse.merged
            );
            let total = (plan.victims.len() * plan.attacks.len() * plan.episodes) as u64;
            (eps, total, start.elapsed().as_secs_f64())
        }
    };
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
