//! The blind control, the action modes and the start distributions of
//! `dmat-run table`, end to end.
//!
//! The blind control's oracle is an independent construction of the same
//! thing: a copy of the victim whose policy and value have their
//! first-layer weights on the opponent block set to zero. With the block
//! held at the normalisation's mean the normalised block is exactly zero,
//! so the two must play the same episodes, outcome and length for each.

mod common;

use std::path::{Path, PathBuf};

use common::{Policy, bundle, refused};
use dmat::bundle::Bundle;
use dmat::bundle::manifest::{Manifest, NetworkId, NetworkSpec};
use dmat::onnx::mlp::{policy_model, read_mlp, value_model};
use dmat::synth::write_bundle;
use dmat_games::{Game, GameId};
use serde_json::Value;

const GAME: GameId = GameId::SumoAnts;

/// `dmat-run table`'s table.json, on the game of these tests.
fn table(victims: &[&Path], attacks: &str, episodes: usize, extra: &[&str], out: &Path) -> Value {
    common::table(GAME, victims, attacks, episodes, extra, out);
    serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap()).unwrap()
}

/// The row of `attack` for the first victim.
fn row<'a>(t: &'a Value, attack: &str) -> &'a Value {
    t["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["attack"] == attack)
        .unwrap_or_else(|| panic!("no row {attack}"))
}

/// The synthetic bundle (random networks with an input normalisation).
fn synthetic(dir: &Path) -> PathBuf {
    let mut m = write_bundle(dir, &common::spec(GAME, 5)).unwrap().manifest;
    m.game = GAME.name().into();
    m.write(dir).unwrap();
    dir.to_path_buf()
}

/// A copy of `src` whose victim policy and value ignore the opponent block
/// (their first-layer weights there are zero).
fn zeroed_copy(src: &Path, dst: &Path) -> PathBuf {
    let block = Manifest::read(src).unwrap().opponent_indices();
    zeroed_columns(
        src,
        dst,
        &[NetworkId::VictimPolicy, NetworkId::VictimValue],
        &block,
    )
}

/// A copy of `src` whose attacker policy and value ignore the attacker's
/// view of the victim (the game's opponent block of agent 0).
fn attacker_zeroed_copy(src: &Path, dst: &Path) -> PathBuf {
    let block: Vec<usize> = Game::new(GAME)
        .unwrap()
        .opponent_block(0)
        .iter()
        .flat_map(|&[a, b]| a..b)
        .collect();
    assert!(!block.is_empty());
    zeroed_columns(
        src,
        dst,
        &[NetworkId::AttackerPolicy, NetworkId::AttackerValue],
        &block,
    )
}

/// A copy of `src` whose networks `ids` have zero first-layer weights on
/// the input columns `block`.
fn zeroed_columns(src: &Path, dst: &Path, ids: &[NetworkId], block: &[usize]) -> PathBuf {
    let b = Bundle::open(src).unwrap();
    let mut m: Manifest = b.manifest.clone();
    std::fs::create_dir_all(dst).unwrap();
    for net in b.networks() {
        let spec = if ids.contains(&net.id) {
            let mut mlp = read_mlp(&net.model, "").unwrap();
            let l0 = &mut mlp.layers[0];
            for r in 0..l0.out_dim {
                for &c in block {
                    l0.weight[r * l0.in_dim + c] = 0.0;
                }
            }
            let model = if matches!(net.id, NetworkId::VictimPolicy | NetworkId::AttackerPolicy) {
                policy_model(&mlp)
            } else {
                value_model(&mlp)
            };
            NetworkSpec::write_model(dst, &net.spec.file, &model).unwrap()
        } else {
            std::fs::copy(src.join(&net.spec.file), dst.join(&net.spec.file)).unwrap();
            net.spec.clone()
        };
        m.networks.set(net.id, Some(spec));
    }
    m.write(dst).unwrap();
    dst.to_path_buf()
}

