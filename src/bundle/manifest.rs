//! `bundle.json`: the manifest of a bundle (docs/runtime.md, "Bundles").
//!
//! This module owns the manifest's serde types and the checks that need
//! nothing but the manifest itself (sizes, bounds, index ranges, file names).
//! Checks that need the network files (existence, sha256, ONNX interfaces)
//! are made when a bundle is opened ([`super::Bundle::open`]); writing is
//! [`super::write()`].
//!
//! Every check reports the manifest path and the JSON field (`agents.victim.obs_scale[3]`,
//! `networks.dynamics.file`), because whoever reads the error is usually
//! integrating a bundle someone else produced.

use std::fmt;
use std::path::{Component, Path};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use super::networks::{NetworkId, Networks};
use crate::{Error, Result};

/// The manifest's file name inside a bundle folder.
pub const MANIFEST_FILE: &str = "bundle.json";

/// The only `schema_version` this runtime reads. A manifest with another
/// version is refused before its other fields are interpreted, since their
/// meaning may have changed.
pub const SCHEMA_VERSION: u32 = 1;

/// The parsed `bundle.json`.
///
/// Unknown fields are refused: a misspelt optional field (say
/// `attacker_self_blocks`) would otherwise be silently ignored and change
/// what the attacks compute.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub schema_version: u32,
    /// Game id, e.g. `"you_shall_not_pass"`.
    pub game: String,
    pub method: Method,
    pub agents: Agents,
    /// Half-open `[start, end)` index ranges of the victim's observation that
    /// describe the attacker: the only entries any attack may change.
    pub opponent_block: Vec<[usize; 2]>,
    /// Ranges of the attacker's own observation holding the same quantities,
    /// element for element with `opponent_block`; absent, δ moves only the
    /// victim's view.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attacker_self_block: Option<Vec<[usize; 2]>>,
    /// How the game placed the agents at the start of the episodes the
    /// bundle was trained on (`"fixed"` or `"original"`, the game's names).
    /// The start distribution is part of a game's identity: an evaluator
    /// plays a bundle on its own unless told otherwise. Absent in bundles
    /// made before games had a choice; those were trained on fixed starts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<String>,
    pub networks: Networks<NetworkSpec>,
    pub detector: Detector,
}

/// The training method that produced the victim, and its settings.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Method {
    /// `"ppo"`, `"dmat"`, `"sa-ppo"`, `"radial"`, ...
    pub name: String,
    #[serde(default)]
    pub settings: MethodSettings,
}

/// Method settings; all optional because they only document how the bundle
/// was made (the runtime's defaults come from the caller).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSettings {
    /// Forward-looking horizon h of DMAT's training attack.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<u32>,
    /// Which reading of the forward-looking objective DMAT's training
    /// attack maximised (`literal` or `consequence`; bundles made before
    /// the choice existed say nothing, and were trained with `literal`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reading: Option<String>,
    /// Perturbation budget ε, in `obs_scale` units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eps: Option<f32>,
    /// Environment steps trained.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Source revision of the trainer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub commit: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Agents {
    pub attacker: AgentSpec,
    pub victim: AgentSpec,
}

/// One agent's observation and action spaces.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `[act_dim]`, finite, `act_low[i] <= act_high[i]`.
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
    /// `[obs_dim]`, positive and finite: the per-dimension scale in which ε
    /// is expressed (1 means raw units).
    pub obs_scale: Vec<f32>,
    /// `[act_dim]`: the policy's state-independent log standard deviation,
    /// when it has one (MAD needs σ).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_std: Option<Vec<f32>>,
    /// `[obs_dim]`: the mean of the observation normalisation inside the
    /// agent's networks, when it has one. The blind control shows the agent
    /// this in place of its opponent block: what the networks then see is
    /// what a network whose first-layer opponent columns are zero sees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_mean: Option<Vec<f32>>,
}

/// One ONNX file of the bundle.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSpec {
    /// Path relative to the bundle folder; may not leave it.
    pub file: String,
    /// Hex sha256 of the file's bytes (either case; compared in lowercase).
    pub sha256: String,
    /// The graph's input names, in the order the runtime feeds them (see
    /// [`NetworkId::ports`]).
    pub inputs: Vec<String>,
    /// The graph's output names, in the order the runtime reads them.
    pub outputs: Vec<String>,
}

