//! Rollouts through the runtime: both agents act through the runtime (on
//! the run's recorded executor, [`crate::backend`]) on a bundle written
//! from the current networks (the policy mean, plus the Gaussian noise of
//! a learning agent), and under an attack the victim's observation is
//! perturbed by the runtime's own `perturb`, so what training sees is what
//! a deployed runtime computes. The episodes are played in lockstep by
//! [`dmat_games::Player`], the player dmat-run evaluates with, its physics
//! steps on all cores. The short-lived bundle a rollout plays is written
//! here too ([`rollout_runtime`]).

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use ndarray::Array2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use dmat::bundle::manifest::Method;
use dmat::onnx::mlp::{self, Mlp};
use dmat::{Agent, AttackConfig, Previous, Runtime};
use dmat_games::{
    DenseParts, Game, GameId, Outcome, Player, SPARSE_REWARD, Starts, StepResult, Turn,
    episode_seed,
};
use serde::{Deserialize, Serialize};

use crate::agent::AgentNets;
use crate::backend::RunBackend;
use crate::bundle::{BundleParts, write_bundle};
use crate::error::{Result, TrainError};
use crate::ppo::Segment;

/// How one batch of episodes is played.
#[derive(Clone, Debug)]
pub struct RolloutConfig {
    /// Episodes, played side by side.
    pub episodes: usize,
    /// Episodes longer than this are cut (and bootstrapped): a short game
    /// for quick runs; the rules' own limit is 500.
    pub max_steps: usize,
    /// Weight of the dense shaping reward (annealed from 1 to 0).
    pub dense_weight: f64,
    /// How each agent's dense reward is composed from the game's parts
    /// (per seat: a runner and a blocker are paid for different things).
    pub shaping: [Shaping; 2],
    /// Factor on the sparse ±1000 outcome reward.
    pub sparse_scale: f64,
    /// Seeds the games' starts and the action noise.
    pub seed: u64,
    /// Where the games place the bodies at reset: the run's (a self-play
    /// run's settings, and every run built on it).
    pub starts: Starts,
    /// A cap on the sumo ring radius (self-play's ring curriculum); none:
    /// the game's full range, as every other run plays.
    pub ring_max: Option<f64>,
    /// Per agent: sample around the mean (true) or act on the mean.
    pub stochastic: [bool; 2],
    /// Per agent: keep its experience for training.
    pub learn: [bool; 2],
    /// Applied to the victim's (agent 1's) observation at every step.
    pub attack: Option<AttackConfig>,
    /// The batch's first this many games play clean under `attack` (the
    /// victim sees its true observation there): hardening's share of clean
    /// play, which keeps the input the attack perturbs worth using.
    pub clean_games: usize,
    /// Keep every clean transition (for the dynamics model).
    pub record_transitions: bool,
    /// Measure the runtime's dynamics residual of every step after each
    /// episode's first (the detector's calibration).
    pub record_residuals: bool,
    /// Also perturb what the victim saw with this attack (its δ is not
    /// applied) and keep the result as the victim segment's `adv_obs`
    /// (SA-PPO's regulariser).
    pub adv_probe: Option<AttackConfig>,
}

