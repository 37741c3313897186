//! The start distribution a run records (`dmat_games::Starts`): a new
//! self-play run takes the game's default (the original games' starts), a
//! resumed run keeps its own (a state written before the field existed is
//! a fixed-starts run) and its log replays, a `--starts` contradicting the
//! record is refused with nothing written, and every run built on a
//! self-play run (dynamics data, hardening, Robust Sarsa, bundles and their
//! import) plays that run's starts. Where the bodies stood is checked
//! against the distributions' own rule (the original games', as gym_compete draws them), read from the
//! first observation of each episode.

mod common;

use common::{log_numbers, ok, snapshot, train, walk};
use std::path::{Path, PathBuf};

use dmat::bundle::manifest::{MANIFEST_FILE, Method};
use dmat_games::{GameId, Starts};
use dmat_trainer::bundle::{BundleParts, write_bundle};
use dmat_trainer::checkpoint;
use dmat_trainer::harden::{self, Budget, HardenMethod, HardenSettings};
use dmat_trainer::rs::{self, RsSettings};
use dmat_trainer::selfplay::{self, RunOptions, SelfplaySettings, SelfplayState};

const QUIET: RunOptions = RunOptions { quiet: true };

/// `common::selfplay_args` with 2 episodes an iteration.
fn selfplay_args<'a>(out: &'a str, iterations: &'a str) -> Vec<&'a str> {
    common::selfplay_args(out, "2", iterations)
}

fn state_json(run: &Path) -> PathBuf {
    run.join("checkpoint").join("state.json")
}

/// The `settings.starts` of the run's `state.json`, as written (`None`: absent).
fn recorded(run: &Path) -> Option<String> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(state_json(run)).unwrap()).unwrap();
    v["settings"]
        .get("starts")
        .map(|s| s.as_str().unwrap().to_string())
}

/// Sets (`Some`) or removes (`None`: a state as written before the field
/// existed) the `settings.starts` of the run's `state.json`.
fn set_recorded(run: &Path, starts: Option<&str>) {
    let p = state_json(run);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let settings = v["settings"].as_object_mut().unwrap();
    match starts {
        Some(s) => {
            settings.insert("starts".into(), s.into());
        }
        None => {
            settings.remove("starts");
        }
    }
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap() + "\n").unwrap();
}