/// The most steps a manifest's latch may ask for: a chain must be flagged
/// on every one of them, so more would never latch in an episode of the
/// games' lengths (at most 1000 steps).
pub const MAX_LATCH_STEPS: usize = 1000;

/// Perturbation-detector calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Detector {
    /// Threshold on the RMS residual of the opponent block (observed minus
    /// dynamics-predicted), in `obs_scale` units.
    pub residual_threshold: f32,
    /// Thresholds of the chained residual (docs/runtime.md, "Checks"): entry
    /// `i` is for a prediction chained `i + 2` steps from its anchor, the
    /// last one also for every longer chain. A one-step chain is the first
    /// check's prediction, so it has no entry. Absent in bundles exported
    /// before the chained check existed: the check is then off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chained_residual_thresholds: Option<Vec<f32>>,
    /// When the chained check latches (docs/runtime.md, "Checks"): a chain
    /// flagged by the chained residual alone (the one-step check quiet) on
    /// this many steps in a row is taken to be an offset held since its
    /// first step, and the offset is tracked instead of chained further.
    /// Absent: chains never latch (bundles exported before the latch).
    /// Needs the chained thresholds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latch_steps: Option<usize>,
}

impl Detector {
    /// The chained-residual threshold of a chain `length` steps long
    /// (`length >= 2`; longer than calibrated: the last), `None` without
    /// chained thresholds.
    pub fn chained_threshold(&self, length: usize) -> Option<f32> {
        let t = self.chained_residual_thresholds.as_deref()?;
        let i = length.saturating_sub(2).min(t.len().checked_sub(1)?);
        Some(t[i])
    }
}

/// The shape a network's input or output must have, `N` being the batch
/// dimension (symbolic, unknown or fixed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortShape {
    /// `[N, d]`.
    Rows(usize),
    /// One number per row: `[N, 1]` or `[N]` (value and q outputs; exporters
    /// differ on whether they squeeze).
    PerRow,
    /// `[N, d]` or `[d]`: a policy's state-independent `log_std` output.
    RowsOrVector(usize),
}

impl fmt::Display for PortShape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PortShape::Rows(d) => write!(f, "[N, {d}]"),
            PortShape::PerRow => write!(f, "[N, 1] or [N]"),
            PortShape::RowsOrVector(d) => write!(f, "[N, {d}] or [{d}]"),
        }
    }
}

/// One input or output of a network's interface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Port {
    /// What the runtime feeds or reads there (`"obs_vic"`, `"mean"`, ...).
    pub role: &'static str,
    pub shape: PortShape,
    /// The manifest field its size comes from, for error messages.
    pub size_field: &'static str,
}

/// The interface the runtime expects of one network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ports {
    pub inputs: Vec<Port>,
    /// Outputs every such network has.
    pub outputs: Vec<Port>,
    /// Outputs that may follow them (a policy's `log_std`).
    pub optional_outputs: Vec<Port>,
}