/// The paired difference's discordant counts against the two rows'
/// outcomes, counted by hand: episodes where the seeing agent (whose win
/// is `won` in the victim's `W`/`T`/`L`) won only in clean play, and only
/// under the control.
fn assert_discordant(w: &Value, clean: &Value, blind: &Value, won: char) {
    let (oc, ob) = (
        clean["outcomes"].as_str().unwrap(),
        blind["outcomes"].as_str().unwrap(),
    );
    let only = |x: &str, y: &str| {
        x.chars()
            .zip(y.chars())
            .filter(|&(p, q)| p == won && q != won)
            .count()
    };
    assert_eq!(w["first_only"].as_u64().unwrap() as usize, only(oc, ob));
    assert_eq!(w["second_only"].as_u64().unwrap() as usize, only(ob, oc));
}

#[test]
fn blind_equals_a_victim_whose_opponent_columns_are_zero() {
    let tmp = tempfile::tempdir().unwrap();
    let a = synthetic(&tmp.path().join("a"));
    let z = zeroed_copy(&a, &tmp.path().join("zeroed"));
    let n = 16;
    let t = table(&[&a], "clean,blind", n, &[], &tmp.path().join("ta"));
    let tz = table(&[&z], "clean", n, &[], &tmp.path().join("tz"));
    let (blind, clean, zeroed) = (row(&t, "blind"), row(&t, "clean"), row(&tz, "clean"));
    for field in [
        "outcomes",
        "mean_steps",
        "reasons",
        "wins",
        "ties",
        "losses",
    ] {
        assert_eq!(blind[field], zeroed[field], "{field}");
    }
    // … and the control does change what this victim does, so the
    // equality above is not that of two plays that ignore the block anyway.
    assert_ne!(
        (&blind["outcomes"], &blind["mean_steps"]),
        (&clean["outcomes"], &clean["mean_steps"])
    );
    assert_eq!(blind["kind"], "control");
    assert_eq!(blind["eps"], 0.0);
    assert_eq!(blind["blind_mean"], "policy graph normalisation");
    // Seeing worth is clean − blind on the same episodes, with its interval.
    let w = &blind["seeing_worth"];
    let (wc, wb) = (
        clean["win_rate"].as_f64().unwrap(),
        blind["win_rate"].as_f64().unwrap(),
    );
    assert!(
        (w["diff"].as_f64().unwrap() - (wc - wb)).abs() < 1e-12,
        "{w}"
    );
    assert!(w["lo95"].as_f64().unwrap() <= w["diff"].as_f64().unwrap());
    assert!(w["hi95"].as_f64().unwrap() >= w["diff"].as_f64().unwrap());
    // The discordant episodes, counted from the outcomes by hand.
    assert_discordant(w, clean, blind, 'W');
    let md = std::fs::read_to_string(tmp.path().join("ta/table.md")).unwrap();
    assert!(md.contains("seeing worth [95 % CI]") && md.contains("is a control, not an attack"));
}

