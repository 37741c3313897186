//! `harden`: fine-tunes the self-play victim against the fixed self-play
//! attacker (acting on its mean, part of the environment), from the same
//! starting point and with the same step budget for every method:
//!
//! - `ppo`: plain PPO, no perturbation (the fair baseline);
//! - `dmat --horizon h [--reading literal|consequence]`: every rollout step
//!   the victim's opponent block is perturbed by the runtime's `fla(h)`, in
//!   the reading asked, on a bundle written from the
//!   current networks and the trained dynamics model (a fresh snapshot each
//!   iteration); PPO trains on the perturbed observations and the actions
//!   they induced (paper eq. 4–5);
//! - `sappo`: PPO + κ·KL(π(s) ‖ π(s + δ)) with δ from the runtime's MAD-PGD
//!   at every visited state (SA-PPO's max-KL regulariser), ε ramped;
//! - `radial`: PPO + κ·the clipped surrogate at the worst policy mean inside
//!   the interval bounds of the ε-ball on the opponent block (RADIAL-PPO's
//!   adversarial loss; bounds propagated through the network in libtorch,
//!   differentiable in its parameters), ε ramped.
//!
//! The victim's observation statistics stay those of self-play, so ε means
//! the same for every method and in the bundle (`obs_scale`).
//!
//! The budget ([`Budget`]) is counted in iterations or in env steps. Episodes
//! end when the contest is decided, so equal iterations are not equal
//! experience: a victim that falls early sees fewer steps per batch. A
//! step budget stops every method at the first iteration that reaches it
//! (each overshoots by less than one batch; the log says by how much).

use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Kind, Tensor};

use dmat::onnx::mlp::Mlp;
use dmat::{AttackConfig, AttackKind};
use dmat_games::{Game, GameId, Starts, episode_seed};

use crate::adam::Adam;
use crate::agent::{AgentNets, gaussian_log_prob};
use crate::backend::RunBackend;
use crate::error::{Result, TrainError};
use crate::ppo::{self, Minibatch};
use crate::rollout::{self, RolloutConfig, rollout_runtime, still_dynamics};
use crate::run::{self, Curves, Progress, Step};
pub use crate::runs::harden::{HardenMethod, HardenSettings, HardenState, Pair, load_pair};

pub const LOG_HEADER: &str =
    "iteration,env_steps,eps,wins,losses,ties,return,kl,value_loss,extra_loss,steps_per_s";

/// One CSV row per iteration (the victim's batch, under the training condition).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HardenLog {
    pub iteration: usize,
    pub env_steps: u64,
    pub eps: f32,
    pub wins: usize,
    pub losses: usize,
    pub ties: usize,
    pub mean_return: f64,
    pub kl: f64,
    pub value_loss: f64,
    pub extra_loss: f64,
    pub steps_per_s: f64,
}

/// Interval bounds `[lo, hi]` of the policy mean when each raw observation
/// entry may move by ±`radius` (zero outside the opponent block): the
/// normalisation is monotone, then [`crate::mlp::TorchMlp::bounds`].
pub fn mean_bounds(agent: &AgentNets, obs: &Tensor, radius: &Tensor) -> (Tensor, Tensor) {
    let lo = agent.norm.apply(&(obs - radius));
    let hi = agent.norm.apply(&(obs + radius));
    agent.policy.bounds(&lo, &hi)
}

/// The victim's opponent block in raw units per unit of ε: its
/// observation std there (`obs_scale`), 0 elsewhere.
pub fn opponent_unit(victim: &AgentNets, game: &Game) -> Tensor {
    let scale = victim.norm.to_obs_norm().std;
    let mut unit = vec![0.0f32; victim.obs_dim];
    for r in game.opponent_block(1) {
        unit[r[0]..r[1]].copy_from_slice(&scale[r[0]..r[1]]);
    }
    Tensor::from_slice(&unit)
}

/// Per entry, the bound of `[lo, hi]` farther from the action `a` (the
/// worst mean for a sample with A ≥ 0).
pub fn far_bound(lo: &Tensor, hi: &Tensor, a: &Tensor) -> Tensor {
    // `x.where_self(c, y)` is `c ? x : y`.
    lo.where_self(&(a - lo).abs().gt_tensor(&(a - hi).abs()), hi)
}