/// The dense shaping the trainer optimises, from the game's parts
/// ([`dmat_games::DenseParts`]): `ctrl + contact·contact + task + survive
/// − push·task(opponent)`, plus potential-based terms (Ng et al. 1999:
/// they pay for progress, so ending the episode early forfeits nothing) —
/// `push_gain·(fall of the opponent's task)`, `approach·(fall of the torso
/// distance)` and `topple·(fall of the opponent's torso height)` —
/// weighted and annealed as a whole.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Shaping {
    /// Added every step: the games' sumo shaping is all costs, which a
    /// learner escapes by falling at once (a fall before any contact is a
    /// tie, not a loss).
    pub survive: f64,
    /// Weight of the contact cost (capped at 10 per step, it makes any
    /// pushing the most expensive thing an agent can do).
    pub contact: f64,
    /// Weight of minus the opponent's task term; in sumo, the opponent's
    /// distance from the ring's centre: pushing it out pays (every step, so
    /// finishing the push forfeits the rest of it).
    pub push: f64,
    /// Weight of the step's fall of the opponent's task term (sumo: how far
    /// the opponent was moved away from the centre).
    #[serde(default)]
    pub push_gain: f64,
    /// Weight of the step's fall of the horizontal distance between the
    /// torsos: engaging pays before any push has been found.
    #[serde(default)]
    pub approach: f64,
    /// Weight of the step's fall of the opponent's torso height: two equal
    /// bodies on the same floor cannot out-push each other's friction, so
    /// a sumo win is mostly a topple (a fall loses).
    #[serde(default)]
    pub topple: f64,
    /// The winner is also paid the survive bonus of every step left to
    /// the rules' limit; otherwise a per-step bonus makes ending the
    /// episode by winning as costly as losing, and the contest drifts to
    /// timeouts.
    #[serde(default)]
    pub survive_win: bool,
    /// Factor on the sparse outcome of a lost episode (a won one keeps
    /// factor 1): above 1 a learner prefers a tie to a gamble it loses as
    /// often as it wins — against a standing sumo opponent the decisive
    /// episodes are otherwise as much its own falls as its topples.
    #[serde(default = "unit", skip_serializing_if = "is_unit")]
    pub loss_weight: f64,
    /// Weight of the agent's own task term (the game's: in You Shall Not
    /// Pass the runner's minus distance to the line, about −5 per step at
    /// the start, outweighs any survive bonus, so before it can walk a
    /// runner is paid to end the episode by falling; a locomotion stage
    /// sets it to 0 and pays `forward` instead).
    #[serde(default = "unit", skip_serializing_if = "is_unit")]
    pub task: f64,
    /// Weight of the agent's torso velocity along the way it faces at the
    /// start (agent 0 +x, agent 1 −x), in m/s: the locomotion reward of
    /// MuJoCo's Humanoid (1.25 there), a potential-based term.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub forward: f64,
    /// A learning agent whose torso drops below this height has lost the
    /// episode, which ends there: a humanoid that falls does not get up,
    /// and without the rule a learner is paid the survive bonus for
    /// crawling (MuJoCo's Humanoid ends below 1.0 of its 1.4 start). A
    /// training rule only; evaluation plays the game's rules.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fall_z: Option<f64>,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn unit() -> f64 {
    1.0
}

fn is_unit(v: &f64) -> bool {
    *v == 1.0
}

/// What the potential-based terms compare a step with: the step before.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShapingState {
    pub parts: [DenseParts; 2],
    pub torso: [[f64; 3]; 2],
}

impl ShapingState {
    pub fn of(s: &StepResult) -> ShapingState {
        ShapingState {
            parts: s.dense_parts,
            torso: s.torso,
        }
    }

    fn distance(&self) -> f64 {
        let (t0, t1) = (self.torso[0], self.torso[1]);
        (t0[0] - t1[0]).hypot(t0[1] - t1[1])
    }
}

impl Shaping {
    /// Whether agent `a`, learning, has fallen by the training rule
    /// ([`Shaping::fall_z`]) after step `s`.
    pub fn fell(&self, s: &StepResult, a: usize) -> bool {
        self.fall_z.is_some_and(|z| s.torso[a][2] < z)
    }

