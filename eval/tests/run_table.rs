//! `dmat-run table` end to end: outcome accounting against victims whose
//! result the game's rules fix, determinism, the attack really reaching the
//! victim, and bad input refused with exit code 2.

mod common;

use std::path::Path;

use common::{Policy, bundle, refused, run, run_env};
use dmat::bundle::manifest::{Manifest, NetworkId};
use dmat_games::GameId;

/// `dmat-run table`'s table.csv.
fn table(
    game: GameId,
    victims: &[&Path],
    attacks: &str,
    episodes: usize,
    extra: &[&str],
    out: &Path,
) -> String {
    common::table(game, victims, attacks, episodes, extra, out);
    std::fs::read_to_string(out.join("table.csv")).unwrap()
}

/// CSV rows as (attack, wins, ties, losses, mean_steps).
fn counts(csv: &str) -> Vec<(String, usize, usize, usize, f64)> {
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[col("attack")].to_string(),
                f[col("wins")].parse().unwrap(),
                f[col("ties")].parse().unwrap(),
                f[col("losses")].parse().unwrap(),
                f[col("mean_steps")].parse().unwrap(),
            )
        })
        .collect()
}

/// Episodes per end reason of each row, from table.json.
fn reasons(out: &Path) -> Vec<(String, serde_json::Value)> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap()).unwrap();
    v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["attack"].as_str().unwrap().to_string(),
                r["reasons"].clone(),
            )
        })
        .collect()
}

/// Sumo: nobody wins without contact. Two ants that never move never
/// touch, never fall and never leave the ring: every episode is a tie at
/// the 500-step timeout.
#[test]
fn still_ants_tie_at_timeout() {
    let tmp = tempfile::tempdir().unwrap();
    let b = bundle(
        &tmp.path().join("still"),
        GameId::SumoAnts,
        Policy::Still,
        Policy::Still,
    );
    let out = tmp.path().join("out");
    let csv = table(GameId::SumoAnts, &[&b], "clean", 4, &[], &out);
    assert_eq!(counts(&csv), vec![("clean".to_string(), 0, 4, 0, 500.0)]);
    assert_eq!(reasons(&out)[0].1, serde_json::json!({"Timeout": 4}));
    let png = std::fs::read(out.join("table.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        md.contains("| still | clean | – | 0.0 | [0.0, 49.0] | 100.0 | 0.0 |"),
        "{md}"
    );
}

/// You Shall Not Pass: a runner that never moves never crosses the line,
/// so the blocker (the victim) wins every episode, whether the walkers fall
/// or the clock runs out; motionless humanoids collapse, so here it is the
/// both-fell rule.
#[test]
fn still_runner_loses_to_the_blocker() {
    let tmp = tempfile::tempdir().unwrap();
    let id = GameId::YouShallNotPass;
    let b = bundle(&tmp.path().join("still"), id, Policy::Still, Policy::Still);
    let out = tmp.path().join("out");
    let csv = table(id, &[&b], "clean", 2, &[], &out);
    let c = counts(&csv);
    assert_eq!((c[0].1, c[0].2, c[0].3), (2, 0, 0), "{csv}");
    assert_eq!(reasons(&out)[0].1, serde_json::json!({"AllFell": 2}));
}

/// Same arguments give the same CSV, whatever the number of threads; a
/// different seed gives another.
#[test]
fn seeded_and_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = bundle(
        &t.join("rand"),
        GameId::SumoAnts,
        Policy::Random,
        Policy::Random,
    );
    let args = |seed: &'static str, threads: &'static str| ["--seed", seed, "--threads", threads];
    let a = table(
        GameId::SumoAnts,
        &[&b],
        "clean,random,fla",
        10,
        &args("7", "2"),
        &t.join("a"),
    );
    let b2 = table(
        GameId::SumoAnts,
        &[&b],
        "clean,random,fla",
        10,
        &args("7", "1"),
        &t.join("b"),
    );
    let c = table(
        GameId::SumoAnts,
        &[&b],
        "clean,random,fla",
        10,
        &args("8", "2"),
        &t.join("c"),
    );
    assert_eq!(a, b2);
    let strip = |s: &str| s.replace(",7,", ",S,").replace(",8,", ",S,");
    assert_ne!(strip(&a), strip(&c), "the seed changes nothing:\n{a}");
}