/// RADIAL-PPO's adversarial loss on a minibatch: the clipped surrogate with
/// each sample's log-probability at the worst mean inside the bounds (for
/// A ≥ 0 the bound farthest from the action, else the point nearest to it).
///
/// The log-std is held fixed here (detached): it does not depend on the
/// observation, so no perturbation moves it, but for A < 0 the worst mean
/// sits on the action and the loss falls as the std grows — trained
/// through this term, the Sumo Ants victim's log-std rose from about −2.1
/// to +0.4 in 100 iterations and it stopped playing (onnx/sumo-ants/NOTES.md).
pub fn radial_loss(agent: &AgentNets, mb: &Minibatch, radius: &Tensor, clip: f64) -> Tensor {
    let (lo, hi) = mean_bounds(agent, &mb.obs, radius);
    let a = &mb.act;
    let far = far_bound(&lo, &hi, a);
    let near = a.maximum(&lo).minimum(&hi);
    // `x.where_self(c, y)` is `c ? x : y`.
    let worst = far.where_self(&mb.adv.ge(0.0).unsqueeze(1), &near);
    let logp = gaussian_log_prob(&worst, &agent.log_std.detach(), a);
    ppo::clipped_surrogate(&logp, &mb.old_logp, &mb.adv, clip)
}

/// SA-PPO's regulariser: mean over the minibatch of KL(π(s) ‖ π(s + δ)).
pub fn sappo_kl(agent: &AgentNets, obs: &Tensor, adv_obs: &Tensor) -> Tensor {
    let d = agent.mean(obs) - agent.mean(adv_obs);
    let inv = (agent.log_std.shallow_clone() * -2.0).exp() * 0.5;
    (d.pow_tensor_scalar(2) * inv)
        .sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
        .mean(Kind::Float)
}

/// When a hardening run stops (a resumed run continues to it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Budget {
    /// This many iterations in all.
    Iterations(usize),
    /// Iterations until the victim's env steps reach this many.
    EnvSteps(u64),
}

impl Budget {
    /// Whether a run at `state` has spent the budget.
    pub fn spent(self, state: &HardenState) -> bool {
        match self {
            Budget::Iterations(n) => state.iteration >= n,
            Budget::EnvSteps(n) => state.env_steps >= n,
        }
    }

    /// The progress bar's unit, length and position at `state`.
    fn progress(self, state: &HardenState) -> (&'static str, usize, usize) {
        match self {
            Budget::Iterations(n) => ("it", n, state.iteration),
            Budget::EnvSteps(n) => ("steps", n as usize, state.env_steps as usize),
        }
    }
}

fn fresh_state(settings: &HardenSettings, backend: RunBackend) -> HardenState {
    HardenState {
        kind: "harden".into(),
        settings: settings.clone(),
        iteration: 0,
        env_steps: 0,
        seconds: 0.0,
        backend,
    }
}

/// Runs (or resumes) hardening in `out` until `budget` is spent; rollouts
/// on `Backend::Auto` ([`run_on`]).
pub fn run(
    settings: &HardenSettings,
    budget: Budget,
    out: &Path,
    quiet: bool,
) -> Result<Vec<HardenLog>> {
    run_on(settings, budget, out, quiet, dmat::Backend::Auto)
}

/// [`run`] with the executor asked for: a new run records what `backend`
/// resolves to at its batch of `episodes`; a resumed run keeps its
/// recorded one and refuses an explicit other ([`RunBackend::choose`]).
pub fn run_on(
    settings: &HardenSettings,
    budget: Budget,
    out: &Path,
    quiet: bool,
    backend: dmat::Backend,
) -> Result<Vec<HardenLog>> {
    settings.validate()?;
    if budget == Budget::EnvSteps(0) {
        return Err(TrainError::invalid("--env-steps", "must be at least 1"));
    }
    let (sp, agents) = crate::runs::selfplay::load_agents(&settings.agents)?;
    let id: GameId = sp.settings.validate()?;
    // The victim hardens on the starts it was trained on.
    let starts = sp.settings.starts;
    let game = sp.settings.new_game()?;
    let dynamics = match &settings.dynamics {
        Some(d) => crate::runs::dynamics::load_for(d, &sp.settings.game)?.1,
        None => still_dynamics(&game),
    };
    let [attacker, mut victim] = agents;
    let mut adam = Adam::new(&victim.named_parameters(), settings.ppo.lr);
    let ckpt = run::checkpoint_dir(out);
    let (resumed, backend) = run::resume::<HardenState>(out, settings, backend, settings.episodes)?;
    let state = match resumed {
        Some(s) => {
            victim.load(&ckpt, "vic")?;
            adam.load(&ckpt.join("vic.adam"))?;
            s
        }
        None => fresh_state(settings, backend),
    };
    run::start_log(out, state.iteration, LOG_HEADER)?;
    let label = format!("harden {}", settings.method.name());
    let (unit, len, _) = budget.progress(&state);
    let progress = Progress {
        quiet,
        label: &label,
        unit,
        len,
    };
    let unit = opponent_unit(&victim, &game);
    let title = format!(
        "harden {}: each iteration's batch of the victim, over env steps",
        settings.method.name()
    );
    let mut job = HardenRun {
        settings,
        out,
        budget,
        id,
        starts,
        attacker,
        victim,
        adam,
        dynamics,
        unit,
        state,
        backend,
        secs: 0.0,
    };
    run::drive(
        out,
        &mut job,
        progress,
        Some(Curves {
            title: &title,
            x: "env_steps",
            series: &[
                ("win rate", "wins", 1.0 / settings.episodes as f64),
                ("mean return / 10", "return", 0.1),
            ],
        }),
    )
}

