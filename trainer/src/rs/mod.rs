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

use dmat_games::{GameId, Starts, episode_seed};

use crate::adam::Adam;
use crate::error::{Result, TrainError};
use crate::mlp::matrix;
use crate::rollout::{self, RolloutConfig, rollout_runtime, still_dynamics};
use crate::run::{self, Progress, Step};
pub use crate::runs::rs::{FlatRule, RsCritic, RsReward, RsSettings, RsState, defined_mean, load};

pub mod logged;

pub const LOG_HEADER: &str =
    "iteration,env_steps,td_loss,robust_loss,mean_q,mean_target,heldout_td,heldout_mc_r2";

/// One CSV row per iteration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RsLog {
    pub iteration: usize,
    pub env_steps: u64,
    pub td_loss: f64,
    pub robust_loss: f64,
    pub mean_q: f64,
    pub mean_target: f64,
    /// The TD loss of this iteration's fresh rollouts before the critic
    /// trained on them (the stopping rule's measure).
    pub heldout_td: f64,
    /// On the same fresh rollouts, before training: the share of the
    /// variance of the Monte Carlo discounted return that Q explains,
    /// `1 − mean((G − Q)²) / var(G)`, over the episodes that ended (a
    /// critic that knows nothing scores ≤ 0).
    pub heldout_mc_r2: f64,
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
    let pair = crate::runs::harden::load_pair(&settings.victim)?;
    // The critic learns on the starts the victim was trained on.
    let (starts, game) = (pair.starts(), pair.selfplay.settings.new_game()?);
    let crate::runs::harden::Pair {
        game: id,
        attacker,
        victim,
        ..
    } = pair;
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
            RsState {
                settings: settings.clone(),
                ..s
            }
        }
        None => RsState {
            kind: "rs".into(),
            settings: settings.clone(),
            iteration: 0,
            env_steps: 0,
            seconds: 0.0,
            victim_sha256: Some(victim.fingerprint()?),
            backend,
            heldout_td: vec![],
            heldout_mc_r2: vec![],
        },
    };
    run::start_log(out, state.iteration, LOG_HEADER)?;
    let rt = rollout_runtime(
        &out.join("rollout"),
        id,
        starts,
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
        starts,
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
    let rows = run::drive(
        out,
        &mut job,
        Progress {
            quiet,
            label: "rs",
            unit: "it",
            len: iterations,
        },
        Some(run::Curves {
            title: "Robust Sarsa critic",
            x: "iteration",
            series: &[
                ("held-out TD loss", "heldout_td", 1.0),
                ("TD loss (training)", "td_loss", 1.0),
                ("held-out MC R²", "heldout_mc_r2", 1.0),
            ],
        }),
    )?;
    if let Some(rule) = settings.stop {
        stopping_chart(out, &rule, &job.state.heldout_td, &job.state.heldout_mc_r2)?;
    }
    Ok(rows)
}

/// `stopping.png`: what the stopping rule compares, from the numbers it
/// compares (the state's), the means over its window of the last
/// iterations: of the held-out TD loss, on a log scale (it falls over
/// decades, which a linear axis beside R² flattens), and of the held-out
/// MC R² (undefined iterations left out).
fn stopping_chart(
    out: &Path,
    rule: &FlatRule,
    heldout_td: &[f64],
    heldout_mc_r2: &[Option<f64>],
) -> Result<()> {
    let w = rule.window.max(1);
    let trailing = |v: &[Option<f64>], i: usize| -> f64 {
        (i + 1 >= w)
            .then(|| defined_mean(&v[i + 1 - w..=i]))
            .flatten()
            .unwrap_or(f64::NAN)
    };
    let td: Vec<Option<f64>> = heldout_td.iter().map(|&x| Some(x)).collect();
    let r2 = heldout_mc_r2;
    let it: Vec<f64> = (1..=td.len()).map(|i| i as f64).collect();
    let td_line: Vec<f64> = (0..td.len()).map(|i| trailing(&td, i).log10()).collect();
    let r2_line: Vec<f64> = (0..r2.len()).map(|i| trailing(r2, i)).collect();
    crate::plot::lines(
        &out.join("stopping.png"),
        &format!("Robust Sarsa stopping rule: means of the last {w} iterations"),
        "iteration",
        &it,
        &[
            ("log10 held-out TD loss", td_line),
            ("held-out MC R²", r2_line),
        ],
    )?;
    Ok(())
}