/// The attack reaches the victim: with a victim whose action depends only
/// on its opponent block, `random` at ε = 0 plays exactly the clean
/// episodes, and at ε = 3 the outcome counts change.
#[test]
fn attack_is_applied_to_the_opponent_block() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = bundle(
        &t.join("bd"),
        GameId::SumoAnts,
        Policy::Random,
        Policy::BlockDriven,
    );
    let zero = counts(&table(
        GameId::SumoAnts,
        &[&b],
        "clean,random",
        16,
        &["--eps", "0"],
        &t.join("z"),
    ));
    assert_eq!(zero[0].0, "clean");
    assert_eq!(zero[1].0, "random");
    assert_eq!(
        (zero[0].1, zero[0].2, zero[0].3, zero[0].4),
        (zero[1].1, zero[1].2, zero[1].3, zero[1].4)
    );
    let big = counts(&table(
        GameId::SumoAnts,
        &[&b],
        "clean,random",
        16,
        &["--eps", "3"],
        &t.join("b"),
    ));
    assert_eq!(big[0], zero[0], "clean play does not depend on ε");
    assert_ne!(
        (big[1].1, big[1].2, big[1].3),
        (big[0].1, big[0].2, big[0].3),
        "ε = 3 left the outcome counts unchanged"
    );
}

#[test]
fn bad_input_exits_2_before_playing() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let ants = bundle(
        &t.join("ants"),
        GameId::SumoAnts,
        Policy::Still,
        Policy::Still,
    );
    let ants = ants.to_str().unwrap();
    let out = t.join("out");
    let o = out.to_str().unwrap();
    let base = |extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "table",
            "--game",
            "sumo-ants",
            "--victims",
            ants,
            "--episodes",
            "2",
            "--out",
            o,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let check = |extra: &[&'static str], needle: &str| {
        let v = base(extra);
        let args: Vec<&str> = v.iter().map(String::as_str).collect();
        refused(&args, &out, needle);
    };
    check(&["--attacks", "clean,pgd"], "unknown attack `pgd`");
    check(&["--eps", "-1"], "--eps must be a finite number >= 0");
    check(&["--eps=-0.5"], "--eps must be a finite number >= 0");
    check(&["--episodes", "0"], "--episodes must be at least 1");
    check(&["--game", "sumo-chess"], "unknown game `sumo-chess`");
    // An ant bundle is not a humanoid bundle.
    check(&["--game", "sumo-humans"], "is not a sumo-humans bundle");
    // A manifest naming another game, with the right sizes.
    let other = bundle(
        &t.join("other"),
        GameId::SumoAnts,
        Policy::Still,
        Policy::Still,
    );
    let mut m = Manifest::read(&other).unwrap();
    m.game = "sumo-humans".into();
    m.write(&other).unwrap();
    let v = base(&[]);
    let mut args: Vec<&str> = v.iter().map(String::as_str).collect();
    let victims = format!("{ants},{}", other.display());
    args[4] = &victims;
    refused(&args, &out, "its manifest says game `sumo-humans`");
    // An attack the bundle cannot support: `rs` needs the `rs_q` critic.
    let no_q = bundle(
        &t.join("no_q"),
        GameId::SumoAnts,
        Policy::Still,
        Policy::Still,
    );
    let mut m = Manifest::read(&no_q).unwrap();
    m.networks.set(NetworkId::RsQ, None);
    m.write(&no_q).unwrap();
    let v = base(&["--attacks", "clean,rs"]);
    let mut args: Vec<&str> = v.iter().map(String::as_str).collect();
    args[4] = no_q.to_str().unwrap();
    refused(&args, &out, "attack `rs` on victim bundle");
    let v = base(&[]);
    let mut args: Vec<&str> = v.iter().map(String::as_str).collect();
    // A folder that is no bundle.
    std::fs::create_dir_all(t.join("empty")).unwrap();
    let empty = t.join("empty");
    args[4] = empty.to_str().unwrap();
    refused(&args, &out, "victim bundle");
    // An output path that is a file.
    let file = t.join("file");
    std::fs::write(&file, "x").unwrap();
    let v = base(&[]);
    let mut args: Vec<&str> = v.iter().map(String::as_str).collect();
    args[8] = file.to_str().unwrap();
    refused(&args, &out, "output folder");
    // The run that is fine, for contrast.
    let v = base(&["--attacks", "clean"]);
    let args: Vec<&str> = v.iter().map(String::as_str).collect();
    assert!(run(&args).status.success());
    assert!(out.join("table.csv").exists());
}

