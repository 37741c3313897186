//! `bundle`: a bundle from a user's own files — their policies and values
//! as ONNX (any exporter whose ops the runtime supports, `torch.onnx.export`
//! among them), a dynamics model and optionally a Robust Sarsa critic
//! trained on their logged play (`dynamics --transitions`, `rs
//! --transitions`), and that log, whose held-out episodes calibrate the
//! detector. No game of ours is involved.
//!
//! The user's ONNX files are copied byte for byte; their port names and
//! sizes are read from the files and checked against each other and the
//! log before anything is written. The bundle is written beside `out`,
//! opened with [`dmat::Bundle::open`] and a runtime, and only then moved
//! into place, so a refusal or a failure leaves nothing behind.

use std::path::{Path, PathBuf};

use dmat::bundle::manifest::{
    AgentSpec, Agents, Detector, Manifest, Method, MethodSettings, NetworkId, NetworkSpec,
    SCHEMA_VERSION, sha256_hex,
};
use dmat::bundle::{Networks, file_name, real_inputs};
use dmat::onnx::mlp;
use dmat::onnx::proto::{DeclaredDim, ModelProto, decode_model};
use serde::Deserialize;

use crate::calibrate::{self, CleanEpisode};
use crate::error::{Result, TrainError};
use crate::norm::{MIN_STD, RunningNorm};
use crate::transitions::{Transitions, block_columns, file_sha256, heldout_episodes};

/// What `dmat-train bundle` assembles.
#[derive(Clone, Debug)]
pub struct AssembleOptions {
    /// The manifest's game id (free text naming your simulator).
    pub game: String,
    /// The manifest's method name (how the victim was trained).
    pub method: String,
    pub attacker_policy: PathBuf,
    pub attacker_value: PathBuf,
    pub victim_policy: PathBuf,
    pub victim_value: PathBuf,
    /// A dynamics run trained on `transitions` (`dynamics --transitions`).
    pub dynamics: PathBuf,
    /// A Robust Sarsa run of `victim_policy` (`rs --transitions`).
    pub rs: Option<PathBuf>,
    /// The log the dynamics model was trained on: its held-out episodes
    /// calibrate the detector, its std is the default `obs_scale`.
    pub transitions: PathBuf,
    pub opponent_block: Vec<[usize; 2]>,
    pub attacker_self_block: Option<Vec<[usize; 2]>>,
    /// A JSON file `{"attacker": [...], "victim": [...]}` of per-dimension
    /// scales; `None`: the log's standard deviations.
    pub obs_scale: Option<PathBuf>,
    /// Per agent (attacker, victim): the policy's log-std, one value or one
    /// per action dimension; `None`: the policy's second output, if it has
    /// one (checked not to depend on the state).
    pub log_std: [Option<Vec<f32>>; 2],
    /// Per agent: `(low, high)` of every action dimension, or one pair for all.
    pub act_bounds: [Vec<[f32; 2]>; 2],
    /// The detector's threshold is this quantile of the held-out clean
    /// residuals (its false-positive rate there is about 1 − q).
    pub quantile: f64,
    pub out: PathBuf,
    /// Source revision recorded in the manifest.
    pub commit: Option<String>,
}

/// What was assembled, for the command's report.
#[derive(Clone, Debug)]
pub struct Assembled {
    pub manifest: Manifest,
    /// One-step residuals measured on the held-out episodes, and how many
    /// the threshold flags (the calibrated rate).
    pub residuals: usize,
    pub flagged: usize,
}

/// One of the user's ONNX files, decoded, with what the bundle needs.
struct UserNet {
    path: PathBuf,
    bytes: Vec<u8>,
    inputs: Vec<String>,
    outputs: Vec<String>,
    /// The last declared dimension of the first input and of each output.
    in_dim: Option<usize>,
    out_dims: Vec<Option<usize>>,
}

fn last_dim(v: &dmat::onnx::proto::ValueInfoProto) -> Option<usize> {
    match v.declared_shape()?.last()? {
        DeclaredDim::Fixed(n) if *n > 0 => Some(*n as usize),
        _ => None,
    }
}

impl UserNet {
    fn read(path: &Path, what: &str) -> Result<UserNet> {
        let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
        let model: ModelProto = decode_model(&bytes).map_err(|e| {
            TrainError::invalid(what, format!("{}: not an ONNX model ({e})", path.display()))
        })?;
        let graph = model.graph.as_ref().ok_or_else(|| {
            TrainError::invalid(what, format!("{}: the model has no graph", path.display()))
        })?;
        let ins: Vec<_> = real_inputs(graph).collect();
        Ok(UserNet {
            path: path.to_path_buf(),
            inputs: ins.iter().map(|v| v.name.clone()).collect(),
            outputs: graph.output.iter().map(|v| v.name.clone()).collect(),
            in_dim: ins.first().and_then(|v| last_dim(v)),
            out_dims: graph.output.iter().map(last_dim).collect(),
            bytes,
        })
    }

