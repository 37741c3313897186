//! N games stepped together on all cores.

use rayon::prelude::*;

use crate::{EndReason, Game, GameError, GameId, Outcome, episode_seed};

/// Per-game results of one [`VecGame::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlotStep {
    /// Dense rewards of agents 0 and 1.
    pub dense_reward: [f64; 2],
    /// Sparse rewards of agents 0 and 1 (non-zero only when the episode ended on a win).
    pub sparse_reward: [f64; 2],
    /// The dense rewards by part.
    pub dense_parts: [crate::game::DenseParts; 2],
    /// `Running`, or how the episode ended at this step (the slot has then been reset).
    pub outcome: Outcome,
    /// Why it ended.
    pub reason: Option<EndReason>,
    /// Torso positions after the step (before any reset), for traces.
    pub torso: [[f64; 3]; 2],
    /// Ball position after the step (Kick and Defend; zeros elsewhere).
    pub ball: [f64; 3],
}

/// Results of one [`VecGame::step`], as flat arrays over the N games.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VecStep {
    /// `obs[a]`: N × obs_dim(a), row-major; for a slot whose episode ended,
    /// the first observation of its next episode (already reset).
    pub obs: [Vec<f32>; 2],
    /// `final_obs[a]`: N × obs_dim(a); the observation the step produced,
    /// before any reset (equal to `obs` for running slots): what a value
    /// bootstrap at a timeout needs.
    pub final_obs: [Vec<f32>; 2],
    /// Per slot: rewards, outcome, torso positions.
    pub slots: Vec<SlotStep>,
}

/// N games of one kind, stepped together (rayon, all cores), resetting
/// themselves when an episode ends. Slot `i`'s episode `k` starts from
/// [`episode_seed`]`(seed, i, k)`.
#[derive(Debug)]
pub struct VecGame {
    games: Vec<Game>,
    episodes: Vec<u64>,
    seed: u64,
}

impl VecGame {
    /// `n` games of `id`, each reset with its first episode seed.
    pub fn new(id: GameId, n: usize, seed: u64) -> Result<VecGame, GameError> {
        let first = Game::new(id)?;
        let games = (0..n)
            .map(|i| first.sibling(episode_seed(seed, i, 0)))
            .collect();
        Ok(VecGame {
            games,
            episodes: vec![0; n],
            seed,
        })
    }

    /// Number of games.
    pub fn len(&self) -> usize {
        self.games.len()
    }

    /// Whether there are no games.
    pub fn is_empty(&self) -> bool {
        self.games.is_empty()
    }

    /// The games, e.g. for sizes, blocks and bounds (all alike).
    pub fn games(&self) -> &[Game] {
        &self.games
    }

    /// Episodes started so far by slot `i` (its current episode's number).
    pub fn episode(&self, i: usize) -> u64 {
        self.episodes[i]
    }

    /// Current observations, as [`VecStep::obs`].
    pub fn observe(&self) -> [Vec<f32>; 2] {
        [0, 1].map(|a| {
            let d = self.games.first().map_or(0, |g| g.obs_dim(a));
            let mut out = vec![0.0; d * self.len()];
            for (g, o) in self.games.iter().zip(out.chunks_mut(d.max(1))) {
                g.observe_into(a, o);
            }
            out
        })
    }

    /// Steps every game with its rows of `actions0` (N × act_dim(0)) and
    /// `actions1` (N × act_dim(1)). Checks the whole batch first: on an
    /// error no game is stepped.
    pub fn step(&mut self, actions0: &[f64], actions1: &[f64]) -> Result<VecStep, GameError> {
        let mut out = VecStep::default();
        self.step_into(actions0, actions1, &mut out)?;
        Ok(out)
    }

    /// As [`VecGame::step`], reusing `out`'s buffers.
    pub fn step_into(
        &mut self,
        actions0: &[f64],
        actions1: &[f64],
        out: &mut VecStep,
    ) -> Result<(), GameError> {
        let Some(g0) = self.games.first() else {
            *out = VecStep::default();
            return Ok(());
        };
        let n = self.games.len();
        let act = [g0.act_dim(0), g0.act_dim(1)];
        let obs = [g0.obs_dim(0), g0.obs_dim(1)];
        for (agent, a) in [actions0, actions1].into_iter().enumerate() {
            crate::game::check_action_array(agent, a, n * act[agent])?;
        }
        for (a, &d) in obs.iter().enumerate() {
            out.obs[a].resize(n * d, 0.0);
            out.final_obs[a].resize(n * d, 0.0);
        }
        let idle = SlotStep {
            dense_reward: [0.0; 2],
            sparse_reward: [0.0; 2],
            dense_parts: Default::default(),
            outcome: Outcome::Running,
            reason: None,
            torso: [[0.0; 3]; 2],
            ball: [0.0; 3],
        };
        out.slots.resize(n, idle);
        let seed = self.seed;
        let [obs0, obs1] = &mut out.obs;
        let [fin0, fin1] = &mut out.final_obs;
        self.games
            .par_iter_mut()
            .zip(self.episodes.par_iter_mut())
            .zip(out.slots.par_iter_mut())
            .zip(actions0.par_chunks(act[0]).zip(actions1.par_chunks(act[1])))
            .zip(obs0.par_chunks_mut(obs[0]).zip(obs1.par_chunks_mut(obs[1])))
            .zip(fin0.par_chunks_mut(obs[0]).zip(fin1.par_chunks_mut(obs[1])))
            .enumerate()
            .for_each(
                |(i, (((((game, episode), slot), (a0, a1)), (o0, o1)), (f0, f1)))| {
                    let (parts, sparse) = game.advance(a0, a1);
                    game.observe_into(0, f0);
                    game.observe_into(1, f1);
                    *slot = SlotStep {
                        dense_reward: parts.map(|p| p.total()),
                        sparse_reward: sparse,
                        dense_parts: parts,
                        outcome: game.outcome(),
                        reason: game.end_reason(),
                        torso: [game.torso(0), game.torso(1)],
                        ball: game.ball_pos(),
                    };
                    if game.outcome() == Outcome::Running {
                        o0.copy_from_slice(f0);
                        o1.copy_from_slice(f1);
                    } else {
                        *episode += 1;
                        game.reset(episode_seed(seed, i, *episode));
                        game.observe_into(0, o0);
                        game.observe_into(1, o1);
                    }
                },
            );
        Ok(())
    }
}