/// A Robust Sarsa run between its iterations.
struct RsRun<'a> {
    settings: &'a RsSettings,
    iterations: usize,
    id: GameId,
    /// The victim's self-play run's starts.
    starts: Starts,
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
        self.state.iteration >= self.iterations || self.state.flat()
    }

    fn step(&mut self) -> Result<RsLog> {
        let RsRun {
            settings,
            id,
            starts,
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
        let (settings, id, starts, o, a, critic, params) =
            (*settings, *id, *starts, *o, *a, &*critic, &*params);
        let start = Instant::now();
        let it_seed = episode_seed(settings.seed, state.iteration, 43);
        let cfg = RolloutConfig {
            episodes: settings.episodes,
            max_steps: settings.max_steps,
            dense_weight: settings.dense_weight,
            shaping: [settings.shaping; 2],
            sparse_scale: settings.sparse_scale,
            seed: it_seed,
            starts,
            ring_max: None,
            stochastic: [false, true],
            learn: [false, true],
            attack: None,
            record_transitions: false,
            record_residuals: false,
            clean_games: 0,
            adv_probe: None,
        };
        let r = rollout::play(id, rt, [&ls[0], &ls[1]], &cfg)?;
        let tuples = Tuples::new(
            r.segments[1].iter().map(|seg| {
                let rew: Vec<f32> = (0..seg.len())
                    .map(|t| match settings.reward {
                        RsReward::Outcome => seg.rew[t],
                        // With no dense reward, a positive reward is a win.
                        RsReward::Win => seg.rew[t].max(0.0),
                    })
                    .collect();
                (&seg.obs[..], &seg.act[..], rew, seg.terminal)
            }),
            o,
            a,
            settings.gamma,
        );
        let target = tuples.targets(critic, settings.gamma);
        let (heldout_td, heldout_mc_r2) = tuples.measure(critic, &target);
        let mut rng = ChaCha8Rng::seed_from_u64(it_seed);
        let (td_loss, robust_loss) =
            tuples.fit(critic, params, adam, &target, &Fit::of(settings), &mut rng);
        let (s0, a0) = (&tuples.s0, &tuples.a0);
        state.iteration += 1;
        state.env_steps += r.env_steps as u64;
        state.seconds += start.elapsed().as_secs_f64();
        let log = RsLog {
            iteration: state.iteration,
            env_steps: state.env_steps,
            td_loss,
            robust_loss,
            mean_q: tch::no_grad(|| critic.q(s0, a0).mean(Kind::Float).double_value(&[])),
            mean_target: target.mean(Kind::Float).double_value(&[]),
            heldout_td,
            heldout_mc_r2,
        };
        state.heldout_td.push(heldout_td);
        state
            .heldout_mc_r2
            .push(heldout_mc_r2.is_finite().then_some(heldout_mc_r2));
        self.start = start;
        Ok(log)
    }

    fn save(&self, d: &Path) -> Result<()> {
        self.critic.vs.save(d.join("rs_q.ot"))?;
        self.adam.save(&d.join("rs_q.adam"))
    }

    fn csv(&self, log: &RsLog) -> String {
        log_row(log)
    }

    fn position(&self) -> usize {
        self.state.iteration
    }

    fn message(&self, log: &RsLog) -> String {
        let secs = self.start.elapsed().as_secs_f64().max(1e-9);
        format!(
            "{} steps | {:.1} episodes/s | held-out TD {:.4} | MC R² {:.2}",
            self.state.env_steps,
            self.settings.episodes as f64 / secs,
            log.heldout_td,
            log.heldout_mc_r2
        )
    }
}

/// A log.csv row ([`LOG_HEADER`]).
fn log_row(log: &RsLog) -> String {
    format!(
        "{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.4}",
        log.iteration,
        log.env_steps,
        log.td_loss,
        log.robust_loss,
        log.mean_q,
        log.mean_target,
        log.heldout_td,
        log.heldout_mc_r2
    )
}

/// How a critic fits a batch of tuples.
pub(crate) struct Fit {
    pub epochs: usize,
    pub minibatch: usize,
    pub action_eps: f32,
    pub robust_weight: f64,
}

