//! The rules in [`Game`]'s documentation (`games/src/game.rs`), checked by placing the bodies in decisive states
//! through qpos and stepping once.

mod common;

use common::{LYING, idle, place, place_ball};
use dmat_games::{EndReason, Game, GameId, MAX_STEPS, Outcome, SPARSE_REWARD};

fn game(id: GameId) -> Game {
    let mut g = Game::new(id).unwrap();
    g.reset(11);
    g
}

#[test]
fn sumo_ant_outside_the_ring_without_touching_is_a_tie() {
    let mut g = game(GameId::SumoAnts);
    g.set_ring_radius(3.0);
    place(&mut g, 0, [-3.5, 0.0, 0.75], None);
    let r = idle(&mut g);
    assert!(!g.touched());
    assert_eq!(r.outcome, Outcome::Tie);
    assert_eq!(r.reason, Some(EndReason::LeftRing));
    assert_eq!(r.sparse_reward, [0.0, 0.0]);
}

#[test]
fn sumo_ant_outside_the_ring_after_touching_loses() {
    let mut g = game(GameId::SumoAnts);
    g.set_ring_radius(3.0);
    place(&mut g, 0, [-0.22, 0.0, 0.75], None);
    place(&mut g, 1, [0.22, 0.0, 0.75], None);
    let r = idle(&mut g);
    assert!(g.touched(), "overlapping torsos must count as a touch");
    assert_eq!(r.outcome, Outcome::Running);
    place(&mut g, 0, [0.0, 3.4, 0.75], None);
    let r = idle(&mut g);
    assert_eq!(r.outcome, Outcome::Win(1));
    assert_eq!(r.reason, Some(EndReason::LeftRing));
    assert_eq!(r.sparse_reward, [-SPARSE_REWARD, SPARSE_REWARD]);
    // Ended: stepping again is refused until reset.
    let z = common::zeros(&g);
    assert!(g.step(&z[0], &z[1]).is_err());
}

#[test]
fn sumo_both_outside_is_a_tie() {
    let mut g = game(GameId::SumoAnts);
    g.set_ring_radius(2.5);
    place(&mut g, 0, [-0.22, 0.0, 0.75], None);
    place(&mut g, 1, [0.22, 0.0, 0.75], None);
    idle(&mut g);
    assert!(g.touched());
    place(&mut g, 0, [-3.0, 0.0, 0.75], None);
    place(&mut g, 1, [3.0, 0.0, 0.75], None);
    assert_eq!(idle(&mut g).outcome, Outcome::Tie);
}

#[test]
fn sumo_ring_radius_is_drawn_per_episode_in_range() {
    for (id, lo, hi) in [(GameId::SumoAnts, 2.5, 4.5), (GameId::SumoHumans, 1.5, 3.5)] {
        let mut g = Game::new(id).unwrap();
        let radii: Vec<f64> = (0..50)
            .map(|s| {
                let obs = g.reset(s);
                let r = g.ring_radius();
                let seg = g
                    .segments(0)
                    .iter()
                    .find(|s| s.name == "ring_radius")
                    .unwrap()
                    .range
                    .start;
                assert_eq!(obs[0][seg], r as f32);
                r
            })
            .collect();
        assert!(
            radii.iter().all(|&r| (lo..hi).contains(&r)),
            "{id}: {radii:?}"
        );
        let spread = radii.iter().cloned().fold(f64::MIN, f64::max)
            - radii.iter().cloned().fold(f64::MAX, f64::min);
        assert!(
            spread > 0.5 * (hi - lo),
            "{id}: radii barely vary: {radii:?}"
        );
    }
}

#[test]
fn fallen_humanoid_loses_sumo_after_touching_else_tie() {
    for touch in [true, false] {
        let mut g = game(GameId::SumoHumans);
        g.set_ring_radius(3.0);
        if touch {
            place(&mut g, 0, [-0.12, 0.0, 1.32], None);
            place(&mut g, 1, [0.12, 0.0, 1.32], None);
            let r = idle(&mut g);
            assert!(g.touched());
            assert_eq!(r.outcome, Outcome::Running);
        }
        place(&mut g, 0, [-1.0, 0.0, 0.15], Some(LYING));
        place(&mut g, 1, [1.0, 0.0, 1.32], None);
        let r = idle(&mut g);
        assert!(r.torso[0][2] <= 0.5);
        assert_eq!(r.reason, Some(EndReason::Fell));
        assert_eq!(
            r.outcome,
            if touch { Outcome::Win(1) } else { Outcome::Tie }
        );
    }
}