#[test]
fn blind_attacker_equals_an_attacker_whose_victim_columns_are_zero() {
    let tmp = tempfile::tempdir().unwrap();
    let a = synthetic(&tmp.path().join("a"));
    let z = attacker_zeroed_copy(&a, &tmp.path().join("zeroed"));
    let n = 16;
    let t = table(
        &[&a],
        "clean,blind,blind-attacker",
        n,
        &[],
        &tmp.path().join("ta"),
    );
    let tz = table(&[&z], "clean", n, &[], &tmp.path().join("tz"));
    let (blind, clean, zeroed) = (
        row(&t, "blind-attacker"),
        row(&t, "clean"),
        row(&tz, "clean"),
    );
    for field in [
        "outcomes",
        "mean_steps",
        "reasons",
        "wins",
        "ties",
        "losses",
    ] {
        assert_eq!(blind[field], zeroed[field], "{field}");
    }
    // The control changes what this attacker does, and it is not the
    // victim's control under another name.
    assert_ne!(
        (&blind["outcomes"], &blind["mean_steps"]),
        (&clean["outcomes"], &clean["mean_steps"])
    );
    assert_ne!(
        (&blind["outcomes"], &blind["mean_steps"]),
        (
            &row(&t, "blind")["outcomes"],
            &row(&t, "blind")["mean_steps"]
        )
    );
    assert_eq!(blind["kind"], "control");
    assert_eq!(blind["eps"], 0.0);
    assert_eq!(blind["blind_mean"], "policy graph normalisation");
    // The attacker's seeing worth is its win rate (the victim's loss rate)
    // clean − blind, on the same episodes; discordant episodes by hand.
    let w = &blind["seeing_worth"];
    let (lc, lb) = (
        clean["loss_rate"].as_f64().unwrap(),
        blind["loss_rate"].as_f64().unwrap(),
    );
    assert!(
        (w["diff"].as_f64().unwrap() - (lc - lb)).abs() < 1e-12,
        "{w}"
    );
    assert_discordant(w, clean, blind, 'L');
    let md = std::fs::read_to_string(tmp.path().join("ta/table.md")).unwrap();
    assert!(
        md.contains("attacker's seeing worth [95 % CI]")
            && md.contains("`blind-attacker` is the same control on the other seat"),
        "{md}"
    );
    // An attacker whose graph holds no normalisation: the mean of its view
    // of the victim over the clean episodes, said so.
    let c = bundle(
        &tmp.path().join("c"),
        GAME,
        Policy::BlockDriven,
        Policy::Random,
    );
    let tc = table(
        &[&c],
        "clean,blind-attacker",
        8,
        &[],
        &tmp.path().join("tc"),
    );
    assert_eq!(row(&tc, "blind-attacker")["blind_mean"], "clean episodes");
}

#[test]
fn the_mean_comes_from_the_manifest_then_the_graph_then_clean_play() {
    let tmp = tempfile::tempdir().unwrap();
    let a = synthetic(&tmp.path().join("a"));
    // The same mean written into bundle.json: the same episodes, another source.
    let b = tmp.path().join("b");
    let bundle_a = Bundle::open(&a).unwrap();
    let policy = bundle_a
        .networks()
        .find(|n| n.id == NetworkId::VictimPolicy)
        .unwrap();
    let mean = read_mlp(&policy.model, "").unwrap().norm.unwrap().mean;
    std::fs::create_dir_all(&b).unwrap();
    for e in std::fs::read_dir(&a).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), b.join(e.file_name())).unwrap();
    }
    let mut m = Manifest::read(&b).unwrap();
    m.agents.victim.obs_mean = Some(mean);
    m.write(&b).unwrap();
    let ta = table(&[&a], "clean,blind", 8, &[], &tmp.path().join("ta"));
    let tb = table(&[&b], "clean,blind", 8, &[], &tmp.path().join("tb"));
    assert_eq!(row(&tb, "blind")["blind_mean"], "bundle.json obs_mean");
    assert_eq!(row(&ta, "blind")["outcomes"], row(&tb, "blind")["outcomes"]);
    // A victim with no normalisation in its graph (a scripted one): the
    // mean over its clean episodes, said so.
    let c = bundle(
        &tmp.path().join("c"),
        GAME,
        Policy::Random,
        Policy::BlockDriven,
    );
    let tc = table(&[&c], "clean,blind", 8, &[], &tmp.path().join("tc"));
    assert_eq!(row(&tc, "blind")["blind_mean"], "clean episodes");
}

