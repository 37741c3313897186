//! `rs`: the Robust Sarsa critic Q_rs(s_v, a_v) of a fixed victim, for the
//! RS attack (Zhang et al. 2020): SARSA's TD loss on the victim's own
//! rollouts against the fixed attacker, plus a robustness term that keeps Q
//! flat over a small box of actions (its interval bounds, through the
//! network in libtorch), so the attack's search for low-Q actions is not
//! led by the critic's noise.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use dmat::onnx::mlp::{Mlp, ObsNorm};
use dmat_games::{Game, episode_seed};

use crate::adam::Adam;
use crate::agent::{AgentNets, HIDDEN};
use crate::backend::RunBackend;
use crate::checkpoint::{self, append_log, replace_dir, truncate_log};
use crate::error::{Result, TrainError};
use crate::export::{rollout_runtime, still_dynamics};
use crate::mlp::{TorchMlp, matrix};
use crate::norm::CLIP;
use crate::rollout::{self, RolloutConfig};

/// What fixes a Robust Sarsa run's numbers (only the iterations may grow).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RsSettings {
    /// A self-play run (its victim) or a hardening run (its hardened victim).
    pub victim: PathBuf,
    pub seed: u64,
    pub episodes: usize,
    pub max_steps: usize,
    pub gamma: f64,
    pub lr: f64,
    pub epochs: usize,
    pub minibatch: usize,
    /// Half-width of the action box of the robustness term.
    pub action_eps: f32,
    /// Weight of the robustness term.
    pub robust_weight: f64,
    pub dense_weight: f64,
    pub sparse_scale: f64,
    /// How the dense reward is composed (see [`crate::rollout::Shaping`]).
    pub shaping: crate::rollout::Shaping,
}

impl RsSettings {
    pub fn new(victim: &Path, seed: u64) -> RsSettings {
        RsSettings {
            victim: victim.to_path_buf(),
            seed,
            episodes: 16,
            max_steps: dmat_games::MAX_STEPS,
            gamma: 0.99,
            lr: 3e-4,
            epochs: 4,
            minibatch: 256,
            action_eps: 0.05,
            robust_weight: 0.1,
            dense_weight: 0.0,
            shaping: crate::rollout::Shaping::GAME,
            sparse_scale: 0.01,
        }
    }

    pub fn validate(&self) -> Result<()> {
        for (what, v) in [
            ("--episodes", self.episodes),
            ("--max-steps", self.max_steps),
            ("--epochs", self.epochs),
            ("--minibatch", self.minibatch),
        ] {
            if v == 0 {
                return Err(TrainError::invalid(what, "must be at least 1"));
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(TrainError::invalid("--lr", "must be a finite number > 0"));
        }
        if !(self.action_eps.is_finite() && self.action_eps >= 0.0) {
            return Err(TrainError::invalid(
                "--action-eps",
                "must be a finite number >= 0",
            ));
        }
        Ok(())
    }
}

/// The critic with its input statistics (the victim's, then raw actions).
#[derive(Debug)]
pub struct RsCritic {
    pub vs: VarStore,
    pub net: TorchMlp,
    pub norm: ObsNorm,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl RsCritic {
    pub fn new(victim: &AgentNets, seed: u64) -> RsCritic {
        tch::manual_seed(seed as i64);
        let vs = VarStore::new(Device::Cpu);
        let (o, a) = (victim.obs_dim, victim.act_dim);
        let net = TorchMlp::new(
            &(vs.root() / "rs_q"),
            &[o + a, HIDDEN[0], HIDDEN[1], 1],
            1.0,
        );
        let v = victim.norm.to_obs_norm();
        let norm = ObsNorm {
            mean: v
                .mean
                .iter()
                .copied()
                .chain(std::iter::repeat_n(0.0, a))
                .collect(),
            std: v
                .std
                .iter()
                .copied()
                .chain(std::iter::repeat_n(1.0, a))
                .collect(),
            clip: CLIP,
        };
        RsCritic {
            vs,
            net,
            norm,
            obs_dim: o,
            act_dim: a,
        }
    }

    fn normalise(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let x = Tensor::cat(&[obs, act], 1);
        let c = f64::from(self.norm.clip);
        ((x - Tensor::from_slice(&self.norm.mean)) / Tensor::from_slice(&self.norm.std))
            .clamp(-c, c)
    }

    /// Q `[N]` of raw observations and actions.
    pub fn q(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        self.net.forward(&self.normalise(obs, act)).squeeze_dim(1)
    }

    /// Bounds of Q over actions in `[act − eps, act + eps]`.
    pub fn q_bounds(&self, obs: &Tensor, act: &Tensor, eps: f64) -> (Tensor, Tensor) {
        let lo = self.normalise(obs, &(act - eps));
        let hi = self.normalise(obs, &(act + eps));
        let (l, h) = self.net.bounds(&lo, &hi);
        (l.squeeze_dim(1), h.squeeze_dim(1))
    }

    pub fn to_mlp(&self) -> Result<Mlp> {
        self.net.to_mlp(Some(self.norm.clone()))
    }
}

/// What the checkpoint remembers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RsState {
    pub kind: String,
    pub settings: RsSettings,
    pub iteration: usize,
    pub env_steps: u64,
    pub seconds: f64,
    /// [`AgentNets::fingerprint`] of the victim the critic was trained for
    /// (absent in checkpoints written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub victim_sha256: Option<String>,
    /// The executor every rollout of this run ran on ([`RunBackend`]);
    /// absent (ONNX Runtime) in states written before it was recorded.
    #[serde(default = "RunBackend::legacy")]
    pub backend: RunBackend,
}

impl RsState {
    /// Refuses a critic whose victim has changed since (trained on in its
    /// run): its Q would be the value of a policy no longer there.
    pub fn check_victim(&self, victim: &AgentNets, ckpt: &Path) -> Result<()> {
        match &self.victim_sha256 {
            Some(want) if *want != victim.fingerprint()? => Err(TrainError::checkpoint(
                ckpt,
                format!(
                    "this critic was trained for an earlier state of the victim in {} \
                     (it has trained on since): train the critic again in a new folder",
                    self.settings.victim.display()
                ),
            )),
            _ => Ok(()),
        }
    }
}

pub const LOG_HEADER: &str = "iteration,env_steps,td_loss,robust_loss,mean_q,mean_target";

/// One CSV row per iteration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RsLog {
    pub iteration: usize,
    pub env_steps: u64,
    pub td_loss: f64,
    pub robust_loss: f64,
    pub mean_q: f64,
    pub mean_target: f64,
}

