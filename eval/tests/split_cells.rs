//! A table computed as episode ranges (`table --cells D --range A..B`, any
//! order, as a cluster's machines would) and merged (`table --cells D`) is
//! byte for byte the table one `table` run writes; ranges that are not
//! whole chunks are refused before anything is written, and parts that
//! do not tile a cell are not merged (the cell is played whole, the table
//! still the same). `results --only-cells … --range …` plays just its
//! cells' parts into results/cells/ and nothing else.

mod common;

use std::path::{Path, PathBuf};

use common::{Policy, bundle, collection, ok, refused, run};
use dmat_games::GameId;

/// Enough episodes for three chunks, the last one cut (8 + 8 + 4).
const EPISODES: usize = 20;
const ATTACKS: &str = "clean,random,mad,blind";
const OUTPUTS: [&str; 4] = ["table.csv", "table.json", "table.md", "table.png"];

/// Two victims that play differently: one that sees only its opponent
/// block (so every attack moves it), one random network.
fn victims(dir: &Path) -> Vec<PathBuf> {
    vec![
        bundle(
            &dir.join("seeing"),
            GameId::SumoAnts,
            Policy::Random,
            Policy::BlockDriven,
        ),
        bundle(
            &dir.join("random"),
            GameId::SumoAnts,
            Policy::Random,
            Policy::Random,
        ),
    ]
}

/// `table`'s arguments for `victims`, with `extra` after them.
fn args<'a>(victims: &'a str, out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "table",
        "--game",
        "sumo-ants",
        "--victims",
        victims,
        "--attacks",
        ATTACKS,
        "--episodes",
        "20",
        "--threads",
        "2",
        "--out",
        out.to_str().unwrap(),
    ];
    a.extend_from_slice(extra);
    a
}

fn joined(victims: &[PathBuf]) -> String {
    let v: Vec<String> = victims.iter().map(|p| p.display().to_string()).collect();
    v.join(",")
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&read(p)).unwrap()
}

/// Every file under `dir`, relative to it, sorted.
fn files(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, d: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push(p.strip_prefix(root).unwrap().display().to_string());
            }
        }
    }
    let mut out = Vec::new();
    if dir.exists() {
        walk(dir, dir, &mut out);
    }
    out.sort();
    out
}

fn assert_same_outputs(want: &Path, got: &Path, what: &str) {
    for f in OUTPUTS {
        assert!(
            read(&want.join(f)) == read(&got.join(f)),
            "{what}: {f} differs:\n{}\n---\n{}",
            String::from_utf8_lossy(&read(&want.join(f))),
            String::from_utf8_lossy(&read(&got.join(f)))
        );
    }
}

/// Plays `ranges` of every cell into `cells` (each by its own run, whose
/// `--out` must stay unwritten), then merges them with `table --cells`
/// into `out`; returns the merge run's stderr.
fn split_then_merge(
    v: &str,
    tmp: &Path,
    cells: &Path,
    ranges: &[&str],
    out: &Path,
    extra: &[&str],
) -> String {
    for r in ranges {
        let part_out = tmp.join(format!("part-out-{r}"));
        let mut a = args(
            v,
            &part_out,
            &["--cells", cells.to_str().unwrap(), "--range", r],
        );
        a.extend_from_slice(extra);
        ok(&a);
        assert!(
            !part_out.exists(),
            "`--range {r}` wrote into its --out {}",
            part_out.display()
        );
    }
    let mut a = args(v, out, &["--cells", cells.to_str().unwrap()]);
    a.extend_from_slice(extra);
    let o = run(&a);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{a:?}: {err}");
    err
}

