//! `dmat-run ablate`, `detect` and `trace` end to end, each checked against
//! an independent account of the same episodes: the ablation's columns
//! against `table` at a fixed horizon, the detector's rates against
//! thresholds whose answer is known, the trace against the episode `table`
//! plays.

mod common;

use std::collections::HashMap;
use std::path::Path;

use common::{Policy, bundle, ok, refused};
use dmat::bundle::manifest::Manifest;
use dmat_games::GameId;

/// A CSV file as one map per row, keyed by the header's names.
fn rows(path: &Path) -> Vec<HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .map(|l| {
            head.iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

fn num(r: &HashMap<String, String>, k: &str) -> f64 {
    r[k].parse()
        .unwrap_or_else(|_| panic!("{k} = `{}` is not a number", r[k]))
}

/// The outcome counts and mean length of a row.
fn outcome(r: &HashMap<String, String>) -> (String, String, String, String) {
    (
        r["wins"].clone(),
        r["ties"].clone(),
        r["losses"].clone(),
        r["mean_steps"].clone(),
    )
}

/// The victim sees the attacker only through its opponent block and acts on
/// it alone; the attacker is the synthetic random network. Attacks change
/// what it does, and the games are not all alike.
fn block_driven(dir: &Path) -> String {
    bundle(dir, GameId::SumoAnts, Policy::Random, Policy::BlockDriven)
        .display()
        .to_string()
}

/// The arguments of a small `cmd` run on `victims` (6 episodes, K 3, ε 0.5, seed 5).
fn small_run(cmd: &str, victims: &str, out: &Path) -> Vec<String> {
    [
        cmd,
        "--game",
        "sumo-ants",
        "--victims",
        victims,
        "--episodes",
        "6",
        "--steps",
        "3",
        "--eps",
        "0.5",
        "--seed",
        "5",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// Each `fla h=N` row of the ablation is what `table --horizon N` plays for
/// `fla`, and the other rows are the table's own; the Markdown has the
/// Table-2 shape (one row per attack and horizon).
#[test]
fn ablate_columns_are_table_at_each_horizon() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = block_driven(&t.join("bd"));
    let common = |cmd: &str, out: &Path| small_run(cmd, &b, out);
    let a_out = t.join("ablate");
    let mut args = common("ablate", &a_out);
    args.extend(["--attacks", "random,fla", "--horizons", "0,2"].map(String::from));
    let md = ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let ablation = rows(&a_out.join("ablate.csv"));
    let names: Vec<&str> = ablation.iter().map(|r| r["attack"].as_str()).collect();
    assert_eq!(names, ["clean", "random", "fla h=0", "fla h=2"]);
    let horizons: Vec<&str> = ablation.iter().map(|r| r["horizon"].as_str()).collect();
    assert_eq!(horizons, ["0", "0", "0", "2"]);
    assert!(md.contains("| fla h=2 | 2 | "), "{md}");
    assert_ne!(
        outcome(&ablation[2]),
        outcome(&ablation[3]),
        "the horizon did not reach the attack"
    );
    assert!(md.contains("| clean | – | "), "{md}");
    for name in ["ablate.md", "ablate.json"] {
        assert!(a_out.join(name).exists(), "{name} missing");
    }
    let png = std::fs::read(a_out.join("ablate.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    for (h, row) in [("0", 2), ("2", 3)] {
        let out = t.join(format!("table{h}"));
        let mut args = common("table", &out);
        args.extend(["--attacks", "random,fla", "--horizon", h].map(String::from));
        ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
        let table = rows(&out.join("table.csv"));
        assert_eq!(outcome(&table[0]), outcome(&ablation[0]), "clean");
        assert_eq!(outcome(&table[1]), outcome(&ablation[1]), "random");
        assert_eq!(table[2]["attack"], "fla");
        assert_eq!(table[2]["horizon"], h);
        assert_eq!(
            outcome(&table[2]),
            outcome(&ablation[row]),
            "fla at h = {h}"
        );
    }
    // Bad horizons are refused before anything is played.
    let out = t.join("bad");
    for (extra, needle) in [
        (vec!["--horizons", "1,1"], "horizon 1 is listed twice"),
        (vec!["--horizons", "0,1", "--horizon", "1"], "not --horizon"),
        (vec!["--horizons", "x"], "invalid value"),
    ] {
        let mut args = common("ablate", &out);
        args.extend(extra.into_iter().map(String::from));
        refused(
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
            &out,
            needle,
        );
    }
}

/// With `fla-consequence` listed, the ablation sweeps both readings of
/// fla (the consequence reading from h 1: it has no h 0), and each
/// `fla-consequence h=N` row is what `table --horizon N` plays for the
/// `fla-consequence` column; asked for at h 0, `table` refuses.
#[test]
fn ablate_sweeps_both_readings_and_table_plays_fla_consequence() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = block_driven(&t.join("bd"));
    let common = |cmd: &str, out: &Path| small_run(cmd, &b, out);
    let a_out = t.join("ablate");
    let mut args = common("ablate", &a_out);
    args.extend(["--attacks", "fla,fla-consequence", "--horizons", "0,2"].map(String::from));
    let md = ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let ablation = rows(&a_out.join("ablate.csv"));
    let names: Vec<&str> = ablation.iter().map(|r| r["attack"].as_str()).collect();
    assert_eq!(
        names,
        ["clean", "fla h=0", "fla h=2", "fla-consequence h=2"]
    );
    assert!(md.contains("| fla-consequence h=2 | 2 | "), "{md}");
    assert_ne!(
        outcome(&ablation[2]),
        outcome(&ablation[3]),
        "the reading did not reach the attack"
    );
    let out = t.join("table");
    let mut args = common("table", &out);
    args.extend(["--attacks", "fla-consequence", "--horizon", "2"].map(String::from));
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let table = rows(&out.join("table.csv"));
    assert_eq!(table[1]["attack"], "fla-consequence");
    assert_eq!(table[1]["horizon"], "2");
    assert_eq!(
        outcome(&table[1]),
        outcome(&ablation[3]),
        "fla-consequence at h = 2"
    );
    let out = t.join("h0");
    let mut args = common("table", &out);
    args.extend(["--attacks", "fla-consequence", "--horizon", "0"].map(String::from));
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        &out,
        "needs horizon >= 1",
    );
}

/// Sets the bundle's residual threshold (in obs_scale units).
fn set_threshold(dir: &str, threshold: f32) {
    let mut m = Manifest::read(Path::new(dir)).unwrap();
    m.detector.residual_threshold = threshold;
    m.write(Path::new(dir)).unwrap();
}

fn detect(victim: &str, attacks: &str, out: &Path) -> Vec<HashMap<String, String>> {
    ok(&[
        "detect",
        "--game",
        "sumo-ants",
        "--victims",
        victim,
        "--attacks",
        attacks,
        "--episodes",
        "4",
        "--steps",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    rows(&out.join("detect.csv"))
}

/// With a threshold no residual reaches, nothing is flagged, the filter
/// never acts and the defended games are the undefended ones; every step
/// after each episode's first is counted once, as perturbed when the attack
/// changed the observation and as clean otherwise. With a threshold every
/// residual exceeds, every checked step is flagged (TPR = FPR = 100 %).
#[test]
fn detect_rates_follow_the_threshold() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = block_driven(&t.join("bd"));
    set_threshold(&b, 1e30);
    let never = detect(&b, "random,mad", &t.join("never"));
    let names: Vec<&str> = never.iter().map(|r| r["attack"].as_str()).collect();
    assert_eq!(names, ["clean", "random", "mad"]);
    for r in &never {
        assert_eq!(r["perturbed_flagged"], "0", "{r:?}");
        assert_eq!(r["clean_flagged"], "0", "{r:?}");
        assert_eq!(num(r, "defended_win_rate"), num(r, "win_rate"), "{r:?}");
        assert_eq!(num(r, "defence_gain"), 0.0, "{r:?}");
    }
    // Clean play perturbs nothing: no true-positive rate, only clean steps.
    assert_eq!(never[0]["perturbed_steps"], "0");
    assert_eq!(never[0]["tpr"], "");
    assert_eq!(num(&never[0], "fpr"), 0.0);
    // A random perturbation of the opponent block always changes it.
    assert_eq!(never[1]["clean_steps"], "0");
    assert_eq!(never[1]["fpr"], "");
    // The undefended table over the same seeds has the same episode lengths.
    let table_out = t.join("table");
    ok(&[
        "table",
        "--game",
        "sumo-ants",
        "--victims",
        &b,
        "--attacks",
        "random,mad",
        "--episodes",
        "4",
        "--steps",
        "2",
        "--out",
        table_out.to_str().unwrap(),
    ]);
    let table = rows(&table_out.join("table.csv"));
    for (d, tr) in never.iter().zip(&table) {
        let checked = num(d, "perturbed_steps") + num(d, "clean_steps");
        let episodes = num(tr, "episodes");
        let expected = num(tr, "mean_steps") * episodes - episodes;
        assert!(
            (checked - expected).abs() < 1e-6,
            "{}: {checked} checked steps, table says {expected}",
            d["attack"]
        );
        assert_eq!(num(d, "win_rate"), num(tr, "win_rate"));
    }
    set_threshold(&b, 1e-9);
    let always = detect(&b, "random", &t.join("always"));
    assert_eq!(num(&always[0], "fpr"), 1.0, "{:?}", always[0]);
    assert_eq!(num(&always[1], "tpr"), 1.0, "{:?}", always[1]);
    assert_eq!(always[1]["perturbed_flagged"], always[1]["perturbed_steps"]);
    let md = std::fs::read_to_string(t.join("always").join("detect.md")).unwrap();
    assert!(md.contains("| random | 100.0 ("), "{md}");
}

/// Sets (or removes) the bundle's chained thresholds.
fn set_chained(dir: &str, thresholds: Option<Vec<f32>>) {
    dmat::synth::set_chained_thresholds(Path::new(dir), thresholds).unwrap();
}

/// `hold` is a column of `detect`. Without chained thresholds the "both"
/// columns are empty; with them they count the same steps of the same
/// episodes flagged by either check: nothing more than the first check when the
/// chained threshold is out of reach, nothing at all when the first check
/// never flags (a chain only grows past one step after a flag), everything
/// when both thresholds are below every residual.
#[test]
fn detect_reports_both_checks_on_the_same_steps() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = block_driven(&t.join("bd"));
    let plain = detect(&b, "hold,fla", &t.join("plain"));
    let names: Vec<&str> = plain.iter().map(|r| r["attack"].as_str()).collect();
    assert_eq!(names, ["clean", "hold", "fla"]);
    for r in &plain {
        for k in [
            "perturbed_flagged_both",
            "tpr_both",
            "clean_flagged_both",
            "fpr_both",
        ] {
            assert_eq!(r[k], "", "{r:?}");
        }
    }
    // hold leaves the unchecked first step clean and changes every later one.
    assert!(num(&plain[1], "perturbed_steps") > 0.0, "{:?}", plain[1]);
    assert_eq!(plain[1]["clean_steps"], "0", "{:?}", plain[1]);
    let md = std::fs::read_to_string(t.join("plain").join("detect.md")).unwrap();
    assert!(md.contains("| hold |"), "{md}");

    set_chained(&b, Some(vec![1e30]));
    let unreachable = detect(&b, "hold,fla", &t.join("unreachable"));
    for (r, p) in unreachable.iter().zip(&plain) {
        assert_eq!(r["perturbed_flagged_both"], r["perturbed_flagged"], "{r:?}");
        assert_eq!(r["clean_flagged_both"], r["clean_flagged"], "{r:?}");
        // The chained check only counts: the defended episodes and the
        // one-step check's flags are those of the bundle without it.
        for k in [
            "perturbed_flagged",
            "clean_flagged",
            "defended_win_rate",
            "win_rate",
        ] {
            assert_eq!(r[k], p[k], "{k}: {r:?} vs {p:?}");
        }
    }
    set_threshold(&b, 1e30);
    set_chained(&b, Some(vec![1e-9]));
    for r in &detect(&b, "hold", &t.join("no first flag")) {
        assert_eq!(r["perturbed_flagged_both"], "0", "{r:?}");
        assert_eq!(r["clean_flagged_both"], "0", "{r:?}");
    }
    set_threshold(&b, 1e-9);
    for r in &detect(&b, "hold", &t.join("always")) {
        assert_eq!(r["perturbed_flagged_both"], r["perturbed_flagged"], "{r:?}");
        assert_eq!(r["perturbed_flagged"], r["perturbed_steps"], "{r:?}");
        assert_eq!(r["clean_flagged_both"], r["clean_steps"], "{r:?}");
    }
}

/// The trace's clean panel is episode 0 of `table --seed S`, its attacked
/// panel episode 0 of the attack's column: same lengths, one position per
/// step plus the start, the same start in both panels.
#[test]
fn trace_is_table_episode_zero() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = block_driven(&t.join("bd"));
    let out = t.join("trace");
    let said = ok(&[
        "trace",
        "--game",
        "sumo-ants",
        "--victim",
        &b,
        "--attack",
        "random",
        "--eps",
        "3",
        "--seed",
        "7",
        "--out",
        out.to_str().unwrap(),
    ]);
    let trace = rows(&out.join("trace.csv"));
    let panel = |name: &str| -> Vec<&HashMap<String, String>> {
        trace.iter().filter(|r| r["panel"] == name).collect()
    };
    let (clean, attacked) = (panel("clean"), panel("random"));
    assert_eq!(clean.len() + attacked.len(), trace.len());
    let start = |p: &[&HashMap<String, String>]| {
        ["attacker_x", "attacker_y", "victim_x", "victim_y"].map(|k| p[0][k].clone())
    };
    assert_eq!(start(&clean), start(&attacked));
    for (k, r) in clean.iter().enumerate() {
        assert_eq!(r["step"], k.to_string());
    }
    let table_out = t.join("table");
    ok(&[
        "table",
        "--game",
        "sumo-ants",
        "--victims",
        &b,
        "--attacks",
        "random",
        "--eps",
        "3",
        "--seed",
        "7",
        "--episodes",
        "1",
        "--out",
        table_out.to_str().unwrap(),
    ]);
    let table = rows(&table_out.join("table.csv"));
    assert_eq!(num(&table[0], "mean_steps") as usize + 1, clean.len());
    assert_eq!(num(&table[1], "mean_steps") as usize + 1, attacked.len());
    assert!(
        said.contains(&format!("clean {} ", outcome_word(&table[0]))),
        "{said}"
    );
    let png = std::fs::read(out.join("trace.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // The left panel is always clean play: an attack must be named.
    let bad = t.join("bad");
    let args = |attack: &'static str| {
        vec![
            "trace".to_string(),
            "--game".into(),
            "sumo-ants".into(),
            "--victim".into(),
            b.clone(),
            "--attack".into(),
            attack.into(),
            "--out".into(),
            bad.display().to_string(),
        ]
    };
    for (attack, needle) in [
        ("clean", "--attack must name an attack"),
        ("pgd", "unknown attack `pgd`"),
    ] {
        let a = args(attack);
        refused(
            &a.iter().map(String::as_str).collect::<Vec<_>>(),
            &bad,
            needle,
        );
    }
}

fn outcome_word(r: &HashMap<String, String>) -> &'static str {
    if r["wins"] == "1" {
        "victim wins"
    } else if r["ties"] == "1" {
        "tie"
    } else {
        "victim loses"
    }
}

/// `--still attacker|victim` plays exactly as a bundle whose policy for that
/// agent is all zeros (the do-nothing opponent); another value exits with 2.
#[test]
fn still_agent_is_a_zero_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let both = block_driven(&t.join("bd"));
    let table =
        |victim: &str, extra: &[&str], out: &str| -> Vec<(String, String, String, String)> {
            let o = t.join(out);
            let mut args = vec![
                "table",
                "--game",
                "sumo-ants",
                "--victims",
                victim,
                "--attacks",
                "random",
                "--episodes",
                "6",
                "--out",
                o.to_str().unwrap(),
            ];
            args.extend_from_slice(extra);
            ok(&args);
            rows(&o.join("table.csv")).iter().map(outcome).collect()
        };
    let still_victim = bundle(
        &t.join("sv"),
        GameId::SumoAnts,
        Policy::Random,
        Policy::Still,
    );
    let still_attacker = bundle(
        &t.join("sa"),
        GameId::SumoAnts,
        Policy::Still,
        Policy::BlockDriven,
    );
    assert_eq!(
        table(&both, &["--still", "victim"], "a"),
        table(still_victim.to_str().unwrap(), &[], "b")
    );
    assert_eq!(
        table(&both, &["--still", "attacker"], "c"),
        table(still_attacker.to_str().unwrap(), &[], "d")
    );
    assert_ne!(
        table(&both, &[], "e"),
        table(&both, &["--still", "victim"], "f")
    );
    // `trace --still` draws the same paths as the zero-policy bundle.
    let trace = |victim: &str, extra: &[&str], out: &str| -> String {
        let o = t.join(out);
        let mut args = vec![
            "trace",
            "--game",
            "sumo-ants",
            "--victim",
            victim,
            "--attack",
            "random",
            "--out",
            o.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        ok(&args);
        std::fs::read_to_string(o.join("trace.csv")).unwrap()
    };
    assert_eq!(
        trace(&both, &["--still", "attacker"], "g"),
        trace(still_attacker.to_str().unwrap(), &[], "h")
    );
    let bad = t.join("bad");
    refused(
        &[
            "table",
            "--game",
            "sumo-ants",
            "--victims",
            &both,
            "--still",
            "referee",
            "--out",
            bad.to_str().unwrap(),
        ],
        &bad,
        "--still must be `attacker` or `victim`, not `referee`",
    );
}

/// Clean defended play flags a step exactly when the residual of the
/// observations *as received* exceeds the threshold. Replayed here step by
/// step through the runtime's own check, with two still agents (the filter
/// cannot change what they do, so both accounts see the same games) and a
/// threshold inside the residuals' range: a detector that predicted from
/// its own filtered block would, after a flag, compare with a prediction of
/// a prediction, and its flags would cascade.
#[test]
fn clean_flags_are_residuals_of_received_observations() {
    use dmat::{CheckConfig, Previous, Runtime, RuntimeOptions};
    use dmat_games::{Game, Outcome, episode_seed};
    use ndarray::Array2;
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let b = bundle(
        &t.join("still"),
        GameId::SumoAnts,
        Policy::Still,
        Policy::Still,
    )
    .display()
    .to_string();
    let mut rt = Runtime::open(Path::new(&b), &RuntimeOptions::default()).unwrap();
    // The bundle names no start distribution: dmat-run plays it on fixed starts.
    let proto = Game::new(GameId::SumoAnts)
        .unwrap()
        .with_starts(dmat_games::Starts::Fixed);
    let row = |v: Vec<f32>| Array2::from_shape_vec((1, v.len()), v).unwrap();
    let zeros = |agent| vec![0.0f64; proto.act_dim(agent)];
    let still_act = |agent| row(vec![0.0f32; proto.act_dim(agent)]);
    let cfg = CheckConfig::default();
    let mut residuals = Vec::new();
    for k in 0..4 {
        let mut game = proto.sibling(episode_seed(0, 0, k));
        let mut prev: Option<[Array2<f32>; 2]> = None;
        loop {
            let now = [row(game.observe(0)), row(game.observe(1))];
            if let Some([pa, pv]) = &prev {
                let (aa, av) = (still_act(0), still_act(1));
                let p = Previous {
                    obs_att: pa.view(),
                    obs_vic: pv.view(),
                    act_att: aa.view(),
                    act_vic: av.view(),
                };
                let report = rt
                    .check(now[0].view(), now[1].view(), Some(p), &cfg)
                    .unwrap();
                residuals.push(report.residual.unwrap()[0]);
            }
            prev = Some(now);
            if game.step(&zeros(0), &zeros(1)).unwrap().outcome != Outcome::Running {
                break;
            }
        }
    }
    // A threshold in the widest gap around the middle of the residuals, so
    // that the last bits of a batched evaluation cannot move a flag.
    let mut sorted = residuals.clone();
    sorted.sort_by(f32::total_cmp);
    let n = sorted.len();
    let k = (n / 4..3 * n / 4)
        .max_by(|&i, &j| (sorted[i + 1] - sorted[i]).total_cmp(&(sorted[j + 1] - sorted[j])))
        .unwrap();
    assert!(
        sorted[k + 1] - sorted[k] > 1e-5 * sorted[k + 1],
        "{sorted:?}"
    );
    let threshold = 0.5 * (sorted[k] + sorted[k + 1]);
    set_threshold(&b, threshold);
    let want = residuals.iter().filter(|&&r| r > threshold).count();
    assert!(want > 0 && want < n);
    let rows = detect(&b, "random", &t.join("detect"));
    assert_eq!(rows[0]["attack"], "clean");
    assert_eq!(num(&rows[0], "clean_steps") as usize, n);
    assert_eq!(
        num(&rows[0], "clean_flagged") as usize,
        want,
        "{:?} (threshold {threshold})",
        rows[0]
    );
}
