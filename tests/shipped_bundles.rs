//! The trained bundles the repository ships under `onnx/<game>/`: every
//! bundle RESULTS.md lists opens (files, sha256, ONNX interfaces all
//! validated by `Bundle::open`), RESULTS.md names each by the sha256 of its
//! manifest as committed, and every bundle folder shipped is listed — so
//! the numbers in RESULTS.md are the numbers of these files.

use std::path::{Path, PathBuf};

use dmat::bundle::Bundle;
use dmat::bundle::manifest::sha256_hex;

/// `(name, sha256)` of each row of RESULTS.md's "Bundles" table.
fn listed(results: &str) -> Vec<(String, String)> {
    let section = results
        .split("## Bundles")
        .nth(1)
        .expect("RESULTS.md has a Bundles section");
    section
        .lines()
        .skip_while(|l| !l.starts_with("| bundle |"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let name = cells[1].to_string();
            let sha = cells[cells.len() - 2].trim_matches('`').to_string();
            (name, sha)
        })
        .collect()
}

fn shipped_games() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("onnx");
    let mut games: Vec<PathBuf> = std::fs::read_dir(&root)
        .expect("onnx/ holds the shipped bundles")
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    games.sort();
    games
}

#[test]
fn every_shipped_bundle_loads_and_results_name_them() {
    let games = shipped_games();
    for game in ["sumo-ants", "you-shall-not-pass"] {
        assert!(
            games.iter().any(|g| g.ends_with(game)),
            "onnx/{game} is shipped"
        );
    }
    for game in games {
        let results = std::fs::read_to_string(game.join("RESULTS.md"))
            .unwrap_or_else(|e| panic!("{}/RESULTS.md: {e}", game.display()));
        let rows = listed(&results);
        assert!(!rows.is_empty(), "{}: no bundles listed", game.display());
        for (name, sha) in &rows {
            let dir = game.join(name);
            Bundle::open(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
            let manifest = std::fs::read(dir.join("bundle.json")).unwrap();
            assert_eq!(
                &sha256_hex(&manifest),
                sha,
                "{}: RESULTS.md names another bundle.json",
                dir.display()
            );
        }
        // No bundle ships without its numbers.
        for e in std::fs::read_dir(&game).unwrap() {
            let p = e.unwrap().path();
            if p.join("bundle.json").exists() {
                let name = p.file_name().unwrap().to_string_lossy().into_owned();
                assert!(
                    rows.iter().any(|(n, _)| *n == name),
                    "{} is shipped but RESULTS.md does not list it",
                    p.display()
                );
            }
        }
    }
}