impl NetworkId {
    /// The inputs and outputs the runtime uses, in order, with the sizes the
    /// manifest gives them: policy `(obs) -> (mean[, log_std])`, value
    /// `(obs) -> (value)`, dynamics `(obs_att, obs_vic, act_att, act_vic) ->
    /// (dobs_att, dobs_vic)`, rs_q `(obs, act) -> (q)` (victim sizes).
    pub fn ports(self, agents: &Agents) -> Ports {
        use PortShape::*;
        let (a, v) = (&agents.attacker, &agents.victim);
        let p = |role, shape, size_field| Port {
            role,
            shape,
            size_field,
        };
        let policy = |s: &AgentSpec, obs_f, act_f| Ports {
            inputs: vec![p("obs", Rows(s.obs_dim), obs_f)],
            outputs: vec![p("mean", Rows(s.act_dim), act_f)],
            optional_outputs: vec![p("log_std", RowsOrVector(s.act_dim), act_f)],
        };
        let value = |s: &AgentSpec, obs_f| Ports {
            inputs: vec![p("obs", Rows(s.obs_dim), obs_f)],
            outputs: vec![p("value", PerRow, "")],
            optional_outputs: vec![],
        };
        match self {
            NetworkId::VictimPolicy => policy(v, "agents.victim.obs_dim", "agents.victim.act_dim"),
            NetworkId::AttackerPolicy => {
                policy(a, "agents.attacker.obs_dim", "agents.attacker.act_dim")
            }
            NetworkId::VictimValue => value(v, "agents.victim.obs_dim"),
            NetworkId::AttackerValue => value(a, "agents.attacker.obs_dim"),
            NetworkId::Dynamics => Ports {
                inputs: vec![
                    p("obs_att", Rows(a.obs_dim), "agents.attacker.obs_dim"),
                    p("obs_vic", Rows(v.obs_dim), "agents.victim.obs_dim"),
                    p("act_att", Rows(a.act_dim), "agents.attacker.act_dim"),
                    p("act_vic", Rows(v.act_dim), "agents.victim.act_dim"),
                ],
                outputs: vec![
                    p("dobs_att", Rows(a.obs_dim), "agents.attacker.obs_dim"),
                    p("dobs_vic", Rows(v.obs_dim), "agents.victim.obs_dim"),
                ],
                optional_outputs: vec![],
            },
            NetworkId::RsQ => Ports {
                inputs: vec![
                    p("obs", Rows(v.obs_dim), "agents.victim.obs_dim"),
                    p("act", Rows(v.act_dim), "agents.victim.act_dim"),
                ],
                outputs: vec![p("q", PerRow, "")],
                optional_outputs: vec![],
            },
        }
    }
}

/// Lowercase hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

impl Manifest {
    /// Parses and validates a manifest's text; `file` is only used in
    /// errors. The schema version is read first, on its own, so a manifest
    /// of another version is reported as such rather than as whatever field
    /// it happens to spell differently.
    pub fn from_json(text: &str, file: &Path) -> Result<Manifest> {
        #[derive(Deserialize)]
        struct Probe {
            schema_version: Option<serde_json::Value>,
        }
        let parse_err = |e: serde_json::Error| Error::Manifest {
            file: file.to_path_buf(),
            field: "(json)".into(),
            msg: format!("cannot parse: {e}"),
        };
        let probe: Probe = serde_json::from_str(text).map_err(parse_err)?;
        let version = probe.schema_version.ok_or_else(|| {
            manifest_err(
                file,
                "schema_version",
                "missing; this runtime reads schema_version 1",
            )
        })?;
        if version.as_u64() != Some(SCHEMA_VERSION as u64) {
            return Err(manifest_err(
                file,
                "schema_version",
                format!(
                    "unsupported schema version {version}; this runtime reads version {SCHEMA_VERSION}"
                ),
            ));
        }
        let manifest: Manifest = serde_json::from_str(text).map_err(parse_err)?;
        manifest.validate(file)?;
        Ok(manifest)
    }

