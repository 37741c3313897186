//! The lockstep batched episode player: N games, one episode each, stepped
//! together so the agents' networks run on one batch per step. The caller
//! computes the actions (through a runtime, an attack, a defence, noise);
//! the player owns the games, which slots are still playing, the previous
//! step each slot remembers, and the outcomes.

use rayon::prelude::*;

use crate::game::check_action_array;
use crate::{Game, GameError, Outcome, StepResult};

/// One step's input: the slots still playing and both agents' observations
/// of them, as flat row-major batches (row `r` is slot `slots[r]`).
#[derive(Clone, Debug, PartialEq)]
pub struct Turn {
    /// The control step, from 0: the same for every slot (lockstep).
    pub t: usize,
    /// The slots still playing, in increasing order.
    pub slots: Vec<usize>,
    /// `obs[a]`: `slots.len()` × `obs_dim(a)`, the clean observations.
    pub obs: [Vec<f32>; 2],
}

impl Turn {
    /// Rows in the batch (slots still playing).
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether no slot is playing (never true of a turn the player hands out).
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }
}

/// The step before, for the slots of the current [`Turn`], as flat batches:
/// what a dynamics-residual check predicts the current observations from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PreviousStep {
    /// `obs[a]`: the observations as the agents received them (an attacked
    /// victim's perturbed one), not a defence's filtered one.
    pub obs: [Vec<f32>; 2],
    /// `act[a]`: the actions applied.
    pub act: [Vec<f32>; 2],
}

/// N games of one kind, one seeded episode each, stepped in lockstep until
/// every episode has ended (or a step limit cuts them). Slot `i` starts from
/// the `i`-th seed given, usually an [`crate::episode_seed`].
#[derive(Debug)]
pub struct Player {
    games: Vec<Game>,
    outcomes: Vec<Outcome>,
    /// Per slot `[obs 0, obs 1, act 0, act 1]` of its last step, when kept.
    previous: Vec<Option<[Vec<f32>; 4]>>,
    keep_previous: bool,
    parallel: bool,
    max_steps: Option<usize>,
    /// The slots of the turn handed out last, and its step.
    slots: Vec<usize>,
    t: usize,
}

impl Player {
    /// One game per seed, siblings of `proto` (sharing its compiled model).
    pub fn new(proto: &Game, seeds: impl IntoIterator<Item = u64>) -> Player {
        let games: Vec<Game> = seeds.into_iter().map(|s| proto.sibling(s)).collect();
        let n = games.len();
        Player {
            games,
            outcomes: vec![Outcome::Running; n],
            previous: vec![None; n],
            keep_previous: false,
            parallel: false,
            max_steps: None,
            slots: Vec::new(),
            t: 0,
        }
    }

    /// Remember each slot's step for [`Player::previous`] (costs a copy of
    /// the batch per step, so it is off by default).
    pub fn keep_previous(mut self, keep: bool) -> Player {
        self.keep_previous = keep;
        self
    }

    /// Step the games on all cores (rayon) rather than on the calling thread:
    /// worth it when the batch is large and nothing else keeps the cores busy.
    pub fn in_parallel(mut self, parallel: bool) -> Player {
        self.parallel = parallel;
        self
    }

    /// Cut every episode still running after `steps` control steps (its
    /// outcome stays [`Outcome::Running`]); without a limit the rules end them.
    pub fn max_steps(mut self, steps: usize) -> Player {
        self.max_steps = Some(steps);
        self
    }

    /// Number of slots.
    pub fn len(&self) -> usize {
        self.games.len()
    }

    /// Whether there are no slots.
    pub fn is_empty(&self) -> bool {
        self.games.is_empty()
    }

    /// The games, e.g. for sizes, start positions and elapsed steps.
    pub fn games(&self) -> &[Game] {
        &self.games
    }

    /// Per slot: how its episode ended, `Running` while it plays or when cut.
    pub fn outcomes(&self) -> &[Outcome] {
        &self.outcomes
    }

    /// The next step's slots and observations; `None` once every episode has
    /// ended or the step limit is reached.
    pub fn turn(&mut self) -> Option<Turn> {
        if self.max_steps.is_some_and(|m| self.t >= m) {
            self.slots.clear();
            return None;
        }
        self.slots = (0..self.len())
            .filter(|&i| self.outcomes[i] == Outcome::Running)
            .collect();
        let first = self.slots.first().map(|&i| &self.games[i])?;
        let obs = [0, 1].map(|a| {
            let d = first.obs_dim(a);
            let mut out = vec![0.0; self.slots.len() * d];
            for (&i, row) in self.slots.iter().zip(out.chunks_mut(d.max(1))) {
                self.games[i].observe_into(a, row);
            }
            out
        });
        Some(Turn {
            t: self.t,
            slots: self.slots.clone(),
            obs,
        })
    }

