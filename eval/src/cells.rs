//! Table cells measured once: each (bundle, attack) cell's episodes are
//! kept in a file beside the results with everything that decides them, so
//! a regeneration that was stopped resumes where it was, and a cell is
//! played again as soon as its bundle or one of its settings changes.
//!
//! A cell's episodes depend only on its own pair and settings (play seeds
//! every episode and attack step from the base seed, the chunk and the
//! step), so a cell played alone equals the same cell played in a table.
//!
//! For the same reason a cell can be played in parts: episodes `a..b`
//! (whole chunks of the full run, [`crate::setup::parse_range`]) stored as
//! `<label>/<attack>.<a>-<b>.json` beside the whole cell's
//! `<label>/<attack>.json`, with the same key and the range. When the whole
//! cell's file is missing or stale, parts whose key matches and which tile
//! `0..episodes` (no gap, no overlap) are merged into it: their episodes
//! concatenated in range order are the full run's episodes, so a table
//! computed as parts on several machines is byte for byte the table one
//! run gives.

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
///
/// A part of a cell (episodes `a..b` of it, played on its own, e.g. by one
/// machine of a cluster) is a file of the same form with `range`; a whole
/// cell has none, so whole cell files written before parts existed read
/// (and are written) exactly as before.
#[derive(Serialize, Deserialize)]
struct CellFile {
    key: Key,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    range: Option<(usize, usize)>,
    seconds: f64,
    episodes: Vec<String>,
}