/// Parts played in any order and merged give the single run's table.csv,
/// table.json, table.md and table.png byte for byte; the merged cell files
/// hold the single run's episodes; a later run reuses them; `--cells`
/// alone writes the same table as no `--cells`.
#[test]
fn parts_merged_give_the_single_runs_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let vs = victims(&t.join("bundles"));
    let v = joined(&vs);
    let single = t.join("single");
    ok(&args(&v, &single, &[]));
    // The victims differ and the attacks move the seeing one, so equal
    // tables are not equal by accident.
    let rows = json(&single.join("table.json"))["rows"].clone();
    let outcomes: Vec<&str> = rows
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["outcomes"].as_str().unwrap())
        .collect();
    assert!(
        outcomes.iter().any(|o| o.contains('W') || o.contains('L')),
        "{outcomes:?}"
    );
    assert!(
        outcomes[..4].iter().any(|o| *o != outcomes[0]),
        "{outcomes:?}"
    );

    for (name, ranges) in [
        ("three", &["16..20", "0..8", "8..16"][..]),
        ("two", &["16..20", "0..16"][..]),
    ] {
        let cells = t.join(format!("cells-{name}"));
        let out = t.join(format!("merged-{name}"));
        // Before the merge: only part files, named by their range.
        let err = split_then_merge(&v, t, &cells, ranges, &out, &[]);
        assert!(err.contains("8 of 8 cells reused"), "{name}: {err}");
        assert!(err.contains("(8 merged from parts)"), "{name}: {err}");
        assert_same_outputs(&single, &out, name);
        let listed = files(&cells);
        for label in ["seeing", "random"] {
            for attack in ATTACKS.split(',') {
                let whole = format!("{label}/{attack}.json");
                assert!(listed.contains(&whole), "{name}: no {whole} in {listed:?}");
                for r in ranges {
                    let part = format!("{label}/{attack}.{}.json", r.replace("..", "-"));
                    assert!(listed.contains(&part), "{name}: no {part} in {listed:?}");
                }
                let f = json(&cells.join(&whole));
                assert_eq!(f["episodes"].as_array().unwrap().len(), EPISODES);
                assert!(f.get("range").is_none(), "{name}: {whole} has a range");
                if name == "three" {
                    let p = json(&cells.join(format!("{label}/{attack}.0-8.json")));
                    assert_eq!(p["range"], serde_json::json!([0, 8]));
                    assert_eq!(p["key"], f["key"]);
                    assert_eq!(
                        p["episodes"].as_array().unwrap()[..],
                        f["episodes"].as_array().unwrap()[..8]
                    );
                }
            }
        }
        assert_eq!(listed.len(), 8 * (1 + ranges.len()), "{name}: {listed:?}");
        // Run again: every cell is its whole file now.
        let again = t.join(format!("again-{name}"));
        let o = run(&args(&v, &again, &["--cells", cells.to_str().unwrap()]));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("8 of 8 cells reused") && err.contains("(0 merged"),
            "{err}"
        );
        assert_same_outputs(&single, &again, &format!("{name}, again"));
    }

    // `--cells` with nothing in it: every cell played and stored whole,
    // the same bytes, the same cell files' episodes as the merged ones.
    let fresh = t.join("cells-fresh");
    let out = t.join("fresh");
    let o = run(&args(&v, &out, &["--cells", fresh.to_str().unwrap()]));
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("0 of 8 cells reused"));
    assert_same_outputs(&single, &out, "fresh cells");
    for f in files(&fresh) {
        let (a, b) = (json(&fresh.join(&f)), json(&t.join("cells-three").join(&f)));
        assert_eq!(a["key"], b["key"], "{f}");
        assert_eq!(a["episodes"], b["episodes"], "{f}");
    }
}

/// Sampled actions draw their noise by episode: parts give the same bytes
/// there too; and a range that is the whole cell writes the whole file.
#[test]
fn sampled_parts_merge_and_a_whole_range_is_the_whole_cell() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let vs = victims(&t.join("bundles"));
    let v = joined(&vs);
    let sample = ["--actions", "sample"];
    let single = t.join("single");
    ok(&args(&v, &single, &sample));
    let cells = t.join("cells");
    let out = t.join("merged");
    split_then_merge(&v, t, &cells, &["8..16", "16..20", "0..8"], &out, &sample);
    assert_same_outputs(&single, &out, "sampled");

    let whole = t.join("cells-whole");
    ok(&args(
        &v,
        &t.join("unused"),
        &["--cells", whole.to_str().unwrap(), "--range", "0..20"],
    ));
    assert!(!t.join("unused").exists());
    let listed = files(&whole);
    assert_eq!(listed.len(), 8, "{listed:?}");
    assert!(listed.iter().all(|f| !f.contains('-')), "{listed:?}");
}

