//! N games of one kind stepped together: the safe core behind the C
//! functions (which only check pointers and counts and copy results out).

use games::{Game, GameError, GameId, MAX_STEPS, Outcome, Starts};
use rayon::prelude::*;

use crate::status::{CallError, DmatGamesStatus, fail};

/// How many dense shaping parts each agent has per step (ctrl, contact,
/// task: `games::DenseParts`).
/// cbindgen:ignore
pub const PARTS: usize = 3;

/// What one batched step returns, flat and row-major per game.
#[derive(Clone, Debug, PartialEq)]
pub struct Stepped {
    /// Each agent's observation, `games x obs_dim(agent)`.
    pub obs: [Vec<f32>; 2],
    /// The sparse outcome reward, `games x 2` (±1000 on the ending step).
    pub outcome_reward: Vec<f64>,
    /// The game's dense shaping reward, `games x 2`.
    pub shaping_reward: Vec<f64>,
    /// The shaping by part, `games x 2 x PARTS` (ctrl, contact, task).
    pub shaping_parts: Vec<f64>,
    /// The episode ended by the rules (a win, a tie, the rules' timeout).
    pub terminated: Vec<u8>,
    /// The episode was cut by the batch's step limit, undecided.
    pub truncated: Vec<u8>,
    /// 0 or 1 when that agent won on this step, else -1.
    pub winner: Vec<i32>,
}

/// The games, the step limit, and the threads that step them.
pub struct Batch {
    games: Vec<Game>,
    truncated: Vec<bool>,
    max_steps: usize,
    pool: Option<rayon::ThreadPool>,
}

fn model_error(e: GameError) -> CallError {
    let status = match e {
        GameError::Model { .. } => DmatGamesStatus::Model,
        _ => DmatGamesStatus::InvalidArgument,
    };
    CallError::new(status, e.to_string())
}

impl Batch {
    /// `n` games of `id` on `starts`, each reset with seed 0, cut after
    /// `max_steps` control steps (at most the rules' 500), stepped on
    /// `threads` threads (0: every core; 1: the calling thread).
    pub fn new(
        id: GameId,
        n: usize,
        starts: Starts,
        max_steps: usize,
        threads: usize,
    ) -> Result<Batch, CallError> {
        if n == 0 {
            fail!(InvalidArgument, "games is 0: a batch has at least one game");
        }
        if max_steps == 0 || max_steps > MAX_STEPS {
            fail!(
                InvalidArgument,
                "max_steps is {max_steps}: it must be 1..={MAX_STEPS} (the rules' limit)"
            );
        }
        let first = Game::new(id).map_err(model_error)?.with_starts(starts);
        let mut games = Vec::with_capacity(n);
        for _ in 1..n {
            games.push(first.sibling(0));
        }
        games.insert(0, first);
        let pool = if threads == 1 || n == 1 {
            None
        } else {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| {
                        CallError::new(
                            DmatGamesStatus::InvalidArgument,
                            format!("cannot start {threads} threads: {e}"),
                        )
                    })?,
            )
        };
        Ok(Batch {
            games,
            truncated: vec![false; n],
            max_steps,
            pool,
        })
    }

    pub fn len(&self) -> usize {
        self.games.len()
    }

    pub fn is_empty(&self) -> bool {
        self.games.is_empty()
    }

    pub fn game(&self) -> &Game {
        &self.games[0]
    }

    pub fn max_steps(&self) -> usize {
        self.max_steps
    }

    /// Resets game `i` with `seeds[i]` where `mask` is absent or nonzero,
    /// and returns every game's current observations.
    pub fn reset(&mut self, seeds: &[u64], mask: Option<&[u8]>) -> [Vec<f32>; 2] {
        for (i, g) in self.games.iter_mut().enumerate() {
            if mask.is_none_or(|m| m[i] != 0) {
                g.reset(seeds[i]);
                self.truncated[i] = false;
            }
        }
        self.observe()
    }

    /// Every game's current observations.
    pub fn observe(&self) -> [Vec<f32>; 2] {
        [0, 1].map(|a| {
            let d = self.game().obs_dim(a);
            let mut out = vec![0.0; self.len() * d];
            for (g, row) in self.games.iter().zip(out.chunks_mut(d)) {
                g.observe_into(a, row);
            }
            out
        })
    }

    /// Steps every game with its rows of `act0` and `act1` (lengths and
    /// finiteness checked by the caller). Refused, with nothing stepped,
    /// when any game's episode has ended.
    pub fn step(&mut self, act0: &[f32], act1: &[f32]) -> Result<Stepped, CallError> {
        for (i, g) in self.games.iter().enumerate() {
            if g.outcome() != Outcome::Running || self.truncated[i] {
                let how = if self.truncated[i] {
                    format!("truncated at step {}", g.elapsed())
                } else {
                    format!("{:?}", g.outcome())
                };
                fail!(
                    EpisodeOver,
                    "game {i}'s episode has ended ({how}); reset it before stepping (no game was stepped)"
                );
            }
        }
        let (d0, d1) = (self.game().act_dim(0), self.game().act_dim(1));
        let widen = |a: &[f32]| a.iter().map(|&v| f64::from(v)).collect::<Vec<f64>>();
        let step_one = |(i, g): (usize, &mut Game)| {
            g.step(
                &widen(&act0[i * d0..(i + 1) * d0]),
                &widen(&act1[i * d1..(i + 1) * d1]),
            )
        };
        let results = match &self.pool {
            Some(pool) => pool.install(|| {
                self.games
                    .par_iter_mut()
                    .enumerate()
                    .map(step_one)
                    .collect::<Result<Vec<_>, _>>()
            }),
            None => self
                .games
                .iter_mut()
                .enumerate()
                .map(step_one)
                .collect::<Result<Vec<_>, _>>(),
        }
        .map_err(model_error)?;
        let n = self.len();
        let mut out = Stepped {
            obs: [Vec::new(), Vec::new()],
            outcome_reward: Vec::with_capacity(2 * n),
            shaping_reward: Vec::with_capacity(2 * n),
            shaping_parts: Vec::with_capacity(2 * PARTS * n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            winner: Vec::with_capacity(n),
        };
        for (i, s) in results.into_iter().enumerate() {
            for a in 0..2 {
                out.obs[a].extend_from_slice(&s.obs[a]);
                out.outcome_reward.push(s.sparse_reward[a]);
                out.shaping_reward.push(s.dense_reward[a]);
                let p = s.dense_parts[a];
                out.shaping_parts.extend([p.ctrl, p.contact, p.task]);
            }
            let ended = s.outcome != Outcome::Running;
            let cut = !ended && self.games[i].elapsed() >= self.max_steps;
            self.truncated[i] = cut;
            out.terminated.push(u8::from(ended));
            out.truncated.push(u8::from(cut));
            out.winner.push(match s.outcome {
                Outcome::Win(a) => a as i32,
                _ => -1,
            });
        }
        Ok(out)
    }
}
