//! The C ABI against the Rust game it wraps: a batch played through the C
//! functions equals `dmat_games::Game`s played with the same seeds and
//! actions, step for step and bit for bit; bad arguments are refused with
//! their status and a message naming them, and change nothing.

use std::ffi::{CStr, CString};
use std::ptr;

use dmat_games::*;
use games::{Game, GameId, Outcome, SPARSE_REWARD, Starts};

fn last_error() -> String {
    // SAFETY: never NULL, NUL-terminated.
    unsafe { CStr::from_ptr(dmat_games_last_error()) }
        .to_string_lossy()
        .into_owned()
}

/// An open batch, freed on drop.
struct Batch {
    h: *mut DmatGames,
    info: DmatGamesInfo,
}

impl Drop for Batch {
    fn drop(&mut self) {
        // SAFETY: opened by `open` and freed once.
        unsafe { dmat_games_free(self.h) };
    }
}

fn open(game: &str, n: usize, opts: Option<DmatGamesOptions>) -> Result<Batch, (u32, String)> {
    let name = CString::new(game).unwrap();
    let mut h = ptr::null_mut();
    let o = opts.as_ref().map_or(ptr::null(), |o| o as *const _);
    // SAFETY: valid string, options and out pointer.
    let s = unsafe { dmat_games_open(name.as_ptr(), n, o, &mut h) };
    if s != 0 {
        return Err((s, last_error()));
    }
    let mut info = DmatGamesInfo {
        games: 0,
        obs_dim: [0; 2],
        act_dim: [0; 2],
        max_steps: 0,
    };
    // SAFETY: a live handle, a valid out.
    assert_eq!(unsafe { dmat_games_info(h, &mut info) }, 0);
    Ok(Batch { h, info })
}

/// What one step wrote.
#[derive(Clone, Debug, PartialEq)]
struct Step {
    obs: [Vec<f32>; 2],
    outcome: Vec<f64>,
    shaping: Vec<f64>,
    parts: Vec<f64>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    winner: Vec<i32>,
}

impl Batch {
    fn reset(&self, seeds: &[u64], mask: Option<&[u8]>) -> Result<[Vec<f32>; 2], (u32, String)> {
        let n = self.info.games;
        let mut o0 = vec![f32::NAN; n * self.info.obs_dim[0]];
        let mut o1 = vec![f32::NAN; n * self.info.obs_dim[1]];
        let (m, ml) = mask.map_or((ptr::null(), 0), |m| (m.as_ptr(), m.len()));
        // SAFETY: every buffer is valid for its count.
        let s = unsafe {
            dmat_games_reset(
                self.h,
                seeds.as_ptr(),
                seeds.len(),
                m,
                ml,
                o0.as_mut_ptr(),
                o0.len(),
                o1.as_mut_ptr(),
                o1.len(),
            )
        };
        if s != 0 {
            return Err((s, last_error()));
        }
        Ok([o0, o1])
    }

    fn step(&self, a0: &[f32], a1: &[f32]) -> Result<Step, (u32, String)> {
        let n = self.info.games;
        let mut s = Step {
            obs: [
                vec![f32::NAN; n * self.info.obs_dim[0]],
                vec![f32::NAN; n * self.info.obs_dim[1]],
            ],
            outcome: vec![f64::NAN; 2 * n],
            shaping: vec![f64::NAN; 2 * n],
            parts: vec![f64::NAN; 2 * DMAT_GAMES_SHAPING_PARTS * n],
            terminated: vec![9; n],
            truncated: vec![9; n],
            winner: vec![9; n],
        };
        let out = DmatGamesStep {
            obs0: s.obs[0].as_mut_ptr(),
            obs0_len: s.obs[0].len(),
            obs1: s.obs[1].as_mut_ptr(),
            obs1_len: s.obs[1].len(),
            outcome_reward: s.outcome.as_mut_ptr(),
            outcome_reward_len: s.outcome.len(),
            shaping_reward: s.shaping.as_mut_ptr(),
            shaping_reward_len: s.shaping.len(),
            shaping_parts: s.parts.as_mut_ptr(),
            shaping_parts_len: s.parts.len(),
            terminated: s.terminated.as_mut_ptr(),
            terminated_len: n,
            truncated: s.truncated.as_mut_ptr(),
            truncated_len: n,
            winner: s.winner.as_mut_ptr(),
            winner_len: n,
        };
        // SAFETY: every buffer is valid for its count.
        let st =
            unsafe { dmat_games_step(self.h, a0.as_ptr(), a0.len(), a1.as_ptr(), a1.len(), &out) };
        if st != 0 {
            return Err((st, last_error()));
        }
        Ok(s)
    }
}