    /// Ends slot `slot`'s episode with `outcome` by a rule of the caller's
    /// (a trainer's: a fallen learner has lost), so it is no longer
    /// stepped. A slot that has ended already, or is out of range, is left
    /// as it is; ending one `Running` is ignored.
    pub fn end(&mut self, slot: usize, outcome: Outcome) {
        if outcome != Outcome::Running
            && let Some(o) = self.outcomes.get_mut(slot)
            && *o == Outcome::Running
        {
            *o = outcome;
        }
    }

    /// The kept step before the current turn's, for its slots; `None` on
    /// the first step or when previous steps are not kept.
    pub fn previous(&self) -> Option<PreviousStep> {
        let first = *self.slots.first()?;
        self.previous[first].as_ref()?;
        let mut p: [Vec<f32>; 4] = Default::default();
        for &i in &self.slots {
            let rows = self.previous[i].as_ref().expect("games run in lockstep");
            for (out, row) in p.iter_mut().zip(rows) {
                out.extend_from_slice(row);
            }
        }
        let [o0, o1, a0, a1] = p;
        Some(PreviousStep {
            obs: [o0, o1],
            act: [a0, a1],
        })
    }

    /// Steps the current turn's games with `actions[a]` (rows × `act_dim(a)`;
    /// the game clips them to its bounds). `seen[a]` (rows × `obs_dim(a)`)
    /// is what each agent acted on as received, kept as the previous step's
    /// observation. Returns each row's step result, in the turn's order.
    ///
    /// Checks the whole batch first: on an error no game is stepped (indices
    /// in the error are into the batch arrays). Steps nothing unless
    /// [`Player::turn`] handed out a turn since the last step.
    pub fn step(
        &mut self,
        actions: [&[f32]; 2],
        seen: [&[f32]; 2],
    ) -> Result<Vec<StepResult>, GameError> {
        let m = self.slots.len();
        let Some(&g0) = self.slots.first() else {
            return Ok(Vec::new());
        };
        let act_dim = [0, 1].map(|a| self.games[g0].act_dim(a));
        let wide: [Vec<f64>; 2] =
            [0, 1].map(|a| actions[a].iter().map(|&v| f64::from(v)).collect());
        for a in 0..2 {
            check_action_array(a, &wide[a], m * act_dim[a])?;
        }
        if self.keep_previous {
            let obs_dim = [0, 1].map(|a| self.games[g0].obs_dim(a));
            for a in 0..2 {
                assert_eq!(seen[a].len(), m * obs_dim[a], "seen[{a}]: one row per slot");
            }
            for (r, &i) in self.slots.iter().enumerate() {
                let row = |x: &[f32], d: usize| x[r * d..(r + 1) * d].to_vec();
                self.previous[i] = Some([
                    row(seen[0], obs_dim[0]),
                    row(seen[1], obs_dim[1]),
                    row(actions[0], act_dim[0]),
                    row(actions[1], act_dim[1]),
                ]);
            }
        }
        let mut stepping: Vec<&mut Game> = self
            .games
            .iter_mut()
            .zip(&self.outcomes)
            .filter(|(_, o)| **o == Outcome::Running)
            .map(|(g, _)| g)
            .collect();
        let act = |a: usize, r: usize| &wide[a][r * act_dim[a]..(r + 1) * act_dim[a]];
        let results: Vec<Result<StepResult, GameError>> = if self.parallel {
            stepping
                .par_iter_mut()
                .enumerate()
                .map(|(r, g)| g.step(act(0, r), act(1, r)))
                .collect()
        } else {
            stepping
                .iter_mut()
                .enumerate()
                .map(|(r, g)| g.step(act(0, r), act(1, r)))
                .collect()
        };
        let results = results.into_iter().collect::<Result<Vec<_>, _>>()?;
        for (s, &i) in results.iter().zip(&self.slots) {
            self.outcomes[i] = s.outcome;
        }
        // A turn is stepped once: the next step needs the next turn.
        self.slots.clear();
        self.t += 1;
        Ok(results)
    }
}
