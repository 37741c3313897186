//! The rollout executor a run records: a new run records the concrete
//! executor `--backend` resolves to at its rollout batch, a resumed run
//! keeps it (and its log replays exactly), a state written before the
//! field existed resumes on ONNX Runtime, and an explicit `--backend`
//! contradicting the record is refused with nothing written.

mod common;

use common::{log_numbers, ok, selfplay_args, snapshot, train};
use std::path::{Path, PathBuf};

use dmat::Backend;
use dmat_games::GameId;
use dmat_trainer::RunBackend;
use dmat_trainer::checkpoint;
use dmat_trainer::dynamics::{self, DynamicsSettings, DynamicsState};
use dmat_trainer::export::{self, ExportOptions};
use dmat_trainer::harden::{self, Budget, HardenMethod, HardenSettings, HardenState};
use dmat_trainer::rs::{self, RsSettings, RsState};
use dmat_trainer::selfplay::{self, RunOptions, SelfplaySettings, SelfplayState};

const QUIET: RunOptions = RunOptions { quiet: true };

/// The `backend` of the run's `state.json`, as written (`None`: absent).
fn recorded(run: &Path) -> Option<String> {
    let text = std::fs::read_to_string(run.join("checkpoint").join("state.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v.get("backend").map(|b| b.as_str().unwrap().to_string())
}

/// Removes `backend` from the run's `state.json`: a state as written
/// before the field existed.
fn forget_backend(run: &Path) {
    let p = run.join("checkpoint").join("state.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    assert!(v.as_object_mut().unwrap().remove("backend").is_some());
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap() + "\n").unwrap();
}

/// Both agents' weights (the runs' end points).
fn fingerprints(run: &Path) -> [String; 2] {
    let (_, agents) = selfplay::load_agents(run).unwrap();
    agents.map(|a| a.fingerprint().unwrap())
}

/// A run started with `--backend native` where `auto` would take ONNX
/// Runtime (17 episodes, above `NATIVE_MAX_BATCH`): it records native,
/// resumed without `--backend` it stays native, and 1 + 1 iterations end
/// where 2 do; the same run on `auto` records ort and ends elsewhere (the
/// executors differ in the last bits), so the resumed run did not switch.
#[test]
fn a_native_run_resumes_on_native() {
    const { assert!(17 > dmat::NATIVE_MAX_BATCH) };
    let tmp = tempfile::tempdir().unwrap();
    let [whole, parts, auto] = ["whole", "parts", "auto"].map(|n| tmp.path().join(n));
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    let (w, p, a) = (s(&whole), s(&parts), s(&auto));
    ok(&[&selfplay_args(&w, "17", "2")[..], &["--backend", "native"]].concat());
    ok(&[&selfplay_args(&p, "17", "1")[..], &["--backend", "native"]].concat());
    assert_eq!(recorded(&parts).as_deref(), Some("native"));
    ok(&selfplay_args(&p, "17", "2"));
    assert_eq!(recorded(&parts).as_deref(), Some("native"));
    assert_eq!(recorded(&whole).as_deref(), Some("native"));
    assert_eq!(log_numbers(&whole), log_numbers(&parts));
    assert_eq!(fingerprints(&whole), fingerprints(&parts));
    ok(&selfplay_args(&a, "17", "2"));
    assert_eq!(recorded(&auto).as_deref(), Some("ort"));
    assert_ne!(
        fingerprints(&whole),
        fingerprints(&auto),
        "native and ort trained identical agents: this test cannot tell them apart"
    );
}

/// A state without `backend` (every run committed before the native
/// executor) resumes on ONNX Runtime, even where `auto` would now take the
/// native executor (2 episodes), and replays the log of an uninterrupted
/// ort run; `--backend native` on it is refused before anything is written.
#[test]
fn a_state_without_backend_resumes_on_ort() {
    let tmp = tempfile::tempdir().unwrap();
    let [whole, parts, fresh] = ["whole", "parts", "fresh"].map(|n| tmp.path().join(n));
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    let (w, p, f) = (s(&whole), s(&parts), s(&fresh));
    ok(&selfplay_args(&f, "2", "1"));
    assert_eq!(
        recorded(&fresh).as_deref(),
        Some("native"),
        "auto at 2 episodes"
    );
    ok(&[&selfplay_args(&w, "2", "2")[..], &["--backend", "ort"]].concat());
    ok(&[&selfplay_args(&p, "2", "1")[..], &["--backend", "ort"]].concat());
    forget_backend(&parts);
    assert_eq!(
        selfplay::read_state(&parts).unwrap().backend,
        RunBackend::Ort
    );
    let before = snapshot(&parts);
    let o = train(&[&selfplay_args(&p, "2", "2")[..], &["--backend", "native"]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--backend") && err.contains("rolled out on `ort`"),
        "{err}"
    );
    assert_eq!(snapshot(&parts), before, "a refused resume wrote something");
    ok(&selfplay_args(&p, "2", "2"));
    assert_eq!(recorded(&parts).as_deref(), Some("ort"));
    assert_eq!(log_numbers(&whole), log_numbers(&parts));
    assert_eq!(fingerprints(&whole), fingerprints(&parts));
}

/// Dynamics, hardening, Robust Sarsa and export: a run started on ort
/// (where `auto` would take native) records it, keeps it on resume
/// (hardening's 1 + 1 iterations end where 2 do) and refuses an explicit
/// native with nothing written; export calibrates on the victim run's
/// executor unless told otherwise, and says which in provenance.json.
#[test]
fn every_command_records_and_keeps_its_backend() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let agents = t.join("selfplay");
    let mut s = SelfplaySettings::new(GameId::SumoAnts, 1);
    s.episodes = 4;
    s.max_steps = 20;
    s.ppo.minibatch = 64;
    selfplay::run_on(&s, 1, &agents, &QUIET, Backend::Ort).unwrap();
    assert_eq!(
        selfplay::read_state(&agents).unwrap().backend,
        RunBackend::Ort
    );
    let refused = |dir: &Path, f: &dyn Fn() -> dmat_trainer::Result<()>| {
        let before = snapshot(dir);
        let err = f().unwrap_err();
        assert!(err.to_string().starts_with("--backend:"), "{err}");
        assert_eq!(snapshot(dir), before, "a refused resume wrote something");
    };

    let mut d = DynamicsSettings::new(&agents, 2);
    d.train_episodes = 6;
    d.heldout_episodes = 2;
    d.max_steps = 20;
    d.hidden = 32;
    let dyn_dir = t.join("dynamics");
    dynamics::run_on(&d, 1, &dyn_dir, true, Backend::Ort).unwrap();
    refused(&dyn_dir, &|| {
        dynamics::run_on(&d, 2, &dyn_dir, true, Backend::Native).map(drop)
    });
    dynamics::run(&d, 2, &dyn_dir, true).unwrap();
    let st: DynamicsState = checkpoint::read_state(&dyn_dir.join("checkpoint"), "dynamics")
        .unwrap()
        .unwrap();
    assert_eq!((st.epoch, st.backend), (2, RunBackend::Ort));

    let mut h = HardenSettings::new(HardenMethod::Dmat, &agents, 5);
    h.dynamics = Some(dyn_dir.clone());
    h.episodes = 4;
    h.max_steps = 20;
    h.attack_steps = 2;
    h.ppo.minibatch = 32;
    let (whole, parts) = (t.join("harden-whole"), t.join("harden-parts"));
    harden::run_on(&h, Budget::Iterations(2), &whole, true, Backend::Ort).unwrap();
    harden::run_on(&h, Budget::Iterations(1), &parts, true, Backend::Ort).unwrap();
    refused(&parts, &|| {
        harden::run_on(&h, Budget::Iterations(2), &parts, true, Backend::Native).map(drop)
    });
    harden::run(&h, Budget::Iterations(2), &parts, true).unwrap();
    assert_eq!(log_numbers(&whole), log_numbers(&parts));
    let st: HardenState = checkpoint::read_state(&parts.join("checkpoint"), "harden")
        .unwrap()
        .unwrap();
    assert_eq!((st.iteration, st.backend), (2, RunBackend::Ort));

    let mut r = RsSettings::new(&whole, 6);
    r.episodes = 4;
    r.max_steps = 20;
    let rs_dir = t.join("rs");
    rs::run_on(&r, 1, &rs_dir, true, Backend::Ort).unwrap();
    refused(&rs_dir, &|| {
        rs::run_on(&r, 2, &rs_dir, true, Backend::Native).map(drop)
    });
    let st: RsState = checkpoint::read_state(&rs_dir.join("checkpoint"), "rs")
        .unwrap()
        .unwrap();
    assert_eq!(st.backend, RunBackend::Ort);

    let opts = ExportOptions {
        victim: whole.clone(),
        dynamics: dyn_dir.clone(),
        rs: Some(rs_dir.clone()),
        out: t.join("bundle"),
        calibration_episodes: 2,
        quantile: 0.9,
        seed: 0,
        commit: Some("test".into()),
        backend: Backend::Auto,
    };
    let calibration = |opts: &ExportOptions| {
        export::export(opts).unwrap();
        let prov: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(opts.out.join("provenance.json")).unwrap(),
        )
        .unwrap();
        for stage in ["selfplay", "dynamics", "harden", "rs"] {
            assert_eq!(prov[stage]["backend"], "ort", "{stage}");
        }
        prov["calibration"]["backend"].as_str().unwrap().to_string()
    };
    assert_eq!(calibration(&opts), "ort", "the victim run's executor");
    let native = ExportOptions {
        out: t.join("bundle-native"),
        backend: Backend::Native,
        ..opts.clone()
    };
    assert_eq!(calibration(&native), "native");
}

/// Every run committed under runs/ reads with the executor its state.json
/// names, and as ort where it names none (runs from before the field).
#[test]
fn committed_runs_read_with_their_recorded_backend() {
    let runs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../runs");
    let (mut seen, mut unrecorded) = (0, 0);
    for game in std::fs::read_dir(&runs).unwrap() {
        for run in std::fs::read_dir(game.unwrap().path()).unwrap() {
            let ckpt = run.unwrap().path().join("checkpoint");
            let Some(kind) = checkpoint::kind(&ckpt).unwrap() else {
                continue;
            };
            let backend = match kind.as_str() {
                "selfplay" => checkpoint::read_state::<SelfplayState>(&ckpt, "selfplay")
                    .unwrap()
                    .map(|s| s.backend),
                "dynamics" => checkpoint::read_state::<DynamicsState>(&ckpt, "dynamics")
                    .unwrap()
                    .map(|s| s.backend),
                "harden" => checkpoint::read_state::<HardenState>(&ckpt, "harden")
                    .unwrap()
                    .map(|s| s.backend),
                "rs" => checkpoint::read_state::<RsState>(&ckpt, "rs")
                    .unwrap()
                    .map(|s| s.backend),
                other => panic!("{}: unknown kind {other}", ckpt.display()),
            };
            let raw: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(ckpt.join("state.json")).unwrap())
                    .unwrap();
            let want = match raw.get("backend").and_then(|b| b.as_str()) {
                None => {
                    unrecorded += 1;
                    RunBackend::Ort
                }
                Some("ort") => RunBackend::Ort,
                Some("native") => RunBackend::Native,
                Some(other) => panic!("{}: backend {other}", ckpt.display()),
            };
            assert_eq!(backend, Some(want), "{}", ckpt.display());
            seen += 1;
        }
    }
    assert!(
        unrecorded > 0,
        "no run from before the field under {}",
        runs.display()
    );
    assert!(seen > 0, "no committed run under {}", runs.display());
}