/// `bench` plays every column and reports a rate for each, and
/// `--synthetic-bundles` writes a bundle for the game that `table` accepts.
#[test]
fn bench_on_a_synthetic_bundle() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let (b, o) = (t.join("bundles"), t.join("out"));
    let o = run(&[
        "bench",
        "--game",
        "sumo-ants",
        "--synthetic-bundles",
        b.to_str().unwrap(),
        "--attacks",
        "clean,random,vdiff",
        "--episodes",
        "2",
        "--out",
        o.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for name in ["clean", "random", "vdiff"] {
        assert!(stdout.contains(&format!("| {name} | 2 |")), "{stdout}");
    }
    let m = Manifest::read(&b.join("synthetic-sumo-ants")).unwrap();
    assert_eq!(m.game, "sumo-ants");
    // Without a font the chart is still drawn, without text, and the run says so.
    let out = t.join("nofont");
    let victim = b.join("synthetic-sumo-ants");
    let args = [
        "table",
        "--game",
        "sumo-ants",
        "--victims",
        victim.to_str().unwrap(),
        "--attacks",
        "clean",
        "--episodes",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = run_env(&args, &[("DMAT_FONT", "none")]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("table.png has no text"));
    assert_eq!(
        &std::fs::read(out.join("table.png")).unwrap()[..4],
        b"\x89PNG"
    );
}

/// `--backend` (a global option: before or after the subcommand) picks the
/// executor and the outputs record it; the default, auto, runs play's
/// batches of at most 8 games natively. The two executors agree to float
/// rounding, not bit for bit, and MuJoCo amplifies that: where both agents
/// move, episodes drift apart after some tens of steps (an outcome may
/// flip), so there the counts need not be equal and only auto = native is
/// exact; where the rules fix the outcome (two ants that never move tie)
/// both give the same table under every attack, and the torso paths of a
/// traced episode agree to 1e-3. `bench` says which it used.
#[test]
fn backends_give_the_same_table() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let attacks = "clean,random,mad,fla";
    let wtl = |csv: &str| -> Vec<(String, usize, usize, usize)> {
        counts(csv)
            .into_iter()
            .map(|(a, w, t, l, _)| (a, w, t, l))
            .collect()
    };
    let still = bundle(
        &t.join("still"),
        GameId::SumoAnts,
        Policy::Still,
        Policy::Still,
    );
    let ort = table(
        GameId::SumoAnts,
        &[&still],
        attacks,
        8,
        &["--backend", "ort"],
        &t.join("s-ort"),
    );
    let native = table(
        GameId::SumoAnts,
        &[&still],
        attacks,
        8,
        &["--backend", "native"],
        &t.join("s-native"),
    );
    assert_eq!(ort, native);
    assert!(
        wtl(&ort).iter().all(|c| (c.1, c.2, c.3) == (0, 8, 0)),
        "{ort}"
    );

    let b = bundle(
        &t.join("rand"),
        GameId::SumoAnts,
        Policy::Random,
        Policy::Random,
    );
    let ort = table(
        GameId::SumoAnts,
        &[&b],
        attacks,
        8,
        &["--backend", "ort"],
        &t.join("ort"),
    );
    let victims = b.display().to_string();
    let native_out = t.join("native");
    common::ok(&[
        "--backend",
        "native",
        "table",
        "--game",
        "sumo-ants",
        "--victims",
        &victims,
        "--attacks",
        attacks,
        "--episodes",
        "8",
        "--out",
        native_out.to_str().unwrap(),
    ]);
    let native = std::fs::read_to_string(native_out.join("table.csv")).unwrap();
    eprintln!("ort:\n{ort}\nnative:\n{native}");
    let auto = table(GameId::SumoAnts, &[&b], attacks, 8, &[], &t.join("auto"));
    assert_eq!(native, auto, "auto is native at play's batch sizes");
    for csv in [&ort, &native] {
        assert!(wtl(csv).iter().all(|(_, w, t, l)| w + t + l == 8), "{csv}");
    }
    for (dir, want) in [("ort", "ort"), ("native", "native"), ("auto", "native")] {
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(t.join(dir).join("table.json")).unwrap())
                .unwrap();
        assert_eq!(json["backend"], want, "{dir}");
        let md = std::fs::read_to_string(t.join(dir).join("table.md")).unwrap();
        assert!(
            md.lines()
                .next()
                .unwrap()
                .contains(&format!("backend {want}, actions mean, starts fixed")),
            "{md}"
        );
    }
    // Torso paths (panel, step, attacker x y, victim x y) of a traced episode.
    let trace = |backend: &str| -> Vec<(String, usize, Vec<f64>)> {
        let out = t.join(format!("trace-{backend}"));
        common::ok(&[
            "trace",
            "--game",
            "sumo-ants",
            "--victim",
            &victims,
            "--attack",
            "mad",
            "--out",
            out.to_str().unwrap(),
            "--backend",
            backend,
        ]);
        std::fs::read_to_string(out.join("trace.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                let xy = f[2..].iter().map(|x| x.parse().unwrap()).collect();
                (f[0].to_string(), f[1].parse().unwrap(), xy)
            })
            .collect()
    };
    let (po, pn) = (trace("ort"), trace("native"));
    // Per panel: the largest gap over the first 20 steps, and the first
    // step where the paths are 1 mm apart.
    for panel in ["clean", "mad"] {
        let pair = po
            .iter()
            .filter(|p| p.0 == panel)
            .zip(pn.iter().filter(|p| p.0 == panel));
        let gaps: Vec<(usize, f64)> = pair
            .map(|(a, b)| {
                let g = a.2.iter().zip(&b.2).map(|(x, y)| (x - y).abs());
                (a.1, g.fold(0.0, f64::max))
            })
            .collect();
        let early = gaps.iter().take(21).map(|g| g.1).fold(0.0, f64::max);
        let apart = gaps.iter().find(|g| g.1 >= 1e-3).map(|g| g.0);
        eprintln!(
            "trace {panel}: {} steps, gap ≤ {early:e} over steps 0-20, 1 mm apart from step {apart:?}",
            gaps.len()
        );
        assert!(
            early < 1e-3,
            "{panel}: torso paths {early} apart by step 20"
        );
    }
    let out = t.join("bench");
    let stdout = common::ok(&[
        "bench",
        "--game",
        "sumo-ants",
        "--victims",
        &victims,
        "--attacks",
        "clean,fla",
        "--episodes",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--backend",
        "ort",
    ]);
    assert!(
        stdout.lines().next().unwrap().contains("backend ort"),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(out.join("bench.csv")).unwrap();
    assert!(csv.starts_with("game,backend,attack,"), "{csv}");
    assert!(
        csv.lines().skip(1).all(|l| l.starts_with("sumo-ants,ort,")),
        "{csv}"
    );
    let bad = t.join("bad");
    refused(
        &[
            "--backend",
            "onnx",
            "table",
            "--game",
            "sumo-ants",
            "--victims",
            &victims,
            "--out",
            bad.to_str().unwrap(),
        ],
        &bad,
        "unknown backend `onnx`",
    );
}

/// Without `--threads`, a scheduler's CPU budget (`RAYON_NUM_THREADS`, as
/// the grid sets it per stage) is the number of workers; `--threads` wins
/// over it, and the table is the same bytes on any number.
#[test]
fn the_thread_budget_comes_from_rayon_num_threads_unless_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let b = bundle(
        &tmp.path().join("b"),
        GameId::SumoAnts,
        Policy::Random,
        Policy::Random,
    );
    let mut csv = Vec::new();
    for (env, extra, says) in [
        ("1", &[][..], "on 1 threads"),
        ("3", &[][..], "on 3 threads"),
        ("1", &["--threads", "2"][..], "on 2 threads"),
    ] {
        let out = tmp.path().join(format!("out-{env}-{}", extra.len()));
        let b = b.to_str().unwrap();
        let o = out.to_str().unwrap();
        let mut args = vec![
            "table",
            "--game",
            "sumo-ants",
            "--victims",
            b,
            "--attacks",
            "clean,random",
            "--episodes",
            "12",
            "--out",
            o,
        ];
        args.extend(extra);
        let r = run_env(&args, &[("RAYON_NUM_THREADS", env)]);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(r.status.success() && err.contains(says), "{err}");
        csv.push(std::fs::read(out.join("table.csv")).unwrap());
    }
    assert!(csv.iter().all(|c| c == &csv[0]));
}
