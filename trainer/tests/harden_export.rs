//! Hardening, Robust Sarsa and export, end to end on runs of seconds: DMAT
//! at ε = 0 is PPO exactly and at ε > 0 is not (the perturbation reaches
//! the rollouts); SA-PPO's and RADIAL's extra losses are active; a resumed
//! hardening run ends where an uninterrupted one does; the exported bundle
//! loads, names its provenance and has a calibrated detector; mismatched
//! inputs are refused with exit code 2.

mod common;

use common::log_numbers;
use std::path::{Path, PathBuf};
use std::process::Command;

use dmat::bundle::manifest::{Manifest, NetworkId};
use dmat::{FlaReading, Runtime, RuntimeOptions};
use dmat_games::GameId;
use dmat_trainer::dynamics::{self, DynamicsSettings};
use dmat_trainer::export::{self, ExportOptions};
use dmat_trainer::harden::{self, Budget, HardenMethod, HardenSettings};
use dmat_trainer::rs::{self, RsSettings};
use dmat_trainer::selfplay::{self, RunOptions, SelfplaySettings};

const QUIET: RunOptions = RunOptions { quiet: true };

/// A self-play run and a dynamics model of it, both tiny.
fn base(dir: &Path, game: GameId) -> (PathBuf, PathBuf) {
    let agents = dir.join(format!("{}-selfplay", game.name()));
    let mut s = SelfplaySettings::new(game, 1);
    s.episodes = 4;
    s.max_steps = 20;
    s.ppo.minibatch = 64;
    selfplay::run(&s, 1, &agents, &QUIET).unwrap();
    let dyn_dir = dir.join(format!("{}-dynamics", game.name()));
    let mut d = DynamicsSettings::new(&agents, 2);
    d.train_episodes = 6;
    d.heldout_episodes = 2;
    d.max_steps = 20;
    d.hidden = 32;
    dynamics::run(&d, 2, &dyn_dir, true).unwrap();
    (agents, dyn_dir)
}

fn harden_settings(method: HardenMethod, agents: &Path, dynamics: &Path) -> HardenSettings {
    let mut h = HardenSettings::new(method, agents, 5);
    h.dynamics = Some(dynamics.to_path_buf());
    h.episodes = 4;
    h.max_steps = 20;
    h.attack_steps = 2;
    h.eps_ramp_iterations = 1;
    h.dense_weight = 1.0;
    h.ppo.minibatch = 32;
    h
}

/// Per iteration: env steps, outcomes, return, KL, losses (not ε, not the wall clock).
fn training_numbers(dir: &Path) -> Vec<String> {
    log_numbers(dir)[1..]
        .iter()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            format!("{},{}", f[1], f[3..].join(","))
        })
        .collect()
}

fn onnx_bytes(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(format!("{name}.onnx"))).unwrap()
}

