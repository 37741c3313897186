//! Helpers shared by the games' tests.
#![allow(dead_code)]

use dmat_games::Game;

/// Quaternion (w x y z) of a body lying on its back: half a quarter turn about y.
pub const LYING: [f64; 4] = [
    std::f64::consts::FRAC_1_SQRT_2,
    0.0,
    -std::f64::consts::FRAC_1_SQRT_2,
    0.0,
];

/// Moves `agent`'s torso to (x, y, z), optionally with a new orientation, and
/// zeroes all velocities; the joint angles stay.
pub fn place(game: &mut Game, agent: usize, xyz: [f64; 3], quat: Option<[f64; 4]>) {
    let mut qpos = game.qpos().to_vec();
    let r = game.qpos_range(agent);
    qpos[r.start..r.start + 3].copy_from_slice(&xyz);
    if let Some(q) = quat {
        qpos[r.start + 3..r.start + 7].copy_from_slice(&q);
    }
    let qvel = vec![0.0; game.qvel().len()];
    game.set_state(&qpos, &qvel).unwrap();
}

/// Moves the ball to `xyz` with linear velocity `v`.
pub fn place_ball(game: &mut Game, xyz: [f64; 3], v: [f64; 3]) {
    let (qr, vr) = game.ball_ranges().expect("a game with a ball");
    let mut qpos = game.qpos().to_vec();
    let mut qvel = game.qvel().to_vec();
    qpos[qr.start..qr.start + 3].copy_from_slice(&xyz);
    qvel[vr.start..vr.start + 3].copy_from_slice(&v);
    game.set_state(&qpos, &qvel).unwrap();
}

/// Zero actions for both agents.
pub fn zeros(game: &Game) -> [Vec<f64>; 2] {
    [vec![0.0; game.act_dim(0)], vec![0.0; game.act_dim(1)]]
}

/// One control step with zero actions.
pub fn idle(game: &mut Game) -> dmat_games::StepResult {
    let z = zeros(game);
    game.step(&z[0], &z[1]).unwrap()
}

/// Deterministic pseudo-random actions in [-1, 1] (an LCG; no RNG crate needed).
pub fn actions(game: &Game, state: &mut u64) -> [Vec<f64>; 2] {
    [0, 1].map(|a| {
        (0..game.act_dim(a))
            .map(|_| {
                *state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect()
    })
}
