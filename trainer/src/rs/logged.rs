//! Robust Sarsa on a transitions file: the critic Q_rs(s_v, a_v) of a
//! user's victim from its logged on-policy play (docs/transitions.md), no
//! game needed. The same TD and robustness losses as on our games
//! ([`super::Tuples`]); the episodes are split once, by the run's seed,
//! into the ones it trains on and the held-out ones whose TD loss and
//! Monte Carlo R² the stopping rule reads (measured before each
//! iteration trains). The victim's policy file fixes the sizes the critic
//! is for and names the victim by sha256; it also measures how far the
//! logged actions lie from the policy's mean, so play that is not this
//! victim's shows.

use std::path::Path;
use std::time::Instant;

use ndarray::{Array2, Axis, s};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use dmat_games::episode_seed;

use super::{LOG_HEADER, RsCritic, RsLog, Tuples};
use crate::adam::Adam;
use crate::error::{Result, TrainError};
use crate::norm::{MIN_STD, RunningNorm};
use crate::run::{self, Progress, RunState, Step};
pub use crate::runs::rs_logged::{LoggedRsSettings, LoggedRsState, load};
use crate::transitions::Transitions;

fn fit_of(s: &LoggedRsSettings) -> super::Fit {
    super::Fit {
        epochs: s.epochs,
        minibatch: s.minibatch,
        action_eps: s.action_eps,
        robust_weight: s.robust_weight,
    }
}

/// The victim's policy means at `obs` (`[N, obs_vic]`), through ONNX
/// Runtime, checked to be `[N, act]`.
fn policy_means(
    net: &mut dmat::session::Net,
    obs: &Array2<f32>,
    act: usize,
) -> Result<Array2<f32>> {
    let out = net.run(&[obs.view().into_dyn()])?;
    let m = out.into_iter().next().unwrap_or_default();
    let n = obs.nrows();
    if m.len() != n * act {
        return Err(TrainError::invalid(
            format!("{}: output", net.context()),
            format!(
                "{} values for {n} observations; the log's act_vic has {act} per step: \
                 the policy and the transitions are not for the same victim",
                m.len()
            ),
        ));
    }
    Ok(Array2::from_shape_vec((n, act), m.iter().copied().collect()).expect("checked length"))
}

/// Trains (or resumes) the critic in `out` up to `iterations` iterations.
pub fn run(
    settings: &LoggedRsSettings,
    iterations: usize,
    out: &Path,
    quiet: bool,
) -> Result<Vec<RsLog>> {
    settings.validate()?;
    let t = Transitions::read(&settings.transitions)?;
    let (o, a) = (t.obs[1].ncols(), t.act[1].ncols());
    let bytes = std::fs::read(&settings.victim_policy)
        .map_err(|e| TrainError::io(&settings.victim_policy, e))?;
    let mut policy =
        dmat::session::Net::from_bytes(&bytes, &settings.victim_policy.display().to_string(), 1)?;
    // One row first, so a policy of another input width is refused with
    // ONNX Runtime's own message before the whole log goes through it.
    policy_means(&mut policy, &t.obs[1].slice(s![0..1, ..]).to_owned(), a)?;
    let means = policy_means(&mut policy, &t.obs[1], a)?;
    let diff = &t.act[1] - &means;
    let policy_gap =
        diff.iter().map(|&d| f64::from(d).powi(2)).sum::<f64>() / diff.len().max(1) as f64;
    let episodes = t.episodes();
    let is_held = crate::transitions::heldout_episodes(
        episodes.len(),
        settings.heldout_fraction,
        episode_seed(settings.seed, 3, 41),
        &settings.transitions,
    )?;
    let tuples = |held: bool| {
        let eps: Vec<_> = episodes
            .iter()
            .zip(&is_held)
            .filter(|(_, h)| **h == held)
            .map(|(r, _)| {
                let obs: Vec<f32> = t.obs[1].slice(s![r.clone(), ..]).iter().copied().collect();
                let act: Vec<f32> = t.act[1].slice(s![r.clone(), ..]).iter().copied().collect();
                let rew = t.reward_vic.slice(s![r.clone()]).to_vec();
                (obs, act, rew, t.done[r.end - 1])
            })
            .collect();
        let view = eps
            .iter()
            .map(|(o, a, r, d)| (&o[..], &a[..], r.clone(), *d));
        Tuples::new(view, o, a, settings.gamma)
    };
    let (train, heldout) = (tuples(false), tuples(true));
    let ckpt = run::checkpoint_dir(out);
    let (resumed, _) = run::resume::<LoggedRsState>(out, settings, dmat::Backend::Auto, 1)?;
    let state = match resumed {
        Some(s) => LoggedRsState {
            settings: settings.clone(),
            ..s
        },
        None => {
            let rows: Vec<usize> = episodes
                .iter()
                .zip(&is_held)
                .filter(|(_, h)| !**h)
                .flat_map(|(r, _)| r.clone())
                .collect();
            let mut norm = RunningNorm::new(o);
            let sel = t.obs[1].select(Axis(0), &rows);
            norm.update(&sel.iter().copied().collect::<Vec<f32>>());
            LoggedRsState {
                kind: LoggedRsState::KIND.into(),
                settings: settings.clone(),
                iteration: 0,
                env_steps: 0,
                seconds: 0.0,
                sizes: [o, a],
                obs_mean: norm.mean.iter().map(|&m| m as f32).collect(),
                obs_std: norm.std().iter().map(|&s| s.max(MIN_STD) as f32).collect(),
                policy_gap,
                heldout_td: vec![],
                heldout_mc_r2: vec![],
            }
        }
    };
    let mut critic = RsCritic::from_stats(
        &state.obs_mean,
        &state.obs_std,
        a,
        episode_seed(settings.seed, 0, 41),
    );
    let mut params: Vec<(String, Tensor)> = critic.vs.variables().into_iter().collect();
    params.sort_by(|x, y| x.0.cmp(&y.0));
    let mut adam = Adam::new(&params, settings.lr);
    if state.iteration > 0 {
        critic
            .vs
            .load(ckpt.join("rs_q.ot"))
            .map_err(|e| TrainError::checkpoint(&ckpt, format!("cannot load weights: {e}")))?;
        adam.load(&ckpt.join("rs_q.adam"))?;
    }
    run::start_log(out, state.iteration, LOG_HEADER)?;
    let mut job = LoggedRun {
        settings,
        iterations,
        critic,
        params,
        adam,
        state,
        train,
        heldout,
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
            title: "Robust Sarsa critic (logged play)",
            x: "iteration",
            series: &[
                ("held-out TD loss", "heldout_td", 1.0),
                ("TD loss (training)", "td_loss", 1.0),
                ("held-out MC R²", "heldout_mc_r2", 1.0),
            ],
        }),
    )?;
    if let Some(rule) = settings.stop {
        super::stopping_chart(out, &rule, &job.state.heldout_td, &job.state.heldout_mc_r2)?;
    }
    Ok(rows)
}