    /// Reads and validates `dir/bundle.json`.
    pub fn read(dir: &Path) -> Result<Manifest> {
        let file = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&file).map_err(|e| Error::io(&file, e))?;
        Manifest::from_json(&text, &file)
    }

    /// Pretty JSON with a trailing newline; field order is fixed, so the same
    /// manifest always gives the same bytes.
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("manifest serialises");
        s.push('\n');
        s
    }

    /// The checks that need only the manifest: schema version, sizes, bounds,
    /// index blocks, network entries and file names. `file` is the manifest
    /// path named in errors.
    pub fn validate(&self, file: &Path) -> Result<()> {
        let err = |field: String, msg: String| Error::Manifest {
            file: file.to_path_buf(),
            field,
            msg,
        };
        if self.schema_version != SCHEMA_VERSION {
            return Err(err(
                "schema_version".into(),
                format!(
                    "unsupported schema version {}; this runtime reads version {SCHEMA_VERSION}",
                    self.schema_version
                ),
            ));
        }
        if self.game.trim().is_empty() {
            return Err(err("game".into(), "is empty".into()));
        }
        if let Some(eps) = self.method.settings.eps
            && !(eps.is_finite() && eps >= 0.0)
        {
            return Err(err(
                "method.settings.eps".into(),
                format!("{eps} is not a finite non-negative number"),
            ));
        }
        for (side, agent) in [
            ("attacker", &self.agents.attacker),
            ("victim", &self.agents.victim),
        ] {
            check_agent(agent).map_err(|(f, m)| err(format!("agents.{side}.{f}"), m))?;
        }
        let vic_obs = self.agents.victim.obs_dim;
        let opp = check_block(&self.opponent_block, vic_obs, "agents.victim.obs_dim")
            .map_err(|(f, m)| err(format!("opponent_block{f}"), m))?;
        if let Some(sb) = &self.attacker_self_block {
            let own = check_block(sb, self.agents.attacker.obs_dim, "agents.attacker.obs_dim")
                .map_err(|(f, m)| err(format!("attacker_self_block{f}"), m))?;
            if own != opp {
                return Err(err(
                    "attacker_self_block".into(),
                    format!(
                        "covers {own} entries but opponent_block covers {opp}; they must match element for element"
                    ),
                ));
            }
        }
        let t = self.detector.residual_threshold;
        if !(t.is_finite() && t > 0.0) {
            return Err(err(
                "detector.residual_threshold".into(),
                format!("{t} is not a positive finite number"),
            ));
        }
        if let Some(ts) = &self.detector.chained_residual_thresholds {
            if ts.is_empty() {
                return Err(err(
                    "detector.chained_residual_thresholds".into(),
                    "is empty: leave it out to turn the chained check off".into(),
                ));
            }
            if let Some((i, t)) = ts
                .iter()
                .enumerate()
                .find(|(_, t)| !(t.is_finite() && **t > 0.0))
            {
                return Err(err(
                    format!("detector.chained_residual_thresholds[{i}]"),
                    format!("{t} is not a positive finite number"),
                ));
            }
        }
        if let Some(l) = self.detector.latch_steps {
            if self.detector.chained_residual_thresholds.is_none() {
                return Err(err(
                    "detector.latch_steps".into(),
                    "is given without detector.chained_residual_thresholds: the latch is \
                     part of the chained check"
                        .into(),
                ));
            }
            if !(1..=MAX_LATCH_STEPS).contains(&l) {
                return Err(err(
                    "detector.latch_steps".into(),
                    format!("{l} is outside 1 ..= {MAX_LATCH_STEPS}"),
                ));
            }
        }
        for id in NetworkId::ALL {
            let field = format!("networks.{id}");
            let Some(spec) = self.networks.get(id) else {
                if id.required() {
                    return Err(err(
                        field,
                        "missing: every bundle needs this network".into(),
                    ));
                }
                continue;
            };
            check_file_name(&spec.file).map_err(|m| err(format!("{field}.file"), m))?;
            if spec.sha256.len() != 64 || !spec.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(err(
                    format!("{field}.sha256"),
                    format!("`{}` is not 64 hex digits", spec.sha256),
                ));
            }
            let ports = id.ports(&self.agents);
            if spec.inputs.len() != ports.inputs.len() {
                return Err(err(
                    format!("{field}.inputs"),
                    format!(
                        "lists {} names, {id} takes {} ({})",
                        spec.inputs.len(),
                        ports.inputs.len(),
                        roles(&ports.inputs)
                    ),
                ));
            }
            let (lo, hi) = (
                ports.outputs.len(),
                ports.outputs.len() + ports.optional_outputs.len(),
            );
            if spec.outputs.len() < lo || spec.outputs.len() > hi {
                let all: Vec<Port> = ports
                    .outputs
                    .iter()
                    .chain(&ports.optional_outputs)
                    .copied()
                    .collect();
                return Err(err(
                    format!("{field}.outputs"),
                    format!(
                        "lists {} names, {id} has {} ({})",
                        spec.outputs.len(),
                        if lo == hi {
                            lo.to_string()
                        } else {
                            format!("{lo} to {hi}")
                        },
                        roles(&all)
                    ),
                ));
            }
            for (kind, names) in [("inputs", &spec.inputs), ("outputs", &spec.outputs)] {
                for (i, n) in names.iter().enumerate() {
                    if n.is_empty() {
                        return Err(err(format!("{field}.{kind}[{i}]"), "is empty".into()));
                    }
                    if names[..i].contains(n) {
                        return Err(err(
                            format!("{field}.{kind}[{i}]"),
                            format!("`{n}` is listed twice"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The victim-observation indices of `opponent_block`, in manifest order
    /// (the order δ's entries have).
    pub fn opponent_indices(&self) -> Vec<usize> {
        block_indices(&self.opponent_block)
    }

    /// The attacker-observation indices of `attacker_self_block`, element
    /// for element with [`Manifest::opponent_indices`].
    pub fn attacker_self_indices(&self) -> Option<Vec<usize>> {
        self.attacker_self_block.as_deref().map(block_indices)
    }
}

fn roles(ports: &[Port]) -> String {
    ports.iter().map(|p| p.role).collect::<Vec<_>>().join(", ")
}

fn block_indices(ranges: &[[usize; 2]]) -> Vec<usize> {
    ranges.iter().flat_map(|&[a, b]| a..b).collect()
}

fn manifest_err(file: &Path, field: &str, msg: impl Into<String>) -> Error {
    Error::Manifest {
        file: file.to_path_buf(),
        field: field.into(),
        msg: msg.into(),
    }
}

/// Checks one agent; errors are `(field below agents.<side>, message)`.
fn check_agent(a: &AgentSpec) -> std::result::Result<(), (String, String)> {
    let e = |f: &str, m: String| Err((f.to_string(), m));
    if a.obs_dim == 0 {
        return e("obs_dim", "must be positive".into());
    }
    if a.act_dim == 0 {
        return e("act_dim", "must be positive".into());
    }
    for (name, v, want, want_name) in [
        ("obs_scale", &a.obs_scale, a.obs_dim, "obs_dim"),
        ("act_low", &a.act_low, a.act_dim, "act_dim"),
        ("act_high", &a.act_high, a.act_dim, "act_dim"),
    ] {
        if v.len() != want {
            return e(
                name,
                format!("has {} values, {want_name} is {want}", v.len()),
            );
        }
    }
    if let Some(i) = a
        .obs_scale
        .iter()
        .position(|s| !(s.is_finite() && *s > 0.0))
    {
        return Err((
            format!("obs_scale[{i}]"),
            format!("{} is not a positive finite number", a.obs_scale[i]),
        ));
    }
    for i in 0..a.act_dim {
        let (lo, hi) = (a.act_low[i], a.act_high[i]);
        if !lo.is_finite() {
            return Err((format!("act_low[{i}]"), format!("{lo} is not finite")));
        }
        if !hi.is_finite() {
            return Err((format!("act_high[{i}]"), format!("{hi} is not finite")));
        }
        if lo > hi {
            return Err((
                format!("act_low[{i}]"),
                format!("{lo} exceeds act_high[{i}] = {hi}"),
            ));
        }
    }
    if let Some(ls) = &a.log_std {
        if ls.len() != a.act_dim {
            return e(
                "log_std",
                format!("has {} values, act_dim is {}", ls.len(), a.act_dim),
            );
        }
        if let Some(i) = ls.iter().position(|v| !v.is_finite()) {
            return Err((format!("log_std[{i}]"), format!("{} is not finite", ls[i])));
        }
    }
    if let Some(m) = &a.obs_mean {
        if m.len() != a.obs_dim {
            return e(
                "obs_mean",
                format!("has {} values, obs_dim is {}", m.len(), a.obs_dim),
            );
        }
        if let Some(i) = m.iter().position(|v| !v.is_finite()) {
            return Err((format!("obs_mean[{i}]"), format!("{} is not finite", m[i])));
        }
    }
    Ok(())
}

/// Checks a list of half-open ranges inside `[0, dim)`; returns how many
/// indices it covers. Errors are `(suffix such as "[1]", message)`.
fn check_block(
    ranges: &[[usize; 2]],
    dim: usize,
    dim_field: &str,
) -> std::result::Result<usize, (String, String)> {
    if ranges.is_empty() {
        return Err((
            String::new(),
            "is empty: attacks need at least one range".into(),
        ));
    }
    for (i, &[a, b]) in ranges.iter().enumerate() {
        if a >= b {
            return Err((format!("[{i}]"), format!("range [{a}, {b}) is empty")));
        }
        if b > dim {
            return Err((
                format!("[{i}]"),
                format!("range [{a}, {b}) ends past the observation ({dim_field} = {dim})"),
            ));
        }
    }
    let mut order: Vec<usize> = (0..ranges.len()).collect();
    order.sort_by_key(|&i| ranges[i][0]);
    for w in order.windows(2) {
        let (p, q) = (ranges[w[0]], ranges[w[1]]);
        if q[0] < p[1] {
            let (i, j) = (w[0].min(w[1]), w[0].max(w[1]));
            return Err((
                format!("[{j}]"),
                format!(
                    "range [{}, {}) overlaps range {i} [{}, {})",
                    ranges[j][0], ranges[j][1], ranges[i][0], ranges[i][1]
                ),
            ));
        }
    }
    Ok(ranges.iter().map(|[a, b]| b - a).sum())
}

/// A network file name must be a relative path that stays inside the bundle
/// folder syntactically (no root, no drive prefix, no `..`). Symlinks are
/// checked against the real folder when the bundle is opened.
pub(super) fn check_file_name(file: &str) -> std::result::Result<(), String> {
    if file.is_empty() {
        return Err("is empty".into());
    }
    let p = Path::new(file);
    if p.is_absolute() || p.has_root() {
        return Err(format!(
            "`{file}` is an absolute path; files must be relative to the bundle folder"
        ));
    }
    for c in p.components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => {
                return Err(format!(
                    "`{file}` contains `..`; files may not leave the bundle folder"
                ));
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(format!(
                    "`{file}` is an absolute path; files must be relative to the bundle folder"
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agent(obs: usize, act: usize) -> AgentSpec {
        AgentSpec {
            obs_dim: obs,
            act_dim: act,
            act_low: vec![-1.0; act],
            act_high: vec![1.0; act],
            obs_scale: vec![1.0; obs],
            log_std: Some(vec![-0.5; act]),
            obs_mean: None,
        }
    }

    fn spec(file: &str, inputs: &[&str], outputs: &[&str]) -> NetworkSpec {
        NetworkSpec {
            file: file.into(),
            sha256: "ab".repeat(32),
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: outputs.iter().map(|s| s.to_string()).collect(),
        }
    }

    fn manifest() -> Manifest {
        Manifest {
            schema_version: 1,
            game: "test".into(),
            method: Method {
                name: "ppo".into(),
                settings: MethodSettings {
                    eps: Some(1.5),
                    ..Default::default()
                },
            },
            agents: Agents {
                attacker: agent(6, 2),
                victim: agent(8, 3),
            },
            opponent_block: vec![[5, 8], [0, 2]],
            attacker_self_block: Some(vec![[0, 5]]),
            starts: None,
            networks: [
                (
                    NetworkId::VictimPolicy,
                    spec("vp.onnx", &["obs"], &["mean"]),
                ),
                (
                    NetworkId::VictimValue,
                    spec("vv.onnx", &["obs"], &["value"]),
                ),
                (
                    NetworkId::AttackerPolicy,
                    spec("ap.onnx", &["obs"], &["mean", "log_std"]),
                ),
                (
                    NetworkId::AttackerValue,
                    spec("av.onnx", &["obs"], &["value"]),
                ),
                (
                    NetworkId::Dynamics,
                    spec(
                        "sub/dyn.onnx",
                        &["obs_att", "obs_vic", "act_att", "act_vic"],
                        &["dobs_att", "dobs_vic"],
                    ),
                ),
            ]
            .into_iter()
            .collect(),
            detector: Detector {
                residual_threshold: 3.0,
                chained_residual_thresholds: None,
                latch_steps: None,
            },
        }
    }

    /// Validates `m` and returns the field its error names.
    fn field_of(m: &Manifest) -> String {
        match m.validate(Path::new("b/bundle.json")) {
            Err(Error::Manifest { field, file, .. }) => {
                assert_eq!(file, Path::new("b/bundle.json"));
                field
            }
            other => panic!("expected a manifest error, got {other:?}"),
        }
    }

    #[test]
    fn good_manifest_round_trips() {
        let m = manifest();
        m.validate(Path::new("x")).unwrap();
        let text = m.to_json();
        assert_eq!(Manifest::from_json(&text, Path::new("x")).unwrap(), m);
        assert!(
            !text.contains("rs_q"),
            "absent optional network is not written"
        );
        assert_eq!(m.opponent_indices(), vec![5, 6, 7, 0, 1]);
        assert_eq!(m.attacker_self_indices(), Some(vec![0, 1, 2, 3, 4]));
    }

    /// A manifest without chained thresholds (every bundle exported before
    /// the chained check) reads as `None` and is written back without the
    /// field; with them, each chain length finds its threshold, the last
    /// one for every longer chain.
    #[test]
    fn chained_thresholds_are_optional_and_indexed_by_length() {
        let m = manifest();
        let text = m.to_json();
        assert!(!text.contains("chained_residual_thresholds"));
        let back = Manifest::from_json(&text, Path::new("x")).unwrap();
        assert_eq!(back.detector.chained_residual_thresholds, None);
        assert_eq!(back.detector.chained_threshold(2), None);
        let mut m = m;
        m.detector.chained_residual_thresholds = Some(vec![4.0, 5.0, 6.0]);
        m.validate(Path::new("x")).unwrap();
        let back = Manifest::from_json(&m.to_json(), Path::new("x")).unwrap();
        assert_eq!(back, m);
        let d = &back.detector;
        let got: Vec<Option<f32>> = (2..=6).map(|l| d.chained_threshold(l)).collect();
        assert_eq!(got, [Some(4.0), Some(5.0), Some(6.0), Some(6.0), Some(6.0)]);
        assert!(!m.to_json().contains("latch_steps"));
        m.detector.latch_steps = Some(5);
        let back = Manifest::from_json(&m.to_json(), Path::new("x")).unwrap();
        assert_eq!(back.detector.latch_steps, Some(5));
    }

    #[test]
    fn each_field_problem_is_named() {
        /// The field the error must name, and how to break the manifest.
        type Case = (&'static str, fn(&mut Manifest));
        let cases: Vec<Case> = vec![
            ("game", |m| m.game.clear()),
            ("method.settings.eps", |m| {
                m.method.settings.eps = Some(-1.0)
            }),
            ("agents.victim.obs_dim", |m| m.agents.victim.obs_dim = 0),
            ("agents.attacker.act_dim", |m| m.agents.attacker.act_dim = 0),
            ("agents.victim.obs_scale", |m| {
                m.agents.victim.obs_scale.pop().map(drop).unwrap()
            }),
            ("agents.victim.obs_scale[2]", |m| {
                m.agents.victim.obs_scale[2] = 0.0
            }),
            ("agents.attacker.obs_scale[1]", |m| {
                m.agents.attacker.obs_scale[1] = f32::NAN
            }),
            ("agents.victim.act_low", |m| {
                m.agents.victim.act_low.push(0.0)
            }),
            ("agents.victim.act_high[1]", |m| {
                m.agents.victim.act_high[1] = f32::INFINITY
            }),
            ("agents.victim.act_low[0]", |m| {
                m.agents.victim.act_low[0] = 2.0
            }),
            ("agents.victim.obs_mean", |m| {
                m.agents.victim.obs_mean = Some(vec![0.0; 3])
            }),
            ("agents.victim.obs_mean[4]", |m| {
                let mut mean = vec![0.0; m.agents.victim.obs_dim];
                mean[4] = f32::NAN;
                m.agents.victim.obs_mean = Some(mean)
            }),
            ("agents.attacker.log_std", |m| {
                m.agents.attacker.log_std = Some(vec![0.0])
            }),
            ("agents.attacker.log_std[1]", |m| {
                m.agents.attacker.log_std = Some(vec![0.0, f32::NAN])
            }),
            ("opponent_block", |m| m.opponent_block.clear()),
            ("opponent_block[1]", |m| m.opponent_block[1] = [1, 1]),
            ("opponent_block[0]", |m| m.opponent_block[0] = [5, 9]),
            ("opponent_block[1]", |m| m.opponent_block[1] = [0, 6]),
            ("attacker_self_block", |m| {
                m.attacker_self_block = Some(vec![[0, 4]])
            }),
            ("attacker_self_block[0]", |m| {
                m.attacker_self_block = Some(vec![[2, 7]])
            }),
            ("attacker_self_block[1]", |m| {
                m.attacker_self_block = Some(vec![[0, 3], [2, 4]])
            }),
            ("detector.residual_threshold", |m| {
                m.detector.residual_threshold = 0.0
            }),
            ("detector.chained_residual_thresholds", |m| {
                m.detector.chained_residual_thresholds = Some(vec![])
            }),
            ("detector.chained_residual_thresholds[1]", |m| {
                m.detector.chained_residual_thresholds = Some(vec![1.0, f32::NAN])
            }),
            ("detector.latch_steps", |m| m.detector.latch_steps = Some(4)),
            ("detector.latch_steps", |m| {
                m.detector.chained_residual_thresholds = Some(vec![1.0]);
                m.detector.latch_steps = Some(0)
            }),
            ("detector.latch_steps", |m| {
                m.detector.chained_residual_thresholds = Some(vec![1.0]);
                m.detector.latch_steps = Some(MAX_LATCH_STEPS + 1)
            }),
            ("networks.dynamics", |m| {
                m.networks.set(NetworkId::Dynamics, None)
            }),
            ("networks.victim_value.file", |m| {
                m.networks[NetworkId::VictimValue].file = "../v.onnx".into()
            }),
            ("networks.victim_value.file", |m| {
                m.networks[NetworkId::VictimValue].file = "/tmp/v.onnx".into()
            }),
            ("networks.victim_value.file", |m| {
                m.networks[NetworkId::VictimValue].file = "a/../../v.onnx".into()
            }),
            ("networks.victim_value.sha256", |m| {
                m.networks[NetworkId::VictimValue].sha256 = "xyz".into()
            }),
            ("networks.dynamics.inputs", |m| {
                m.networks[NetworkId::Dynamics]
                    .inputs
                    .pop()
                    .map(drop)
                    .unwrap()
            }),
            ("networks.victim_policy.outputs", |m| {
                m.networks[NetworkId::VictimPolicy].outputs.clear()
            }),
            ("networks.victim_policy.outputs", |m| {
                m.networks[NetworkId::VictimPolicy] = spec("vp.onnx", &["obs"], &["a", "b", "c"])
            }),
            ("networks.dynamics.outputs[1]", |m| {
                m.networks[NetworkId::Dynamics].outputs[1] = "dobs_att".into()
            }),
        ];
        for (want, corrupt) in cases {
            let mut m = manifest();
            corrupt(&mut m);
            assert_eq!(field_of(&m), want);
        }
    }

    #[test]
    fn schema_version_is_checked_first() {
        let f = Path::new("b/bundle.json");
        let v2 = r#"{"schema_version": 2, "something": "new"}"#;
        let e = Manifest::from_json(v2, f).unwrap_err();
        let msg = e.to_string();
        assert!(
            matches!(&e, Error::Manifest { field, .. } if field == "schema_version"),
            "{msg}"
        );
        assert!(
            msg.contains("unsupported schema version 2") && msg.contains("b/bundle.json"),
            "{msg}"
        );
        let none = r#"{"game": "x"}"#;
        assert!(
            Manifest::from_json(none, f)
                .unwrap_err()
                .to_string()
                .contains("schema_version")
        );
        let string = r#"{"schema_version": "1"}"#;
        assert!(
            Manifest::from_json(string, f)
                .unwrap_err()
                .to_string()
                .contains("unsupported schema version \"1\"")
        );
    }

    #[test]
    fn parse_errors_carry_line_and_column() {
        let f = Path::new("b/bundle.json");
        let text = manifest()
            .to_json()
            .replacen("\"game\": \"test\"", "\"game\": 7", 1);
        let msg = Manifest::from_json(&text, f).unwrap_err().to_string();
        assert!(
            msg.contains("b/bundle.json") && msg.contains("line 3 column"),
            "{msg}"
        );
        let typo =
            manifest()
                .to_json()
                .replacen("\"attacker_self_block\"", "\"attacker_self_blocks\"", 1);
        let msg = Manifest::from_json(&typo, f).unwrap_err().to_string();
        assert!(
            msg.contains("unknown field `attacker_self_blocks`"),
            "{msg}"
        );
        let msg = Manifest::from_json("{\"schema_version\": 1,", f)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("line 1 column"), "{msg}");
    }

    #[test]
    fn optional_settings_default() {
        let mut v: serde_json::Value = serde_json::from_str(&manifest().to_json()).unwrap();
        v["method"] = serde_json::json!({"name": "ppo"});
        v["agents"]["victim"]
            .as_object_mut()
            .unwrap()
            .remove("log_std");
        let m = Manifest::from_json(&v.to_string(), Path::new("x")).unwrap();
        assert_eq!(m.method.settings, MethodSettings::default());
        assert_eq!(m.agents.victim.log_std, None);
    }

    #[test]
    fn sha256_matches_known_vector() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