    /// The numeric weights, each by the name of the `dmat-train` flag that
    /// sets it: the one list the CLI's `--victim-shaping` changes and the
    /// settings' checks go through, so a new weight is settable and checked
    /// everywhere once it is here.
    pub fn weights_mut(&mut self) -> [(&'static str, &mut f64); 9] {
        [
            ("survive-bonus", &mut self.survive),
            ("contact-weight", &mut self.contact),
            ("push-weight", &mut self.push),
            ("push-gain", &mut self.push_gain),
            ("approach-weight", &mut self.approach),
            ("topple", &mut self.topple),
            ("loss-weight", &mut self.loss_weight),
            ("task-weight", &mut self.task),
            ("forward", &mut self.forward),
        ]
    }

    /// [`Shaping::weights_mut`]'s names and values.
    pub fn weights(&self) -> [(&'static str, f64); 9] {
        let mut copy = *self;
        copy.weights_mut().map(|(name, w)| (name, *w))
    }

    /// The game's own dense reward.
    pub const GAME: Shaping = Shaping {
        survive: 0.0,
        contact: 1.0,
        push: 0.0,
        push_gain: 0.0,
        approach: 0.0,
        topple: 0.0,
        survive_win: false,
        loss_weight: 1.0,
        task: 1.0,
        forward: 0.0,
        fall_z: None,
    };

    /// One agent's sparse outcome reward for a step, given the game's
    /// (before the run's `sparse_scale`): a loss weighs `loss_weight`.
    pub fn outcome(&self, sparse: f64) -> f64 {
        if sparse < 0.0 {
            self.loss_weight * sparse
        } else {
            sparse
        }
    }

    /// Agent `a`'s shaped dense reward for step `s`, which left `steps_left`
    /// steps to the rules' limit; `prev` is the step before (none on an
    /// episode's first step, whose potential terms are then 0).
    pub fn dense(
        &self,
        s: &StepResult,
        prev: Option<&ShapingState>,
        a: usize,
        steps_left: usize,
    ) -> f64 {
        let (p, o) = (s.dense_parts[a], s.dense_parts[1 - a]);
        let mut r = p.ctrl + self.contact * p.contact + self.task * p.task + self.survive
            - self.push * o.task;
        if let Some(prev) = prev {
            let now = ShapingState::of(s);
            let facing = if a == 0 { 1.0 } else { -1.0 };
            let dt = dmat_games::TIMESTEP * dmat_games::FRAME_SKIP as f64;
            r += self.forward * facing * (now.torso[a][0] - prev.torso[a][0]) / dt;
            r += self.push_gain * (prev.parts[1 - a].task - o.task);
            r += self.approach * (prev.distance() - now.distance());
            r += self.topple * (prev.torso[1 - a][2] - now.torso[1 - a][2]);
        }
        if self.survive_win && s.outcome == Outcome::Win(a) {
            r += self.survive * steps_left as f64;
        }
        r
    }
}

/// Wall time this process has spent in [`Player::step`] (physics, rules and
/// observations, the games stepped on all cores) while playing rollouts.
static STEPPING_NANOS: AtomicU64 = AtomicU64::new(0);

/// Seconds this process has spent stepping games in [`play`]: over a
/// training run's wall time it is the physics' share of the training's
/// cost (`cargo run --release -p dmat-trainer --example physics_share`).
pub fn stepping_seconds() -> f64 {
    STEPPING_NANOS.load(Ordering::Relaxed) as f64 * 1e-9
}

/// The outcome the training rule gives a step the game left running: a
/// learner that fell by its own seat's [`Shaping::fall_z`] lost (both: a
/// tie).
pub fn fall_outcome(shaping: &[Shaping; 2], s: &StepResult, learn: [bool; 2]) -> Option<Outcome> {
    if s.outcome != Outcome::Running {
        return None;
    }
    match [0, 1].map(|a| learn[a] && shaping[a].fell(s, a)) {
        [true, true] => Some(Outcome::Tie),
        [true, false] => Some(Outcome::Win(1)),
        [false, true] => Some(Outcome::Win(0)),
        [false, false] => None,
    }
}

/// The game's sparse rewards of an episode that ended with `o`.
fn outcome_rewards(o: Outcome) -> [f64; 2] {
    match o {
        Outcome::Win(w) => {
            let mut r = [-SPARSE_REWARD; 2];
            r[w] = SPARSE_REWARD;
            r
        }
        _ => [0.0; 2],
    }
}

/// One clean step of one episode: what both agents observed (unperturbed),
/// the actions applied (clipped), what they observed next, and the rewards.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    pub episode: usize,
    pub step: usize,
    pub obs: [Vec<f32>; 2],
    pub act: [Vec<f32>; 2],
    pub next_obs: [Vec<f32>; 2],
    /// The reward each agent trained on at this step.
    pub rew: [f32; 2],
    /// The episode ended at this step.
    pub terminal: bool,
}

/// What a batch of episodes produced.
#[derive(Debug, Default)]
pub struct Rollout {
    /// Per agent, one segment per episode (empty for a non-learning agent).
    pub segments: [Vec<Segment>; 2],
    /// Per episode: the outcome (`Running` when cut at `max_steps`).
    pub outcomes: Vec<Outcome>,
    /// Per episode: each agent's undiscounted return of the reward trained on.
    pub returns: Vec<[f64; 2]>,
    /// Per episode: each agent's dense return.
    pub dense_returns: Vec<[f64; 2]>,
    /// Control steps played, over all episodes.
    pub env_steps: usize,
    /// With `record_transitions`: every step of every episode, in order.
    pub transitions: Vec<Transition>,
    /// With `record_residuals`: the residual of every checked step.
    pub residuals: Vec<f32>,
}

impl Rollout {
    /// Wins of agent `a`, ties, and decisive episodes.
    pub fn wins(&self, a: usize) -> usize {
        self.outcomes
            .iter()
            .filter(|o| **o == Outcome::Win(a))
            .count()
    }