/// A deterministic action in [-1.2, 1.2] (beyond the bounds now and then,
/// so clipping is exercised) for game `i`, agent `a`, step `t`, entry `k`.
fn action(i: usize, a: usize, t: usize, k: usize) -> f32 {
    (1.2 * ((0.37 * t as f64 + 1.3 * k as f64 + 2.1 * i as f64 + 0.7 * a as f64).sin())) as f32
}

fn actions(n: usize, dim: usize, a: usize, t: usize) -> Vec<f32> {
    (0..n * dim)
        .map(|j| action(j / dim, a, t, j % dim))
        .collect()
}

/// Plays `steps` steps of a batch of 3 through the C ABI and 3 Rust games,
/// resetting each finished game (by mask) with the next seed, and
/// compares everything each step.
fn parity(id: GameId, starts: Starts, code: u32, threads: u32, steps: usize) {
    let n = 3;
    let opts = DmatGamesOptions {
        starts: code,
        threads,
        max_steps: 0,
    };
    let b = open(id.name(), n, Some(opts)).unwrap();
    let mut games: Vec<Game> = (0..n)
        .map(|_| Game::new(id).unwrap().with_starts(starts))
        .collect();
    let mut seeds: Vec<u64> = (0..n as u64).map(|i| 100 + i).collect();
    let obs = b.reset(&seeds, None).unwrap();
    for (i, g) in games.iter_mut().enumerate() {
        let [o0, o1] = g.reset(seeds[i]);
        assert_eq!(obs[0][i * o0.len()..(i + 1) * o0.len()], o0[..]);
        assert_eq!(obs[1][i * o1.len()..(i + 1) * o1.len()], o1[..]);
    }
    let [d0, d1] = b.info.act_dim;
    let mut ended = 0;
    for t in 0..steps {
        let (a0, a1) = (actions(n, d0, 0, t), actions(n, d1, 1, t));
        let s = b.step(&a0, &a1).unwrap();
        let mut mask = vec![0u8; n];
        for (i, g) in games.iter_mut().enumerate() {
            let widen = |a: &[f32]| a.iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
            let r = g
                .step(
                    &widen(&a0[i * d0..(i + 1) * d0]),
                    &widen(&a1[i * d1..(i + 1) * d1]),
                )
                .unwrap();
            for a in 0..2 {
                let d = r.obs[a].len();
                assert_eq!(
                    s.obs[a][i * d..(i + 1) * d],
                    r.obs[a][..],
                    "obs {a}, game {i}, step {t}"
                );
                assert_eq!(s.outcome[2 * i + a], r.sparse_reward[a]);
                assert_eq!(s.shaping[2 * i + a], r.dense_reward[a]);
                let p = &s.parts[(2 * i + a) * 3..(2 * i + a + 1) * 3];
                assert_eq!(
                    p,
                    [
                        r.dense_parts[a].ctrl,
                        r.dense_parts[a].contact,
                        r.dense_parts[a].task
                    ]
                );
            }
            let done = r.outcome != Outcome::Running;
            assert_eq!(s.terminated[i], u8::from(done));
            assert_eq!(s.truncated[i], 0);
            let want = match r.outcome {
                Outcome::Win(w) => {
                    assert_eq!(r.sparse_reward[w], SPARSE_REWARD);
                    w as i32
                }
                _ => -1,
            };
            assert_eq!(s.winner[i], want);
            if done {
                ended += 1;
                mask[i] = 1;
                seeds[i] += 10;
                g.reset(seeds[i]);
            }
        }
        if mask.iter().any(|&m| m != 0) {
            let obs = b.reset(&seeds, Some(&mask)).unwrap();
            for (i, g) in games.iter().enumerate() {
                for (a, all) in obs.iter().enumerate() {
                    let o = g.observe(a);
                    assert_eq!(all[i * o.len()..(i + 1) * o.len()], o[..], "after a reset");
                }
            }
        }
    }
    assert!(
        ended > 0,
        "{id}: no episode ended in {steps} steps, so resets were not tested"
    );
}

#[test]
fn a_batch_plays_as_the_rust_games_step_for_step() {
    parity(GameId::SumoAnts, Starts::Original, 0, 0, 700);
    parity(GameId::SumoAnts, Starts::Fixed, 2, 1, 520);
    parity(GameId::YouShallNotPass, Starts::Original, 1, 2, 520);
    parity(GameId::KickAndDefend, Starts::Original, 0, 0, 520);
    parity(GameId::SumoHumans, Starts::Original, 0, 0, 520);
}

