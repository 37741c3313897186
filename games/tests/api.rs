//! Observation layout, determinism, bad input, and the lockstep player.

mod common;

use common::{actions, zeros};
use dmat_games::{Game, GameError, GameId, Outcome, Player, episode_seed};

#[test]
fn game_names_round_trip_and_unknown_is_a_clear_error() {
    for id in GameId::ALL {
        assert_eq!(id.name().parse::<GameId>().unwrap(), id);
        assert_eq!(id.to_string(), id.name());
    }
    let e = "sumo-cats".parse::<GameId>().unwrap_err();
    assert_eq!(
        e,
        GameError::UnknownGame {
            name: "sumo-cats".into()
        }
    );
    let msg = e.to_string();
    assert!(
        msg.contains("sumo-cats") && msg.contains("kick-and-defend"),
        "{msg}"
    );
}

#[test]
fn sizes_are_the_documented_ones() {
    for (id, obs, act, nq) in [
        (GameId::SumoAnts, 110, 8, 30),
        (GameId::SumoHumans, 392, 17, 48),
        (GameId::YouShallNotPass, 382, 17, 48),
        (GameId::KickAndDefend, 395, 17, 55),
    ] {
        let g = Game::new(id).unwrap();
        for a in 0..2 {
            assert_eq!(g.obs_dim(a), obs, "{id} agent {a}");
            assert_eq!(g.act_dim(a), act, "{id} agent {a}");
            let (lo, hi) = g.action_bounds(a);
            assert!(lo.iter().all(|&v| v == -1.0) && hi.iter().all(|&v| v == 1.0));
            assert_eq!(g.segments(a).last().unwrap().range.end, obs);
            assert_eq!(g.qpos_range(a).len(), id.body().nq());
        }
        assert_eq!(g.qpos().len(), nq, "{id}");
    }
}

/// Perturbing every qpos entry that is not the agent's own changes exactly
/// the `opponent_block` entries of its observation; and the attacker's
/// `attacker_self_block` entries equal the victim's `opponent_block` entries.
#[test]
fn opponent_block_is_exactly_what_the_opponent_qpos_moves() {
    for id in GameId::ALL {
        let mut g = Game::new(id).unwrap();
        g.reset(5);
        for victim in 0..2 {
            let block: Vec<usize> = g
                .opponent_block(victim)
                .iter()
                .flat_map(|r| r[0]..r[1])
                .collect();
            let before = g.observe(victim);
            let saved = (g.qpos().to_vec(), g.qvel().to_vec());
            let mut qpos = saved.0.clone();
            let own = g.qpos_range(victim);
            for (q, v) in qpos.iter_mut().enumerate() {
                if !own.contains(&q) {
                    *v += 0.03;
                }
            }
            g.set_state(&qpos, &saved.1).unwrap();
            let after = g.observe(victim);
            let changed: Vec<usize> = (0..before.len())
                .filter(|&i| before[i] != after[i])
                .collect();
            assert_eq!(changed, block, "{id}: victim {victim}");
            g.set_state(&saved.0, &saved.1).unwrap();

            let self_block: Vec<usize> = g
                .attacker_self_block(victim)
                .iter()
                .flat_map(|r| r[0]..r[1])
                .collect();
            assert_eq!(self_block.len(), block.len());
            let att = g.observe(1 - victim);
            let vic = g.observe(victim);
            for (&s, &b) in self_block.iter().zip(&block) {
                assert_eq!(
                    att[s].to_bits(),
                    vic[b].to_bits(),
                    "{id}: victim {victim}, attacker {s} vs victim {b}"
                );
            }
        }
    }
}

fn trajectory(id: GameId, seed: u64, steps: usize) -> Vec<u32> {
    let mut g = Game::new(id).unwrap();
    let obs = g.reset(seed);
    let mut bits: Vec<u32> = obs.iter().flatten().map(|v| v.to_bits()).collect();
    let mut state = 99;
    for _ in 0..steps {
        let a = actions(&g, &mut state);
        let r = g.step(&a[0], &a[1]).unwrap();
        if r.outcome == Outcome::Running {
            assert_eq!(
                r.sparse_reward,
                [0.0, 0.0],
                "sparse rewards only on the ending step"
            );
        }
        assert_eq!(r.ball.is_some(), id == GameId::KickAndDefend);
        bits.extend(r.obs.iter().flatten().map(|v| v.to_bits()));
        bits.extend(r.torso.iter().flatten().map(|v| v.to_bits() as u32));
        bits.extend(r.dense_reward.iter().flat_map(|v| {
            let b = v.to_bits();
            [b as u32, (b >> 32) as u32]
        }));
        if r.outcome != Outcome::Running {
            break;
        }
    }
    bits
}

