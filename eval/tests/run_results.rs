//! `dmat-run results` end to end on scripted bundles, checked against
//! independent accounts: its Table 1 cells against what `table` plays for the
//! same bundle, its ε sweep at ε = 0 against clean play, its blind control
//! against a victim that sees the opponent, and the sha256 it names against
//! the bundle files.

mod common;

use std::path::Path;

use common::{Policy, bundle, collection, ok, refused};
use dmat::bundle::manifest::sha256_hex;
use dmat_games::GameId;

fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

const SMALL: [&str; 16] = [
    "--table1",
    "ppo,sappo,dmat-h1",
    "--table2",
    "dmat-h0,dmat-h1",
    "--detect",
    "ppo",
    "--sweep-eps",
    "0,3",
    "--sweep-attacks",
    "random,mad",
    "--episodes",
    "6",
    "--sweep-episodes",
    "4",
    "--attacks",
    "clean,random,mad,rs,rs+mad,vdiff",
];

#[test]
fn results_agree_with_table_and_name_every_bundle() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bundles");
    collection(&dir);
    // Two bundles that share the self-play run and the dynamics model, as
    // the trainer's provenance.json records them.
    for (name, its, steps, secs) in [("ppo", 5, 300, 30.0), ("dmat-h1", 7, 310, 42.0)] {
        let prov = serde_json::json!({
            "selfplay": {"run": "runs/x/selfplay", "iterations": 0, "env_steps": 1000, "seconds": 60.0},
            "dynamics": {"run": "runs/x/dyn", "epochs": 3, "seconds": 12.0},
            "harden": {"iterations": its, "env_steps": steps, "seconds": secs},
            "victim_run": format!("runs/x/{name}"),
            "rs": {"run": format!("runs/x/{name}-rs"), "iterations": 2, "env_steps": 50, "seconds": 6.0},
        });
        std::fs::write(dir.join(name).join("provenance.json"), prov.to_string()).unwrap();
    }
    let d = dir.to_str().unwrap();
    let mut args = vec!["results", "--game", "sumo-ants", "--dir", d];
    args.extend(SMALL);
    ok(&args);
    let md = std::fs::read_to_string(dir.join("RESULTS.md")).unwrap();
    // Each run once, with its own numbers; each bundle with the sum of its runs.
    for (line, times) in [
        ("| `runs/x/selfplay` | selfplay | 0 | 1000 | 1.0 min |", 1),
        ("| `runs/x/dyn` | dynamics | 3 | – | 0.2 min |", 1),
        ("| `runs/x/ppo` | harden | 5 | 300 | 0.5 min |", 1),
        ("| `runs/x/dmat-h1` | harden | 7 | 310 | 0.7 min |", 1),
        ("| `runs/x/dmat-h1-rs` | rs | 2 | 50 | 0.1 min |", 1),
        ("| 1350 | 1.8 min |", 1),
        ("| 1360 | 2.0 min |", 1),
    ] {
        assert_eq!(md.matches(line).count(), times, "`{line}` in:\n{md}");
    }
    // Every bundle by the sha256 of its manifest (which holds the sha256 of
    // each network file).
    for name in ["selfplay", "ppo", "sappo", "dmat-h0", "dmat-h1"] {
        let sha = sha256_hex(&std::fs::read(dir.join(name).join("bundle.json")).unwrap());
        assert!(md.contains(&sha), "RESULTS.md does not name {name}'s {sha}");
    }
    // Table 1's ppo row is what `table` plays for that bundle alone.
    let t = tmp.path().join("t");
    ok(&[
        "table",
        "--game",
        "sumo-ants",
        "--victims",
        dir.join("ppo").to_str().unwrap(),
        "--attacks",
        "clean,random,mad,rs,rs+mad,vdiff,blind",
        "--episodes",
        "6",
        "--horizon",
        "1",
        "--out",
        t.to_str().unwrap(),
    ]);
    let table = csv_rows(&t.join("table.csv"));
    let pct = |x: &str| format!("{:.1}", 100.0 * x.parse::<f64>().unwrap());
    let mut cells: Vec<String> = table
        .iter()
        .filter(|r| r[3] != "blind")
        .map(|r| {
            if r[3] == "clean" {
                pct(&r[12])
            } else {
                format!("{} ({})", pct(&r[12]), pct(&r[18]))
            }
        })
        .collect();
    // Seeing worth, clean − blind, in points; one seed: marked when its
    // paired interval does not lie above zero.
    let blind = table.iter().find(|r| r[3] == "blind").unwrap();
    let worth: f64 = blind[24].parse().unwrap();
    let lo: f64 = blind[25].parse().unwrap();
    assert!((worth + blind[17].parse::<f64>().unwrap()).abs() < 1e-9);
    cells.push(format!(
        "{:+.1}{}",
        100.0 * worth,
        if lo > 0.0 { "" } else { " (0/1 seeds see)" }
    ));
    let line = format!("| ppo | {} | 1 |", cells.join(" | "));
    assert!(md.contains(&line), "no `{line}` in:\n{md}");
    // The block-driven victim is moved by the attacks (else the checks
    // below say nothing) …
    assert!(
        table.iter().any(|r| r[9..12] != table[0][9..12]),
        "no attack changed the block-driven victim's outcomes: {table:?}"
    );
    // … and the same victim made blind to the block is not.
    assert!(
        md.contains("every attack leaves its outcomes unchanged"),
        "{md}"
    );
    // The sweep at ε = 0: random noise of size 0 is clean play.
    let sweep = csv_rows(&dir.join("results/sweep/sweep.csv"));
    let clean = sweep.iter().find(|r| r[3] == "clean").unwrap();
    let random0 = sweep
        .iter()
        .find(|r| r[3] == "random" && r[4] == "0")
        .unwrap();
    assert_eq!(clean[9..12], random0[9..12]);
    assert_eq!(sweep.len(), 1 + 2 * 2, "clean + 2 attacks × 2 ε: {sweep:?}");
    // What sight is worth: the blind copy's clean wins, played again by
    // `table` on the copy results wrote, against the sweep's clean wins.
    let tb = tmp.path().join("blind");
    ok(&[
        "table",
        "--game",
        "sumo-ants",
        "--victims",
        dir.join("results/blind/ppo-blind").to_str().unwrap(),
        "--attacks",
        "clean",
        "--episodes",
        "4",
        "--out",
        tb.to_str().unwrap(),
    ]);
    let blind = csv_rows(&tb.join("table.csv"));
    let blind_clean = &blind[0];
    let (b, c): (f64, f64) = (blind_clean[9].parse().unwrap(), clean[9].parse().unwrap());
    let n: f64 = clean[8].parse().unwrap();
    let line = format!(
        "Blind, it wins {b}/{n} clean episodes; seeing, {c}/{n} (the sweep's clean play, \
         the same starts): seeing the opponent is worth {:+.1} points of its win rate.",
        100.0 * (c - b) / n
    );
    assert!(md.contains(&line), "no `{line}` in:\n{md}");
    for png in [
        "results/table/table.png",
        "results/sweep/sweep.png",
        "results/trace/trace.png",
    ] {
        let b = std::fs::read(dir.join(png)).unwrap();
        assert_eq!(&b[..4], b"\x89PNG", "{png}");
    }
    // The competence block and the claims are there, the tables have their shapes.
    assert!(md.contains("| victim vs do-nothing attacker |"));
    assert!(md.contains("| attack | dmat-h0 (1 seed) | dmat-h1 (1 seed) |"));
    // One bundle per name: one seed each, so every verdict needs a spread
    // that is not there.
    assert!(verdict_is(
        &md,
        "1. *Undefended PPO loses much of its win rate under MAD, RS, RS+MAD and VDiff.*",
        "undecided (one seed)"
    ));
    assert!(md.contains("| ppo | mad |"), "detector rows for ppo");
    // `hold` in the detector only, its undefended win rate its own row's.
    assert!(md.contains("| ppo | hold |"), "the detector plays hold");
    let results_table = std::fs::read_to_string(dir.join("results/table/table.csv")).unwrap();
    assert!(
        !results_table.contains(",hold,"),
        "hold is not a table attack"
    );
}