/// A range that is not whole chunks of the cell, or `--range` without
/// `--cells`, is refused naming `--range`, and nothing is written.
#[test]
fn bad_ranges_are_refused_before_writing() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let vs = victims(&t.join("bundles"));
    let v = joined(&vs);
    let out = t.join("out");
    let cells = t.join("cells");
    let c = cells.to_str().unwrap();
    for (range, why) in [
        ("3..8", "--range 3..8: A = 3 is not a multiple of 8"),
        (
            "0..12",
            "--range 0..12: B = 12 is neither a multiple of 8 nor --episodes (20)",
        ),
        ("8..8", "--range 8..8: A = 8 is not below B = 8"),
        ("16..8", "--range 16..8: A = 16 is not below B = 8"),
        ("16..24", "--range 16..24: B = 24 is beyond --episodes (20)"),
        ("0-8", "--range 0-8: not of the form A..B"),
    ] {
        refused(
            &args(&v, &out, &["--cells", c, "--range", range]),
            &out,
            why,
        );
        assert!(!cells.exists(), "--range {range} wrote {}", cells.display());
    }
    refused(
        &args(&v, &out, &["--range", "0..8"]),
        &out,
        "--range 0..8 needs --cells DIR",
    );
    // A synthetic bundle is not written either: the range is checked first.
    let synth = t.join("synth");
    refused(
        &[
            "table",
            "--game",
            "sumo-ants",
            "--synthetic-bundles",
            synth.to_str().unwrap(),
            "--episodes",
            "20",
            "--cells",
            c,
            "--range",
            "4..8",
            "--out",
            out.to_str().unwrap(),
        ],
        &out,
        "--range 4..8",
    );
    assert!(!synth.exists() && !cells.exists());
}

/// Parts that leave a gap, or only overlap, are not merged: the cell is
/// played whole, and the table is still the single run's.
#[test]
fn parts_that_do_not_tile_are_not_merged() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let vs = victims(&t.join("bundles"));
    let v = joined(&vs[..1]);
    let single = t.join("single");
    ok(&args(&v, &single, &[]));
    for (name, ranges) in [
        ("gap", &["0..8", "16..20"][..]),
        ("overlap", &["0..16", "8..20"][..]),
        ("no-start", &["8..16", "16..20"][..]),
    ] {
        let cells = t.join(format!("cells-{name}"));
        let out = t.join(format!("out-{name}"));
        let err = split_then_merge(&v, t, &cells, ranges, &out, &[]);
        assert!(err.contains("0 of 4 cells reused"), "{name}: {err}");
        assert!(err.contains("played in"), "{name}: {err}");
        assert_same_outputs(&single, &out, name);
        let f = json(&cells.join("seeing/mad.json"));
        assert_eq!(f["episodes"].as_array().unwrap().len(), EPISODES);
        // The parts are left as they were.
        for r in ranges {
            let part = cells.join(format!("seeing/mad.{}.json", r.replace("..", "-")));
            assert!(part.is_file(), "{}", part.display());
        }
    }
    // A part of other settings (another seed) does not fill a gap.
    let cells = t.join("cells-other-seed");
    let c = cells.to_str().unwrap();
    ok(&args(&v, &t.join("x"), &["--cells", c, "--range", "0..8"]));
    ok(&args(
        &v,
        &t.join("x"),
        &["--cells", c, "--range", "16..20"],
    ));
    ok(&args(
        &v,
        &t.join("x"),
        &["--cells", c, "--range", "8..16", "--seed", "1"],
    ));
    let out = t.join("out-other-seed");
    let o = run(&args(&v, &out, &["--cells", c]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success() && err.contains("0 of 4 cells reused"),
        "{err}"
    );
    assert_same_outputs(&single, &out, "other seed");
}

