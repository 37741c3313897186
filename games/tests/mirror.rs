//! The seat swap of the sumo games against MuJoCo itself: the half-turned,
//! seat-swapped state must give agent 1 the observation agent 0 had (after
//! the map), contacts included, and the physics must play it out the same.

mod common;

use common::actions;
use dmat_games::{Game, GameId, Outcome, Starts};

/// A state mid-episode with the two bodies pressed together (so contact
/// forces are in the observations), for each sumo game. From the fixed
/// starts: the slide below is sized for agents that start facing each
/// other on the x axis.
fn pressed(id: GameId, seed: u64) -> Game {
    let mut g = Game::new(id).unwrap().with_starts(Starts::Fixed);
    g.reset(seed);
    let mut lcg = seed;
    for _ in 0..10 {
        let a = actions(&g, &mut lcg);
        g.step(&a[0], &a[1]).unwrap();
    }
    // Slide agent 1 towards agent 0 until they overlap a little.
    let mut qpos = g.qpos().to_vec();
    let (r0, r1) = (g.qpos_range(0), g.qpos_range(1));
    let gap = if id == GameId::SumoAnts { 0.95 } else { 0.3 };
    qpos[r1.start] = qpos[r0.start] + gap;
    qpos[r1.start + 1] = qpos[r0.start + 1] + 0.05;
    let qvel = g.qvel().to_vec();
    placed(&g, &qpos, &qvel)
}

/// A fresh game of `g`'s episode (ring, clock) in the state (qpos, qvel).
/// Fresh, so that both sides of a comparison start the contact solver from
/// the same (zero) warm start: MuJoCo's solution is only converged to a
/// tolerance, and light contacts show the difference.
fn placed(g: &Game, qpos: &[f64], qvel: &[f64]) -> Game {
    let mut s = Game::new(g.id()).unwrap();
    s.reset(0);
    s.set_state(qpos, qvel).unwrap();
    s.set_ring_radius(g.ring_radius());
    s.set_elapsed(g.elapsed());
    s
}

fn swapped(g: &Game) -> Game {
    let (qpos, qvel) = g.seat_swapped_state().unwrap();
    placed(g, &qpos, &qvel)
}

fn max_diff(a: &[f32], b: &[f32]) -> (f32, usize) {
    a.iter()
        .zip(b)
        .enumerate()
        .map(|(i, (x, y))| ((x - y).abs(), i))
        .fold((0.0, 0), |m, d| if d.0 > m.0 { d } else { m })
}

#[test]
fn the_swapped_state_shows_each_seat_what_the_other_saw() {
    for id in [GameId::SumoAnts, GameId::SumoHumans] {
        for seed in [3, 11] {
            let g = pressed(id, seed);
            let s = swapped(&g);
            let m = g.seat_mirror().unwrap();
            assert_eq!(m.len(), g.obs_dim(1));
            let cfrc = g
                .segments(0)
                .iter()
                .find(|x| x.name == "cfrc_ext")
                .unwrap()
                .range
                .clone();
            let o0 = g.observe(0);
            let touching = o0[cfrc].iter().any(|v| v.abs() > 1e-2);
            assert!(touching, "{id} seed {seed}: the bodies must be in contact");
            // Agent 1 of the swapped state, carried back, is agent 0 here;
            // and agent 1 here, carried, is agent 0 there.
            for (seen, want, what) in [
                (s.observe(1), o0, "seat 1 of the swap"),
                (g.observe(1), s.observe(0), "seat 1 here"),
            ] {
                let (d, i) = max_diff(&m.apply(&seen), &want);
                let seg = g.segments(0).iter().find(|x| x.range.contains(&i)).unwrap();
                assert!(
                    d < 1e-4,
                    "{id} seed {seed} {what}: entry {i} ({}) off by {d}",
                    seg.name
                );
            }
        }
    }
}

#[test]
fn the_swapped_game_plays_out_as_the_mirror_image() {
    let seed = 5;
    let mut g = pressed(GameId::SumoAnts, seed);
    let mut s = swapped(&g);
    let mut lcg = 99u64;
    for step in 0..20 {
        let a = actions(&g, &mut lcg);
        let rg = g.step(&a[0], &a[1]).unwrap();
        let rs = s.step(&a[1], &a[0]).unwrap();
        let image = match rg.outcome {
            Outcome::Win(w) => Outcome::Win(1 - w),
            o => o,
        };
        assert_eq!(image, rs.outcome, "step {step}");
        for agent in 0..2 {
            let p = g.torso(agent);
            let q = s.torso(1 - agent);
            let d = (p[0] + q[0]).abs() + (p[1] + q[1]).abs() + (p[2] - q[2]).abs();
            assert!(
                d < 1e-3,
                "step {step}: agent {agent} at {p:?}, its image at {q:?}"
            );
        }
    }
    // A half turn of the other games is no seat swap: they have roles.
    for id in [GameId::YouShallNotPass, GameId::KickAndDefend] {
        let g = Game::new(id).unwrap();
        assert!(
            g.seat_mirror().is_none() && g.seat_swapped_state().is_none(),
            "{id}"
        );
    }
}
