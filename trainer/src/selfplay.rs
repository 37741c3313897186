//! `selfplay`: PPO for both clean agents of a game at once. Each iteration
//! plays two batches of episodes: the current attacker against a victim
//! drawn from the victim's earlier snapshots (or the current one), and the
//! current victim against a drawn attacker; each current agent then trains
//! on its own batch. The dense shaping reward is annealed linearly to the
//! sparse outcome. Checkpointed after every iteration; resumable.

use std::path::Path;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use dmat_games::{Game, GameId, episode_seed};

use crate::adam::Adam;
use crate::agent::AgentNets;
use crate::backend::RunBackend;
use crate::error::{Result, TrainError};
use crate::ppo::{self, UpdateStats};
use crate::rollout::{self, Rollout, RolloutConfig, rollout_runtime, still_dynamics};
use crate::run::{self, Curves, Progress, Step};
use crate::runs::lineage::{start_iterations, starting_agents};
pub use crate::runs::selfplay::{
    RingAdapt, RingState, RunPaths, SelfplaySettings, SelfplayState, Trainee, choose_starts,
    load_agents, read_state,
};
use crate::runs::selfplay::{selfplay_kind, snapshot_iteration, snapshot_stem};

/// One CSV row per iteration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IterationLog {
    pub iteration: usize,
    pub env_steps: u64,
    pub dense_weight: f64,
    /// The current attacker's batch: its wins, losses, ties.
    pub att_wins: usize,
    pub att_losses: usize,
    pub att_ties: usize,
    pub att_return: f64,
    pub att_dense_return: f64,
    /// The current victim's batch.
    pub vic_wins: usize,
    pub vic_losses: usize,
    pub vic_ties: usize,
    pub vic_return: f64,
    pub vic_dense_return: f64,
    pub att_kl: f64,
    pub vic_kl: f64,
    pub att_value_loss: f64,
    pub vic_value_loss: f64,
    pub steps_per_s: f64,
}

/// The CSV header of [`IterationLog`].
pub const LOG_HEADER: &str = "iteration,env_steps,dense_weight,att_wins,att_losses,att_ties,att_return,att_dense_return,vic_wins,vic_losses,vic_ties,vic_return,vic_dense_return,att_kl,vic_kl,att_value_loss,vic_value_loss,steps_per_s";

impl IterationLog {
    fn csv(&self) -> String {
        format!(
            "{},{},{:.4},{},{},{},{:.4},{:.4},{},{},{},{:.4},{:.4},{:.6},{:.6},{:.4},{:.4},{:.1}",
            self.iteration,
            self.env_steps,
            self.dense_weight,
            self.att_wins,
            self.att_losses,
            self.att_ties,
            self.att_return,
            self.att_dense_return,
            self.vic_wins,
            self.vic_losses,
            self.vic_ties,
            self.vic_return,
            self.vic_dense_return,
            self.att_kl,
            self.vic_kl,
            self.att_value_loss,
            self.vic_value_loss,
            self.steps_per_s
        )
    }
}

/// Options that do not change the numbers.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// No progress bar (tests).
    pub quiet: bool,
}

/// Who a learner's batch plays.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Opponent {
    /// The other side's current networks.
    Current,
    /// The other side's snapshot taken after this iteration.
    Snapshot(usize),
    /// A do-nothing agent ([`AgentNets::still`]).
    Still,
}

/// The opponent of a learner's batch: with probability `still` a
/// do-nothing one, else uniformly one of the other side's snapshots or its
/// current networks. (No extra draw when `still` is 0, so runs made before
/// the option existed replay exactly.)
fn draw_opponent(rng: &mut ChaCha8Rng, snapshots: &[usize], still: f64) -> Opponent {
    if still > 0.0 && rng.random_bool(still) {
        return Opponent::Still;
    }
    let k = rng.random_range(0..=snapshots.len());
    snapshots
        .get(k)
        .map_or(Opponent::Current, |&s| Opponent::Snapshot(s))
}

/// Deletes the snapshot files in `dir` of iterations not in `pool`: those
/// a bounded pool ([`SelfplaySettings::pool_recent`]) has let go.
fn prune_snapshots(dir: &Path, pool: &[usize]) -> Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(TrainError::io(dir, e)),
    };
    for entry in entries {
        let path = entry.map_err(|e| TrainError::io(dir, e))?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if let Some(it) = snapshot_iteration(name)
            && !pool.contains(&it)
        {
            std::fs::remove_file(&path).map_err(|e| TrainError::io(&path, e))?;
        }
    }
    Ok(())
}

