//! Table cells measured once: each (bundle, attack) cell's episodes are
//! kept in a file beside the results with everything that decides them, so
//! a regeneration that was stopped resumes where it was, and a cell is
//! played again as soon as its bundle or one of its settings changes.
//!
//! A cell's episodes depend only on its own pair and settings (play seeds
//! every episode and attack step from the base seed, the chunk and the
//! step), so a cell played alone equals the same cell played in a table.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use dmat::AttackKind;
use dmat::bundle::manifest::sha256_hex;
use dmat_games::EndReason;
use serde::{Deserialize, Serialize};

use crate::play::{Episode, Episodes, VictimOutcome};
use crate::report;
use crate::setup::{AttackSpec, Plan, Victim};

/// Everything a cell's episodes depend on. The bundle is named by what the
/// cell plays of it ([`plays_sha256`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Key {
    pub game: String,
    pub plays_sha256: String,
    pub attack: String,
    pub episodes: usize,
    pub eps: f32,
    pub steps: usize,
    pub horizon: usize,
    pub seed: u64,
    pub backend: String,
    pub defence: bool,
    pub still: Option<usize>,
    /// Every setting of the attack as played (step size, restarts, the
    /// horizon …), so a changed default is a changed cell.
    pub config: String,
    /// How the agents acted, when not both by their means (cells measured
    /// before the choice existed played means and have no such field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actions: Option<String>,
    /// The start distribution, when not `fixed` (likewise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<String>,
    /// The evaluator's version. A change to how episodes are played that
    /// keeps the version and the settings is not seen: delete the cell
    /// files after one.
    pub version: String,
}

/// A cell file: its key, how long it took to play, and one line per
/// episode (`W|T|L steps reason perturbed flagged clean flagged`, then the
/// chained check's `perturbed-flagged clean-flagged`, `-` without it).
#[derive(Serialize, Deserialize)]
struct CellFile {
    key: Key,
    seconds: f64,
    episodes: Vec<String>,
}

/// How much of a table came from cell files.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reuse {
    pub cells: usize,
    pub reused: usize,
    /// Seconds the cells played in this run took.
    pub played_seconds: f64,
    /// Seconds the reused cells had taken when they were played.
    pub reused_seconds: f64,
}

const REASONS: [EndReason; 9] = [
    EndReason::Timeout,
    EndReason::Fell,
    EndReason::LeftRing,
    EndReason::RunnerCrossed,
    EndReason::AllFell,
    EndReason::Goal,
    EndReason::BallOut,
    EndReason::BallBack,
    EndReason::KeeperStrayed,
];

fn encode(e: &Episode) -> String {
    let o = match e.outcome {
        VictimOutcome::Win => 'W',
        VictimOutcome::Tie => 'T',
        VictimOutcome::Loss => 'L',
    };
    let reason = e.reason.map_or("None".to_string(), |r| format!("{r:?}"));
    let both = |n: Option<usize>| n.map_or("-".to_string(), |n| n.to_string());
    format!(
        "{o} {} {reason} {} {} {} {} {} {}",
        e.steps,
        e.perturbed_steps,
        e.perturbed_flagged,
        e.clean_steps,
        e.clean_flagged,
        both(e.perturbed_flagged_both),
        both(e.clean_flagged_both)
    )
}

/// The episode of a line, or None for a line this version cannot read
/// (the cell is then played again).
fn decode(line: &str) -> Option<Episode> {
    let both = |s: &str| match s {
        "-" => Some(None),
        n => n.parse().ok().map(Some),
    };
    let f: Vec<&str> = line.split(' ').collect();
    let [o, steps, reason, ps, pf, cs, cf, pb, cb] = f[..] else {
        return None;
    };
    let outcome = match o {
        "W" => VictimOutcome::Win,
        "T" => VictimOutcome::Tie,
        "L" => VictimOutcome::Loss,
        _ => return None,
    };
    let reason = match reason {
        "None" => None,
        r => Some(*REASONS.iter().find(|x| format!("{x:?}") == r)?),
    };
    Some(Episode {
        outcome,
        steps: steps.parse().ok()?,
        reason,
        perturbed_steps: ps.parse().ok()?,
        perturbed_flagged: pf.parse().ok()?,
        clean_steps: cs.parse().ok()?,
        clean_flagged: cf.parse().ok()?,
        perturbed_flagged_both: both(pb)?,
        clean_flagged_both: both(cb)?,
    })
}

/// Whether `attack` queries the bundle's Robust Sarsa critic.
fn plays_critic(attack: &AttackSpec) -> bool {
    attack
        .config
        .as_ref()
        .is_some_and(|c| matches!(c.kind, AttackKind::Rs | AttackKind::RsMad))
}