/// A new run records `original` (the game's default) unless `--starts`
/// says `fixed`; a state without the field (every run committed before
/// it) is a fixed-starts run: resumed without `--starts` it stays fixed and
/// replays the log of an uninterrupted fixed run, and `--starts original`
/// on it is refused before anything is written. Fixed and original runs
/// train on different episodes.
#[test]
fn a_new_run_takes_the_original_starts_and_a_resumed_run_keeps_its_own() {
    let tmp = tempfile::tempdir().unwrap();
    let [fresh, whole, parts] = ["fresh", "whole", "parts"].map(|n| tmp.path().join(n));
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    let (f, w, p) = (s(&fresh), s(&whole), s(&parts));
    ok(&selfplay_args(&f, "2"));
    assert_eq!(recorded(&fresh).as_deref(), Some("original"));
    ok(&[&selfplay_args(&w, "2")[..], &["--starts", "fixed"]].concat());
    assert_eq!(recorded(&whole).as_deref(), Some("fixed"));
    assert_ne!(
        log_numbers(&fresh),
        log_numbers(&whole),
        "fixed and original starts trained on the same episodes"
    );
    ok(&[&selfplay_args(&p, "1")[..], &["--starts", "fixed"]].concat());
    set_recorded(&parts, None);
    assert_eq!(
        selfplay::read_state(&parts).unwrap().settings.starts,
        Starts::Fixed
    );
    let before = snapshot(&parts);
    let o = train(&[&selfplay_args(&p, "2")[..], &["--starts", "original"]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--starts") && err.contains("trained on `fixed` starts"),
        "{err}"
    );
    assert_eq!(snapshot(&parts), before, "a refused resume wrote something");
    // The library refuses it too, with the same reason.
    let mut other = selfplay::read_state(&parts).unwrap().settings;
    other.starts = Starts::Original;
    let e = selfplay::run(&other, 2, &parts, &QUIET).unwrap_err();
    assert!(e.to_string().contains("--starts"), "{e}");
    assert_eq!(snapshot(&parts), before, "a refused resume wrote something");
    ok(&selfplay_args(&p, "2"));
    assert_eq!(recorded(&parts).as_deref(), Some("fixed"));
    assert_eq!(log_numbers(&whole), log_numbers(&parts));
    // The recorded starts, asked again, resume too.
    ok(&[&selfplay_args(&p, "3")[..], &["--starts", "fixed"]].concat());
    // Not a distribution: refused by the parser.
    let o = train(&[&selfplay_args(&f, "3")[..], &["--starts", "random"]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("random") && err.contains("original"), "{err}");
}

/// Every self-play run committed under runs/ was trained before the field
/// existed, on the fixed starts: its state reads as such.
#[test]
fn committed_self_play_runs_read_as_fixed_starts_runs() {
    let runs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../runs");
    let mut seen = 0;
    for game in std::fs::read_dir(&runs).unwrap() {
        for run in std::fs::read_dir(game.unwrap().path()).unwrap() {
            let run = run.unwrap().path();
            let ckpt = run.join("checkpoint");
            if checkpoint::kind(&ckpt).unwrap().as_deref() != Some("selfplay") {
                continue;
            }
            let state: SelfplayState = checkpoint::read_state(&ckpt, "selfplay").unwrap().unwrap();
            let want = match recorded(&run).as_deref() {
                None => Starts::Fixed,
                Some(name) => name.parse().unwrap(),
            };
            assert_eq!(state.settings.starts, want, "{}", ckpt.display());
            seen += 1;
        }
    }
    assert!(
        seen > 0,
        "no committed self-play run under {}",
        runs.display()
    );
}

/// A copy of the run folder `from` at `to`.
fn copy_run(from: &Path, to: &Path) {
    for f in walk(from) {
        let dst = to.join(f.strip_prefix(from).unwrap());
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        std::fs::copy(&f, &dst).unwrap();
    }
}

/// Agent 0's and agent 1's torso (x, y) in the first observation of each
/// episode of the dynamics data collected from the run in `run`: own qpos
/// opens each agent's observation.
fn first_torsos(run: &Path, scratch: &Path) -> Vec<[[f32; 2]; 2]> {
    let (sp, agents) = selfplay::load_agents(run).unwrap();
    let data =
        dmat_trainer::dynamics::collect(&sp, &agents, scratch, 24, 2, 9, sp.backend).unwrap();
    data.iter()
        .filter(|t| t.step == 0)
        .map(|t| [0, 1].map(|a| [t.obs[a][0], t.obs[a][1]]))
        .collect()
}

fn harden_numbers(run: &Path, out: &Path) -> Vec<String> {
    let mut h = HardenSettings::new(HardenMethod::Ppo, run, 5);
    h.episodes = 2;
    h.max_steps = 5;
    h.ppo.minibatch = 32;
    harden::run(&h, Budget::Iterations(1), out, true).unwrap();
    log_numbers(out)
}

fn rs_numbers(run: &Path, out: &Path) -> Vec<String> {
    let mut r = RsSettings::new(run, 6);
    r.episodes = 2;
    r.max_steps = 5;
    rs::run(&r, 1, out, true).unwrap();
    log_numbers(out)
}

/// Dynamics data, hardening and Robust Sarsa play the starts of the
/// self-play run they build on; a bundle records them, and an import
/// takes them from it (a manifest without them: fixed).
#[test]
fn the_runs_built_on_a_self_play_run_play_its_starts() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let fixed = t.join("fixed");
    let mut s = SelfplaySettings::new(GameId::SumoAnts, 1);
    s.starts = Starts::Fixed;
    s.episodes = 2;
    s.max_steps = 5;
    s.ppo.minibatch = 32;
    selfplay::run(&s, 1, &fixed, &QUIET).unwrap();
    // The same agents, recorded as trained on the original starts.
    let original = t.join("original");
    copy_run(&fixed, &original);
    set_recorded(&original, Some("original"));

    // Fixed: the model's places x = ∓1, y = 0, each within the ±0.1 noise.
    for [a0, a1] in first_torsos(&fixed, &t.join("scratch")) {
        for (xy, x) in [(a0, -1.0), (a1, 1.0)] {
            assert!(
                (xy[0] - x).abs() <= 0.1 && xy[1].abs() <= 0.1,
                "fixed start at {xy:?}"
            );
        }
    }
    // Original: each in its half of the ring (R ≤ 4.5, g = 1.55), and not
    // all at the fixed places.
    let starts = first_torsos(&original, &t.join("scratch"));
    assert_eq!(starts.len(), 24);
    for [a0, a1] in &starts {
        assert!((-2.95..=-0.3).contains(&a0[0]), "agent 0 at {a0:?}");
        assert!((0.3..=2.95).contains(&a1[0]), "agent 1 at {a1:?}");
    }
    let away = starts
        .iter()
        .filter(|[a0, _]| (a0[0] + 1.0).abs() > 0.1 || a0[1].abs() > 0.1)
        .count();
    assert!(
        away > 12,
        "only {away} of 24 original starts off the fixed place"
    );

    // Hardening and Robust Sarsa: the same agents, other starts, other
    // numbers; the same starts again, the same numbers.
    let h_fixed = harden_numbers(&fixed, &t.join("h-fixed"));
    assert_eq!(h_fixed, harden_numbers(&fixed, &t.join("h-fixed-again")));
    assert_ne!(
        h_fixed,
        harden_numbers(&original, &t.join("h-original")),
        "hardening did not play the self-play run's starts"
    );
    let r_fixed = rs_numbers(&fixed, &t.join("rs-fixed"));
    assert_eq!(r_fixed, rs_numbers(&fixed, &t.join("rs-fixed-again")));
    assert_ne!(
        r_fixed,
        rs_numbers(&original, &t.join("rs-original")),
        "Robust Sarsa did not play the self-play run's starts"
    );

    // A bundle records the starts; an import takes them back.
    let (sp, agents) = selfplay::load_agents(&original).unwrap();
    let game = sp.settings.new_game().unwrap();
    let bundle = t.join("bundle");
    let m = write_bundle(
        &bundle,
        &BundleParts {
            game: GameId::SumoAnts,
            starts: sp.settings.starts,
            attacker: &agents[0],
            victim: &agents[1],
            dynamics: dmat_trainer::rollout::still_dynamics(&game),
            rs_q: None,
            method: Method::default(),
            residual_threshold: 1.0,
        },
    )
    .unwrap();
    assert_eq!(m.starts.as_deref(), Some("original"));
    let manifest = bundle.join(MANIFEST_FILE);
    let edit = |starts: Option<&str>| {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
        let o = v.as_object_mut().unwrap();
        match starts {
            Some(s) => o.insert("starts".into(), s.into()),
            None => o.remove("starts"),
        };
        std::fs::write(&manifest, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    };
    for (k, (written, want)) in [
        (None, Some(Starts::Original)),
        (Some(None), Some(Starts::Fixed)),
        (Some(Some("fixed")), Some(Starts::Fixed)),
        (Some(Some("random")), None),
    ]
    .into_iter()
    .enumerate()
    {
        if let Some(w) = written {
            edit(w);
        }
        let out = t.join(format!("imported-{k}"));
        match (dmat_trainer::import::import_bundle(&bundle, &out), want) {
            (Ok(st), Some(w)) => {
                assert_eq!(st.settings.starts, w, "{written:?}");
                assert_eq!(selfplay::read_state(&out).unwrap().settings.starts, w);
            }
            (Err(e), None) => {
                assert!(e.to_string().contains("starts"), "{e}");
                assert!(!out.join("checkpoint").exists());
            }
            (got, want) => panic!(
                "{written:?}: {:?}, wanted {want:?}",
                got.map(|s| s.settings)
            ),
        }
    }
}

/// Self-play's ring curriculum (`--ring-growth`): the run records it, a
/// game without a ring refuses it, and a rollout given the cap of an
/// iteration plays rings no larger (read from the ring-radius entry of
/// each episode's first observation), while one without plays the rules'
/// whole range.
#[test]
fn a_ring_curriculum_is_recorded_and_its_rollouts_play_rings_below_the_cap() {
    use dmat_trainer::rollout::{self, RolloutConfig, rollout_runtime, still_dynamics};
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("sp");
    let r = run.to_str().unwrap();
    let mut args = selfplay_args(r, "1");
    args.extend(["--ring-growth", "0.001"]);
    ok(&args);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(state_json(&run)).unwrap()).unwrap();
    assert_eq!(v["settings"]["ring_growth"], 0.001);
    let y = tmp.path().join("ysnp");
    let ys = y.to_str().unwrap();
    let mut bad = selfplay_args(ys, "1");
    let game_at = bad.iter().position(|a| *a == "sumo-ants").unwrap();
    bad[game_at] = "you-shall-not-pass";
    bad.extend(["--ring-growth", "0.001"]);
    let o = train(&bad);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no ring"));
    assert!(!y.exists());

    let (sp, agents) = selfplay::load_agents(&run).unwrap();
    let cap = sp.settings.ring_max(0).unwrap();
    assert!((cap - 2.6).abs() < 1e-12);
    let g = sp.settings.new_game().unwrap();
    let at = g
        .segments(1)
        .iter()
        .find(|s| s.name == "ring_radius")
        .unwrap()
        .range
        .start;
    let mut rt = rollout_runtime(
        &tmp.path().join("rt"),
        GameId::SumoAnts,
        sp.settings.starts,
        &agents[0],
        &agents[1],
        still_dynamics(&g),
        sp.backend,
    )
    .unwrap();
    let ls = [
        agents[0].log_std_vec().unwrap(),
        agents[1].log_std_vec().unwrap(),
    ];
    let mut radii = |ring_max: Option<f64>| -> Vec<f32> {
        let cfg = RolloutConfig {
            episodes: 24,
            max_steps: 2,
            dense_weight: 1.0,
            shaping: sp.settings.shapings(),
            sparse_scale: 0.1,
            seed: 11,
            starts: sp.settings.starts,
            ring_max,
            stochastic: [true, true],
            learn: [false, false],
            attack: None,
            record_transitions: true,
            record_residuals: false,
            clean_games: 0,
            adv_probe: None,
        };
        rollout::play(GameId::SumoAnts, &mut rt, [&ls[0], &ls[1]], &cfg)
            .unwrap()
            .transitions
            .iter()
            .filter(|t| t.step == 0)
            .map(|t| t.obs[1][at])
            .collect()
    };
    let capped = radii(Some(cap));
    let full = radii(None);
    assert_eq!(capped.len(), 24);
    assert!(
        capped.iter().all(|&r| (2.5..2.6).contains(&r)),
        "{capped:?}"
    );
    assert!(full.iter().all(|&r| (2.5..4.5).contains(&r)));
    assert!(full.iter().any(|&r| r > 3.0), "{full:?}");
}