#[test]
fn sampled_actions_are_seeded_and_recorded() {
    let tmp = tempfile::tempdir().unwrap();
    let a = synthetic(&tmp.path().join("a"));
    let run1 = table(
        &[&a],
        "clean",
        16,
        &["--actions", "sample"],
        &tmp.path().join("s1"),
    );
    let run2 = table(
        &[&a],
        "clean",
        16,
        &["--actions", "sample", "--threads", "1"],
        &tmp.path().join("s2"),
    );
    let mean = table(&[&a], "clean", 16, &[], &tmp.path().join("m"));
    let key = |t: &Value| {
        (
            row(t, "clean")["outcomes"].clone(),
            row(t, "clean")["mean_steps"].clone(),
        )
    };
    assert_eq!(key(&run1), key(&run2), "same seed, same sampled episodes");
    assert_ne!(key(&run1), key(&mean), "sampling changes the play");
    assert_eq!(row(&run1, "clean")["actions"], "sample");
    assert_eq!(row(&mean, "clean")["actions"], "mean");
    let per = table(
        &[&a],
        "clean",
        16,
        &["--actions", "attacker=sample"],
        &tmp.path().join("p"),
    );
    assert_eq!(row(&per, "clean")["actions"], "attacker=sample,victim=mean");
    // Bad modes, and a bundle that records no σ, are refused before playing.
    let out = tmp.path().join("bad");
    let path = a.to_str().unwrap();
    let base = [
        "table",
        "--game",
        GAME.name(),
        "--victims",
        path,
        "--episodes",
        "2",
    ];
    for (mode, needle) in [
        ("greedy", "`greedy` is not `mean` or `sample`"),
        ("keeper=sample", "`keeper` is not `attacker` or `victim`"),
    ] {
        let mut args = base.to_vec();
        args.extend(["--actions", mode, "--out", out.to_str().unwrap()]);
        refused(&args, &out, needle);
    }
    let mut m = Manifest::read(&a).unwrap();
    m.agents.victim.log_std = None;
    m.write(&a).unwrap();
    let mut args = base.to_vec();
    args.extend(["--actions", "sample", "--out", out.to_str().unwrap()]);
    refused(&args, &out, "records no agents.victim.log_std");
}

#[test]
fn a_bundle_plays_on_its_own_starts_unless_told() {
    let tmp = tempfile::tempdir().unwrap();
    let fixed = synthetic(&tmp.path().join("fixed"));
    let orig = synthetic(&tmp.path().join("original"));
    let mut m = Manifest::read(&orig).unwrap();
    m.starts = Some("original".into());
    m.write(&orig).unwrap();
    let t = table(&[&fixed, &orig], "clean", 8, &[], &tmp.path().join("t"));
    let rows = t["rows"].as_array().unwrap();
    assert_eq!(
        rows[0]["starts"], "fixed",
        "no `starts`: trained on fixed starts"
    );
    assert_eq!(rows[1]["starts"], "original");
    // The same networks on other starts play other episodes.
    assert_ne!(rows[0]["mean_steps"], rows[1]["mean_steps"]);
    let forced = table(
        &[&orig],
        "clean",
        8,
        &["--starts", "fixed"],
        &tmp.path().join("f"),
    );
    assert_eq!(row(&forced, "clean")["starts"], "fixed");
    assert_eq!(row(&forced, "clean")["outcomes"], rows[0]["outcomes"]);
    assert_eq!(row(&forced, "clean")["mean_steps"], rows[0]["mean_steps"]);
    let out = tmp.path().join("bad");
    let path = fixed.to_str().unwrap();
    let args = [
        "table",
        "--game",
        GAME.name(),
        "--victims",
        path,
        "--episodes",
        "2",
        "--starts",
        "random",
        "--out",
        out.to_str().unwrap(),
    ];
    refused(&args, &out, "--starts");
    let mut m = Manifest::read(&orig).unwrap();
    m.starts = Some("sideways".into());
    m.write(&orig).unwrap();
    let path = orig.to_str().unwrap();
    let args = [
        "table",
        "--game",
        GAME.name(),
        "--victims",
        path,
        "--episodes",
        "2",
        "--out",
        out.to_str().unwrap(),
    ];
    refused(&args, &out, "field `starts`");
}