/// The sha256 a cell names its bundle by: of `bundle.json` (which holds
/// the sha256 of every network file) less what the cell does not play —
/// `method` (the name and how the networks were trained, the export
/// commit among it) and, for an attack that does not query it, the Robust
/// Sarsa critic's entry. So a bundle exported again with only a retrained
/// critic keeps every cell but its RS ones. The detector stays in: every
/// cell counts the steps it flags.
pub fn plays_sha256(manifest: &[u8], attack: &AttackSpec) -> Result<String> {
    let mut m: serde_json::Value =
        serde_json::from_slice(manifest).context("bundle.json is not JSON")?;
    let o = m
        .as_object_mut()
        .context("bundle.json is not a JSON object")?;
    o.remove("method");
    if !plays_critic(attack)
        && let Some(n) = o.get_mut("networks").and_then(|n| n.as_object_mut())
    {
        n.remove("rs_q");
    }
    Ok(sha256_hex(&serde_json::to_vec(&m)?))
}

/// Every setting of an attack as a cell key records it. The literal
/// reading of `fla` is left out: cells measured before the runtime had a
/// reading played it, and keep their keys.
fn config_text(c: &dmat::AttackConfig) -> String {
    let text = format!("{c:?}");
    if c.reading == dmat::FlaReading::Literal {
        let field = ", reading: Literal";
        debug_assert!(text.contains(field), "AttackConfig's Debug changed: {text}");
        return text.replacen(field, "", 1);
    }
    text
}

/// The key of cell (`victim`, `attack`) of `plan`.
pub fn key(plan: &Plan, victim: &Victim, attack: &AttackSpec, sha: &str) -> Key {
    Key {
        game: plan.game.name().into(),
        plays_sha256: sha.into(),
        attack: attack.name.clone(),
        episodes: plan.episodes,
        eps: plan.eps,
        steps: plan.steps,
        horizon: attack.horizon_on(victim.horizon),
        seed: plan.seed,
        backend: plan.backend_used().into(),
        defence: plan.defence,
        still: plan.still,
        actions: (plan.actions != crate::setup::Actions::default()).then(|| plan.actions.name()),
        starts: (victim.starts != dmat_games::Starts::Fixed).then(|| victim.starts.name().into()),
        config: attack.config.as_ref().map_or_else(
            || {
                if attack.blind {
                    format!("blind, mean from {}", victim.blind_source().name())
                } else {
                    "clean".into()
                }
            },
            |_| {
                let c = attack
                    .config_on(victim.horizon)
                    .expect("an attack column has a config");
                config_text(&c)
            },
        ),
        version: env!("CARGO_PKG_VERSION").into(),
    }
}

/// The cell file of (`label`, `attack`) under `dir`.
fn path(dir: &Path, label: &str, attack: &str) -> PathBuf {
    let safe = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || "+-_.".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    };
    dir.join(safe(label)).join(format!("{}.json", safe(attack)))
}

/// The episodes of the cell file at `p` when its key is `key`, and
/// whether the file must be written again in this version's form.
///
/// A file written while keys named the whole `bundle.json`
/// (`bundle_sha256`) is read as this key when that sha256 is
/// `bundle_sha256` (the bundle it played is the one here), so cells
/// measured before are kept.
fn load(p: &Path, key: &Key, bundle_sha256: &str) -> Option<(Vec<Episode>, f64, bool)> {
    let text = std::fs::read_to_string(p).ok()?;
    let mut v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let k = v.get_mut("key")?.as_object_mut()?;
    let legacy = match k.remove("bundle_sha256") {
        Some(old) if old.as_str() == Some(bundle_sha256) => {
            k.insert("plays_sha256".into(), key.plays_sha256.clone().into());
            true
        }
        Some(_) => return None,
        None => false,
    };
    let f: CellFile = serde_json::from_value(v).ok()?;
    if &f.key != key || f.episodes.len() != key.episodes {
        return None;
    }
    let eps: Option<Vec<Episode>> = f.episodes.iter().map(|l| decode(l)).collect();
    Some((eps?, f.seconds, legacy))
}

/// Writes the cell file whole or not at all (a stopped run leaves no half file).
fn store(p: &Path, key: &Key, episodes: &[Episode], seconds: f64) -> Result<()> {
    let dir = p.parent().expect("a cell file has a folder");
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let f = CellFile {
        key: key.clone(),
        seconds,
        episodes: episodes.iter().map(encode).collect(),
    };
    let mut json = serde_json::to_string_pretty(&f).context("serialising a cell")?;
    json.push('\n');
    let tmp = p.with_extension("json.part");
    std::fs::write(&tmp, json).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, p).with_context(|| format!("writing {}", p.display()))
}