    /// Checks one input of `obs` columns and `outs` outputs (counts allowed)
    /// whose first is `out0` wide.
    fn expect(
        &self,
        what: &str,
        obs: (usize, &str),
        outs: &[usize],
        out0: (usize, &str),
    ) -> Result<()> {
        let file = self.path.display();
        if self.inputs.len() != 1 {
            return Err(TrainError::invalid(
                what,
                format!(
                    "{file}: takes {} inputs {:?}; a policy or value takes the observation alone",
                    self.inputs.len(),
                    self.inputs
                ),
            ));
        }
        if !outs.contains(&self.outputs.len()) {
            return Err(TrainError::invalid(
                what,
                format!(
                    "{file}: has {} outputs {:?}, expected {}",
                    self.outputs.len(),
                    self.outputs,
                    outs.iter()
                        .map(|n| n.to_string())
                        .collect::<Vec<_>>()
                        .join(" or ")
                ),
            ));
        }
        for (got, (want, of), port) in [
            (self.in_dim, obs, "input"),
            (self.out_dims.first().copied().flatten(), out0, "output"),
        ] {
            if got.is_some_and(|g| g != want) {
                return Err(TrainError::invalid(
                    what,
                    format!(
                        "{file}: its {port} is {} wide, the transitions' {of} has {want}",
                        got.unwrap_or(0)
                    ),
                ));
            }
        }
        Ok(())
    }

    fn spec(&self, id: NetworkId) -> NetworkSpec {
        NetworkSpec {
            file: file_name(id),
            sha256: sha256_hex(&self.bytes),
            inputs: self.inputs.clone(),
            outputs: self.outputs.clone(),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScaleFile {
    attacker: Vec<f32>,
    victim: Vec<f32>,
}

/// Per-dimension values from one value for all or one per dimension.
fn per_dim(v: &[f32], n: usize, what: &str) -> Result<Vec<f32>> {
    match v.len() {
        1 => Ok(vec![v[0]; n]),
        k if k == n => Ok(v.to_vec()),
        k => Err(TrainError::invalid(
            what,
            format!("{k} values; give one, or one per action dimension ({n})"),
        )),
    }
}

/// The policy's log-std: given, or its second output at two logged states
/// (refused when they differ: the runtime's MAD needs a state-independent σ).
fn log_std_of(
    given: Option<&[f32]>,
    net: &UserNet,
    obs: &ndarray::Array2<f32>,
    act: usize,
    what: &str,
) -> Result<Option<Vec<f32>>> {
    if let Some(v) = given {
        let v = per_dim(v, act, what)?;
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            return Err(TrainError::invalid(what, format!("{x} is not finite")));
        }
        return Ok(Some(v));
    }
    if net.outputs.len() < 2 {
        return Ok(None);
    }
    let mut s = dmat::session::Net::from_bytes(&net.bytes, &net.path.display().to_string(), 1)?;
    let rows = [0, obs.nrows() - 1];
    let mut got: Vec<Vec<f32>> = Vec::new();
    for r in rows {
        let x = obs.slice(ndarray::s![r..r + 1, ..]).to_owned().into_dyn();
        let out = s.run(&[x.view()])?;
        let ls: Vec<f32> = out
            .get(1)
            .map(|a| a.iter().copied().collect())
            .unwrap_or_default();
        if ls.len() != act {
            return Err(TrainError::invalid(
                what,
                format!(
                    "{}: its second output `{}` has {} values, not one per action ({act})",
                    net.path.display(),
                    net.outputs[1],
                    ls.len()
                ),
            ));
        }
        got.push(ls);
    }
    if got[0] != got[1] {
        return Err(TrainError::invalid(
            what,
            format!(
                "{}: its log-std output differs between logged states (rows 0 and {}); \
                 give the log-std instead",
                net.path.display(),
                rows[1]
            ),
        ));
    }
    Ok(got.pop())
}

fn bounds(b: &[[f32; 2]], n: usize, what: &str) -> Result<(Vec<f32>, Vec<f32>)> {
    let b: Vec<[f32; 2]> = match b.len() {
        1 => vec![b[0]; n],
        k if k == n => b.to_vec(),
        k => {
            return Err(TrainError::invalid(
                what,
                format!("{k} ranges; give one, or one per action dimension ({n})"),
            ));
        }
    };
    if let Some((i, r)) = b
        .iter()
        .enumerate()
        .find(|(_, r)| !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]))
    {
        return Err(TrainError::invalid(
            what,
            format!("dimension {i}: {}:{} is not a range low:high", r[0], r[1]),
        ));
    }
    Ok((
        b.iter().map(|r| r[0]).collect(),
        b.iter().map(|r| r[1]).collect(),
    ))
}