#[test]
fn the_shape_and_bounds_are_the_games() {
    let b = open("kick-and-defend", 2, None).unwrap();
    let g = Game::new(GameId::KickAndDefend).unwrap();
    assert_eq!(b.info.games, 2);
    assert_eq!(b.info.obs_dim, [g.obs_dim(0), g.obs_dim(1)]);
    assert_eq!(b.info.act_dim, [g.act_dim(0), g.act_dim(1)]);
    assert_eq!(b.info.max_steps, 500);
    for agent in 0..2u32 {
        let d = g.act_dim(agent as usize);
        let (mut lo, mut hi) = (vec![0f32; d], vec![0f32; d]);
        // SAFETY: valid buffers.
        let s =
            unsafe { dmat_games_action_bounds(b.h, agent, lo.as_mut_ptr(), d, hi.as_mut_ptr(), d) };
        assert_eq!(s, 0);
        let (l, h) = g.action_bounds(agent as usize);
        assert_eq!(lo, l.iter().map(|&v| v as f32).collect::<Vec<_>>());
        assert_eq!(hi, h.iter().map(|&v| v as f32).collect::<Vec<_>>());
    }
    let mut names = Vec::new();
    for i in 0.. {
        let p = dmat_games_game_name(i);
        if p.is_null() {
            break;
        }
        // SAFETY: a static C string.
        names.push(unsafe { CStr::from_ptr(p) }.to_str().unwrap().to_string());
    }
    let want: Vec<String> = GameId::ALL.iter().map(|g| g.name().to_string()).collect();
    assert_eq!(names, want);
    assert_eq!(dmat_games_abi_version(), DMAT_GAMES_ABI_VERSION);
}

#[test]
fn the_step_limit_truncates_and_a_finished_game_must_be_reset() {
    let opts = DmatGamesOptions {
        max_steps: 4,
        ..dmat_games_default_options()
    };
    let b = open("sumo-ants", 2, Some(opts)).unwrap();
    b.reset(&[1, 2], None).unwrap();
    let [d0, d1] = b.info.act_dim;
    let zero = |d| vec![0f32; 2 * d];
    for t in 1..=4 {
        let s = b.step(&zero(d0), &zero(d1)).unwrap();
        assert_eq!(s.truncated, if t == 4 { vec![1, 1] } else { vec![0, 0] });
        assert_eq!(s.terminated, vec![0, 0]);
        assert_eq!(s.winner, vec![-1, -1]);
    }
    let (code, msg) = b.step(&zero(d0), &zero(d1)).unwrap_err();
    assert_eq!(code, DmatGamesStatus::EpisodeOver as u32);
    assert!(
        msg.starts_with("dmat_games_step: game 0's episode has ended (truncated at step 4)"),
        "{msg}"
    );
    // Resetting game 0 alone still leaves game 1 finished.
    b.reset(&[5, 0], Some(&[1, 0])).unwrap();
    let (_, msg) = b.step(&zero(d0), &zero(d1)).unwrap_err();
    assert!(msg.contains("game 1's episode has ended"), "{msg}");
    b.reset(&[5, 6], Some(&[0, 1])).unwrap();
    b.step(&zero(d0), &zero(d1)).unwrap();
}

