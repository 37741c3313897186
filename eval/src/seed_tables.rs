//! The tables over training seeds: per method the seed mean ± sd of
//! each cell (Tables 1 and 2), and every seed's own cells beside them
//! (`results/seeds/seeds.md`, `seeds.csv`), from the rows of the one
//! table every seed bundle was played in.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::Result;

use crate::claims::Sight;
use crate::cli::ResultsArgs;
use crate::report::{self, Row, pct};
use crate::seeds::{Measured, Seed, spread};

/// Per method, each seed bundle's win rate and difference to its own
/// clean win rate, from the table's rows.
pub fn measured(seeds: &BTreeMap<String, Vec<String>>, rows: &[Row]) -> Measured {
    let mut m = Measured::default();
    for (method, labels) in seeds {
        let per_seed = labels
            .iter()
            .map(|l| Seed {
                label: l.clone(),
                cells: rows
                    .iter()
                    .filter(|r| &r.victim == l)
                    .map(|r| (r.attack.clone(), (r.win_rate, r.win_diff)))
                    .collect(),
            })
            .collect();
        m.methods.insert(method.clone(), per_seed);
    }
    m
}

/// How many seeds a method has, for the tables' headers.
fn n_seeds(seeds: &BTreeMap<String, Vec<String>>, method: &str) -> usize {
    seeds.get(method).map_or(0, Vec::len)
}

/// Table 1 in the paper's shape: methods × attacks, seed means.
pub fn table1(
    args: &ResultsArgs,
    m: &Measured,
    seeds: &BTreeMap<String, Vec<String>>,
    attacks: &[String],
    sight: &BTreeMap<String, Sight>,
) -> Result<String> {
    let mut s = String::new();
    let seeing = !sight.is_empty();
    let (head, rule) = if seeing {
        (" seeing worth |", "---:|")
    } else {
        ("", "")
    };
    let _ = writeln!(s, "| victim | {} |{head} seeds |", attacks.join(" | "));
    let _ = writeln!(s, "|---|{}{rule}---:|", "---:|".repeat(attacks.len()));
    let mut victims = vec![args.reference.clone()];
    victims.extend(args.table1.iter().cloned());
    for v in &victims {
        let mut cells = Vec::new();
        for a in attacks {
            cells.push(m.cell(v, a)?);
        }
        if seeing {
            cells.push(sight.get(v).map_or("–".into(), Sight::cell));
        }
        let _ = writeln!(s, "| {v} | {} | {} |", cells.join(" | "), n_seeds(seeds, v));
    }
    Ok(s)
}

/// Table 2 in the paper's shape: attacks × horizons, seed means.
pub fn table2(
    args: &ResultsArgs,
    m: &Measured,
    seeds: &BTreeMap<String, Vec<String>>,
    attacks: &[String],
) -> Result<String> {
    let mut s = String::new();
    let heads: Vec<String> = args
        .table2
        .iter()
        .map(|v| match n_seeds(seeds, v) {
            1 => format!("{v} (1 seed)"),
            n => format!("{v} ({n} seeds)"),
        })
        .collect();
    let _ = writeln!(s, "| attack | {} |", heads.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(args.table2.len()));
    for a in attacks {
        let mut cells = Vec::new();
        for v in &args.table2 {
            cells.push(m.cell(v, a)?);
        }
        let _ = writeln!(s, "| {a} | {} |", cells.join(" | "));
    }
    Ok(s)
}

/// Every method's every seed, per attack: `win (|Δ|)` of each seed and the
/// mean ± sd (`seeds.md`), and the same numbers as CSV (`seeds.csv`).
pub fn seeds_tables(
    names: &[String],
    m: &Measured,
    seeds: &BTreeMap<String, Vec<String>>,
    attacks: &[String],
) -> Result<(String, String)> {
    let mut md = String::from(
        "Per method and attack: each seed's victim win rate % (|Δ| to that seed's clean), \
         then the mean ± sample sd over seeds. Every count is in \
         [../table/table.md](../table/table.md).\n\n",
    );
    let mut csv = String::from(
        "method,attack,seeds,bundles,win_mean,win_sd,abs_diff_mean,abs_diff_sd,per_seed_win,per_seed_abs_diff\n",
    );
    for n in names {
        let labels = &seeds[n];
        let _ = writeln!(md, "### {n}\n");
        let _ = writeln!(md, "| attack | {} | mean ± sd |", labels.join(" | "));
        let _ = writeln!(md, "|---|{}---:|", "---:|".repeat(labels.len()));
        for a in attacks {
            let (w, d) = (m.wins(n, a)?, m.abs_diffs(n, a)?);
            let per: Vec<String> = w
                .iter()
                .zip(&d)
                .map(|(w, d)| {
                    if a == "clean" {
                        pct(*w)
                    } else {
                        format!("{} ({})", pct(*w), pct(*d))
                    }
                })
                .collect();
            let _ = writeln!(md, "| {a} | {} | {} |", per.join(" | "), m.cell(n, a)?);
            let (sw, sd) = (spread(&w), spread(&d));
            let opt = |x: Option<f64>| x.map_or(String::new(), |x| format!("{x:.6}"));
            let join = |xs: &[f64]| {
                xs.iter()
                    .map(|x| format!("{x:.6}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            let _ = writeln!(
                csv,
                "{},{},{},{},{:.6},{},{:.6},{},{},{}",
                report::csv_field(n),
                report::csv_field(a),
                labels.len(),
                report::csv_field(&labels.join(" ")),
                sw.mean,
                opt(sw.sd),
                sd.mean,
                opt(sd.sd),
                join(&w),
                join(&d)
            );
        }
        md.push('\n');
    }
    Ok((md, csv))
}
