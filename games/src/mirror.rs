//! The seat swap of the sumo games: a half turn of the world about the
//! ring's vertical axis maps every state onto one with the two agents'
//! places exchanged (the bodies are the same template, agent 1 placed at
//! the mirrored x and turned half a turn, the ring is round, and the reset
//! noise and both start distributions are symmetric under the turn). An
//! agent trained in seat 0 therefore plays seat 1 exactly as well once its
//! observation is carried over by that turn, which lets one self-play
//! policy sit on either side of a contest.
//!
//! The map is a signed permutation of the observation (world-frame x and y
//! flip sign; free-joint quaternions are multiplied by the half turn, which
//! permutes and signs their components; body-frame and joint quantities are
//! unchanged), so it folds exactly into a network's first layer.

use crate::GameId;
use crate::game::Game;

/// A signed permutation of an observation: `out[i] = sign[i] · obs[source[i]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct SeatMirror {
    pub source: Vec<usize>,
    pub sign: Vec<f32>,
}

impl SeatMirror {
    pub fn len(&self) -> usize {
        self.source.len()
    }

    pub fn is_empty(&self) -> bool {
        self.source.is_empty()
    }

    /// `obs` (length [`SeatMirror::len`]) carried over the half turn.
    pub fn apply(&self, obs: &[f32]) -> Vec<f32> {
        self.source
            .iter()
            .zip(&self.sign)
            .map(|(&s, &g)| g * obs[s])
            .collect()
    }
}

/// How a free joint's quaternion (w, x, y, z) is carried from seat 0 to
/// seat 1: q ↦ q_z(π) ⊗ q with q_z(π) = (0, 0, 0, 1), i.e.
/// (w, x, y, z) ↦ (−z, −y, x, w). Agent 0 starts at (1, 0, 0, 0) and agent
/// 1 at (0, 0, 0, 1); the opposite direction is the inverse map (a
/// quaternion and its negative are one rotation, but not one observation).
const QUAT_TO_SEAT1: [(usize, f32); 4] = [(3, -1.0), (2, -1.0), (1, 1.0), (0, 1.0)];
/// The inverse of [`QUAT_TO_SEAT1`]: (a, b, c, d) ↦ (d, c, −b, −a).
const QUAT_TO_SEAT0: [(usize, f32); 4] = [(3, 1.0), (2, 1.0), (1, -1.0), (0, -1.0)];

/// Signs of a 6-vector of spatial quantities in a world-oriented frame
/// (rotation part, then translation part): x and y flip, z stays.
const SPATIAL: [f32; 6] = [-1.0, -1.0, 1.0, -1.0, -1.0, 1.0];

/// Signs of MuJoCo's 10-number com-based inertia (Ixx Iyy Izz Ixy Ixz Iyz,
/// m·x m·y m·z, m) under the half turn: products with one of x, y flip.
const CINERT: [f32; 10] = [1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0, 1.0, 1.0];

/// One agent's qpos (free joint, then hinges) under the half turn, as
/// (offset within the block it is read from, sign) per entry: x and y flip,
/// the quaternion maps by `quat`, z and the hinges stay.
fn qpos_map(len: usize, quat: &[(usize, f32); 4]) -> impl Iterator<Item = (usize, f32)> + '_ {
    [(0, -1.0), (1, -1.0), (2, 1.0)]
        .into_iter()
        .chain(quat.iter().map(|&(k, g)| (3 + k, g)))
        .chain((7..len).map(|i| (i, 1.0)))
}

/// A free joint's velocity-like block (linear part in the world frame,
/// angular part in the body frame, as MuJoCo orders a free joint's dofs)
/// followed by hinges: only the linear x and y flip.
fn qvel_map(len: usize) -> impl Iterator<Item = (usize, f32)> {
    [(0, -1.0), (1, -1.0)]
        .into_iter()
        .chain((2..len).map(|i| (i, 1.0)))
}

/// Appends a block's map, read from `at` on.
fn push(m: &mut SeatMirror, at: usize, map: impl Iterator<Item = (usize, f32)>) {
    for (k, g) in map {
        m.source.push(at + k);
        m.sign.push(g);
    }
}

/// Appends `count` blocks of `signs.len()` numbers, each signed by `signs`.
fn repeated(m: &mut SeatMirror, at: usize, count: usize, signs: &[f32]) {
    for b in 0..count {
        push(m, at + b * signs.len(), signs.iter().copied().enumerate());
    }
}

impl Game {
    /// The map that carries agent 1's observation to the observation agent
    /// 0 makes in the half-turned state with the seats exchanged
    /// ([`Game::seat_swapped_state`]), so that a seat-0 policy π plays seat
    /// 1 as `π(mirror.apply(obs1))`. `None` for the games whose two sides
    /// play different roles.
    pub fn seat_mirror(&self) -> Option<SeatMirror> {
        if !self.seats_mirrored() {
            return None;
        }
        let nbody = self.id().body().nbody();
        let mut m = SeatMirror {
            source: Vec::new(),
            sign: Vec::new(),
        };
        for seg in self.segments(1) {
            let (at, len) = (seg.range.start, seg.range.len());
            match seg.name {
                // Own quaternion: seat 1 back to seat 0.
                "qpos" => push(&mut m, at, qpos_map(len, &QUAT_TO_SEAT0)),
                // The opponent's: it sits in seat 0 and is seen as seat 1.
                "opponent_qpos" => push(&mut m, at, qpos_map(len, &QUAT_TO_SEAT1)),
                "qvel" | "qfrc_actuator" => push(&mut m, at, qvel_map(len)),
                "cfrc_ext" | "cvel" => repeated(&mut m, at, nbody, &SPATIAL),
                "cinert" => repeated(&mut m, at, nbody, &CINERT),
                // Row-major body-to-world rotation: the turn negates rows x, y.
                "torso_xmat" => repeated(
                    &mut m,
                    at,
                    1,
                    &[-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 1.0, 1.0, 1.0],
                ),
                _ => repeated(&mut m, at, 1, &vec![1.0; len]),
            }
        }
        debug_assert_eq!(m.len(), self.obs_dim(1));
        Some(m)
    }

    /// Whether the two seats are mirror images (the sumo games).
    fn seats_mirrored(&self) -> bool {
        matches!(self.id(), GameId::SumoAnts | GameId::SumoHumans)
    }

    /// The current state turned half a turn about the ring's axis with the
    /// seats exchanged, as (qpos, qvel) for [`Game::set_state`]: agent 1's
    /// body goes where agent 0's was, and the reverse. `None` where
    /// [`Game::seat_mirror`] is.
    pub fn seat_swapped_state(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        if !self.seats_mirrored() {
            return None;
        }
        let (qpos, qvel) = (self.qpos(), self.qvel());
        let (mut p, mut v) = (qpos.to_vec(), qvel.to_vec());
        for (from, quat) in [(0, &QUAT_TO_SEAT1), (1, &QUAT_TO_SEAT0)] {
            let (src, dst) = (self.qpos_range(from), self.qpos_range(1 - from));
            let s = &qpos[src];
            for (d, (k, g)) in p[dst].iter_mut().zip(qpos_map(s.len(), quat)) {
                *d = f64::from(g) * s[k];
            }
            let (src, dst) = (self.qvel_range(from), self.qvel_range(1 - from));
            let s = &qvel[src];
            for (d, (k, g)) in v[dst].iter_mut().zip(qvel_map(s.len())) {
                *d = f64::from(g) * s[k];
            }
        }
        Some((p, v))
    }
}
