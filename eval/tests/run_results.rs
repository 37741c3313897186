//! `dmat-run results` end to end on scripted bundles, checked against
//! independent accounts: its Table 1 cells against what `table` plays for the
//! same bundle, its ε sweep at ε = 0 against clean play, its blind control
//! against a victim that sees the opponent, and the sha256 it names against
//! the bundle files.

mod common;

use std::path::Path;

use common::{Policy, bundle, ok, refused};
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

/// A collection: the victim that sees only the opponent (ppo, dmat-h0),
/// the synthetic random network (selfplay, dmat-h1) and a still victim (sappo).
fn collection(dir: &Path) {
    for (name, victim) in [
        ("selfplay", Policy::Random),
        ("ppo", Policy::BlockDriven),
        ("sappo", Policy::Still),
        ("dmat-h0", Policy::BlockDriven),
        ("dmat-h1", Policy::Random),
    ] {
        bundle(&dir.join(name), GameId::SumoAnts, Policy::Random, victim);
    }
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
        "clean,random,mad,rs,rs+mad,vdiff",
        "--episodes",
        "6",
        "--horizon",
        "1",
        "--out",
        t.to_str().unwrap(),
    ]);
    let table = csv_rows(&t.join("table.csv"));
    let pct = |x: &str| format!("{:.1}", 100.0 * x.parse::<f64>().unwrap());
    let cells: Vec<String> = table
        .iter()
        .map(|r| {
            if r[3] == "clean" {
                pct(&r[12])
            } else {
                format!("{} ({})", pct(&r[12]), pct(&r[18]))
            }
        })
        .collect();
    let line = format!("| ppo | {} |", cells.join(" | "));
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
    assert!(md.contains("| attack | dmat-h0 | dmat-h1 |"));
    assert!(md.contains("1. *Undefended PPO loses much"));
    assert!(md.contains("| ppo | mad |"), "detector rows for ppo");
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