/// How much of a table came from cell files.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reuse {
    pub cells: usize,
    /// Cells not played in this run: read from their file, or merged from
    /// parts (those are counted in `merged` too).
    pub reused: usize,
    /// Cells merged from part files in this run.
    pub merged: usize,
    /// Seconds the cells played in this run took.
    pub played_seconds: f64,
    /// Seconds the reused cells had taken when they were played (a merged
    /// cell: the sum of its parts').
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
                } else if attack.blind_attacker {
                    format!(
                        "blind attacker, mean from {}",
                        victim.attacker_blind_source().name()
                    )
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

/// A label or attack name as a file name: anything but ASCII letters,
/// digits and `+-_.` becomes `_`.
fn safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "+-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The cell file of (`label`, `attack`) under `dir`.
fn path(dir: &Path, label: &str, attack: &str) -> PathBuf {
    dir.join(safe(label)).join(format!("{}.json", safe(attack)))
}

/// The part file of episodes `a..b` of cell (`label`, `attack`) under
/// `dir`: `<label>/<attack>.<a>-<b>.json`, beside the whole cell's file.
fn part_path(dir: &Path, label: &str, attack: &str, (a, b): (usize, usize)) -> PathBuf {
    dir.join(safe(label))
        .join(format!("{}.{a}-{b}.json", safe(attack)))
}

/// The range a part file's name gives, when `name` is the name of a part
/// of `attack`'s cell (`<attack>.<a>-<b>.json`).
fn part_name_range(name: &str, attack: &str) -> Option<(usize, usize)> {
    let prefix = format!("{}.", safe(attack));
    let (a, b) = name
        .strip_prefix(&prefix)?
        .strip_suffix(".json")?
        .split_once('-')?;
    let num = |s: &str| {
        (!s.is_empty() && s.bytes().all(|c| c.is_ascii_digit()))
            .then(|| s.parse().ok())
            .flatten()
    };
    Some((num(a)?, num(b)?))
}

/// A cell file read against `key`: its range (`None`: the whole cell),
/// episodes and seconds, and whether it must be written again in this
/// version's form. `None` when the key differs, the episodes do not fit
/// the range, or a line cannot be read.
///
/// A file written while keys named the whole `bundle.json`
/// (`bundle_sha256`) is read as this key when that sha256 is
/// `bundle_sha256` (the bundle it played is the one here), so cells
/// measured before are kept.
#[allow(clippy::type_complexity)]
fn read(
    p: &Path,
    key: &Key,
    bundle_sha256: &str,
) -> Option<(Option<(usize, usize)>, Vec<Episode>, f64, bool)> {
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
    if &f.key != key {
        return None;
    }
    let want = match f.range {
        None => key.episodes,
        Some((a, b)) if a < b && b <= key.episodes => b - a,
        Some(_) => return None,
    };
    if f.episodes.len() != want {
        return None;
    }
    let eps: Option<Vec<Episode>> = f.episodes.iter().map(|l| decode(l)).collect();
    Some((f.range, eps?, f.seconds, legacy))
}

/// The episodes of the whole cell file at `p` when its key is `key`, and
/// whether the file must be written again in this version's form.
fn load(p: &Path, key: &Key, bundle_sha256: &str) -> Option<(Vec<Episode>, f64, bool)> {
    match read(p, key, bundle_sha256)? {
        (None, eps, secs, legacy) => Some((eps, secs, legacy)),
        (Some(_), ..) => None,
    }
}

/// The episodes of the part file at `p` when it holds episodes `range` of
/// the cell of `key`.
fn load_part(
    p: &Path,
    key: &Key,
    bundle_sha256: &str,
    range: (usize, usize),
) -> Option<(Vec<Episode>, f64, bool)> {
    match read(p, key, bundle_sha256)? {
        (Some(r), eps, secs, legacy) if r == range => Some((eps, secs, legacy)),
        _ => None,
    }
}

/// The parts (indices into `ranges`, in episode order) that tile
/// `0..episodes` exactly: each starts where the one before ended, the
/// first at 0, the last ends at `episodes`; `None` when no choice of them
/// does (a gap, or only overlapping parts). Parts that overlap are never
/// combined, so no episode is counted twice; where several choices tile
/// (a part played twice over different ranges), the one of fewest parts,
/// then the first in `ranges`' order, is taken — any gives the same
/// episodes, the parts being the full run's own chunks.
fn tiling(ranges: &[(usize, usize)], episodes: usize) -> Option<Vec<usize>> {
    // best[pos]: the fewest parts from `pos` to the end, and the first one.
    let mut best: std::collections::BTreeMap<usize, Option<(usize, usize)>> =
        std::collections::BTreeMap::new();
    best.insert(episodes, Some((0, usize::MAX)));
    let mut starts: Vec<usize> = ranges.iter().map(|r| r.0).collect();
    starts.sort_unstable();
    starts.dedup();
    // From the last start back, so every later position is known.
    for &pos in starts.iter().rev() {
        if pos >= episodes {
            continue;
        }
        let mut choice: Option<(usize, usize)> = None;
        for (i, &(a, b)) in ranges.iter().enumerate() {
            if a != pos || b <= a || b > episodes {
                continue;
            }
            if let Some(Some((n, _))) = best.get(&b)
                && choice.is_none_or(|(m, _)| n + 1 < m)
            {
                choice = Some((n + 1, i));
            }
        }
        best.insert(pos, choice);
    }
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < episodes {
        let (_, i) = (*best.get(&pos)?)?;
        out.push(i);
        pos = ranges[i].1;
    }
    Some(out)
}

/// The whole cell of `key` merged from part files of (`label`, `attack`)
/// under `dir` whose key is `key` and which tile its episodes
/// ([`tiling`]): the episodes concatenated in range order, the sum of
/// the parts' seconds, and how many parts were merged.
fn merge_parts(
    dir: &Path,
    label: &str,
    attack: &str,
    key: &Key,
    bundle_sha256: &str,
) -> Option<(Vec<Episode>, f64, usize)> {
    let folder = dir.join(safe(label));
    let mut found: Vec<((usize, usize), PathBuf)> = std::fs::read_dir(&folder)
        .ok()?
        .filter_map(|e| {
            let e = e.ok()?;
            let range = part_name_range(&e.file_name().to_string_lossy(), attack)?;
            Some((range, e.path()))
        })
        .collect();
    found.sort();
    // Only the parts that are what their names say, of this cell.
    let mut parts = Vec::new();
    for (range, p) in found {
        if let Some((eps, secs, _)) = load_part(&p, key, bundle_sha256, range) {
            parts.push((range, eps, secs));
        }
    }
    let ranges: Vec<(usize, usize)> = parts.iter().map(|p| p.0).collect();
    let order = tiling(&ranges, key.episodes)?;
    let mut episodes = Vec::with_capacity(key.episodes);
    let mut seconds = 0.0;
    for &i in &order {
        episodes.extend_from_slice(&parts[i].1);
        seconds += parts[i].2;
    }
    Some((episodes, seconds, order.len()))
}

/// Writes the cell file whole or not at all (a stopped run leaves no half
/// file); `range`: the part of the cell `episodes` are (`None`: all).
fn store(
    p: &Path,
    key: &Key,
    range: Option<(usize, usize)>,
    episodes: &[Episode],
    seconds: f64,
) -> Result<()> {
    let dir = p.parent().expect("a cell file has a folder");
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let f = CellFile {
        key: key.clone(),
        range,
        seconds,
        episodes: episodes.iter().map(encode).collect(),
    };
    let mut json = serde_json::to_string_pretty(&f).context("serialising a cell")?;
    json.push('\n');
    // A name of this process's own: machines of a cluster sharing the
    // folder may write the same cell (a merge) at once, and each rename
    // then puts the same whole file in place.
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let tmp = p.with_extension(format!("json.{}-{nanos}.tmp", std::process::id()));
    std::fs::write(&tmp, json).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, p).with_context(|| format!("writing {}", p.display()))
}