const RESULTS: [&str; 10] = [
    "--table1",
    "ppo,sappo,dmat-h1",
    "--table2",
    "dmat-h0,dmat-h1",
    "--detect",
    "ppo",
    "--episodes",
    "20",
    "--attacks",
    "clean,random,mad,rs,rs+mad,vdiff",
];

/// `results --only-cells L:A,… --range A..B` writes just those parts under
/// results/cells/; without `--range` it merges them into the whole cells,
/// which `table --cells` then reuses for the single run's bytes. Bad
/// values are refused, naming the option and the value, writing nothing.
#[test]
fn results_only_cells_play_just_their_parts() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let dir = t.join("bundles");
    collection(&dir);
    let out = t.join("out");
    let (d, o) = (dir.to_str().unwrap(), out.to_str().unwrap());
    let base = |extra: &[&'static str]| {
        let mut a = vec!["results", "--game", "sumo-ants", "--dir", d, "--out", o];
        a.extend(RESULTS);
        a.extend_from_slice(extra);
        a
    };
    for (extra, why) in [
        (
            &["--only-cells", "nobody:mad"][..],
            "--only-cells nobody:mad: no bundle `nobody` in the main table",
        ),
        (
            &["--only-cells", "ppo:fla"][..],
            "--only-cells ppo:fla: no column `fla` in the main table",
        ),
        (
            &["--only-cells", "ppo"][..],
            "--only-cells `ppo`: not of the form LABEL:ATTACK",
        ),
        (&["--range", "0..8"][..], "--range 0..8 needs --only-cells"),
        (
            &["--only-cells", "ppo:mad", "--range", "4..12"][..],
            "--range 4..12: A = 4 is not a multiple of 8",
        ),
        (
            &["--only-cells", "ppo:mad", "--range", "16..24"][..],
            "--range 16..24: B = 24 is beyond --episodes (20)",
        ),
    ] {
        refused(&base(extra), &out, why);
    }
    for r in ["16..20", "0..8", "8..16"] {
        ok(&base(&["--only-cells", "ppo:mad,ppo:blind", "--range", r]));
    }
    let listed = files(&out);
    let want: Vec<String> = ["blind", "mad"]
        .iter()
        .flat_map(|a| {
            ["0-8", "16-20", "8-16"]
                .iter()
                .map(move |r| format!("results/cells/ppo/{a}.{r}.json"))
        })
        .collect();
    assert_eq!(listed, want, "only the parts, nothing else");
    // The whole cells, merged from the parts.
    ok(&base(&["--only-cells", "ppo:mad,ppo:blind"]));
    let cells = out.join("results/cells");
    assert_eq!(files(&out).len(), 8, "{:?}", files(&out));
    for a in ["mad", "blind"] {
        let f = json(&cells.join(format!("ppo/{a}.json")));
        assert_eq!(f["episodes"].as_array().unwrap().len(), EPISODES);
    }
    // `table` on that bundle with the results' settings reuses them and
    // writes the bytes a single run writes.
    let ppo = dir.join("ppo");
    let table = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "table",
            "--game",
            "sumo-ants",
            "--victims",
            ppo.to_str().unwrap(),
            "--attacks",
            "clean,mad,blind",
            "--episodes",
            "20",
            "--horizon",
            "1",
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        run(&a)
    };
    let single = t.join("single");
    assert!(table(&single, &[]).status.success());
    let merged = t.join("merged");
    let r = table(&merged, &["--cells", cells.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        r.status.success() && err.contains("2 of 3 cells reused"),
        "{err}"
    );
    assert_same_outputs(&single, &merged, "results parts");
}