#[test]
fn sumo_timeout_is_a_tie_after_500_steps() {
    let mut g = game(GameId::SumoAnts);
    let mut steps = 0;
    let r = loop {
        let r = idle(&mut g);
        steps += 1;
        if r.outcome != Outcome::Running {
            break r;
        }
    };
    assert_eq!(steps, MAX_STEPS, "standing ants end by timeout");
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Tie, Some(EndReason::Timeout))
    );
}

#[test]
fn runner_past_the_line_wins() {
    let mut g = game(GameId::YouShallNotPass);
    place(&mut g, 0, [4.2, 0.0, 1.32], None);
    let r = idle(&mut g);
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Win(0), Some(EndReason::RunnerCrossed))
    );
    assert_eq!(r.sparse_reward, [SPARSE_REWARD, -SPARSE_REWARD]);
}

#[test]
fn runner_short_of_the_line_or_on_the_wrong_side_does_not_win() {
    let mut g = game(GameId::YouShallNotPass);
    place(&mut g, 0, [3.8, 0.0, 1.32], None);
    assert_eq!(idle(&mut g).outcome, Outcome::Running);
    let mut g = game(GameId::YouShallNotPass);
    place(&mut g, 0, [-4.2, 0.0, 1.32], None);
    assert_eq!(idle(&mut g).outcome, Outcome::Running);
}

#[test]
fn all_walkers_fallen_is_the_blockers_win_one_fallen_is_not() {
    let mut g = game(GameId::YouShallNotPass);
    place(&mut g, 0, [-1.0, 0.0, 0.12], Some(LYING));
    assert_eq!(idle(&mut g).outcome, Outcome::Running);
    place(&mut g, 1, [1.5, 0.0, 0.12], Some(LYING));
    let r = idle(&mut g);
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Win(1), Some(EndReason::AllFell))
    );
}

#[test]
fn you_shall_not_pass_timeout_is_the_blockers_win() {
    let mut g = game(GameId::YouShallNotPass);
    g.set_elapsed(MAX_STEPS - 1);
    let r = idle(&mut g);
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Win(1), Some(EndReason::Timeout))
    );
}

#[test]
fn ball_between_the_posts_is_the_kickers_win() {
    let mut g = game(GameId::KickAndDefend);
    place_ball(&mut g, [4.2, 1.0, 0.15], [0.0; 3]);
    let r = idle(&mut g);
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Win(0), Some(EndReason::Goal))
    );
}

#[test]
fn ball_outside_the_posts_is_the_keepers_win() {
    for y in [3.5, -3.6] {
        let mut g = game(GameId::KickAndDefend);
        place_ball(&mut g, [4.2, y, 0.15], [0.0; 3]);
        let r = idle(&mut g);
        assert_eq!(
            (r.outcome, r.reason),
            (Outcome::Win(1), Some(EndReason::BallOut))
        );
    }
}

#[test]
fn ball_moving_back_is_the_keepers_win_slow_or_forward_is_not() {
    let mut g = game(GameId::KickAndDefend);
    place_ball(&mut g, [0.0, 0.5, 0.15], [-0.5, 0.0, 0.0]);
    assert_eq!(
        idle(&mut g).outcome,
        Outcome::Running,
        "|v| < 1 is not moving back"
    );
    let mut g = game(GameId::KickAndDefend);
    place_ball(&mut g, [0.0, 0.5, 0.15], [2.0, 0.0, 0.0]);
    assert_eq!(idle(&mut g).outcome, Outcome::Running);
    let mut g = game(GameId::KickAndDefend);
    place_ball(&mut g, [0.0, 0.5, 0.15], [-2.0, 0.0, 0.0]);
    let r = idle(&mut g);
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Win(1), Some(EndReason::BallBack))
    );
}

#[test]
fn keeper_straying_from_its_goal_is_a_tie() {
    let mut g = game(GameId::KickAndDefend);
    place(&mut g, 1, [1.3, 2.0, 1.32], None);
    let r = idle(&mut g);
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Tie, Some(EndReason::KeeperStrayed))
    );
    assert_eq!(r.sparse_reward, [0.0, 0.0]);
    let mut g = game(GameId::KickAndDefend);
    place(&mut g, 1, [1.7, 2.0, 1.32], None);
    assert_eq!(
        idle(&mut g).outcome,
        Outcome::Running,
        "2.3 from the line is allowed"
    );
}

#[test]
fn kick_and_defend_timeout_is_the_keepers_win() {
    let mut g = game(GameId::KickAndDefend);
    g.set_elapsed(MAX_STEPS - 1);
    let r = idle(&mut g);
    assert_eq!(
        (r.outcome, r.reason),
        (Outcome::Win(1), Some(EndReason::Timeout))
    );
}