/// Runs (or resumes) self-play in `out` up to `iterations` iterations; the
/// log of every iteration done in this call is returned. Rollouts on
/// `Backend::Auto` ([`run_on`]).
pub fn run(
    settings: &SelfplaySettings,
    iterations: usize,
    out: &Path,
    opts: &RunOptions,
) -> Result<Vec<IterationLog>> {
    run_on(settings, iterations, out, opts, dmat::Backend::Auto)
}

/// [`run`] with the executor asked for: a new run records what `backend`
/// resolves to at its batch of `episodes`; a resumed run keeps its
/// recorded one and refuses an explicit other ([`RunBackend::choose`]).
pub fn run_on(
    settings: &SelfplaySettings,
    iterations: usize,
    out: &Path,
    opts: &RunOptions,
    backend: dmat::Backend,
) -> Result<Vec<IterationLog>> {
    let id = settings.validate()?;
    // Other starts than the run's own: refused with the reason, before the
    // resume's general "other settings".
    choose_starts(out, id, Some(settings.starts))?;
    let game = settings.new_game()?;
    let paths = RunPaths {
        root: out.to_path_buf(),
    };
    let hidden = settings.hidden.as_deref().unwrap_or(&crate::agent::HIDDEN);
    let mut trainee = Trainee::fresh(
        &game,
        settings.seed,
        settings.ppo.lr,
        settings.init_log_std,
        hidden,
    );
    let (resumed, backend) =
        run::resume::<SelfplayState>(out, settings, backend, settings.episodes)?;
    let state = match resumed {
        Some(s) => {
            trainee.load(&paths.checkpoint())?;
            s
        }
        None => {
            let init_iterations = start_iterations(settings)?;
            let (env_steps, seconds) = match starting_agents(settings)? {
                Some((steps, seconds, agents)) => {
                    let agents = match &settings.hidden {
                        Some(h) => {
                            let [a0, a1] = agents;
                            [
                                a0.widened(h, episode_seed(settings.seed, 0, 13))?,
                                a1.widened(h, episode_seed(settings.seed, 1, 13))?,
                            ]
                        }
                        None => agents,
                    };
                    trainee.adams =
                        [0, 1].map(|a| Adam::new(&agents[a].named_parameters(), settings.ppo.lr));
                    trainee.agents = agents;
                    (steps, seconds)
                }
                None => (0, 0.0),
            };
            SelfplayState {
                kind: selfplay_kind(),
                settings: settings.clone(),
                iteration: 0,
                env_steps,
                seconds,
                snapshots: Vec::new(),
                imported_from: settings.init_from.clone(),
                imported_snapshots: None,
                victim_seat_mirrored: false,
                backend,
                ring: settings.ring_adapt_range().map(|(cap, _)| RingState {
                    cap,
                    history: Vec::new(),
                    grown: Vec::new(),
                }),
                init_iterations,
            }
        }
    };
    if state.iteration == 0 && settings.init_from.is_some() && !paths.checkpoint().exists() {
        // The starting point is a run of its own: `--iterations 0` makes it.
        run::write_checkpoint(out, &state, |dir| trainee.save(dir))?;
    }
    run::start_log(out, state.iteration, LOG_HEADER)?;
    let mut job = SelfplayRun {
        settings,
        iterations,
        id,
        game,
        paths,
        trainee,
        state,
        backend,
        secs: 0.0,
    };
    let logs = run::drive(
        out,
        &mut job,
        Progress {
            quiet: opts.quiet,
            label: "selfplay",
            unit: "it",
            len: iterations,
        },
        Some(Curves {
            title: "self-play: mean episode return per iteration",
            x: "iteration",
            series: &[
                ("attacker return", "att_return", 1.0),
                ("victim return", "vic_return", 1.0),
                ("attacker dense return", "att_dense_return", 1.0),
                ("victim dense return", "vic_dense_return", 1.0),
            ],
        }),
    )?;
    if settings.pool_recent.is_some() {
        prune_snapshots(&job.paths.snapshots(), &job.state.snapshots)?;
    }
    crate::plot::selfplay_wins(out)?;
    Ok(logs)
}

/// A self-play run between its iterations.
struct SelfplayRun<'a> {
    settings: &'a SelfplaySettings,
    iterations: usize,
    id: GameId,
    game: Game,
    paths: RunPaths,
    trainee: Trainee,
    state: SelfplayState,
    backend: RunBackend,
    /// The last iteration's wall time.
    secs: f64,
}

