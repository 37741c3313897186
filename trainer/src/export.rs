//! `export`: a complete bundle from a victim run, its dynamics run and
//! (optionally) its Robust Sarsa run, with the detector thresholds (the
//! one-step one and the chained ones, `calibrate`) calibrated on clean play
//! and `provenance.json` recording every setting.

use std::path::Path;

use dmat::bundle::manifest::{Manifest, Method};

use crate::backend::RunBackend;
use crate::bundle::{BundleParts, write_bundle};
use crate::error::{Result, TrainError};
use crate::rollout::rollout_options;
use crate::runs::harden::HardenMethod;

/// What `dmat-train export` assembles.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// A self-play run (its victim) or a hardening run (its hardened
    /// victim); the attacker is the self-play run's.
    pub victim: std::path::PathBuf,
    /// The dynamics run.
    pub dynamics: std::path::PathBuf,
    /// The Robust Sarsa run of this victim (for the RS attacks).
    pub rs: Option<std::path::PathBuf>,
    /// The bundle folder to write (replaced when it already holds a bundle).
    pub out: std::path::PathBuf,
    /// Clean episodes whose residuals calibrate the detector.
    pub calibration_episodes: usize,
    /// The threshold is this quantile of the clean residuals (its false-positive rate is 1 − q).
    pub quantile: f64,
    pub seed: u64,
    /// Source revision recorded in the manifest.
    pub commit: Option<String>,
    /// The executor of the calibration episodes: `auto` is the victim run's
    /// own (its hardening run's, else its self-play run's), so re-exporting
    /// a run reproduces its threshold; recorded in `provenance.json`.
    pub backend: dmat::Backend,
}

/// The commit of the checkout the trainer runs in, if git can say.
pub fn current_commit() -> Option<String> {
    commit_of(Path::new("."))
}

/// The commit checked out at `dir`, with `+modified` when tracked files
/// other than run outputs (`runs/`, `onnx/`, which training itself
/// rewrites) differ from it: a bundle trained from uncommitted code must
/// not name a commit that lacks that code.
pub fn commit_of(dir: &Path) -> Option<String> {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .output()
            .ok()
    };
    let out = git(&["rev-parse", "HEAD"])?;
    let head = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if !out.status.success() || head.is_empty() {
        return None;
    }
    let diff = git(&[
        "diff",
        "--quiet",
        "HEAD",
        "--",
        ":/",
        ":(exclude,top)runs",
        ":(exclude,top)onnx",
    ])?;
    Some(match diff.status.code() {
        Some(0) => head,
        _ => format!("{head}+modified"),
    })
}