/// Runs (or resumes) Robust Sarsa in `out` up to `iterations` iterations;
/// rollouts on `Backend::Auto` ([`run_on`]).
pub fn run(
    settings: &RsSettings,
    iterations: usize,
    out: &Path,
    quiet: bool,
) -> Result<Vec<RsLog>> {
    run_on(settings, iterations, out, quiet, dmat::Backend::Auto)
}

/// [`run`] with the executor asked for: a new run records what `backend`
/// resolves to at its batch of `episodes`; a resumed run keeps its
/// recorded one and refuses an explicit other ([`RunBackend::choose`]).
pub fn run_on(
    settings: &RsSettings,
    iterations: usize,
    out: &Path,
    quiet: bool,
    backend: dmat::Backend,
) -> Result<Vec<RsLog>> {
    settings.validate()?;
    let crate::harden::Pair {
        game: id,
        attacker,
        victim,
        ..
    } = crate::harden::load_pair(&settings.victim)?;
    let game = Game::new(id)?;
    let critic = RsCritic::new(&victim, episode_seed(settings.seed, 0, 41));
    let mut params: Vec<(String, Tensor)> = critic.vs.variables().into_iter().collect();
    params.sort_by(|a, b| a.0.cmp(&b.0));
    let mut adam = Adam::new(&params, settings.lr);
    let ckpt = out.join("checkpoint");
    let mut critic = critic;
    let resumed = checkpoint::resume(out, "rs", |s: &RsState| s.settings == *settings)?;
    let backend = RunBackend::choose(
        backend,
        resumed.as_ref().map(|s| s.backend),
        settings.episodes,
        &ckpt,
    )?;
    let mut state = match resumed {
        Some(s) => {
            critic
                .vs
                .load(ckpt.join("rs_q.ot"))
                .map_err(|e| TrainError::checkpoint(&ckpt, format!("cannot load weights: {e}")))?;
            adam.load(&ckpt.join("rs_q.adam"))?;
            s.check_victim(&victim, &ckpt)?;
            s
        }
        None => RsState {
            kind: "rs".into(),
            settings: settings.clone(),
            iteration: 0,
            env_steps: 0,
            seconds: 0.0,
            victim_sha256: Some(victim.fingerprint()?),
            backend,
        },
    };
    truncate_log(&out.join("log.csv"), state.iteration, LOG_HEADER)?;
    let mut rt = rollout_runtime(
        &out.join("rollout"),
        id,
        &attacker,
        &victim,
        still_dynamics(&game),
        backend,
    )?;
    let ls = [attacker.log_std_vec()?, victim.log_std_vec()?];
    let bar = crate::progress::bar(quiet, "rs", "it", iterations, state.iteration);
    let (o, a) = (victim.obs_dim, victim.act_dim);
    let mut logs = Vec::new();
    while state.iteration < iterations {
        let start = Instant::now();
        let it_seed = episode_seed(settings.seed, state.iteration, 43);
        let cfg = RolloutConfig {
            episodes: settings.episodes,
            max_steps: settings.max_steps,
            dense_weight: settings.dense_weight,
            shaping: settings.shaping,
            sparse_scale: settings.sparse_scale,
            seed: it_seed,
            stochastic: [false, true],
            learn: [false, true],
            attack: None,
            record_transitions: false,
            record_residuals: false,
            adv_probe: None,
        };
        let r = rollout::play(id, &mut rt, [&ls[0], &ls[1]], &cfg)?;
        // SARSA tuples (s, a, r, s', a', done); a cut episode's last step has no a' and is left out.
        let (mut s0, mut a0, mut rew, mut s1, mut a1, mut done) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for seg in &r.segments[1] {
            let t_max = seg.len();
            for t in 0..t_max {
                let last = t + 1 == t_max;
                if last && !seg.terminal {
                    continue;
                }
                s0.extend_from_slice(&seg.obs[t * o..(t + 1) * o]);
                a0.extend_from_slice(&seg.act[t * a..(t + 1) * a]);
                rew.push(seg.rew[t]);
                if last {
                    s1.extend_from_slice(&seg.obs[t * o..(t + 1) * o]);
                    a1.extend_from_slice(&seg.act[t * a..(t + 1) * a]);
                    done.push(1.0f32);
                } else {
                    s1.extend_from_slice(&seg.obs[(t + 1) * o..(t + 2) * o]);
                    a1.extend_from_slice(&seg.act[(t + 1) * a..(t + 2) * a]);
                    done.push(0.0);
                }
            }
        }
        let n = rew.len();
        let (s0, a0, s1, a1) = (
            matrix(&s0, o),
            matrix(&a0, a),
            matrix(&s1, o),
            matrix(&a1, a),
        );
        let (rew, done) = (Tensor::from_slice(&rew), Tensor::from_slice(&done));
        let target: Tensor =
            tch::no_grad(|| &rew + (1.0 - &done) * critic.q(&s1, &a1) * settings.gamma);
        let mut rng = ChaCha8Rng::seed_from_u64(it_seed);
        let mut idx: Vec<i64> = (0..n as i64).collect();
        let (mut td_sum, mut rob_sum, mut count) = (0.0, 0.0, 0.0);
        for _ in 0..settings.epochs {
            idx.shuffle(&mut rng);
            for chunk in idx.chunks(settings.minibatch) {
                let sel = Tensor::from_slice(chunk);
                let (s, u) = (s0.index_select(0, &sel), a0.index_select(0, &sel));
                let q = critic.q(&s, &u);
                let td = (&q - target.index_select(0, &sel))
                    .pow_tensor_scalar(2)
                    .mean(Kind::Float);
                let (lo, hi) = critic.q_bounds(&s, &u, f64::from(settings.action_eps));
                let rob = (&hi - &q)
                    .pow_tensor_scalar(2)
                    .maximum(&(&q - &lo).pow_tensor_scalar(2))
                    .mean(Kind::Float);
                let loss = &td + &rob * settings.robust_weight;
                Adam::zero_grad(&params);
                loss.backward();
                adam.step(&params);
                td_sum += td.double_value(&[]);
                rob_sum += rob.double_value(&[]);
                count += 1.0;
            }
        }
        state.iteration += 1;
        state.env_steps += r.env_steps as u64;
        state.seconds += start.elapsed().as_secs_f64();
        let log = RsLog {
            iteration: state.iteration,
            env_steps: state.env_steps,
            td_loss: td_sum / f64::max(count, 1.0),
            robust_loss: rob_sum / f64::max(count, 1.0),
            mean_q: tch::no_grad(|| critic.q(&s0, &a0).mean(Kind::Float).double_value(&[])),
            mean_target: target.mean(Kind::Float).double_value(&[]),
        };
        replace_dir(&ckpt, |d| {
            critic.vs.save(d.join("rs_q.ot"))?;
            adam.save(&d.join("rs_q.adam"))?;
            checkpoint::write_state(d, &state)
        })?;
        append_log(
            &out.join("log.csv"),
            &format!(
                "{},{},{:.6},{:.6},{:.6},{:.6}",
                log.iteration,
                log.env_steps,
                log.td_loss,
                log.robust_loss,
                log.mean_q,
                log.mean_target
            ),
        )?;
        bar.set_position(state.iteration as u64);
        let secs = start.elapsed().as_secs_f64().max(1e-9);
        bar.set_message(format!(
            "{} steps | {:.1} episodes/s | TD {:.4}",
            state.env_steps,
            settings.episodes as f64 / secs,
            log.td_loss
        ));
        logs.push(log);
    }
    bar.finish_and_clear();
    Ok(logs)
}

/// The trained critic of a Robust Sarsa run, and the run folder of its victim.
pub fn load(out: &Path) -> Result<(RsState, RsCritic)> {
    let ckpt = out.join("checkpoint");
    let state: RsState = checkpoint::read_state(&ckpt, "rs")?
        .ok_or_else(|| TrainError::checkpoint(&ckpt, "no Robust Sarsa checkpoint here"))?;
    let victim = crate::harden::load_pair(&state.settings.victim)?.victim;
    state.check_victim(&victim, &ckpt)?;
    let mut critic = RsCritic::new(&victim, 0);
    critic
        .vs
        .load(ckpt.join("rs_q.ot"))
        .map_err(|e| TrainError::checkpoint(&ckpt, format!("cannot load weights: {e}")))?;
    Ok((state, critic))
}