struct LoggedRun<'a> {
    settings: &'a LoggedRsSettings,
    iterations: usize,
    critic: RsCritic,
    params: Vec<(String, Tensor)>,
    adam: Adam,
    state: LoggedRsState,
    train: Tuples,
    heldout: Tuples,
}

impl Step for LoggedRun<'_> {
    type State = LoggedRsState;
    type Row = RsLog;

    fn state(&self) -> &LoggedRsState {
        &self.state
    }

    fn finished(&self) -> bool {
        self.state.iteration >= self.iterations || self.state.flat()
    }

    fn step(&mut self) -> Result<RsLog> {
        let start = Instant::now();
        let (settings, critic) = (self.settings, &self.critic);
        let held_target = self.heldout.targets(critic, settings.gamma);
        let (heldout_td, heldout_mc_r2) = self.heldout.measure(critic, &held_target);
        let target = self.train.targets(critic, settings.gamma);
        let mut rng =
            ChaCha8Rng::seed_from_u64(episode_seed(settings.seed, self.state.iteration, 43));
        let (td_loss, robust_loss) = self.train.fit(
            critic,
            &self.params,
            &mut self.adam,
            &target,
            &fit_of(settings),
            &mut rng,
        );
        let st = &mut self.state;
        st.iteration += 1;
        st.env_steps += self.train.n as u64;
        st.seconds += start.elapsed().as_secs_f64();
        st.heldout_td.push(heldout_td);
        st.heldout_mc_r2
            .push(heldout_mc_r2.is_finite().then_some(heldout_mc_r2));
        Ok(RsLog {
            iteration: st.iteration,
            env_steps: st.env_steps,
            td_loss,
            robust_loss,
            mean_q: tch::no_grad(|| {
                critic
                    .q(&self.train.s0, &self.train.a0)
                    .mean(Kind::Float)
                    .double_value(&[])
            }),
            mean_target: target.mean(Kind::Float).double_value(&[]),
            heldout_td,
            heldout_mc_r2,
        })
    }

    fn save(&self, d: &Path) -> Result<()> {
        self.critic.vs.save(d.join("rs_q.ot"))?;
        self.adam.save(&d.join("rs_q.adam"))
    }

    fn csv(&self, log: &RsLog) -> String {
        super::log_row(log)
    }

    fn position(&self) -> usize {
        self.state.iteration
    }

    fn message(&self, log: &RsLog) -> String {
        format!(
            "{} steps | held-out TD {:.4} | MC R² {:.2}",
            self.state.env_steps, log.heldout_td, log.heldout_mc_r2
        )
    }
}