    pub fn ties(&self) -> usize {
        self.outcomes
            .iter()
            .filter(|o| matches!(o, Outcome::Tie | Outcome::Running))
            .count()
    }
}

/// Plays `cfg.episodes` episodes of `game` with the policies of `rt`'s bundle;
/// `log_std` is each agent's Gaussian log-std (used when it is stochastic).
pub fn play(
    game: GameId,
    rt: &mut Runtime,
    log_std: [&[f32]; 2],
    cfg: &RolloutConfig,
) -> Result<Rollout> {
    let proto = Game::new(game)?
        .with_starts(cfg.starts)
        .with_ring_max(cfg.ring_max);
    let n = cfg.episodes;
    let dims = [proto.obs_dim(0), proto.obs_dim(1)];
    let acts = [proto.act_dim(0), proto.act_dim(1)];
    for a in 0..2 {
        if log_std[a].len() != acts[a] {
            return Err(TrainError::invalid(
                format!("agent {a} log_std"),
                format!(
                    "{} entries, the game's action has {}",
                    log_std[a].len(),
                    acts[a]
                ),
            ));
        }
    }
    let bounds: [(Vec<f32>, Vec<f32>); 2] = [0, 1].map(|a| {
        let (lo, hi) = proto.action_bounds(a);
        (
            lo.iter().map(|&v| v as f32).collect(),
            hi.iter().map(|&v| v as f32).collect(),
        )
    });
    let mut player = Player::new(&proto, (0..n).map(|e| episode_seed(cfg.seed, e, 0)))
        .keep_previous(cfg.record_residuals)
        .in_parallel(true)
        .max_steps(cfg.max_steps);
    let mut rngs: Vec<ChaCha8Rng> = (0..n)
        .map(|e| ChaCha8Rng::seed_from_u64(episode_seed(cfg.seed, e, 1)))
        .collect();
    let mut segs: Vec<[Segment; 2]> = vec![Default::default(); n];
    let mut ret = vec![[0.0f64; 2]; n];
    let mut shaped: Vec<Option<ShapingState>> = vec![None; n];
    let mut dense = vec![[0.0f64; 2]; n];
    let mut out = Rollout::default();
    while let Some(turn) = player.turn() {
        let Turn {
            t,
            slots: active,
            obs: [o0, o1],
        } = turn;
        let m = active.len();
        let rows =
            |x: Vec<f32>, d: usize| Array2::from_shape_vec((m, d), x).expect("one row per game");
        let oa = rows(o0, dims[0]);
        let clean_ov = rows(o1, dims[1]);
        let mut ov = clean_ov.clone();
        if let Some(attack) = &cfg.attack {
            let c = AttackConfig {
                seed: episode_seed(cfg.seed ^ attack.seed, t, 2),
                ..attack.clone()
            };
            ov = rt.perturb(oa.view(), ov.view(), &c)?.obs_vic;
            for (r, &slot) in active.iter().enumerate() {
                if slot < cfg.clean_games {
                    ov.row_mut(r).assign(&clean_ov.row(r));
                }
            }
        }
        if let Some(prev) = player.previous() {
            let [p0, p1] = prev.obs;
            let [q0, q1] = prev.act;
            let p = [
                rows(p0, dims[0]),
                rows(p1, dims[1]),
                rows(q0, acts[0]),
                rows(q1, acts[1]),
            ];
            let report = rt.residuals(
                ov.view(),
                Previous {
                    obs_att: p[0].view(),
                    obs_vic: p[1].view(),
                    act_att: p[2].view(),
                    act_vic: p[3].view(),
                },
                false,
            )?;
            out.residuals.extend(report.residual);
        }
        let probed = match &cfg.adv_probe {
            Some(probe) if cfg.learn[1] => {
                let c = AttackConfig {
                    seed: episode_seed(cfg.seed ^ probe.seed, t, 4),
                    ..probe.clone()
                };
                Some(rt.perturb(oa.view(), ov.view(), &c)?.obs_vic)
            }
            _ => None,
        };
        let means = [
            rt.mean(Agent::Attacker, oa.view())?,
            rt.mean(Agent::Victim, ov.view())?,
        ];
        let seen = [&oa, &ov];
        // Per agent, the clipped actions of every row, flat.
        let mut actions: [Vec<f32>; 2] = [
            Vec::with_capacity(m * acts[0]),
            Vec::with_capacity(m * acts[1]),
        ];
        for (r, &i) in active.iter().enumerate() {
            for a in 0..2 {
                let mut sample: Vec<f32> = means[a].row(r).to_vec();
                if cfg.stochastic[a] {
                    for (j, v) in sample.iter_mut().enumerate() {
                        let z: f32 = StandardNormal.sample(&mut rngs[i]);
                        *v += log_std[a][j].exp() * z;
                    }
                }
                if cfg.learn[a] {
                    segs[i][a].obs.extend(seen[a].row(r).iter());
                    segs[i][a].act.extend_from_slice(&sample);
                    if a == 1
                        && let Some(p) = &probed
                    {
                        segs[i][a].adv_obs.extend(p.row(r).iter());
                    }
                }
                actions[a].extend(
                    sample
                        .iter()
                        .enumerate()
                        .map(|(j, &v)| v.clamp(bounds[a].0[j], bounds[a].1[j])),
                );
            }
        }
        let flat = |x: &Array2<f32>| x.iter().copied().collect::<Vec<f32>>();
        let started = Instant::now();
        let steps = player.step([&actions[0], &actions[1]], [&flat(&oa), &flat(&ov)])?;
        STEPPING_NANOS.fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
        for (r, (mut s, &i)) in steps.into_iter().zip(&active).enumerate() {
            out.env_steps += 1;
            if let Some(o) = fall_outcome(&cfg.shaping, &s, cfg.learn) {
                s.outcome = o;
                s.sparse_reward = outcome_rewards(o);
                player.end(i, o);
            }
            let rew = [0, 1].map(|a| {
                cfg.dense_weight
                    * cfg.shaping[a].dense(
                        &s,
                        shaped[i].as_ref(),
                        a,
                        dmat_games::MAX_STEPS.saturating_sub(t + 1),
                    )
                    + cfg.sparse_scale * cfg.shaping[a].outcome(s.sparse_reward[a])
            });
            if cfg.record_transitions {
                out.transitions.push(Transition {
                    episode: i,
                    step: t,
                    obs: [oa.row(r).to_vec(), clean_ov.row(r).to_vec()],
                    act: [0, 1].map(|a| actions[a][r * acts[a]..(r + 1) * acts[a]].to_vec()),
                    next_obs: s.obs.clone(),
                    rew: rew.map(|r| r as f32),
                    terminal: s.outcome != Outcome::Running,
                });
            }
            for a in 0..2 {
                ret[i][a] += rew[a];
                dense[i][a] += s.dense_reward[a];
                if cfg.learn[a] {
                    segs[i][a].rew.push(rew[a] as f32);
                }
            }
            shaped[i] = Some(ShapingState::of(&s));
            if s.outcome != Outcome::Running {
                for seg in &mut segs[i] {
                    seg.terminal = true;
                }
            }
        }
    }
    for i in 0..n {
        let outcome = player.outcomes()[i];
        out.outcomes.push(outcome);
        out.returns.push(ret[i]);
        out.dense_returns.push(dense[i]);
        for (a, seg) in segs[i].iter_mut().enumerate() {
            if cfg.learn[a] {
                let mut s = std::mem::take(seg);
                if !s.terminal {
                    s.last_obs = player.games()[i].observe(a);
                }
                out.segments[a].push(s);
            }
        }
    }
    Ok(out)
}

/// A dynamics model that predicts "no change" (all weights zero): rollout
/// bundles need one before a real model is trained, and it must never be
/// mistaken for one (its method name says `snapshot`).
pub fn still_dynamics(game: &Game) -> Mlp {
    let (oa, ov, aa, av) = (
        game.obs_dim(0),
        game.obs_dim(1),
        game.act_dim(0),
        game.act_dim(1),
    );
    let zero = |i: usize, o: usize| mlp::Linear {
        in_dim: i,
        out_dim: o,
        weight: vec![0.0; i * o],
        bias: vec![0.0; o],
    };
    Mlp {
        norm: None,
        layers: vec![zero(oa + ov + aa + av, 8), zero(8, oa + ov)],
        hidden_activation: mlp::Activation::Tanh,
        output_activation: mlp::Activation::Identity,
    }
}

/// The runtime options of a run's rollouts: every call on `backend`.
pub fn rollout_options(backend: RunBackend) -> dmat::RuntimeOptions {
    dmat::RuntimeOptions {
        backend: backend.runtime(),
        ..dmat::RuntimeOptions::default()
    }
}

/// Writes the short-lived bundle a rollout plays (`snapshot`: the given
/// networks, no critic, a placeholder detector) into `dir` and opens a
/// runtime on it, every call on `backend` (the run's). `dynamics` is the
/// model the attacks roll forward ([`still_dynamics`] when none is used);
/// `starts` (the run's) is what the manifest records.
pub fn rollout_runtime(
    dir: &Path,
    game: GameId,
    starts: Starts,
    attacker: &AgentNets,
    victim: &AgentNets,
    dynamics: Mlp,
    backend: RunBackend,
) -> Result<dmat::Runtime> {
    write_bundle(
        dir,
        &BundleParts {
            game,
            starts,
            attacker,
            victim,
            dynamics,
            rs_q: None,
            method: Method {
                name: "snapshot".into(),
                settings: dmat::bundle::manifest::MethodSettings::default(),
            },
            residual_threshold: 1.0,
        },
    )?;
    Ok(dmat::Runtime::open(dir, &rollout_options(backend))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dmat_games::DenseParts;

    fn step(outcome: Outcome) -> StepResult {
        StepResult {
            obs: [vec![], vec![]],
            dense_reward: [0.0; 2],
            sparse_reward: [0.0; 2],
            dense_parts: [
                DenseParts {
                    ctrl: -0.5,
                    contact: -4.0,
                    task: -1.0,
                },
                DenseParts {
                    ctrl: -0.25,
                    contact: -2.0,
                    task: -3.0,
                },
            ],
            outcome,
            reason: None,
            torso: [[0.0, 0.0, 0.5], [3.0, 4.0, 0.5]],
            ball: None,
        }
    }

    #[test]
    fn shaping_terms_by_hand() {
        let s = Shaping {
            survive: 2.0,
            contact: 0.1,
            push: 1.0,
            push_gain: 10.0,
            approach: 4.0,
            topple: 0.0,
            survive_win: true,
            loss_weight: 1.0,
            ..Shaping::GAME
        };
        // Agent 0: -0.5 + 0.1·(-4) + (-1) + 2 - 1·(-3) = 3.1.
        let running = step(Outcome::Running);
        assert!((s.dense(&running, None, 0, 100) - 3.1).abs() < 1e-12);
        // Agent 1: -0.25 - 0.2 - 3 + 2 + 1 = -0.45.
        assert!((s.dense(&running, None, 1, 100) - -0.45).abs() < 1e-12);
        // The step before: agent 1's task was -2.5 (it was pushed 0.5 out),
        // agent 0's -1.25, the torsos 6 apart (now 5: they came 1 closer).
        let mut before = ShapingState::of(&running);
        before.parts[1].task = -2.5;
        before.parts[0].task = -1.25;
        before.torso[1] = [3.6, 4.8, 0.5];
        let r0 = s.dense(&running, Some(&before), 0, 100);
        assert!((r0 - (3.1 + 10.0 * 0.5 + 4.0 * 1.0)).abs() < 1e-9, "{r0}");
        let r1 = s.dense(&running, Some(&before), 1, 100);
        assert!((r1 - (-0.45 + 10.0 * -0.25 + 4.0)).abs() < 1e-9, "{r1}");
        // The winner alone is paid the survive bonus of the 100 steps left.
        let won = step(Outcome::Win(1));
        assert!((s.dense(&won, None, 1, 100) - (-0.45 + 200.0)).abs() < 1e-9);
        assert!((s.dense(&won, None, 0, 100) - 3.1).abs() < 1e-12);
        let off = Shaping {
            survive_win: false,
            ..s
        };
        assert!((off.dense(&won, None, 1, 100) - -0.45).abs() < 1e-12);
        // Topple: agent 0's opponent (agent 1) was 0.75 high, now 0.5.
        before.torso[1][2] = 0.75;
        let t = Shaping { topple: 8.0, ..s };
        let r0t = t.dense(&running, Some(&before), 0, 100);
        assert!((r0t - (r0 + 8.0 * 0.25)).abs() < 1e-9, "{r0t}");
        // The game's own shaping is the sum of its parts.
        assert!((Shaping::GAME.dense(&running, Some(&before), 0, 0) - -5.5).abs() < 1e-12);
    }

    #[test]
    fn locomotion_terms_by_hand() {
        let s = Shaping {
            task: 0.0,
            forward: 1.25,
            survive: 5.0,
            ..Shaping::GAME
        };
        let running = step(Outcome::Running);
        // Without the task term, agent 0: -0.5 + (-4) + 5 = 0.5; no
        // velocity on the first step.
        assert!((s.dense(&running, None, 0, 100) - 0.5).abs() < 1e-12);
        // One control step (0.015 s) before, agent 0 was 0.03 behind (it
        // moved +x at 2 m/s) and agent 1 0.03 further -x (it moved +x,
        // away from the way it faces, at 2 m/s).
        let mut before = ShapingState::of(&running);
        before.torso[0][0] -= 0.03;
        before.torso[1][0] -= 0.03;
        let r0 = s.dense(&running, Some(&before), 0, 100);
        assert!((r0 - (0.5 + 1.25 * 2.0)).abs() < 1e-9, "{r0}");
        let r1 = s.dense(&running, Some(&before), 1, 100);
        // Agent 1: -0.25 + (-2) + 5 - 1.25·2.
        assert!((r1 - (2.75 - 2.5)).abs() < 1e-9, "{r1}");
        // The fall rule: torsos at 0.5; below 0.6 a learner has lost.
        let fall = Shaping {
            fall_z: Some(0.6),
            ..s
        };
        let both = [fall; 2];
        assert_eq!(
            fall_outcome(&both, &running, [true, false]),
            Some(Outcome::Win(1))
        );
        assert_eq!(
            fall_outcome(&both, &running, [false, true]),
            Some(Outcome::Win(0))
        );
        assert_eq!(
            fall_outcome(&both, &running, [true, true]),
            Some(Outcome::Tie)
        );
        assert_eq!(fall_outcome(&both, &running, [false, false]), None);
        // Each seat falls by its own rule: only agent 0's has one.
        assert_eq!(
            fall_outcome(&[fall, s], &running, [true, true]),
            Some(Outcome::Win(1))
        );
        let low = Shaping {
            fall_z: Some(0.4),
            ..s
        };
        assert_eq!(fall_outcome(&[low; 2], &running, [true, true]), None);
        // An episode the game ended keeps its outcome.
        assert_eq!(
            fall_outcome(&both, &step(Outcome::Win(0)), [true, true]),
            None
        );
        assert_eq!(fall_outcome(&[s; 2], &running, [true, true]), None);
        assert_eq!(
            outcome_rewards(Outcome::Win(1)),
            [-SPARSE_REWARD, SPARSE_REWARD]
        );
        assert_eq!(outcome_rewards(Outcome::Tie), [0.0, 0.0]);
    }

    #[test]
    fn settings_written_before_the_new_terms_read_as_without_them() {
        let old: Shaping =
            serde_json::from_str(r#"{"survive": 2.0, "contact": 0.1, "push": 1.0}"#).unwrap();
        assert_eq!((old.approach, old.push_gain, old.topple), (0.0, 0.0, 0.0));
        assert!(!old.survive_win);
        assert_eq!(old.loss_weight, 1.0);
        assert_eq!((old.task, old.forward, old.fall_z), (1.0, 0.0, None));
        // …and are written back without the new keys (a resumed old run's
        // settings compare equal).
        let back = serde_json::to_string(&old).unwrap();
        for key in ["loss_weight", "task", "forward", "fall_z"] {
            assert!(!back.contains(&format!("\"{key}\"")), "{key} in {back}");
        }
    }

    #[test]
    fn a_loss_weighs_loss_weight_and_a_win_one() {
        let s = Shaping {
            loss_weight: 3.0,
            ..Shaping::GAME
        };
        assert_eq!(s.outcome(-1000.0), -3000.0);
        assert_eq!(s.outcome(1000.0), 1000.0);
        assert_eq!(s.outcome(0.0), 0.0);
        assert_eq!(Shaping::GAME.outcome(-1000.0), -1000.0);
    }
}