#[test]
fn hardening_rs_and_export() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let (agents, dyn_dir) = base(t, GameId::SumoAnts);
    let run = |m: HardenMethod, eps: f32, name: &str, iters: usize| {
        let mut h = harden_settings(m, &agents, &dyn_dir);
        h.eps = eps;
        let out = t.join(name);
        let logs = harden::run(&h, Budget::Iterations(iters), &out, true).unwrap();
        (out, logs)
    };
    // DMAT at ε = 0 perturbs nothing: the same numbers as PPO.
    let (ppo, _) = run(HardenMethod::Ppo, 1.5, "ppo", 2);
    let (dmat0, _) = run(HardenMethod::Dmat, 0.0, "dmat0", 2);
    assert_eq!(
        training_numbers(&ppo),
        training_numbers(&dmat0),
        "dmat at ε = 0 is not ppo"
    );
    let (dmat, _) = run(HardenMethod::Dmat, 1.5, "dmat", 2);
    assert_ne!(
        training_numbers(&dmat0),
        training_numbers(&dmat),
        "fla at ε = 1.5 left the rollouts unchanged"
    );
    // The consequence reading perturbs otherwise, refuses what it cannot
    // mean, and its bundle says which reading trained it.
    let mut hc = harden_settings(HardenMethod::Dmat, &agents, &dyn_dir);
    hc.reading = FlaReading::Consequence;
    let dmat_c = t.join("dmat-consequence");
    harden::run(&hc, Budget::Iterations(2), &dmat_c, true).unwrap();
    assert_ne!(
        training_numbers(&dmat),
        training_numbers(&dmat_c),
        "the consequence reading left the rollouts unchanged"
    );
    for (method, horizon, needle) in [
        (HardenMethod::Ppo, 1, "dmat's"),
        (HardenMethod::Dmat, 0, "--horizon >= 1"),
    ] {
        let bad = HardenSettings {
            method,
            horizon,
            ..hc.clone()
        };
        let out = t.join("bad-reading");
        let err = harden::run(&bad, Budget::Iterations(1), &out, true).unwrap_err();
        assert!(err.to_string().contains(needle), "{err}");
        assert!(!out.exists());
    }
    let c_bundle = t.join("bundle-consequence");
    let m = export::export(&ExportOptions {
        victim: dmat_c.clone(),
        dynamics: dyn_dir.clone(),
        rs: None,
        out: c_bundle.clone(),
        calibration_episodes: 4,
        quantile: 0.9,
        seed: 0,
        commit: None,
        backend: dmat::Backend::Auto,
    })
    .unwrap();
    assert_eq!(m.method.settings.reading.as_deref(), Some("consequence"));
    let prov: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(c_bundle.join("provenance.json")).unwrap())
            .unwrap();
    assert_eq!(prov["harden"]["fla_reading"], "consequence");
    assert_eq!(prov["harden"]["settings"]["reading"], "consequence");
    // SA-PPO and RADIAL add a non-zero loss once ε is up.
    for m in [HardenMethod::Sappo, HardenMethod::Radial] {
        let (_, logs) = run(m, 1.5, m.name(), 2);
        assert!(
            logs.iter().all(|l| l.extra_loss > 0.0),
            "{}: {logs:?}",
            m.name()
        );
    }
    // Resume: 1 + 1 iterations end where 2 do.
    let h = harden_settings(HardenMethod::Dmat, &agents, &dyn_dir);
    let parts = t.join("dmat-parts");
    harden::run(&h, Budget::Iterations(1), &parts, true).unwrap();
    harden::run(&h, Budget::Iterations(2), &parts, true).unwrap();
    assert_eq!(log_numbers(&dmat), log_numbers(&parts));
    // A step budget stops at the first iteration that reaches it (the
    // iteration-budget run's log says where), and a larger one resumes.
    let steps: Vec<u64> = training_numbers(&ppo)
        .iter()
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    let mut h = harden_settings(HardenMethod::Ppo, &agents, &dyn_dir);
    h.eps = 1.5;
    let by_steps = t.join("ppo-steps");
    let logs = harden::run(&h, Budget::EnvSteps(steps[0]), &by_steps, true).unwrap();
    assert_eq!(logs.len(), 1, "stopped at {logs:?}, budget {}", steps[0]);
    let logs = harden::run(&h, Budget::EnvSteps(steps[0] + 1), &by_steps, true).unwrap();
    assert_eq!((logs.len(), logs[0].env_steps), (1, steps[1]));
    assert_eq!(log_numbers(&ppo), log_numbers(&by_steps));
    let err = harden::run(&h, Budget::EnvSteps(0), &t.join("none"), true).unwrap_err();
    assert!(err.to_string().contains("--env-steps"), "{err}");
    assert!(!t.join("none").exists());
    // Robust Sarsa for the DMAT victim, and the bundle.
    let mut r = RsSettings::new(&dmat, 6);
    r.episodes = 4;
    r.max_steps = 20;
    let rs_dir = t.join("rs");
    let logs = rs::run(&r, 2, &rs_dir, true).unwrap();
    assert!(
        logs.iter()
            .all(|l| l.td_loss.is_finite() && l.heldout_td.is_finite() && l.robust_loss >= 0.0)
    );
    // The stopping rule: with a window of 1 and a tolerance of 99 %, the
    // second iteration's held-out loss is above 1 % of the first's, so the
    // run stops there, under its cap of 10, and a resumed run has nothing
    // left to do.
    let mut flat = r.clone();
    flat.reward = rs::RsReward::Win;
    flat.stop = Some(rs::FlatRule {
        window: 1,
        tol: 0.99,
        r2_gain: None,
    });
    let flat_dir = t.join("rs-flat");
    let rows = rs::run(&flat, 10, &flat_dir, true).unwrap();
    assert_eq!(rows.len(), 2);
    assert!(rows[1].heldout_td > 0.01 * rows[0].heldout_td);
    assert!(rs::run(&flat, 10, &flat_dir, true).unwrap().is_empty());
    // The stopping rule does not fix an iteration's numbers: the stopped
    // run goes on under another rule (here none, to a cap of 3), while a
    // setting that does fix them is refused.
    let on = RsSettings {
        stop: None,
        ..flat.clone()
    };
    assert_eq!(rs::run(&on, 3, &flat_dir, true).unwrap().len(), 1);
    let other = RsSettings {
        gamma: 0.9,
        ..on.clone()
    };
    let err = rs::run(&other, 4, &flat_dir, true).unwrap_err();
    assert!(err.to_string().contains("other settings"), "{err}");
    assert!(flat_dir.join("curves.png").exists());
    assert!(flat_dir.join("stopping.png").exists());
    let bundle = t.join("bundle");
    let opts = ExportOptions {
        victim: dmat.clone(),
        dynamics: dyn_dir.clone(),
        rs: Some(rs_dir.clone()),
        out: bundle.clone(),
        calibration_episodes: 4,
        quantile: 0.9,
        seed: 0,
        commit: Some("test".into()),
        backend: dmat::Backend::Auto,
    };
    let m = export::export(&opts).unwrap();
    assert_eq!(m.method.name, "dmat");
    // A new self-play run trains on the game's default starts, and the
    // bundle of a victim hardened from it says so.
    assert_eq!(m.starts.as_deref(), Some("original"));
    assert_eq!(m.method.settings.horizon, Some(1));
    assert_eq!(m.method.settings.reading.as_deref(), Some("literal"));
    assert_eq!(m.method.settings.eps, Some(1.5));
    assert!(m.detector.residual_threshold > 0.0);
    let chained = m.detector.chained_residual_thresholds.clone().unwrap();
    assert_eq!(chained.len(), dmat_trainer::calibrate::CHAIN_CAP - 1);
    assert!(chained.iter().all(|&t| t > 0.0), "{chained:?}");
    assert!(m.networks.get(NetworkId::RsQ).is_some());
    let rt = Runtime::open(&bundle, &RuntimeOptions::default()).unwrap();
    assert!(rt.info().has_rs_q);
    assert!(rt.has_chained_check());
    let prov: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bundle.join("provenance.json")).unwrap())
            .unwrap();
    assert_eq!(prov["harden"]["settings"]["method"], "dmat");
    assert_eq!(prov["starts"], "original");
    assert_eq!(prov["selfplay"]["settings"]["starts"], "original");
    assert_eq!(prov["calibration"]["quantile"], 0.9);
    // The self-play run the pair came from is its one stage, with all its steps.
    let sp = &prov["selfplay"];
    let stages = sp["stages"].as_array().unwrap();
    assert_eq!(stages.len(), 1, "{sp}");
    assert_eq!(stages[0]["env_steps"], sp["env_steps"]);
    assert_eq!(stages[0]["iteration"], sp["iterations"]);
    let c = &prov["calibration"]["chained"];
    assert!(c["quantile"].as_f64().unwrap() >= 0.9, "{c}");
    assert!(
        c["replay_flagged_either_check"].as_u64().unwrap()
            <= (0.1 * c["replayed_steps"].as_f64().unwrap()).floor() as u64,
        "{c}"
    );
    assert_eq!(
        m.detector.latch_steps.map(|l| l as u64),
        c["latch_steps"].as_u64(),
        "{c}"
    );
    assert!(m.detector.latch_steps.unwrap() >= dmat_trainer::calibrate::LATCH_MIN);
    assert_eq!(Manifest::read(&bundle).unwrap(), m);
    // The exported victim is the hardening run's, not self-play's.
    let clean = t.join("clean-bundle");
    export::export(&ExportOptions {
        victim: agents.clone(),
        rs: None,
        out: clean.clone(),
        ..opts.clone()
    })
    .unwrap();
    assert_eq!(
        onnx_bytes(&clean, "attacker_policy"),
        onnx_bytes(&bundle, "attacker_policy")
    );
    assert_ne!(
        onnx_bytes(&clean, "victim_policy"),
        onnx_bytes(&bundle, "victim_policy")
    );
    assert_eq!(Manifest::read(&clean).unwrap().method.name, "selfplay");

    // Import: a self-play run made from the clean bundle exports the same networks.
    let imported = t.join("imported");
    let st = dmat_trainer::import::import_bundle(&clean, &imported).unwrap();
    assert_eq!(st.settings.starts, dmat_games::Starts::Original);
    let again = t.join("again-bundle");
    export::export(&ExportOptions {
        victim: imported.clone(),
        rs: None,
        out: again.clone(),
        ..opts.clone()
    })
    .unwrap();
    for name in [
        "attacker_policy",
        "attacker_value",
        "victim_policy",
        "victim_value",
    ] {
        assert_eq!(
            onnx_bytes(&clean, name),
            onnx_bytes(&again, name),
            "{name} changed through import"
        );
    }
    assert_eq!(
        Manifest::read(&clean).unwrap().agents,
        Manifest::read(&again).unwrap().agents
    );
    assert!(
        dmat_trainer::import::import_bundle(&clean, &imported).is_err(),
        "import overwrote a run"
    );

    // Refused: the critic of another victim, another game's dynamics model,
    // an output folder that holds something else.
    let err = export::export(&ExportOptions {
        victim: agents.clone(),
        out: t.join("x"),
        ..opts.clone()
    })
    .unwrap_err();
    assert!(err.to_string().contains("the critic of victim"), "{err}");
    let (_, ysnp_dyn) = base(t, GameId::YouShallNotPass);
    let err = export::export(&ExportOptions {
        dynamics: ysnp_dyn.clone(),
        out: t.join("y"),
        ..opts.clone()
    })
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("a dynamics model of you-shall-not-pass"),
        "{err}"
    );
    let mut h = harden_settings(HardenMethod::Dmat, &agents, &ysnp_dyn);
    h.eps = 1.5;
    let err = harden::run(&h, Budget::Iterations(1), &t.join("z"), true).unwrap_err();
    assert!(
        err.to_string()
            .contains("a dynamics model of you-shall-not-pass"),
        "{err}"
    );
    assert!(!t.join("z").exists());
    let busy = t.join("busy");
    std::fs::create_dir_all(&busy).unwrap();
    std::fs::write(busy.join("notes.txt"), "mine").unwrap();
    let err = export::export(&ExportOptions {
        out: busy.clone(),
        ..opts.clone()
    })
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("is not a bundle: not overwriting it"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(busy.join("notes.txt")).unwrap(),
        "mine"
    );
    // A dynamics folder given where a self-play run is needed.
    let err = harden::run(
        &harden_settings(HardenMethod::Ppo, &dyn_dir, &dyn_dir),
        Budget::Iterations(1),
        &t.join("w"),
        true,
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("a `dynamics` checkpoint where a `selfplay` one is needed"),
        "{err}"
    );
    // Through the binary: an unknown method exits with 2.
    let o = Command::new(env!("CARGO_BIN_EXE_dmat-train"))
        .args([
            "harden",
            "--method",
            "fgsm",
            "--agents",
            agents.to_str().unwrap(),
            "--out",
            t.join("v").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr)
            .contains("unknown method `fgsm` (known: ppo, sappo, radial, dmat)")
    );
    // Without ONNX Runtime the binary says so before it writes the run.
    let no_ort = t.join("no-ort");
    let o = Command::new(env!("CARGO_BIN_EXE_dmat-train"))
        .args(["harden", "--method", "ppo", "--agents"])
        .arg(&agents)
        .arg("--out")
        .arg(&no_ort)
        .env("ORT_DYLIB_PATH", t.join("nowhere/libonnxruntime.so"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("ONNX Runtime") && stderr.contains("nowhere"),
        "{stderr}"
    );
    assert!(!no_ort.exists());
    // The DMAT victim trained on: its critic is stale, and neither export
    // nor a resumed Robust Sarsa run takes it (nothing is written).
    run(HardenMethod::Dmat, 1.5, "dmat", 3);
    let rs_log = std::fs::read_to_string(rs_dir.join("log.csv")).unwrap();
    let stale = "trained for an earlier state of the victim";
    let err = export::export(&ExportOptions {
        out: t.join("stale"),
        ..opts.clone()
    })
    .unwrap_err();
    assert!(err.to_string().contains(stale), "{err}");
    assert!(!t.join("stale").exists());
    let err = rs::run(&r, 3, &rs_dir, true).unwrap_err();
    assert!(err.to_string().contains(stale), "{err}");
    assert_eq!(
        std::fs::read_to_string(rs_dir.join("log.csv")).unwrap(),
        rs_log
    );
}
