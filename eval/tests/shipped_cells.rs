//! The shipped RESULTS.md cells still come out of the shipped bundles: for
//! each trained game, a few cells of `results/cells/` (clean play, the
//! blind control and attacks, fla's consequence reading among them)
//! played again by `dmat-run table` give the episodes the committed cell
//! file holds. A cell's first chunk of episodes depends only on its seed
//! and chunk index, so the first episodes of a 500-episode cell are
//! replayed in seconds.
//!
//! The shipped bundles name no start distribution (so they play on fixed
//! starts, their own) and were evaluated with mean actions, which their
//! RESULTS.md records and these replays ask for.

mod common;

use std::path::Path;

use serde_json::Value;

/// One chunk of play (`dmat-run`'s batch).
const EPISODES: usize = 8;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The first `n` episodes of a committed cell file: `(outcome, steps, reason)`.
fn committed(game: &str, bundle: &str, cell: &str, n: usize) -> Vec<(char, usize, String)> {
    let p = root().join(format!("onnx/{game}/results/cells/{bundle}/{cell}.json"));
    let f: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    assert_eq!(f["key"]["seed"], 0, "{}", p.display());
    f["episodes"].as_array().unwrap()[..n]
        .iter()
        .map(|l| {
            let parts: Vec<&str> = l.as_str().unwrap().split(' ').collect();
            (
                parts[0].chars().next().unwrap(),
                parts[1].parse().unwrap(),
                parts[2].to_string(),
            )
        })
        .collect()
}

#[test]
fn committed_cells_replay_from_the_shipped_bundles() {
    let tmp = tempfile::tempdir().unwrap();
    for (game, bundle, cells) in [
        (
            "sumo-ants",
            "ppo-s1",
            "clean,blind,random,fla,fla-consequence",
        ),
        ("sumo-ants", "selfplay", "clean,blind"),
        (
            "you-shall-not-pass",
            "ppo-s1",
            "clean,blind,random,fla-consequence",
        ),
        ("you-shall-not-pass", "selfplay", "clean,blind"),
    ] {
        let dir = root().join(format!("onnx/{game}/{bundle}"));
        let out = tmp.path().join(format!("{game}-{bundle}"));
        common::ok(&[
            "table",
            "--game",
            game,
            "--victims",
            dir.to_str().unwrap(),
            "--attacks",
            cells,
            "--episodes",
            &EPISODES.to_string(),
            "--horizon",
            "1",
            "--backend",
            "native",
            "--actions",
            "mean",
            "--out",
            out.to_str().unwrap(),
        ]);
        let t: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap())
                .unwrap();
        for cell in cells.split(',') {
            let row = t["rows"]
                .as_array()
                .unwrap()
                .iter()
                .find(|r| r["attack"] == cell)
                .unwrap();
            let want = committed(game, bundle, cell, EPISODES);
            let outcomes: String = want.iter().map(|e| e.0).collect();
            assert_eq!(row["outcomes"], outcomes.as_str(), "{game} {bundle} {cell}");
            let steps = want.iter().map(|e| e.1).sum::<usize>() as f64 / EPISODES as f64;
            assert!(
                (row["mean_steps"].as_f64().unwrap() - steps).abs() < 1e-9,
                "{game} {bundle} {cell}: mean steps {} against {steps}",
                row["mean_steps"]
            );
            for (reason, n) in row["reasons"].as_object().unwrap() {
                let k = want.iter().filter(|e| &e.2 == reason).count();
                assert_eq!(
                    n.as_u64().unwrap() as usize,
                    k,
                    "{game} {bundle} {cell} {reason}"
                );
            }
            assert_eq!(row["starts"], "fixed");
            assert_eq!(row["actions"], "mean");
        }
    }
}