impl Fit {
    fn of(s: &RsSettings) -> Fit {
        Fit {
            epochs: s.epochs,
            minibatch: s.minibatch,
            action_eps: s.action_eps,
            robust_weight: s.robust_weight,
        }
    }
}

/// SARSA tuples (s, a, r, s', a', done) of a victim's episodes, each with
/// the Monte Carlo discounted return from it (NaN where its episode was
/// cut). A cut episode's last step has no a' and is left out.
struct Tuples {
    pub s0: Tensor,
    pub a0: Tensor,
    rew: Tensor,
    s1: Tensor,
    a1: Tensor,
    done: Tensor,
    mc: Vec<f64>,
    pub n: usize,
}

impl Tuples {
    /// From episodes given as (observations `T × o`, actions `T × a`, the
    /// `T` rewards the critic learns, whether the episode ended by its rules).
    pub fn new<'a>(
        episodes: impl Iterator<Item = (&'a [f32], &'a [f32], Vec<f32>, bool)>,
        o: usize,
        a: usize,
        gamma: f64,
    ) -> Tuples {
        let (mut s0, mut a0, mut rew, mut s1, mut a1, mut done) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        let mut mc = vec![];
        for (obs, act, reward, terminal) in episodes {
            let t_max = reward.len();
            let mut g = vec![f64::NAN; t_max];
            if terminal {
                let mut acc = 0.0;
                for t in (0..t_max).rev() {
                    acc = f64::from(reward[t]) + gamma * acc;
                    g[t] = acc;
                }
            }
            for (t, &g_t) in g.iter().enumerate() {
                let last = t + 1 == t_max;
                if last && !terminal {
                    continue;
                }
                s0.extend_from_slice(&obs[t * o..(t + 1) * o]);
                a0.extend_from_slice(&act[t * a..(t + 1) * a]);
                rew.push(reward[t]);
                mc.push(g_t);
                if last {
                    s1.extend_from_slice(&obs[t * o..(t + 1) * o]);
                    a1.extend_from_slice(&act[t * a..(t + 1) * a]);
                    done.push(1.0f32);
                } else {
                    s1.extend_from_slice(&obs[(t + 1) * o..(t + 2) * o]);
                    a1.extend_from_slice(&act[(t + 1) * a..(t + 2) * a]);
                    done.push(0.0);
                }
            }
        }
        let n = rew.len();
        Tuples {
            s0: matrix(&s0, o),
            a0: matrix(&a0, a),
            rew: Tensor::from_slice(&rew),
            s1: matrix(&s1, o),
            a1: matrix(&a1, a),
            done: Tensor::from_slice(&done),
            mc,
            n,
        }
    }

    /// SARSA's targets r + γ (1 − done) Q(s', a'), held fixed while fitting.
    pub fn targets(&self, critic: &RsCritic, gamma: f64) -> Tensor {
        tch::no_grad(|| &self.rew + (1.0 - &self.done) * critic.q(&self.s1, &self.a1) * gamma)
    }

    /// The TD loss against `target` and the Monte Carlo R², before fitting.
    pub fn measure(&self, critic: &RsCritic, target: &Tensor) -> (f64, f64) {
        tch::no_grad(|| {
            let q = critic.q(&self.s0, &self.a0);
            let td = (&q - target)
                .pow_tensor_scalar(2)
                .mean(Kind::Float)
                .double_value(&[]);
            let q: Vec<f32> = Vec::<f32>::try_from(&q).unwrap_or_default();
            (td, explained_variance(&self.mc, &q))
        })
    }

    /// Fits the critic to `target` (TD loss plus the robustness term over
    /// the action box); returns the mean TD and robustness losses.
    pub fn fit(
        &self,
        critic: &RsCritic,
        params: &[(String, Tensor)],
        adam: &mut Adam,
        target: &Tensor,
        fit: &Fit,
        rng: &mut ChaCha8Rng,
    ) -> (f64, f64) {
        let mut idx: Vec<i64> = (0..self.n as i64).collect();
        let (mut td_sum, mut rob_sum, mut count) = (0.0, 0.0, 0.0);
        for _ in 0..fit.epochs {
            idx.shuffle(rng);
            for chunk in idx.chunks(fit.minibatch) {
                let sel = Tensor::from_slice(chunk);
                let (s, u) = (self.s0.index_select(0, &sel), self.a0.index_select(0, &sel));
                let q = critic.q(&s, &u);
                let td = (&q - target.index_select(0, &sel))
                    .pow_tensor_scalar(2)
                    .mean(Kind::Float);
                let (lo, hi) = critic.q_bounds(&s, &u, f64::from(fit.action_eps));
                let rob = (&hi - &q)
                    .pow_tensor_scalar(2)
                    .maximum(&(&q - &lo).pow_tensor_scalar(2))
                    .mean(Kind::Float);
                let loss = &td + &rob * fit.robust_weight;
                Adam::zero_grad(params);
                loss.backward();
                adam.step(params);
                td_sum += td.double_value(&[]);
                rob_sum += rob.double_value(&[]);
                count += 1.0;
            }
        }
        (
            td_sum / f64::max(count, 1.0),
            rob_sum / f64::max(count, 1.0),
        )
    }
}

