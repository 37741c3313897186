//! `rs`: the Robust Sarsa critic Q_rs(s_v, a_v) of a fixed victim, for the
//! RS attack (Zhang et al. 2020): SARSA's TD loss on the victim's own
//! rollouts against the fixed attacker, plus a robustness term that keeps Q
//! flat over a small box of actions (its interval bounds, through the
//! network in libtorch), so the attack's search for low-Q actions is not
//! led by the critic's noise.

use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Kind, Tensor};

use dmat_games::{Game, GameId, episode_seed};

use crate::adam::Adam;
use crate::error::{Result, TrainError};
use crate::mlp::matrix;
use crate::rollout::{self, RolloutConfig, rollout_runtime, still_dynamics};
use crate::run::{self, Progress, Step};
pub use crate::runs::rs::{RsCritic, RsSettings, RsState, load};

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
    let crate::runs::harden::Pair {
        game: id,
        attacker,
        victim,
        ..
    } = crate::runs::harden::load_pair(&settings.victim)?;
    let game = Game::new(id)?;
    let critic = RsCritic::new(&victim, episode_seed(settings.seed, 0, 41));
    let mut params: Vec<(String, Tensor)> = critic.vs.variables().into_iter().collect();
    params.sort_by(|a, b| a.0.cmp(&b.0));
    let mut adam = Adam::new(&params, settings.lr);
    let ckpt = run::checkpoint_dir(out);
    let mut critic = critic;
    let (resumed, backend) = run::resume::<RsState>(out, settings, backend, settings.episodes)?;
    let state = match resumed {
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
    run::start_log(out, state.iteration, LOG_HEADER)?;
    let rt = rollout_runtime(
        &out.join("rollout"),
        id,
        &attacker,
        &victim,
        still_dynamics(&game),
        backend,
    )?;
    let ls = [attacker.log_std_vec()?, victim.log_std_vec()?];
    let (o, a) = (victim.obs_dim, victim.act_dim);
    let mut job = RsRun {
        settings,
        iterations,
        id,
        rt,
        ls,
        critic,
        params,
        adam,
        state,
        o,
        a,
        start: Instant::now(),
    };
    run::drive(
        out,
        &mut job,
        Progress {
            quiet,
            label: "rs",
            unit: "it",
            len: iterations,
        },
        None,
    )
}

/// A Robust Sarsa run between its iterations.
struct RsRun<'a> {
    settings: &'a RsSettings,
    iterations: usize,
    id: GameId,
    rt: dmat::Runtime,
    /// Both agents' log-std.
    ls: [Vec<f32>; 2],
    critic: RsCritic,
    params: Vec<(String, Tensor)>,
    adam: Adam,
    state: RsState,
    /// The victim's observation and action sizes.
    o: usize,
    a: usize,
    /// When the last iteration began.
    start: Instant,
}

impl Step for RsRun<'_> {
    type State = RsState;
    type Row = RsLog;

    fn state(&self) -> &RsState {
        &self.state
    }

    fn finished(&self) -> bool {
        self.state.iteration >= self.iterations
    }

    fn step(&mut self) -> Result<RsLog> {
        let RsRun {
            settings,
            id,
            rt,
            ls,
            critic,
            params,
            adam,
            state,
            o,
            a,
            ..
        } = self;
        let (settings, id, o, a, critic, params) = (*settings, *id, *o, *a, &*critic, &*params);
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
        let r = rollout::play(id, rt, [&ls[0], &ls[1]], &cfg)?;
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
                Adam::zero_grad(params);
                loss.backward();
                adam.step(params);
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
        self.start = start;
        Ok(log)
    }

    fn save(&self, d: &Path) -> Result<()> {
        self.critic.vs.save(d.join("rs_q.ot"))?;
        self.adam.save(&d.join("rs_q.adam"))
    }

    fn csv(&self, log: &RsLog) -> String {
        format!(
            "{},{},{:.6},{:.6},{:.6},{:.6}",
            log.iteration, log.env_steps, log.td_loss, log.robust_loss, log.mean_q, log.mean_target
        )
    }

    fn position(&self) -> usize {
        self.state.iteration
    }

    fn message(&self, log: &RsLog) -> String {
        let secs = self.start.elapsed().as_secs_f64().max(1e-9);
        format!(
            "{} steps | {:.1} episodes/s | TD {:.4}",
            self.state.env_steps,
            self.settings.episodes as f64 / secs,
            log.td_loss
        )
    }
}