/// Writes a complete bundle: networks, manifest with provenance, the
/// detector threshold calibrated on clean deterministic play (the way
/// `dmat-run` plays), and `provenance.json` with every setting.
pub fn export(opts: &ExportOptions) -> Result<Manifest> {
    use crate::checkpoint::replace_dir;
    use crate::rollout::{self, RolloutConfig};
    use dmat::Runtime;

    if !(opts.quantile > 0.0 && opts.quantile < 1.0) {
        return Err(TrainError::invalid(
            "--quantile",
            "must lie strictly between 0 and 1",
        ));
    }
    if opts.calibration_episodes == 0 {
        return Err(TrainError::invalid(
            "--calibration-episodes",
            "must be at least 1",
        ));
    }
    if opts.out.exists()
        && !opts
            .out
            .join(dmat::bundle::manifest::MANIFEST_FILE)
            .exists()
    {
        let empty = std::fs::read_dir(&opts.out)
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !empty {
            return Err(TrainError::invalid(
                "--out",
                format!(
                    "{} exists and is not a bundle: not overwriting it",
                    opts.out.display()
                ),
            ));
        }
    }
    let pair = crate::runs::harden::load_pair(&opts.victim)?;
    let same_dir = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    };
    let (id, method_name) = (pair.game, pair.method_name().to_string());
    let (sp, harden) = (&pair.selfplay, &pair.harden);
    let selfplay_dir = harden
        .as_ref()
        .map_or(opts.victim.clone(), |h| h.settings.agents.clone());
    let (dyn_state, dynamics) = crate::runs::dynamics::load_for(&opts.dynamics, &sp.settings.game)?;
    // Each run the pair came through, with its own steps and time (a
    // staged recipe's stages; the totals above are their sum).
    let stages = crate::runs::lineage::lineage(&selfplay_dir)?;
    let rs = match &opts.rs {
        Some(dir) => {
            let (st, critic) = crate::runs::rs::load(dir)?;
            if !same_dir(&st.settings.victim, &opts.victim) {
                return Err(TrainError::invalid(
                    "--rs",
                    format!(
                        "the critic of victim {}, not of {}",
                        st.settings.victim.display(),
                        opts.victim.display()
                    ),
                ));
            }
            Some((st, critic.to_mlp()?))
        }
        None => None,
    };
    let method = Method {
        name: method_name.clone(),
        settings: dmat::bundle::manifest::MethodSettings {
            horizon: harden
                .as_ref()
                .filter(|h| h.settings.method == HardenMethod::Dmat)
                .map(|h| h.settings.horizon as u32),
            reading: harden
                .as_ref()
                .filter(|h| h.settings.method == HardenMethod::Dmat)
                .map(|h| h.settings.reading.name().to_string()),
            eps: harden
                .as_ref()
                .and_then(|h| (h.settings.method != HardenMethod::Ppo).then_some(h.settings.eps)),
            steps: Some(sp.env_steps + harden.as_ref().map_or(0, |h| h.env_steps)),
            seed: Some(
                harden
                    .as_ref()
                    .map_or(sp.settings.seed, |h| h.settings.seed),
            ),
            commit: opts.commit.clone(),
        },
    };
    let run_backend = pair
        .harden
        .as_ref()
        .map_or(pair.selfplay.backend, |h| h.backend);
    let backend = match opts.backend {
        dmat::Backend::Auto => run_backend,
        b => RunBackend::resolve(b, opts.calibration_episodes),
    };
    let pair_starts = pair.starts();
    let agents = [pair.attacker, pair.victim];
    let mut manifest = None;
    replace_dir(&opts.out, |dir| {
        let parts = BundleParts {
            game: id,
            starts: pair_starts,
            attacker: &agents[0],
            victim: &agents[1],
            dynamics: dynamics.clone(),
            rs_q: rs.as_ref().map(|(_, q)| q.clone()),
            method: method.clone(),
            residual_threshold: 1.0,
        };
        let mut m = write_bundle(dir, &parts)?;
        let mut rt = Runtime::open(dir, &rollout_options(backend))?;
        let acts = [agents[0].act_dim, agents[1].act_dim];
        let zeros = [vec![0.0f32; acts[0]], vec![0.0f32; acts[1]]];
        let cfg = RolloutConfig {
            episodes: opts.calibration_episodes,
            max_steps: dmat_games::MAX_STEPS,
            dense_weight: 1.0,
            shaping: [crate::rollout::Shaping::GAME; 2],
            sparse_scale: 0.0,
            seed: opts.seed,
            // Calibrated on the starts the bundle was trained on (and records).
            starts: pair_starts,
            ring_max: None,
            stochastic: [false, false],
            learn: [false, false],
            attack: None,
            // The chained check calibrates on the same episodes' steps.
            record_transitions: true,
            record_residuals: true,
            clean_games: 0,
            adv_probe: None,
        };
        let r = rollout::play(id, &mut rt, [&zeros[0], &zeros[1]], &cfg)?;
        let threshold = crate::calibrate::quantile(&r.residuals, opts.quantile)
            .ok_or_else(|| {
                TrainError::invalid(
                    "calibration",
                    "no residual was measured (episodes of one step?)",
                )
            })?
            .max(1e-6);
        m.detector.residual_threshold = threshold;
        m.write(dir)?;
        drop(rt);
        let episodes = crate::calibrate::CleanEpisode::from_transitions(&r.transitions);
        let chained =
            crate::calibrate::calibrate(dir, &rollout_options(backend), &episodes, opts.quantile)?;
        m.detector.chained_residual_thresholds = Some(chained.thresholds.clone());
        m.detector.latch_steps = chained.latch_steps;
        m.write(dir)?;
        let provenance = serde_json::json!({
            "method": method.name,
            "game": sp.settings.game,
            "starts": pair_starts.name(),
            "commit": opts.commit,
            "victim_run": opts.victim,
            "harden": harden.as_ref().map(|h| serde_json::json!({
                "settings": h.settings,
                "fla_reading": (h.settings.method == HardenMethod::Dmat)
                    .then(|| h.settings.reading.name()),
                "iterations": h.iteration,
                "env_steps": h.env_steps,
                "seconds": h.seconds,
                "backend": h.backend,
            })),
            "rs": rs.as_ref().map(|(st, _)| serde_json::json!({
                "run": opts.rs,
                "settings": st.settings,
                "iterations": st.iteration,
                "env_steps": st.env_steps,
                "seconds": st.seconds,
                "backend": st.backend,
            })),
            "selfplay": {
                "run": selfplay_dir,
                "settings": sp.settings,
                "iterations": sp.iteration,
                "env_steps": sp.env_steps,
                "seconds": sp.seconds,
                "imported_from": sp.imported_from,
                "imported_snapshots": sp.imported_snapshots,
                "victim_seat_mirrored": sp.victim_seat_mirrored,
                "backend": sp.backend,
                "stages": stages,
            },
            "dynamics": {
                "run": opts.dynamics,
                "settings": dyn_state.settings,
                "epochs": dyn_state.epoch,
                "seconds": dyn_state.seconds,
                "backend": dyn_state.backend,
            },
            "calibration": {
                "episodes": opts.calibration_episodes,
                "seed": opts.seed,
                "quantile": opts.quantile,
                "residuals": r.residuals.len(),
                "threshold": threshold,
                "backend": backend,
                "chained": {
                    "cap": crate::calibrate::CHAIN_CAP,
                    "quantile": chained.quantile,
                    "thresholds": chained.thresholds,
                    "latch_steps": chained.latch_steps,
                    "longest_clean_chain": chained.longest_clean_chain,
                    "longest_clean_held": chained.longest_clean_held,
                    "chain_starts": chained.chain_starts,
                    "replayed_steps": chained.checked_steps,
                    "replay_flagged_first_check": chained.flagged_first,
                    "replay_flagged_either_check": chained.flagged_either,
                },
            },
        });
        let p = dir.join("provenance.json");
        let mut text = serde_json::to_string_pretty(&provenance)
            .map_err(|e| TrainError::invalid("provenance", e.to_string()))?;
        text.push('\n');
        std::fs::write(&p, text).map_err(|e| TrainError::io(&p, e))?;
        manifest = Some(m);
        Ok(())
    })?;
    Ok(manifest.expect("written"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A change to tracked code marks the commit; a change to run outputs
    /// does not; outside a repository there is no commit.
    #[test]
    fn commit_says_when_the_code_is_not_the_commit() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let git = |args: &[&str]| {
            let o = std::process::Command::new("git")
                .arg("-C")
                .arg(d)
                .args(["-c", "user.name=t", "-c", "user.email=t@t"])
                .args(args)
                .output()
                .unwrap();
            assert!(o.status.success(), "git {args:?}: {o:?}");
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        };
        assert_eq!(commit_of(d), None);
        git(&["init", "-q"]);
        std::fs::create_dir_all(d.join("src")).unwrap();
        std::fs::create_dir_all(d.join("runs/a")).unwrap();
        std::fs::write(d.join("src/lib.rs"), "1").unwrap();
        std::fs::write(d.join("runs/a/log.csv"), "1").unwrap();
        git(&["add", "."]);
        git(&["commit", "-q", "-m", "one"]);
        let head = git(&["rev-parse", "HEAD"]);
        assert_eq!(commit_of(d).as_deref(), Some(head.as_str()));
        std::fs::write(d.join("runs/a/log.csv"), "2").unwrap();
        assert_eq!(commit_of(d).as_deref(), Some(head.as_str()));
        std::fs::write(d.join("src/lib.rs"), "2").unwrap();
        assert_eq!(commit_of(d), Some(format!("{head}+modified")));
        // From a sub-folder the exclusions still name the top's run outputs.
        assert_eq!(commit_of(&d.join("runs")), Some(format!("{head}+modified")));
    }
}