/// Where a cell's episodes came from.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Source {
    /// Its file (the whole cell's, or for a part, that part's or the whole's).
    Reused,
    /// This many part files, merged into the whole cell's file.
    Merged(usize),
    /// Played in this run.
    Played,
}

/// Cell (`v`, `a`) of `plan`: episodes `range` of it (`None`: all), from
/// `dir` where they are there, else played and stored there. A whole cell
/// is its file when that matches, else merged from parts that tile it
/// (and stored whole, as if played), else played whole; a part is cut
/// from the whole cell's file when that matches, else its own part file,
/// else played.
fn cell(
    plan: &Plan,
    dir: &Path,
    v: usize,
    a: usize,
    manifest: &[u8],
    range: Option<(usize, usize)>,
) -> Result<(Vec<Episode>, Source, f64)> {
    let (victim, attack) = (&plan.victims[v], &plan.attacks[a]);
    let file = victim.dir.join("bundle.json");
    let whole = sha256_hex(manifest);
    let sha =
        plays_sha256(manifest, attack).with_context(|| format!("reading {}", file.display()))?;
    let k = key(plan, victim, attack, &sha);
    let range = range.filter(|&r| r != (0, plan.episodes));
    let p = path(dir, &victim.label, &attack.name);
    let name = format!("{} / {}", victim.label, attack.name);
    if let Some((eps, secs, legacy)) = load(&p, &k, &whole) {
        if legacy {
            store(&p, &k, None, &eps, secs)?;
        }
        eprintln!("dmat-run cells: {name}: reused {}", p.display());
        return Ok(match range {
            None => (eps, Source::Reused, secs),
            Some((from, to)) => (eps[from..to].to_vec(), Source::Reused, secs),
        });
    }
    let p = match range {
        None => {
            if let Some((eps, secs, n)) = merge_parts(dir, &victim.label, &attack.name, &k, &whole)
            {
                store(&p, &k, None, &eps, secs)?;
                eprintln!(
                    "dmat-run cells: {name}: merged {n} parts into {}",
                    p.display()
                );
                return Ok((eps, Source::Merged(n), secs));
            }
            p
        }
        Some(r) => {
            let pp = part_path(dir, &victim.label, &attack.name, r);
            if let Some((eps, secs, legacy)) = load_part(&pp, &k, &whole, r) {
                if legacy {
                    store(&pp, &k, range, &eps, secs)?;
                }
                eprintln!("dmat-run cells: {name}: reused {}", pp.display());
                return Ok((eps, Source::Reused, secs));
            }
            pp
        }
    };
    let one = Plan {
        victims: vec![victim.clone()],
        attacks: vec![attack.clone()],
        range,
        ..plan.clone()
    };
    let (mut eps, _, secs) = report::play_timed(&one)?;
    let eps = eps.remove(0).remove(0);
    eprintln!(
        "dmat-run cells: {name}: played in {secs:.0} s into {}",
        p.display()
    );
    store(&p, &k, range, &eps, secs)?;
    Ok((eps, Source::Played, secs))
}

/// Counts a cell of `source` taking `secs` in `reuse`.
fn count(reuse: &mut Reuse, source: Source, secs: f64) {
    reuse.cells += 1;
    match source {
        Source::Played => reuse.played_seconds += secs,
        Source::Reused | Source::Merged(_) => {
            reuse.reused += 1;
            reuse.reused_seconds += secs;
            if let Source::Merged(_) = source {
                reuse.merged += 1;
            }
        }
    }
}

fn read_manifest(victim: &Victim) -> Result<Vec<u8>> {
    let file = victim.dir.join("bundle.json");
    std::fs::read(&file).with_context(|| format!("reading {}", file.display()))
}