/// Every episode of `plan` (`[victim][attack][episode]`), each cell from
/// its file under `dir` when the file's key matches, else played alone
/// and written there.
pub fn play(plan: &Plan, dir: &Path) -> Result<(Episodes, Reuse)> {
    let mut reuse = Reuse::default();
    let mut out = Vec::new();
    for victim in &plan.victims {
        let file = victim.dir.join("bundle.json");
        let manifest =
            std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
        let whole = sha256_hex(&manifest);
        let mut per_attack = Vec::new();
        for attack in &plan.attacks {
            let sha = plays_sha256(&manifest, attack)
                .with_context(|| format!("reading {}", file.display()))?;
            let k = key(plan, victim, attack, &sha);
            let p = path(dir, &victim.label, &attack.name);
            reuse.cells += 1;
            if let Some((eps, secs, legacy)) = load(&p, &k, &whole) {
                if legacy {
                    store(&p, &k, &eps, secs)?;
                }
                reuse.reused += 1;
                reuse.reused_seconds += secs;
                eprintln!(
                    "dmat-run results: {} / {}: reused {}",
                    victim.label,
                    attack.name,
                    p.display()
                );
                per_attack.push(eps);
                continue;
            }
            let one = Plan {
                victims: vec![victim.clone()],
                attacks: vec![attack.clone()],
                ..plan.clone()
            };
            let (mut eps, _, secs) = report::play_timed(&one)?;
            let eps = eps.remove(0).remove(0);
            eprintln!(
                "dmat-run results: {} / {}: played in {secs:.0} s",
                victim.label, attack.name
            );
            store(&p, &k, &eps, secs)?;
            reuse.played_seconds += secs;
            per_attack.push(eps);
        }
        out.push(per_attack);
    }
    Ok((out, reuse))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_names_only_what_it_plays() {
        let spec = |kind: Option<AttackKind>| AttackSpec {
            name: "x".into(),
            config: kind.map(dmat::AttackConfig::new),
            horizon: None,
            hold: false,
            blind: false,
        };
        let (clean, mad, rs) = (
            spec(None),
            spec(Some(AttackKind::Mad)),
            spec(Some(AttackKind::RsMad)),
        );
        let m = |method: &str, rs_q: &str, thr: f64| {
            serde_json::json!({
                "method": {"name": method},
                "networks": {"victim_policy": {"sha256": "a"}, "rs_q": {"sha256": rs_q}},
                "detector": {"residual_threshold": thr},
            })
            .to_string()
            .into_bytes()
        };
        let sha = |b: &[u8], a: &AttackSpec| plays_sha256(b, a).unwrap();
        let base = m("ppo", "q1", 0.5);
        // Another method record and another critic: the same for clean and mad …
        for a in [&clean, &mad] {
            assert_eq!(sha(&base, a), sha(&m("dmat", "q2", 0.5), a));
        }
        // … but not for an attack that queries the critic.
        assert_ne!(sha(&base, &rs), sha(&m("ppo", "q2", 0.5), &rs));
        assert_eq!(sha(&base, &rs), sha(&m("dmat", "q1", 0.5), &rs));
        // Any other field counts for every cell.
        for a in [&clean, &mad, &rs] {
            assert_ne!(sha(&base, a), sha(&m("ppo", "q1", 0.6), a));
        }
        assert!(plays_sha256(b"{", &clean).is_err());
        assert!(plays_sha256(b"[1]", &clean).is_err());
    }

    #[test]
    fn episodes_round_trip_through_their_lines() {
        let e = Episode {
            outcome: VictimOutcome::Loss,
            steps: 123,
            reason: Some(EndReason::LeftRing),
            perturbed_steps: 100,
            perturbed_flagged: 7,
            clean_steps: 22,
            clean_flagged: 1,
            perturbed_flagged_both: None,
            clean_flagged_both: None,
        };
        assert_eq!(encode(&e), "L 123 LeftRing 100 7 22 1 - -");
        assert_eq!(decode(&encode(&e)), Some(e));
        let both = Episode {
            perturbed_flagged_both: Some(40),
            clean_flagged_both: Some(2),
            ..e
        };
        assert_eq!(encode(&both), "L 123 LeftRing 100 7 22 1 40 2");
        assert_eq!(decode(&encode(&both)), Some(both));
        for r in REASONS {
            let e = Episode {
                reason: Some(r),
                ..e
            };
            assert_eq!(decode(&encode(&e)), Some(e));
        }
        let none = Episode {
            outcome: VictimOutcome::Win,
            reason: None,
            ..e
        };
        assert_eq!(decode("W 123 None 100 7 22 1 - -"), Some(none));
        assert_eq!(decode("W 123 Sideways 100 7 22 1 - -"), None);
        // a line of the version before the chained check: played again
        assert_eq!(decode("W 123 None 100 7 22 1"), None);
        assert_eq!(decode("W 123 None 100 7 22 1 x -"), None);
        assert_eq!(decode("W 123"), None);
    }
}