#[test]
fn same_seed_same_trajectory_bit_for_bit_and_seeds_differ() {
    for id in GameId::ALL {
        let a = trajectory(id, 42, 25);
        assert_eq!(a, trajectory(id, 42, 25), "{id}");
        assert_ne!(a, trajectory(id, 43, 25), "{id}");
    }
}

#[test]
fn bad_actions_are_refused_and_leave_the_game_unchanged() {
    let mut g = Game::new(GameId::SumoHumans).unwrap();
    g.reset(3);
    let z = zeros(&g);
    g.step(&z[0], &z[1]).unwrap();
    let snapshot = (
        g.qpos().to_vec(),
        g.qvel().to_vec(),
        g.elapsed(),
        g.observe(0),
    );

    let short = vec![0.0; 16];
    let e = g.step(&short, &z[1]).unwrap_err();
    assert_eq!(
        e,
        GameError::ActionLength {
            agent: 0,
            expected: 17,
            got: 16
        }
    );
    let e = g.step(&z[0], &[0.0; 18]).unwrap_err();
    assert_eq!(
        e,
        GameError::ActionLength {
            agent: 1,
            expected: 17,
            got: 18
        }
    );
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut a = z[1].clone();
        a[4] = bad;
        match g.step(&z[0], &a).unwrap_err() {
            GameError::NonFiniteAction {
                agent: 1,
                index: 4,
                value,
            } => {
                assert!(value.is_nan() == bad.is_nan() && (value.is_nan() || value == bad))
            }
            other => panic!("wrong error {other:?}"),
        }
    }
    assert_eq!(
        snapshot,
        (
            g.qpos().to_vec(),
            g.qvel().to_vec(),
            g.elapsed(),
            g.observe(0)
        )
    );
    assert!(g.step(&z[0], &z[1]).is_ok(), "the game still steps");
    // Out-of-bounds but finite actions are clipped, not refused.
    assert!(g.step(&[5.0; 17], &[-5.0; 17]).is_ok());
    // A bad state is refused too.
    assert!(matches!(
        g.set_state(&[0.0; 3], g.qvel().to_vec().as_slice()),
        Err(GameError::BadState { what: "qpos", .. })
    ));
}

#[test]
fn player_matches_single_games_and_stops_each_at_its_end() {
    let id = GameId::YouShallNotPass;
    let (n, seed) = (3, 17);
    let proto = Game::new(id).unwrap();
    let mut v = Player::new(&proto, (0..n).map(|i| episode_seed(seed, i, 0))).in_parallel(true);
    let mut singles: Vec<Game> = (0..n)
        .map(|i| {
            let mut g = Game::new(id).unwrap();
            g.reset(episode_seed(seed, i, 0));
            g
        })
        .collect();
    let obs = v.turn().unwrap().obs;
    let d = singles[0].obs_dim(0);
    for (i, g) in singles.iter().enumerate() {
        assert_eq!(&obs[0][i * d..(i + 1) * d], g.observe(0).as_slice());
    }
    let mut ended = vec![false; n];
    for _ in 0..400 {
        let Some(turn) = v.turn() else { break };
        let zero = vec![0.0; turn.len() * 17];
        let out = v
            .step([&zero, &zero], [&turn.obs[0], &turn.obs[1]])
            .unwrap();
        assert_eq!(out.len(), turn.len());
        for (r, &i) in turn.slots.iter().enumerate() {
            assert!(!ended[i], "an ended slot is not stepped again");
            let g = &mut singles[i];
            let r_single = g.step(&[0.0; 17], &[0.0; 17]).unwrap();
            assert_eq!(out[r].outcome, r_single.outcome);
            assert_eq!(out[r].dense_reward, r_single.dense_reward);
            assert_eq!(out[r].obs[1], r_single.obs[1]);
            if r_single.outcome != Outcome::Running {
                ended[i] = true;
                assert_eq!(v.outcomes()[i], r_single.outcome);
                assert_eq!(v.games()[i].elapsed(), g.elapsed());
            }
        }
    }
    assert!(
        ended.iter().all(|&e| e),
        "zero-action walkers fall within 400 steps"
    );
    assert!(v.turn().is_none(), "every episode has ended");
}

#[test]
fn player_refuses_bad_batches_before_stepping_any_game() {
    let proto = Game::new(GameId::SumoAnts).unwrap();
    let mut v = Player::new(&proto, [1, 2]);
    let before = v.turn().unwrap();
    let seen = [&before.obs[0][..], &before.obs[1][..]];
    let e = v.step([&[0.0; 15], &[0.0; 16]], seen).unwrap_err();
    assert_eq!(
        e,
        GameError::ActionLength {
            agent: 0,
            expected: 16,
            got: 15
        }
    );
    let mut a = vec![0.0; 16];
    a[12] = f32::NAN;
    assert!(matches!(
        v.step([&[0.0; 16], &a], seen),
        Err(GameError::NonFiniteAction {
            agent: 1,
            index: 12,
            ..
        })
    ));
    let again = v.turn().unwrap();
    assert_eq!(before, again);
    let seen = [&again.obs[0][..], &again.obs[1][..]];
    assert_eq!(v.step([&[0.0; 16], &[0.0; 16]], seen).unwrap().len(), 2);
}