/// Every episode of `plan` (`[victim][attack][episode]`), each cell from
/// its file under `dir` when the file's key matches, else merged from part
/// files under `dir` that tile it, else played alone; written there
/// either way unless read from its file.
pub fn play(plan: &Plan, dir: &Path) -> Result<(Episodes, Reuse)> {
    let mut reuse = Reuse::default();
    let mut out = Vec::new();
    for (v, victim) in plan.victims.iter().enumerate() {
        let manifest = read_manifest(victim)?;
        let mut per_attack = Vec::new();
        for a in 0..plan.attacks.len() {
            let (eps, source, secs) = cell(plan, dir, v, a, &manifest, None)?;
            count(&mut reuse, source, secs);
            per_attack.push(eps);
        }
        out.push(per_attack);
    }
    Ok((out, reuse))
}

/// Episodes `range` of each cell `(victim, attack)` of `cells` (indices
/// into `plan`), each stored under `dir` as a part file, or as the whole
/// cell's file when `range` is all of it (then merged from parts where
/// they tile it). A cluster plays a table so: each machine a range, then
/// one [`play`] merges. A cell whose whole file (or this part's) is
/// already there is not played again, so a stopped part resumes.
pub fn play_cells(
    plan: &Plan,
    dir: &Path,
    cells: &[(usize, usize)],
    range: (usize, usize),
) -> Result<Reuse> {
    let mut reuse = Reuse::default();
    let mut manifests: Vec<Option<Vec<u8>>> = vec![None; plan.victims.len()];
    for &(v, a) in cells {
        let manifest = match &mut manifests[v] {
            Some(m) => m,
            slot => slot.insert(read_manifest(&plan.victims[v])?),
        };
        let (_, source, secs) = cell(plan, dir, v, a, manifest, Some(range))?;
        count(&mut reuse, source, secs);
    }
    Ok(reuse)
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
            blind_attacker: false,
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

    fn test_key(seed: u64) -> Key {
        Key {
            game: "sumo-ants".into(),
            plays_sha256: "abc".into(),
            attack: "mad".into(),
            episodes: 20,
            eps: 1.5,
            steps: 5,
            horizon: 1,
            seed,
            backend: "native".into(),
            defence: false,
            still: None,
            config: "cfg".into(),
            actions: None,
            starts: None,
            version: "0".into(),
        }
    }

    /// Episode `k` of a made-up cell: its steps say which it is.
    fn ep(k: usize) -> Episode {
        Episode {
            outcome: VictimOutcome::Tie,
            steps: 100 + k,
            reason: Some(EndReason::Timeout),
            perturbed_steps: k,
            perturbed_flagged: 0,
            clean_steps: 0,
            clean_flagged: 0,
            perturbed_flagged_both: None,
            clean_flagged_both: None,
        }
    }

    fn eps(a: usize, b: usize) -> Vec<Episode> {
        (a..b).map(ep).collect()
    }

    #[test]
    fn parts_tile_only_without_gaps_or_overlaps() {
        let t = |r: &[(usize, usize)]| tiling(r, 20);
        assert_eq!(t(&[(0, 8), (8, 16), (16, 20)]), Some(vec![0, 1, 2]));
        assert_eq!(t(&[(0, 16), (16, 20)]), Some(vec![0, 1]));
        assert_eq!(t(&[(0, 20)]), Some(vec![0]));
        // Out of order: merged in range order.
        assert_eq!(t(&[(16, 20), (0, 8), (8, 16)]), Some(vec![1, 2, 0]));
        // A gap, a missing start or end.
        assert_eq!(t(&[(0, 8), (16, 20)]), None);
        assert_eq!(t(&[(8, 16), (16, 20)]), None);
        assert_eq!(t(&[(0, 8), (8, 16)]), None);
        assert_eq!(t(&[]), None);
        // Overlapping parts are never combined.
        assert_eq!(t(&[(0, 16), (8, 20)]), None);
        assert_eq!(t(&[(0, 16), (8, 16), (8, 20)]), None);
        // Past the end, or empty.
        assert_eq!(t(&[(0, 24)]), None);
        assert_eq!(t(&[(0, 8), (8, 8), (8, 24)]), None);
        // Parts beside a tiling (a range played twice over): the tiling of
        // fewest parts, the others left out.
        assert_eq!(t(&[(0, 8), (0, 16), (8, 16), (16, 20)]), Some(vec![1, 3]));
        assert_eq!(t(&[(0, 8), (8, 16), (8, 20)]), Some(vec![0, 2]));
    }

    #[test]
    fn parts_of_the_same_key_merge_into_the_whole_cell() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let k = test_key(0);
        let put = |a: usize, b: usize, key: &Key, secs: f64| {
            store(
                &part_path(dir, "ppo-s1", "mad", (a, b)),
                key,
                Some((a, b)),
                &eps(a, b),
                secs,
            )
            .unwrap();
        };
        let merged = || merge_parts(dir, "ppo-s1", "mad", &k, "whole");
        assert!(merged().is_none(), "no parts");
        put(16, 20, &k, 3.0);
        put(0, 8, &k, 1.0);
        assert!(merged().is_none(), "8..16 missing");
        // A part of another key (another seed) does not fill the gap.
        put(8, 16, &test_key(1), 2.0);
        assert!(merged().is_none(), "8..16 is of another key");
        // Nor one whose file holds another range than its name says.
        store(
            &part_path(dir, "ppo-s1", "mad", (8, 16)),
            &k,
            Some((8, 12)),
            &eps(8, 12),
            2.0,
        )
        .unwrap();
        assert!(merged().is_none(), "8..16 holds 8..12");
        // Nor a part of another attack, or a file that is not a part.
        store(
            &part_path(dir, "ppo-s1", "rs+mad", (8, 16)),
            &k,
            Some((8, 16)),
            &eps(8, 16),
            2.0,
        )
        .unwrap();
        std::fs::write(dir.join("ppo-s1/mad.8-16x.json"), "{}").unwrap();
        assert!(merged().is_none());
        put(8, 16, &k, 2.0);
        let (got, secs, n) = merged().unwrap();
        assert_eq!(got, eps(0, 20), "episodes in range order");
        assert_eq!((secs, n), (6.0, 3));
        // A part is not a whole cell, and a whole cell not a part.
        let p = part_path(dir, "ppo-s1", "mad", (0, 8));
        assert!(load(&p, &k, "whole").is_none());
        assert!(load_part(&p, &k, "whole", (0, 8)).is_some());
        let w = path(dir, "ppo-s1", "mad");
        store(&w, &k, None, &got, secs).unwrap();
        assert_eq!(load(&w, &k, "whole").unwrap().0, eps(0, 20));
        assert!(load_part(&w, &k, "whole", (0, 20)).is_none());
        // The whole file is in the form it had before parts existed.
        let text = std::fs::read_to_string(&w).unwrap();
        assert!(!text.contains("range"), "{text}");
        assert!(
            std::fs::read_to_string(&p)
                .unwrap()
                .contains("\"range\": [\n    0,\n    8\n  ]")
        );
    }

    #[test]
    fn part_names_give_their_range() {
        assert_eq!(part_name_range("mad.0-8.json", "mad"), Some((0, 8)));
        assert_eq!(
            part_name_range("rs+mad.16-20.json", "rs+mad"),
            Some((16, 20))
        );
        assert_eq!(
            part_name_range("fla_h_1.8-16.json", "fla h=1"),
            Some((8, 16))
        );
        assert_eq!(part_name_range("mad.json", "mad"), None);
        assert_eq!(part_name_range("mad.0-8.json.part", "mad"), None);
        assert_eq!(part_name_range("mad.0-8.json.12-34.tmp", "mad"), None);
        assert_eq!(part_name_range("rs+mad.0-8.json", "mad"), None);
        assert_eq!(part_name_range("mad.0-8.json", "rs+mad"), None);
        assert_eq!(part_name_range("mad.-8.json", "mad"), None);
        assert_eq!(part_name_range("mad.+0-8.json", "mad"), None);
        assert_eq!(
            part_path(Path::new("c"), "ppo s1", "rs+mad", (8, 16)),
            Path::new("c/ppo_s1/rs+mad.8-16.json")
        );
    }

    /// The committed whole cell files read and write back byte for byte:
    /// parts changed nothing of a whole cell's form.
    #[test]
    fn committed_cell_files_keep_their_form() {
        let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../onnx"));
        let mut seen = 0;
        for game in ["sumo-ants", "you-shall-not-pass"] {
            for cell in [
                "ppo-s1/clean.json",
                "ppo-s1/blind.json",
                "selfplay/clean.json",
            ] {
                let p = root.join(game).join("results/cells").join(cell);
                let Ok(text) = std::fs::read_to_string(&p) else {
                    continue;
                };
                let f: CellFile = serde_json::from_str(&text).unwrap();
                assert!(f.range.is_none(), "{}", p.display());
                let mut again = serde_json::to_string_pretty(&f).unwrap();
                again.push('\n');
                assert!(again == text, "{} is written otherwise", p.display());
                seen += 1;
            }
        }
        assert!(
            seen > 0,
            "no committed cell file found under {}",
            root.display()
        );
    }
}