#[test]
fn results_refuse_bad_input_before_writing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bundles");
    collection(&dir);
    let out = tmp.path().join("out");
    let (d, o) = (dir.to_str().unwrap(), out.to_str().unwrap());
    let base = ["results", "--game", "sumo-ants", "--dir", d, "--out", o];
    // SMALL with `extra`'s option replaced (list options would append).
    let with = |extra: &[&'static str]| {
        let mut a: Vec<&str> = base.to_vec();
        for pair in SMALL.chunks(2) {
            if pair[0] != extra[0] {
                a.extend(pair);
            }
        }
        a.extend(extra);
        a
    };
    refused(
        &with(&["--sweep-victim", "nobody"]),
        &out,
        "victim `nobody` (--detect / --sweep-victim) is not in",
    );
    refused(&with(&["--table1", "ppo,radial"]), &out, "radial");
    refused(
        &with(&["--attacks", "clean,random,mad"]),
        &out,
        "--attacks must include rs",
    );
    refused(
        &with(&["--sweep-eps", "-1"]),
        &out,
        "--sweep-eps must hold finite numbers >= 0",
    );
}

/// A collection with training seeds: `ppo`, `sappo` and `dmat-h1` as two
/// seed bundles each (different victims, so the seeds differ), `dmat-h0`
/// and the reference as one bundle.
fn seeded_collection(dir: &Path) {
    for (name, victim) in [
        ("selfplay", Policy::Random),
        ("ppo-s1", Policy::BlockDriven),
        ("ppo-s2", Policy::Random),
        ("sappo-s1", Policy::Still),
        ("sappo-s2", Policy::BlockDriven),
        ("dmat-h0", Policy::BlockDriven),
        ("dmat-h1-s1", Policy::Random),
        ("dmat-h1-s2", Policy::Still),
    ] {
        bundle(&dir.join(name), GameId::SumoAnts, Policy::Random, victim);
    }
}