/// Refuses an `out` that exists, is not a bundle and is not empty.
pub fn check_out(out: &Path) -> Result<()> {
    if out.exists() && !out.join(dmat::bundle::manifest::MANIFEST_FILE).exists() {
        let empty = std::fs::read_dir(out)
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !empty {
            return Err(TrainError::invalid(
                "--out",
                format!(
                    "{} exists and is not a bundle: not overwriting it",
                    out.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Assembles, calibrates, checks and writes the bundle.
pub fn assemble(o: &AssembleOptions) -> Result<Assembled> {
    if !(o.quantile > 0.0 && o.quantile < 1.0) {
        return Err(TrainError::invalid(
            "--quantile",
            "must lie strictly between 0 and 1",
        ));
    }
    if o.game.trim().is_empty() {
        return Err(TrainError::invalid("--game", "must name your simulator"));
    }
    check_out(&o.out)?;
    let t = Transitions::read(&o.transitions)?;
    let [oa, ov, aa, av] = t.sizes();
    let (dyn_state, dyn_net) = (
        crate::runs::dynamics::read_dynamics_state(&o.dynamics)?,
        crate::runs::dynamics::load(&o.dynamics)?,
    );
    let play = dyn_state.settings.transitions.as_ref().ok_or_else(|| {
        TrainError::invalid(
            "--dynamics",
            format!(
                "{} was trained on a game's play, not on a transitions file",
                o.dynamics.display()
            ),
        )
    })?;
    let log_sha = file_sha256(&o.transitions)?;
    if play.sha256 != log_sha {
        return Err(TrainError::invalid(
            "--transitions",
            format!(
                "{} is not the log the dynamics model in {} was trained on (sha256 {} there, {} here): \
                 the detector calibrates on that log's held-out episodes",
                o.transitions.display(),
                o.dynamics.display(),
                &play.sha256[..12],
                &log_sha[..12]
            ),
        ));
    }
    if dyn_net.sizes != [oa, ov, aa, av] {
        return Err(TrainError::invalid(
            "--dynamics",
            format!(
                "sized {:?}, the transitions {:?}",
                dyn_net.sizes,
                [oa, ov, aa, av]
            ),
        ));
    }
    block_columns(&o.opponent_block, ov, "--opponent-block")?;
    if let Some(sb) = &o.attacker_self_block {
        let own = block_columns(sb, oa, "--attacker-self-block")?;
        let opp: usize = o.opponent_block.iter().map(|r| r[1] - r[0]).sum();
        if own.len() != opp {
            return Err(TrainError::invalid(
                "--attacker-self-block",
                format!(
                    "covers {} entries, --opponent-block {opp}: they name the same quantities, \
                     element for element",
                    own.len()
                ),
            ));
        }
    }
    let nets = [
        UserNet::read(&o.attacker_policy, "--attacker-policy")?,
        UserNet::read(&o.attacker_value, "--attacker-value")?,
        UserNet::read(&o.victim_policy, "--victim-policy")?,
        UserNet::read(&o.victim_value, "--victim-value")?,
    ];
    nets[0].expect(
        "--attacker-policy",
        (oa, "obs_att"),
        &[1, 2],
        (aa, "act_att"),
    )?;
    nets[1].expect("--attacker-value", (oa, "obs_att"), &[1], (1, "value"))?;
    nets[2].expect("--victim-policy", (ov, "obs_vic"), &[1, 2], (av, "act_vic"))?;
    nets[3].expect("--victim-value", (ov, "obs_vic"), &[1], (1, "value"))?;
    let rs = match &o.rs {
        Some(dir) => {
            let (st, critic) = crate::runs::rs_logged::load(dir)?;
            let want = sha256_hex(&nets[2].bytes);
            if st.settings.victim_policy_sha256 != want {
                return Err(TrainError::invalid(
                    "--rs",
                    format!(
                        "the critic in {} was trained for the policy {} (sha256 {}), not {} ({})",
                        dir.display(),
                        st.settings.victim_policy.display(),
                        &st.settings.victim_policy_sha256[..12],
                        o.victim_policy.display(),
                        &want[..12]
                    ),
                ));
            }
            if st.sizes != [ov, av] {
                return Err(TrainError::invalid(
                    "--rs",
                    format!("a critic of {:?}, the victim is {:?}", st.sizes, [ov, av]),
                ));
            }
            Some((st, critic.to_mlp()?))
        }
        None => None,
    };
    let scale = match &o.obs_scale {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| TrainError::io(p, e))?;
            let f: ScaleFile = serde_json::from_str(&text)
                .map_err(|e| TrainError::invalid("--obs-scale", format!("{}: {e}", p.display())))?;
            for (side, v, n) in [("attacker", &f.attacker, oa), ("victim", &f.victim, ov)] {
                if v.len() != n {
                    return Err(TrainError::invalid(
                        "--obs-scale",
                        format!(
                            "{}: {side} has {} values, its observation {n}",
                            p.display(),
                            v.len()
                        ),
                    ));
                }
                if let Some((i, x)) = v
                    .iter()
                    .enumerate()
                    .find(|(_, x)| !(x.is_finite() && **x > 0.0))
                {
                    return Err(TrainError::invalid(
                        "--obs-scale",
                        format!(
                            "{}: {side}[{i}] = {x} is not a positive finite scale",
                            p.display()
                        ),
                    ));
                }
            }
            [f.attacker, f.victim]
        }
        None => [0, 1].map(|a| {
            let mut n = RunningNorm::new(t.obs[a].ncols());
            n.update(&t.obs[a].iter().copied().collect::<Vec<f32>>());
            n.std().iter().map(|&s| s.max(MIN_STD) as f32).collect()
        }),
    };
    let log_std = [
        log_std_of(
            o.log_std[0].as_deref(),
            &nets[0],
            &t.obs[0],
            aa,
            "--attacker-log-std",
        )?,
        log_std_of(
            o.log_std[1].as_deref(),
            &nets[2],
            &t.obs[1],
            av,
            "--victim-log-std",
        )?,
    ];
    let [att_bounds, vic_bounds] = [
        bounds(&o.act_bounds[0], aa, "--attacker-act-bounds")?,
        bounds(&o.act_bounds[1], av, "--victim-act-bounds")?,
    ];
    let [s_att, s_vic] = scale;
    let [ls_att, ls_vic] = log_std;
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION,
        game: o.game.clone(),
        method: Method {
            name: o.method.clone(),
            settings: MethodSettings {
                commit: o.commit.clone(),
                ..MethodSettings::default()
            },
        },
        agents: Agents {
            attacker: AgentSpec {
                obs_dim: oa,
                act_dim: aa,
                act_low: att_bounds.0,
                act_high: att_bounds.1,
                obs_scale: s_att,
                log_std: ls_att,
                obs_mean: None,
            },
            victim: AgentSpec {
                obs_dim: ov,
                act_dim: av,
                act_low: vic_bounds.0,
                act_high: vic_bounds.1,
                obs_scale: s_vic,
                log_std: ls_vic,
                obs_mean: None,
            },
        },
        opponent_block: o.opponent_block.clone(),
        attacker_self_block: o.attacker_self_block.clone(),
        starts: None,
        networks: Networks::new(),
        detector: Detector {
            residual_threshold: 1.0,
            chained_residual_thresholds: None,
            latch_steps: None,
        },
    };
    // The dynamics run's held-out episodes: data its model did not fit.
    let held = heldout_episodes(
        t.episodes().len(),
        play.heldout_fraction,
        dmat_games::episode_seed(dyn_state.settings.seed, 3, 21),
        &o.transitions,
    )?;
    let steps: Vec<_> = t
        .to_steps()
        .into_iter()
        .filter(|s| held[s.episode])
        .collect();
    let episodes = CleanEpisode::from_transitions(&steps);
    let runtime = dmat::RuntimeOptions::default();
    let mut report = None;
    let written = crate::checkpoint::replace_dir(&o.out, |dir| {
        let mut m = manifest.clone();
        for (id, net) in [
            (NetworkId::AttackerPolicy, &nets[0]),
            (NetworkId::AttackerValue, &nets[1]),
            (NetworkId::VictimPolicy, &nets[2]),
            (NetworkId::VictimValue, &nets[3]),
        ] {
            let p = dir.join(file_name(id));
            std::fs::write(&p, &net.bytes).map_err(|e| TrainError::io(&p, e))?;
            m.networks.set(id, Some(net.spec(id)));
        }
        let dynamics = mlp::dynamics_model(&dyn_net.to_mlp()?, oa, ov, aa, av);
        m.networks.set(
            NetworkId::Dynamics,
            Some(NetworkSpec::write_model(
                dir,
                &file_name(NetworkId::Dynamics),
                &dynamics,
            )?),
        );
        if let Some((_, q)) = &rs {
            let model = mlp::q_model(q, ov, av);
            m.networks.set(
                NetworkId::RsQ,
                Some(NetworkSpec::write_model(
                    dir,
                    &file_name(NetworkId::RsQ),
                    &model,
                )?),
            );
        }
        m.write(dir)?;
        let mut rt = dmat::Runtime::open(dir, &runtime)?;
        let one = calibrate::chained_residuals(&mut rt, &episodes, 1, |_, _| true)?;
        let residuals = one.into_iter().next().unwrap_or_default();
        let threshold = calibrate::quantile(&residuals, o.quantile)
            .ok_or_else(|| {
                TrainError::invalid(
                    "calibration",
                    "no residual was measured: the held-out episodes are all one step long",
                )
            })?
            .max(1e-6);
        m.detector.residual_threshold = threshold;
        m.write(dir)?;
        drop(rt);
        let chained = calibrate::calibrate(dir, &runtime, &episodes, o.quantile)?;
        let m = dmat::Bundle::open(dir)?.manifest;
        let flagged = residuals.iter().filter(|&&r| r > threshold).count();
        let inputs = |p: &Path| -> Result<serde_json::Value> {
            Ok(serde_json::json!({"file": p, "sha256": file_sha256(p)?}))
        };
        let provenance = serde_json::json!({
            "method": o.method,
            "game": o.game,
            "commit": o.commit,
            "assembled_by": "dmat-train bundle",
            "inputs": {
                "attacker_policy": inputs(&o.attacker_policy)?,
                "attacker_value": inputs(&o.attacker_value)?,
                "victim_policy": inputs(&o.victim_policy)?,
                "victim_value": inputs(&o.victim_value)?,
                "transitions": inputs(&o.transitions)?,
                "obs_scale": o.obs_scale.as_deref().map(inputs).transpose()?,
            },
            "obs_scale": if o.obs_scale.is_some() { "the file" } else { "the transitions' standard deviations" },
            "dynamics": {
                "run": o.dynamics,
                "settings": dyn_state.settings,
                "epochs": dyn_state.epoch,
                "seconds": dyn_state.seconds,
            },
            "rs": rs.as_ref().map(|(st, _)| serde_json::json!({
                "run": o.rs,
                "settings": st.settings,
                "iterations": st.iteration,
                "seconds": st.seconds,
                "policy_gap": st.policy_gap,
            })),
            "calibration": {
                "on": "the dynamics run's held-out episodes of the transitions",
                "episodes": episodes.len(),
                "quantile": o.quantile,
                "residuals": residuals.len(),
                "threshold": threshold,
                "flagged": flagged,
                "chained": chained,
            },
        });
        let p = dir.join("provenance.json");
        let mut text = serde_json::to_string_pretty(&provenance)
            .map_err(|e| TrainError::invalid("provenance", e.to_string()))?;
        text.push('\n');
        std::fs::write(&p, text).map_err(|e| TrainError::io(&p, e))?;
        // The bundle as a user opens it, every network through the runtime.
        let mut rt = dmat::Runtime::open(dir, &runtime)?;
        let x = t.obs[1].slice(ndarray::s![0..1, ..]).to_owned();
        rt.mean(dmat::Agent::Victim, x.view())?;
        report = Some(Assembled {
            manifest: m,
            residuals: residuals.len(),
            flagged,
        });
        Ok(())
    });
    written?;
    Ok(report.expect("written"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_dimension_values_and_bounds_by_hand() {
        assert_eq!(per_dim(&[0.5], 3, "x").unwrap(), vec![0.5; 3]);
        assert_eq!(per_dim(&[1.0, 2.0], 2, "x").unwrap(), vec![1.0, 2.0]);
        let e = per_dim(&[1.0, 2.0], 3, "--victim-log-std")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "--victim-log-std: 2 values; give one, or one per action dimension (3)"
        );
        assert_eq!(
            bounds(&[[-1.0, 1.0]], 2, "b").unwrap(),
            (vec![-1.0, -1.0], vec![1.0, 1.0])
        );
        let e = bounds(&[[1.0, -1.0]], 2, "--attacker-act-bounds")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("dimension 0: 1:-1 is not a range low:high"),
            "{e}"
        );
    }
}