/// A hardening run between its iterations.
struct HardenRun<'a> {
    settings: &'a HardenSettings,
    out: &'a Path,
    budget: Budget,
    id: GameId,
    /// The self-play run's starts.
    starts: Starts,
    attacker: AgentNets,
    victim: AgentNets,
    adam: Adam,
    dynamics: Mlp,
    /// The opponent block in raw units per unit of ε.
    unit: Tensor,
    state: HardenState,
    backend: RunBackend,
    /// The last iteration's wall time.
    secs: f64,
}

impl Step for HardenRun<'_> {
    type State = HardenState;
    type Row = HardenLog;

    fn state(&self) -> &HardenState {
        &self.state
    }

    fn finished(&self) -> bool {
        self.budget.spent(&self.state)
    }

    fn step(&mut self) -> Result<HardenLog> {
        let HardenRun {
            settings,
            out,
            id,
            starts,
            attacker,
            victim,
            adam,
            dynamics,
            unit,
            state,
            backend,
            ..
        } = self;
        let (settings, out, id, starts, backend, attacker, victim, unit) = (
            *settings, *out, *id, *starts, *backend, &*attacker, &*victim, &*unit,
        );
        let it = state.iteration;
        let start = Instant::now();
        let it_seed = episode_seed(settings.seed, it, 31);
        let mut rng = ChaCha8Rng::seed_from_u64(it_seed);
        let eps = settings.eps_at(it);
        let mut rt = rollout_runtime(
            &out.join("rollout"),
            id,
            starts,
            attacker,
            victim,
            dynamics.clone(),
            backend,
        )?;
        let attack_cfg = |kind| AttackConfig {
            eps,
            steps: settings.attack_steps,
            horizon: settings.horizon,
            reading: settings.reading,
            seed: it_seed,
            ..AttackConfig::new(kind)
        };
        let cfg = RolloutConfig {
            episodes: settings.episodes,
            max_steps: settings.max_steps,
            dense_weight: settings.dense_weight,
            shaping: [settings.shaping; 2],
            sparse_scale: settings.sparse_scale,
            seed: episode_seed(it_seed, 0, 3),
            starts,
            ring_max: None,
            stochastic: [false, true],
            learn: [false, true],
            attack: (settings.method == HardenMethod::Dmat).then(|| attack_cfg(AttackKind::Fla)),
            record_transitions: false,
            record_residuals: false,
            clean_games: settings.clean_episodes,
            adv_probe: (settings.method == HardenMethod::Sappo)
                .then(|| attack_cfg(AttackKind::Mad)),
        };
        let ls = [attacker.log_std_vec()?, victim.log_std_vec()?];
        let r = rollout::play(id, &mut rt, [&ls[0], &ls[1]], &cfg)?;
        let b = ppo::batch(victim, &r.segments[1], &settings.ppo)?;
        let radius = unit * f64::from(eps);
        let (method, kappa, clip) = (settings.method, settings.kappa, settings.ppo.clip);
        let stats = ppo::update(
            victim,
            adam,
            &b,
            &settings.ppo,
            &mut rng,
            &mut |agent, mb| {
                Ok(match method {
                    HardenMethod::Sappo => mb
                        .adv_obs
                        .as_ref()
                        .map(|a| sappo_kl(agent, &mb.obs, a) * kappa),
                    HardenMethod::Radial => Some(radial_loss(agent, mb, &radius, clip) * kappa),
                    HardenMethod::Ppo | HardenMethod::Dmat => None,
                })
            },
        )?;
        state.env_steps += r.env_steps as u64;
        state.iteration += 1;
        let secs = start.elapsed().as_secs_f64();
        state.seconds += secs;
        let log = HardenLog {
            iteration: state.iteration,
            env_steps: state.env_steps,
            eps,
            wins: r.wins(1),
            losses: r.wins(0),
            ties: r.ties(),
            mean_return: r.returns.iter().map(|x| x[1]).sum::<f64>()
                / r.returns.len().max(1) as f64,
            kl: stats.approx_kl,
            value_loss: stats.value_loss,
            extra_loss: stats.extra_loss,
            steps_per_s: r.env_steps as f64 / secs.max(1e-9),
        };
        self.secs = secs;
        Ok(log)
    }

    fn save(&self, d: &Path) -> Result<()> {
        self.victim.save(d, "vic")?;
        self.adam.save(&d.join("vic.adam"))
    }

    fn csv(&self, log: &HardenLog) -> String {
        format!(
            "{},{},{},{},{},{},{:.4},{:.6},{:.4},{:.6},{:.1}",
            log.iteration,
            log.env_steps,
            log.eps,
            log.wins,
            log.losses,
            log.ties,
            log.mean_return,
            log.kl,
            log.value_loss,
            log.extra_loss,
            log.steps_per_s
        )
    }

    fn position(&self) -> usize {
        self.budget.progress(&self.state).2
    }

    fn message(&self, log: &HardenLog) -> String {
        let (settings, secs) = (self.settings, self.secs);
        format!(
            "{} steps | {:.0} steps/s {:.1} episodes/s | victim win {:.0} % (W/L/T {}/{}/{})",
            self.state.env_steps,
            log.steps_per_s,
            settings.episodes as f64 / secs.max(1e-9),
            100.0 * log.wins as f64 / settings.episodes as f64,
            log.wins,
            log.losses,
            log.ties
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn tensor(rng: &mut ChaCha8Rng, shape: &[i64], scale: f32) -> Tensor {
        let n: i64 = shape.iter().product();
        let v: Vec<f32> = (0..n)
            .map(|_| scale * rng.random_range(-1.0f32..1.0))
            .collect();
        Tensor::from_slice(&v).view(shape)
    }

    /// RADIAL's loss is an upper bound of the surrogate at every
    /// perturbation inside the box (sampled, corners included), for
    /// advantages of either sign; it moves the policy, not the log-std.
    #[test]
    fn radial_loss_bounds_the_surrogate_over_the_box() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let agent = AgentNets::new(6, 2, 3);
        let radius = Tensor::from_slice(&[0.0f32, 0.0, 0.4, 0.4, 0.4, 0.0]);
        let clip = 0.2;
        for i in 0..8 {
            let obs = tensor(&mut rng, &[1, 6], 1.0);
            let act = agent.mean(&obs).detach() + tensor(&mut rng, &[1, 2], 0.3);
            let adv = Tensor::from_slice(&[if i % 2 == 0 { 1.3f32 } else { -0.7 }]);
            let old_logp = gaussian_log_prob(&agent.mean(&obs), &agent.log_std, &act).detach()
                + tensor(&mut rng, &[1], 0.5);
            let mb = Minibatch {
                obs: obs.shallow_clone(),
                act: act.shallow_clone(),
                adv: adv.shallow_clone(),
                old_logp: old_logp.shallow_clone(),
                adv_obs: None,
            };
            let bound = radial_loss(&agent, &mb, &radius, clip).double_value(&[]);
            for k in 0..300 {
                // The first 8 draws are corners of the box's 3 free dimensions.
                let unit = if k < 8 {
                    let c: Vec<f32> = (0..6)
                        .map(|d| {
                            if (2..5).contains(&d) && (k >> (d - 2)) & 1 == 1 {
                                1.0
                            } else {
                                -1.0
                            }
                        })
                        .collect();
                    Tensor::from_slice(&c).view([1, 6])
                } else {
                    tensor(&mut rng, &[1, 6], 1.0)
                };
                let moved = &obs + unit * &radius;
                let logp = gaussian_log_prob(&agent.mean(&moved), &agent.log_std, &act);
                let loss = ppo::clipped_surrogate(&logp, &old_logp, &adv, clip).double_value(&[]);
                assert!(
                    loss <= bound + 1e-5,
                    "sample {i}, draw {k}: surrogate {loss} above the bound {bound}"
                );
            }
        }
        let obs = tensor(&mut rng, &[16, 6], 1.0);
        let act = agent.mean(&obs).detach() + tensor(&mut rng, &[16, 2], 0.3);
        let mb = Minibatch {
            adv: tensor(&mut rng, &[16], 1.0),
            old_logp: gaussian_log_prob(&agent.mean(&obs), &agent.log_std, &act).detach(),
            obs,
            act,
            adv_obs: None,
        };
        crate::adam::Adam::zero_grad(&agent.named_parameters());
        radial_loss(&agent, &mb, &radius, clip).backward();
        let grad = |t: &Tensor| {
            let g = t.grad();
            if g.defined() {
                g.abs().sum(Kind::Float).double_value(&[])
            } else {
                0.0
            }
        };
        assert_eq!(grad(&agent.log_std), 0.0, "the log-std was trained");
        let first = &agent.policy.layers[0].ws;
        assert!(grad(first) > 0.0, "the policy was not trained");
    }
}