const SEEDED: [&str; 18] = [
    "--table1",
    "ppo,sappo,dmat-h1",
    "--table2",
    "dmat-h0,dmat-h1",
    "--detect",
    "ppo",
    "--sweep-eps",
    "0",
    "--sweep-attacks",
    "random",
    "--episodes",
    "6",
    "--sweep-episodes",
    "2",
    "--attacks",
    "clean,random,mad,rs,rs+mad,vdiff",
    "--threads",
    "2",
];

/// RESULTS.md without its last line (the wall time, which differs run to run).
fn without_wall_time(md: &str) -> String {
    let t = md.trim_end();
    t[..t.rfind('\n').unwrap()].to_string()
}

/// Gives the bundle in `dir` another Robust Sarsa critic (a synthetic
/// bundle's of another seed) and another `method` record; returns its RS
/// cell file as it was.
fn tmp_bundle_rs_q(dir: &Path) -> String {
    let cells = dir.parent().unwrap().join("results/cells/ppo-s1/rs.json");
    let before = read(&cells);
    let tmp = tempfile::tempdir().unwrap();
    dmat::synth::write_bundle(tmp.path(), &common::spec(GameId::SumoAnts, 4)).unwrap();
    let q = std::fs::read(tmp.path().join("rs_q.onnx")).unwrap();
    std::fs::write(dir.join("rs_q.onnx"), &q).unwrap();
    let file = dir.join("bundle.json");
    let mut m: serde_json::Value = serde_json::from_str(&read(&file)).unwrap();
    assert_ne!(m["networks"]["rs_q"]["sha256"], sha256_hex(&q).as_str());
    m["networks"]["rs_q"]["sha256"] = sha256_hex(&q).into();
    m["method"] = serde_json::json!({"name": "ppo", "settings": {"commit": "another"}});
    std::fs::write(&file, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    before
}

/// Whether the claim starting `head` has the verdict `raw`, or is not
/// measurable (a victim it rests on does not see) with `raw` as the verdict
/// its numbers alone give.
fn verdict_is(md: &str, head: &str, raw: &str) -> bool {
    let line = md.lines().find(|l| l.starts_with(head)).unwrap_or("");
    line.starts_with(&format!("{head} **{raw}**"))
        || (line.starts_with(&format!("{head} **not measurable**"))
            && line.contains(&format!("the claim would be: {raw}.")))
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn results_over_seeds_show_mean_and_sd_and_reuse_measured_cells() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bundles");
    seeded_collection(&dir);
    let d = dir.to_str().unwrap();
    let mut args = vec!["results", "--game", "sumo-ants", "--dir", d];
    args.extend(SEEDED);
    ok(&args);
    let md = read(&dir.join("RESULTS.md"));
    let table = csv_rows(&dir.join("results/table/table.csv"));
    // Every seed bundle was played, each against its own clean.
    let bundles = [
        "selfplay",
        "ppo-s1",
        "ppo-s2",
        "sappo-s1",
        "sappo-s2",
        "dmat-h1-s1",
        "dmat-h1-s2",
        "dmat-h0",
    ];
    let victims: Vec<&str> = table.iter().map(|r| r[1].as_str()).collect();
    for b in bundles {
        assert_eq!(victims.iter().filter(|v| **v == b).count(), 7, "{b}");
        let sha = sha256_hex(&std::fs::read(dir.join(b).join("bundle.json")).unwrap());
        assert!(md.contains(&format!("| {b} |")) && md.contains(&sha), "{b}");
    }
    // Table 1's ppo row: per attack the mean over ppo-s1 and ppo-s2 of the
    // win rate and of |Δ|, ± the sample sd (n − 1 = 1), from table.csv.
    let col = |label: &str, attack: &str, c: usize| -> f64 {
        let r = table
            .iter()
            .find(|r| r[1] == label && r[3] == attack)
            .unwrap();
        r[c].parse().unwrap()
    };
    let mean_sd = |a: f64, b: f64| {
        let m = (a + b) / 2.0;
        let sd = ((a - m).powi(2) + (b - m).powi(2)).sqrt();
        format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * sd)
    };
    let mut cells = Vec::new();
    for a in ["clean", "random", "mad", "rs", "rs+mad", "vdiff"] {
        let win = mean_sd(col("ppo-s1", a, 12), col("ppo-s2", a, 12));
        cells.push(if a == "clean" {
            win
        } else {
            format!(
                "{win} ({})",
                mean_sd(col("ppo-s1", a, 18), col("ppo-s2", a, 18))
            )
        });
    }
    let (w1, w2) = (col("ppo-s1", "blind", 24), col("ppo-s2", "blind", 24));
    // A seed sees when its paired interval lies above zero; the method
    // when both do.
    let seeing = [col("ppo-s1", "blind", 25), col("ppo-s2", "blind", 25)]
        .iter()
        .filter(|&&lo| lo > 0.0)
        .count();
    cells.push(format!(
        "{}{}",
        {
            let m = (w1 + w2) / 2.0;
            let sd = ((w1 - m).powi(2) + (w2 - m).powi(2)).sqrt();
            format!("{:+.1} ± {:.1}", 100.0 * m, 100.0 * sd)
        },
        if seeing == 2 {
            String::new()
        } else {
            format!(" ({seeing}/2 seeds see)")
        }
    ));
    let line = format!("| ppo | {} | 2 |", cells.join(" | "));
    assert!(md.contains(&line), "no `{line}` in:\n{md}");
    // The seeds differ (else the sd says nothing).
    assert!(
        table.iter().any(|r| r[1] == "ppo-s1"
            && r[9..12]
                != table
                    .iter()
                    .find(|q| q[1] == "ppo-s2" && q[3] == r[3])
                    .unwrap()[9..12]),
        "ppo-s1 and ppo-s2 played alike"
    );
    // One bundle: one seed, no sd.
    let clean = 100.0 * col("selfplay", "clean", 12);
    assert!(md.contains(&format!("| selfplay | {clean:.1} | ")), "{md}");
    // The rule is stated, and dmat-h0's single seed leaves claim 4 undecided.
    assert!(md.contains("holds** when d > 2·SE"), "{md}");
    assert!(verdict_is(
        &md,
        "4. *h = 1 is the best horizon (Table 2).*",
        "undecided (one seed)"
    ));
    assert!(md.contains("| attack | dmat-h0 (1 seed) | dmat-h1 (2 seeds) |"));
    // Per-seed tables, the picture, the detector and sweep on the first seed.
    let seeds_md = read(&dir.join("results/seeds/seeds.md"));
    assert!(seeds_md.contains("| attack | ppo-s1 | ppo-s2 | mean ± sd |"));
    for png in ["results/seeds/table1.png", "results/table/table.png"] {
        assert_eq!(&std::fs::read(dir.join(png)).unwrap()[..4], b"\x89PNG");
    }
    assert!(md.contains("| ppo-s1 | mad |"), "detector rows for ppo-s1");
    assert!(md.contains("Attack strength over ε on ppo-s1"));
    // The command names the executor `auto` resolved to (native for play's batches).
    assert!(md.contains("--backend native\n```"), "{md}");
    assert!(md.contains("0 of the 56 table cells were reused"), "{md}");

    // Run again: every cell reused, the same outputs. One cell file is put
    // in the form of the version whose keys named the whole bundle.json:
    // it is reused and written again in this version's form.
    let csv1 = read(&dir.join("results/table/table.csv"));
    let legacy = dir.join("results/cells/selfplay/mad.json");
    let mut f: serde_json::Value = serde_json::from_str(&read(&legacy)).unwrap();
    let k = f["key"].as_object_mut().unwrap();
    k.remove("plays_sha256").unwrap();
    let whole = sha256_hex(&std::fs::read(dir.join("selfplay/bundle.json")).unwrap());
    k.insert("bundle_sha256".into(), whole.into());
    std::fs::write(&legacy, f.to_string()).unwrap();
    ok(&args);
    let rewritten = read(&legacy);
    assert!(rewritten.contains("plays_sha256") && !rewritten.contains("bundle_sha256"));
    let md2 = read(&dir.join("RESULTS.md"));
    assert!(
        md2.contains("56 of the 56 table cells were reused"),
        "{md2}"
    );
    assert_eq!(without_wall_time(&md2), without_wall_time(&md));
    assert_eq!(read(&dir.join("results/table/table.csv")), csv1);

    // A reused cell is read from its file: make ppo-s1's clean cell all
    // wins. Change ppo-s2's bundle: its six cells are played again.
    let cell = dir.join("results/cells/ppo-s1/clean.json");
    let mut f: serde_json::Value = serde_json::from_str(&read(&cell)).unwrap();
    for e in f["episodes"].as_array_mut().unwrap() {
        *e = format!("W{}", &e.as_str().unwrap()[1..]).into();
    }
    std::fs::write(&cell, f.to_string()).unwrap();
    std::fs::remove_dir_all(dir.join("ppo-s2")).unwrap();
    bundle(
        &dir.join("ppo-s2"),
        GameId::SumoAnts,
        Policy::Random,
        Policy::Still,
    );
    ok(&args);
    let md3 = read(&dir.join("RESULTS.md"));
    assert!(
        md3.contains("49 of the 56 table cells were reused"),
        "{md3}"
    );
    let table3 = csv_rows(&dir.join("results/table/table.csv"));
    let s1_clean = table3
        .iter()
        .find(|r| r[1] == "ppo-s1" && r[3] == "clean")
        .unwrap();
    assert_eq!(s1_clean[9..12], ["6", "0", "0"]);

    // A new critic (and another method record, as a re-export writes):
    // only ppo-s1's two RS cells are played again.
    let other = tmp_bundle_rs_q(&dir.join("ppo-s1"));
    ok(&args);
    let md5 = read(&dir.join("RESULTS.md"));
    assert!(
        md5.contains("54 of the 56 table cells were reused"),
        "{md5}"
    );
    assert_ne!(
        read(&dir.join("results/cells/ppo-s1/rs.json")),
        other,
        "the RS cell was played again"
    );

    // Another ε: no cell is what was measured.
    let mut other = args.clone();
    other.extend(["--eps", "2"]);
    ok(&other);
    let md4 = read(&dir.join("RESULTS.md"));
    assert!(md4.contains("0 of the 56 table cells were reused"), "{md4}");
}

#[test]
fn results_refuse_a_name_without_bundles() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bundles");
    seeded_collection(&dir);
    let out = tmp.path().join("out");
    let (d, o) = (dir.to_str().unwrap(), out.to_str().unwrap());
    let mut args = vec!["results", "--game", "sumo-ants", "--dir", d, "--out", o];
    args.extend(SEEDED);
    args.extend(["--table1", "ppo,radial"]);
    refused(&args, &out, "no bundle for `radial` in");
}