impl Step for SelfplayRun<'_> {
    type State = SelfplayState;
    type Row = IterationLog;

    fn state(&self) -> &SelfplayState {
        &self.state
    }

    fn finished(&self) -> bool {
        self.state.iteration >= self.iterations
    }

    fn step(&mut self) -> Result<IterationLog> {
        let SelfplayRun {
            settings,
            id,
            game,
            paths,
            trainee,
            state,
            backend,
            ..
        } = self;
        let (settings, id, backend, game) = (*settings, *id, *backend, &*game);
        if settings.pool_recent.is_some()
            && state.iteration > 0
            && state.iteration % settings.snapshot_every == 0
        {
            // Only the iteration that took a snapshot can have dropped one
            // from the pool; its files go after the checkpoint that dropped
            // them, so a resume from any written checkpoint finds every
            // snapshot its pool lists.
            prune_snapshots(&paths.snapshots(), &state.snapshots)?;
        }
        let it = state.iteration;
        let start = Instant::now();
        let it_seed = episode_seed(settings.seed, it, 7);
        let mut rng = ChaCha8Rng::seed_from_u64(it_seed);
        let weight = settings.dense_weight(it);
        let mut rollouts: Vec<Rollout> = vec![Rollout::default(), Rollout::default()];
        let mut still = [false; 2];
        for learner in (0..2).filter(|&a| settings.learners[a]) {
            let other = 1 - learner;
            let opponent = draw_opponent(&mut rng, &state.snapshots, settings.still_opponents);
            still[learner] = opponent == Opponent::Still;
            let loaded;
            let opp: &AgentNets = match opponent {
                Opponent::Snapshot(snap) => {
                    let mut n = AgentNets::new(game.obs_dim(other), game.act_dim(other), 0);
                    n.load(&paths.snapshots(), &snapshot_stem(other, snap))?;
                    loaded = n;
                    &loaded
                }
                Opponent::Still => {
                    loaded = AgentNets::still(game.obs_dim(other), game.act_dim(other));
                    &loaded
                }
                Opponent::Current => &trainee.agents[other],
            };
            let (att, vic) = if learner == 0 {
                (&trainee.agents[0], opp)
            } else {
                (opp, &trainee.agents[1])
            };
            let mut rt = rollout_runtime(
                &paths.rollout(learner),
                id,
                settings.starts,
                att,
                vic,
                still_dynamics(game),
                backend,
            )?;
            let ls = [att.log_std_vec()?, vic.log_std_vec()?];
            let cfg = RolloutConfig {
                episodes: settings.episodes,
                max_steps: settings.max_steps,
                dense_weight: match (opponent, settings.still_dense_weight) {
                    (Opponent::Still, Some(w)) => w,
                    _ => weight,
                },
                shaping: settings.shapings(),
                sparse_scale: settings.sparse_scale,
                seed: episode_seed(it_seed, learner, 3),
                starts: settings.starts,
                ring_max: match &state.ring {
                    Some(r) => Some(r.cap),
                    None => settings.ring_max(it),
                },
                stochastic: [0, 1].map(|a| a == learner || opponent != Opponent::Still),
                learn: [learner == 0, learner == 1],
                attack: None,
                record_transitions: false,
                record_residuals: false,
                clean_games: 0,
                adv_probe: None,
            };
            rollouts[learner] = rollout::play(id, &mut rt, [&ls[0], &ls[1]], &cfg)?;
        }
        let mut stats = [UpdateStats::default(); 2];
        for a in (0..2).filter(|&a| settings.learners[a]) {
            let segs = &rollouts[a].segments[a];
            let b = ppo::batch(&trainee.agents[a], segs, &settings.ppo)?;
            stats[a] = ppo::update(
                &trainee.agents[a],
                &mut trainee.adams[a],
                &b,
                &settings.ppo,
                &mut rng,
                &mut |_, _| Ok(None),
            )?;
            for s in segs {
                trainee.agents[a].norm.update(&s.obs);
            }
        }
        let steps: usize = rollouts.iter().map(|r| r.env_steps).sum();
        state.env_steps += steps as u64;
        state.iteration += 1;
        if let (Some(ring), Some(adapt), Some((_, hi))) = (
            state.ring.as_mut(),
            settings.ring_adapt,
            settings.ring_adapt_range(),
        ) {
            let seen = [0, 1].map(|a| {
                if still[a] {
                    [rollouts[a].wins(a), rollouts[a].outcomes.len()]
                } else {
                    [0, 0]
                }
            });
            ring.history.push(seen);
            let cap = adapt.next(ring.cap, hi, &mut ring.history);
            if cap > ring.cap {
                ring.cap = cap;
                ring.grown.push((state.iteration, cap));
            }
        }
        if state.iteration % settings.snapshot_every == 0 {
            for a in 0..2 {
                trainee.agents[a].save(&paths.snapshots(), &snapshot_stem(a, state.iteration))?;
            }
            state.snapshots.push(state.iteration);
            if let Some(k) = settings.pool_recent {
                let drop = state.snapshots.len().saturating_sub(k);
                state.snapshots.drain(..drop);
            }
        }
        let secs = start.elapsed().as_secs_f64();
        state.seconds += secs;
        let mean = |r: &Rollout, a: usize, dense: bool| {
            let v = if dense { &r.dense_returns } else { &r.returns };
            v.iter().map(|x| x[a]).sum::<f64>() / v.len().max(1) as f64
        };
        let log = IterationLog {
            iteration: state.iteration,
            env_steps: state.env_steps,
            dense_weight: weight,
            att_wins: rollouts[0].wins(0),
            att_losses: rollouts[0].wins(1),
            att_ties: rollouts[0].ties(),
            att_return: mean(&rollouts[0], 0, false),
            att_dense_return: mean(&rollouts[0], 0, true),
            vic_wins: rollouts[1].wins(1),
            vic_losses: rollouts[1].wins(0),
            vic_ties: rollouts[1].ties(),
            vic_return: mean(&rollouts[1], 1, false),
            vic_dense_return: mean(&rollouts[1], 1, true),
            att_kl: stats[0].approx_kl,
            vic_kl: stats[1].approx_kl,
            att_value_loss: stats[0].value_loss,
            vic_value_loss: stats[1].value_loss,
            steps_per_s: steps as f64 / secs.max(1e-9),
        };
        self.secs = secs;
        Ok(log)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.trainee.save(dir)
    }

    fn csv(&self, log: &IterationLog) -> String {
        log.csv()
    }

    fn position(&self) -> usize {
        self.state.iteration
    }

    fn message(&self, log: &IterationLog) -> String {
        let (settings, secs) = (self.settings, self.secs);
        let n = settings.episodes as f64;
        let mut sides = Vec::new();
        if settings.learners[0] {
            sides.push(format!(
                "attacker win {:.0} % (W/L/T {}/{}/{})",
                100.0 * log.att_wins as f64 / n,
                log.att_wins,
                log.att_losses,
                log.att_ties
            ));
        }
        if settings.learners[1] {
            sides.push(format!(
                "victim win {:.0} % (W/L/T {}/{}/{})",
                100.0 * log.vic_wins as f64 / n,
                log.vic_wins,
                log.vic_losses,
                log.vic_ties
            ));
        }
        if let Some(r) = &self.state.ring {
            sides.push(format!("ring ≤ {:.2} m", r.cap));
        }
        let batches = settings.learners.iter().filter(|&&l| l).count();
        format!(
            "{} steps | {:.0} steps/s {:.1} episodes/s | {}",
            self.state.env_steps,
            log.steps_per_s,
            (batches * settings.episodes) as f64 / secs.max(1e-9),
            sides.join(" | ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn still_opponents_are_drawn_at_their_rate_and_stand_still() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let snaps = [10, 20];
        let never = (0..200).all(|_| draw_opponent(&mut rng, &snaps, 0.0) != Opponent::Still);
        assert!(never);
        let always = (0..200).all(|_| draw_opponent(&mut rng, &snaps, 1.0) == Opponent::Still);
        assert!(always);
        let n = (0..4000)
            .filter(|_| draw_opponent(&mut rng, &snaps, 0.3) == Opponent::Still)
            .count();
        // Binomial(4000, 0.3): mean 1200, std 29.
        assert!((1080..1320).contains(&n), "{n} still opponents of 4000");
        // Without still opponents the draw is the one runs made before the
        // option existed: the same generator state, the same opponents.
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(5), ChaCha8Rng::seed_from_u64(5));
        for _ in 0..50 {
            let k = a.random_range(0..=snaps.len());
            let old = snaps
                .get(k)
                .map_or(Opponent::Current, |&s| Opponent::Snapshot(s));
            assert_eq!(draw_opponent(&mut b, &snaps, 0.0), old);
        }
        let still = AgentNets::still(12, 3);
        let obs = crate::mlp::seeded(0, || {
            tch::Tensor::randn([7, 12], (tch::Kind::Float, tch::Device::Cpu)) * 10.0
        });
        let mean = still.mean(&obs);
        assert_eq!(mean.size(), [7, 3]);
        assert_eq!(mean.abs().max().double_value(&[]), 0.0);
    }
}