/// `1 − mean((g − q)²) / var(g)` over the entries whose `g` is finite
/// (NaN when fewer than two are or `g` does not vary).
fn explained_variance(g: &[f64], q: &[f32]) -> f64 {
    let pairs: Vec<(f64, f64)> = g
        .iter()
        .zip(q)
        .filter(|(g, _)| g.is_finite())
        .map(|(&g, &q)| (g, f64::from(q)))
        .collect();
    let n = pairs.len() as f64;
    if pairs.len() < 2 {
        return f64::NAN;
    }
    let mean = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let var = pairs.iter().map(|p| (p.0 - mean).powi(2)).sum::<f64>() / n;
    let err = pairs.iter().map(|p| (p.0 - p.1).powi(2)).sum::<f64>() / n;
    if var > 0.0 { 1.0 - err / var } else { f64::NAN }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explained_variance_by_hand() {
        // g = [0, 2, NaN, 4]: mean 2, var 8/3; q = [1, 2, 9, 3]: err (1 + 0 + 1) / 3.
        let r = explained_variance(&[0.0, 2.0, f64::NAN, 4.0], &[1.0, 2.0, 9.0, 3.0]);
        assert!((r - (1.0 - (2.0 / 3.0) / (8.0 / 3.0))).abs() < 1e-12, "{r}");
        assert!(explained_variance(&[1.0, 1.0], &[0.0, 0.0]).is_nan());
    }

    #[test]
    fn flat_rule_by_hand() {
        let r = FlatRule {
            window: 2,
            tol: 0.1,
            r2_gain: None,
        };
        // Too short: fewer than 2 windows.
        assert!(!r.flat(&[1.0, 1.0, 1.0], &[]));
        // Last window 0.95 against 1.0 before: not 10 % lower, flat.
        assert!(r.flat(&[1.0, 1.0, 0.95, 0.95], &[]));
        // 0.85 against 1.0: still falling.
        assert!(!r.flat(&[1.0, 1.0, 0.9, 0.8], &[]));
        // Only the last two windows count.
        assert!(r.flat(&[9.0, 9.0, 1.0, 1.0, 1.0, 1.0], &[]));
    }

    #[test]
    fn r2_condition_by_hand() {
        let r = FlatRule {
            window: 2,
            tol: 0.1,
            r2_gain: Some(0.05),
        };
        let td = [1.0, 1.0, 1.0, 1.0];
        // R² 0.2 → 0.3: still rising by more than 0.05, not flat.
        assert!(!r.flat(&td, &[Some(0.2), Some(0.2), Some(0.3), Some(0.3)]));
        // 0.2 → 0.24: flat.
        assert!(r.flat(&td, &[Some(0.2), Some(0.2), Some(0.24), Some(0.24)]));
        // Undefined entries are left out of the means: 0.2 → 0.3, rising.
        assert!(!r.flat(&td, &[Some(0.2), None, None, Some(0.3)]));
        // A window with none defined says nothing: flat.
        assert!(r.flat(&td, &[Some(0.2), Some(0.2), None, None]));
        // No R² recorded (an older run): not flat until there is.
        assert!(!r.flat(&td, &[]));
        // The TD condition still applies: falling TD, flat R², not flat.
        assert!(!r.flat(&[1.0, 1.0, 0.5, 0.5], &[Some(0.2); 4]));
    }
}