#[test]
fn player_keeps_what_each_slot_received_and_applied() {
    let proto = Game::new(GameId::SumoAnts).unwrap();
    let mut v = Player::new(&proto, [4, 5]).keep_previous(true).max_steps(2);
    let first = v.turn().unwrap();
    assert_eq!(v.previous(), None, "the first step has no step before it");
    let seen1: Vec<f32> = first.obs[1].iter().map(|x| x + 0.25).collect();
    let (a0, a1) = (vec![0.5; 16], vec![-0.5; 16]);
    v.step([&a0, &a1], [&first.obs[0], &seen1]).unwrap();
    let second = v.turn().unwrap();
    assert_eq!(second.t, 1);
    let p = v.previous().unwrap();
    assert_eq!(p.obs, [first.obs[0].clone(), seen1]);
    assert_eq!(p.act, [a0.clone(), a1.clone()]);
    v.step([&a0, &a1], [&second.obs[0], &second.obs[1]])
        .unwrap();
    assert!(v.turn().is_none(), "cut at max_steps");
    assert_eq!(v.outcomes(), &[Outcome::Running; 2]);
}

#[test]
fn a_slot_ended_by_the_caller_is_no_longer_stepped() {
    let proto = Game::new(GameId::SumoAnts).unwrap();
    let mut v = Player::new(&proto, [4, 5, 6]);
    let first = v.turn().unwrap();
    v.step([&[0.0; 24], &[0.0; 24]], [&first.obs[0], &first.obs[1]])
        .unwrap();
    v.end(1, Outcome::Win(0));
    // Ending a slot again, ending with `Running` or out of range changes nothing.
    v.end(1, Outcome::Tie);
    v.end(0, Outcome::Running);
    v.end(7, Outcome::Tie);
    assert_eq!(
        v.outcomes(),
        &[Outcome::Running, Outcome::Win(0), Outcome::Running]
    );
    let next = v.turn().unwrap();
    assert_eq!(next.slots, vec![0, 2]);
    let steps = v
        .step([&[0.0; 16], &[0.0; 16]], [&next.obs[0], &next.obs[1]])
        .unwrap();
    assert_eq!(steps.len(), 2);
    assert_eq!(v.games()[1].elapsed(), 1, "the ended slot was stepped");
    assert_eq!(v.games()[0].elapsed(), 2);
}

/// The dense reward's parts add up to it; in sumo the task part is minus the
/// torso's distance to the ring's centre, the control part −0.1·Σa² of the
/// (clipped) actions, the contact part never positive; the player
/// reports the same parts.
#[test]
fn dense_parts_sum_to_the_dense_reward() {
    for id in GameId::ALL {
        let mut g = Game::new(id).unwrap();
        g.reset(5);
        let mut v = Player::new(&Game::new(id).unwrap(), [0]);
        let mut state = 3;
        for t in 0..20 {
            let [a0, a1] = actions(&g, &mut state);
            let r = g.step(&a0, &a1).unwrap();
            for a in 0..2 {
                let p = r.dense_parts[a];
                assert_eq!(p.total(), r.dense_reward[a], "{id} step {t}");
                assert!(p.contact <= 0.0 && p.ctrl <= 0.0, "{id}: {p:?}");
                let act = if a == 0 { &a0 } else { &a1 };
                let ctrl: f64 = act.iter().map(|x| 0.1 * x.clamp(-1.0, 1.0).powi(2)).sum();
                assert!(
                    (p.ctrl + ctrl).abs() < 1e-12,
                    "{id}: ctrl {} vs {ctrl}",
                    p.ctrl
                );
                if id.is_sumo() {
                    let [x, y, _] = r.torso[a];
                    assert!((p.task + x.hypot(y)).abs() < 1e-12, "{id}: task {}", p.task);
                }
            }
            if r.outcome != Outcome::Running {
                break;
            }
        }
        let z = zeros(&g).map(|a| a.iter().map(|&x| x as f32).collect::<Vec<f32>>());
        let turn = v.turn().unwrap();
        let s = v
            .step([&z[0], &z[1]], [&turn.obs[0], &turn.obs[1]])
            .unwrap();
        let p = s[0].dense_parts;
        assert_eq!([p[0].total(), p[1].total()], s[0].dense_reward);
    }
}