#[test]
fn bad_arguments_are_refused_and_change_nothing() {
    let status = |s: DmatGamesStatus| s as u32;
    for (game, n, opts, code, needle) in [
        (
            "sumo-pandas",
            1,
            None,
            DmatGamesStatus::InvalidArgument,
            "unknown game \"sumo-pandas\"",
        ),
        (
            "sumo-ants",
            0,
            None,
            DmatGamesStatus::InvalidArgument,
            "games is 0",
        ),
        (
            "sumo-ants",
            1,
            Some(DmatGamesOptions {
                starts: 7,
                threads: 0,
                max_steps: 0,
            }),
            DmatGamesStatus::InvalidArgument,
            "options.starts is 7",
        ),
        (
            "sumo-ants",
            1,
            Some(DmatGamesOptions {
                starts: 0,
                threads: 0,
                max_steps: 501,
            }),
            DmatGamesStatus::InvalidArgument,
            "max_steps is 501",
        ),
    ] {
        let Err((c, msg)) = open(game, n, opts) else {
            panic!("{game} x {n} opened");
        };
        assert_eq!(c, status(code), "{msg}");
        assert!(
            msg.starts_with("dmat_games_open: ") && msg.contains(needle),
            "{msg}"
        );
    }
    // SAFETY: NULL name, checked.
    let s = unsafe { dmat_games_open(ptr::null(), 1, ptr::null(), &mut ptr::null_mut()) };
    assert_eq!(s, status(DmatGamesStatus::NullPointer));
    assert!(last_error().contains("game is NULL"));
    let bad = [0xffu8, 0];
    // SAFETY: a NUL-terminated (non-UTF-8) string.
    let s = unsafe { dmat_games_open(bad.as_ptr().cast(), 1, ptr::null(), &mut ptr::null_mut()) };
    assert_eq!(s, status(DmatGamesStatus::Utf8));

    let b = open("sumo-ants", 2, None).unwrap();
    let twin = open("sumo-ants", 2, None).unwrap();
    b.reset(&[3, 4], None).unwrap();
    twin.reset(&[3, 4], None).unwrap();
    let [d0, d1] = b.info.act_dim;
    let (a0, a1) = (actions(2, d0, 0, 0), actions(2, d1, 1, 0));
    let mut nan = a1.clone();
    nan[d1 + 2] = f32::NAN;
    let (c, msg) = b.step(&a0, &nan).unwrap_err();
    assert_eq!(c, status(DmatGamesStatus::NonFinite));
    assert!(
        msg.contains(&format!("act1[{}] (game 1, entry 2) is NaN", d1 + 2)),
        "{msg}"
    );
    let (c, msg) = b.step(&a0[..d0], &a1).unwrap_err();
    assert_eq!(c, status(DmatGamesStatus::Length));
    assert!(
        msg.contains(&format!(
            "act0 has {d0} values but games 2 x act_dim[0] {d0} = {}",
            2 * d0
        )),
        "{msg}"
    );
    let (c, msg) = b.reset(&[1], None).unwrap_err();
    assert_eq!(c, status(DmatGamesStatus::Length));
    assert!(msg.contains("seeds has 1 values but games = 2"), "{msg}");
    // Outputs that overlap, and a NULL output.
    let mut buf = vec![0f32; 2 * b.info.obs_dim[0].max(b.info.obs_dim[1])];
    let seeds = [9u64, 9];
    // SAFETY: both outputs valid (and overlapping, which is refused).
    let s = unsafe {
        dmat_games_reset(
            b.h,
            seeds.as_ptr(),
            2,
            ptr::null(),
            0,
            buf.as_mut_ptr(),
            2 * b.info.obs_dim[0],
            buf.as_mut_ptr(),
            2 * b.info.obs_dim[1],
        )
    };
    assert_eq!(s, status(DmatGamesStatus::InvalidArgument));
    assert!(
        last_error().contains("obs0 overlaps obs1"),
        "{}",
        last_error()
    );
    // SAFETY: a NULL out struct, checked.
    let s = unsafe {
        dmat_games_step(
            b.h,
            a0.as_ptr(),
            a0.len(),
            a1.as_ptr(),
            a1.len(),
            ptr::null(),
        )
    };
    assert_eq!(s, status(DmatGamesStatus::NullPointer));
    // SAFETY: a NULL handle, checked.
    let s = unsafe {
        dmat_games_step(
            ptr::null_mut(),
            a0.as_ptr(),
            a0.len(),
            a1.as_ptr(),
            a1.len(),
            ptr::null(),
        )
    };
    assert_eq!(s, status(DmatGamesStatus::NullPointer));
    assert!(last_error().contains("games is NULL"));
    // SAFETY: an unknown agent, refused.
    let s = unsafe { dmat_games_action_bounds(b.h, 2, buf.as_mut_ptr(), d0, ptr::null_mut(), 0) };
    assert_eq!(s, status(DmatGamesStatus::InvalidArgument));
    // After every refusal, the batch plays exactly as its untouched twin.
    for t in 0..30 {
        let (a0, a1) = (actions(2, d0, 0, t), actions(2, d1, 1, t));
        assert_eq!(b.step(&a0, &a1), twin.step(&a0, &a1), "step {t}");
    }
    // SAFETY: static C strings.
    let name = |c| unsafe { CStr::from_ptr(dmat_games_status_name(c)) };
    assert_eq!(name(300), c"DMAT_GAMES_STATUS_EPISODE_OVER");
    assert_eq!(name(7), c"DMAT_GAMES_STATUS_UNKNOWN");
    for s in DmatGamesStatus::ALL {
        assert_eq!(DmatGamesStatus::from_u32(s as u32), Some(s));
    }
}
