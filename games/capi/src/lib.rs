//! The C ABI of dmat's games (`include/dmat_games.h`, generated from this
//! crate by cbindgen): N games of one kind in one handle, reset and
//! stepped in one call each, the games stepped on threads inside. It is
//! what `dmat.games` (the Python package's PettingZoo environments) calls,
//! and what a C or C++ trainer can link to play the games without Rust.
//!
//! Conventions, those of `dmat.h`: every body sits in the panic boundary;
//! a failing call returns a status, sets the thread's last error (naming
//! the function and the argument) and changes nothing; every pointer and
//! count is checked, and actions for NaN/Inf, before any game moves;
//! outputs are written only on success and must not overlap the inputs.

#![allow(
    clippy::missing_safety_doc,
    reason = "the contract of each function is in its header comment"
)]
#![allow(
    clippy::too_many_arguments,
    reason = "C signatures pass every buffer with its count"
)]

pub mod args;
pub mod batch;
pub mod status;

use std::ffi::c_char;
use std::sync::Mutex;

use games::{GameId, MAX_STEPS, Starts};

use self::args::{
    Out, c_str, expect_disjoint, expect_finite, expect_len, input, optional_input, range_of,
};
pub use self::batch::{Batch, PARTS, Stepped};

const _: () = assert!(PARTS == DMAT_GAMES_SHAPING_PARTS);
pub use self::status::DmatGamesStatus;
use self::status::{CallError, fail, last_error_ptr, status_call, value_call};

/// Version of the C ABI described by this header; dmat_games_abi_version()
/// returns the library's. They differ when a program was compiled against
/// another dmat_games.h than the libdmat_games it runs with. Raised
/// whenever a function, struct or enum changes.
pub const DMAT_GAMES_ABI_VERSION: u32 = 1;

/// Dense shaping parts per agent and step (ctrl, contact, task), the
/// length of each agent's row of DmatGamesStep.shaping_parts.
pub const DMAT_GAMES_SHAPING_PARTS: usize = 3;

/// The integers C passes where the header says `DmatGamesStarts` or
/// `DmatGamesStatus`: C may pass any `uint32_t`, so the library receives a
/// plain `u32` and converts it (an unknown value is
/// `DMAT_GAMES_STATUS_INVALID_ARGUMENT`, never undefined behaviour).
/// cbindgen:ignore
pub mod raw {
    pub type DmatGamesStarts = u32;
    pub type DmatGamesStatus = u32;
}

/// Where the bodies start at reset.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DmatGamesStarts {
    /// The game's own: the original games' distribution (random places,
    /// and in Sumo a ring radius drawn per episode).
    Default = 0,
    /// The original games' distribution, named.
    Original = 1,
    /// dmat's fixed places of before (small noise only), for agents
    /// trained on them.
    Fixed = 2,
}

/// How a batch is opened. Zero-initialised, it is the defaults
/// (dmat_games_default_options() returns the same).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DmatGamesOptions {
    /// A DmatGamesStarts value.
    pub starts: raw::DmatGamesStarts,
    /// Threads that step the games: 0 every core, 1 the calling thread.
    pub threads: u32,
    /// Truncate an episode after this many control steps (1..=500); 0 is
    /// the rules' 500, where a game ends by its own timeout rule instead
    /// (terminated, not truncated).
    pub max_steps: u32,
}

/// The shape of a batch: what every buffer's count is reckoned from.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DmatGamesInfo {
    /// Games in the batch.
    pub games: usize,
    /// Observation length of agent 0 and agent 1.
    pub obs_dim: [usize; 2],
    /// Action length of agent 0 and agent 1.
    pub act_dim: [usize; 2],
    /// The step limit the batch truncates at (500: the rules').
    pub max_steps: usize,
}

/// The outputs of dmat_games_step(), each with its count (checked against
/// the batch). Every pointer may be NULL with count 0 where its line says
/// "optional"; the others must be given.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct DmatGamesStep {
    /// games x obs_dim[0]: agent 0's observation after the step.
    pub obs0: *mut f32,
    pub obs0_len: usize,
    /// games x obs_dim[1]: agent 1's observation after the step.
    pub obs1: *mut f32,
    pub obs1_len: usize,
    /// games x 2: the sparse outcome reward of each agent (+-1000 on the
    /// step that decides the episode, else 0).
    pub outcome_reward: *mut f64,
    pub outcome_reward_len: usize,
    /// games x 2: the game's dense shaping reward of each agent.
    pub shaping_reward: *mut f64,
    pub shaping_reward_len: usize,
    /// Optional. games x 2 x DMAT_GAMES_SHAPING_PARTS: the shaping by part
    /// (ctrl, contact, task), summing to shaping_reward.
    pub shaping_parts: *mut f64,
    pub shaping_parts_len: usize,
    /// games: 1 where the episode ended by the rules on this step (a win,
    /// a tie, the rules' own timeout), else 0.
    pub terminated: *mut u8,
    pub terminated_len: usize,
    /// games: 1 where the batch's max_steps cut the episode undecided.
    pub truncated: *mut u8,
    pub truncated_len: usize,
    /// games: 0 or 1 where that agent won on this step, else -1 (running,
    /// a tie, or truncated).
    pub winner: *mut i32,
    pub winner_len: usize,
}

/// A batch of games (opaque).
pub struct DmatGames {
    _private: [u8; 0],
}

type Handle = Mutex<Batch>;

/// # Safety
/// `ptr` is NULL or came from dmat_games_open() and was not freed.
unsafe fn handle<'a>(ptr: *const DmatGames) -> Result<&'a Handle, CallError> {
    // SAFETY: by the contract, a non-NULL `ptr` is a live `Box<Handle>`.
    unsafe { ptr.cast::<Handle>().as_ref() }
        .ok_or_else(|| CallError::new(DmatGamesStatus::NullPointer, "games is NULL"))
}

fn lock(h: &Handle) -> Result<std::sync::MutexGuard<'_, Batch>, CallError> {
    h.lock().map_err(|_| {
        CallError::new(
            DmatGamesStatus::Panic,
            "this batch panicked during an earlier call and may be inconsistent; free it and \
             open another",
        )
    })
}

/// The ABI version of the library (compare with DMAT_GAMES_ABI_VERSION).
#[unsafe(no_mangle)]
pub extern "C" fn dmat_games_abi_version() -> u32 {
    DMAT_GAMES_ABI_VERSION
}

/// This thread's last error message: what the last failing call on this
/// thread was refused for ("" if none). Owned by the library; valid until
/// the next failing call on this thread. Never NULL.
#[unsafe(no_mangle)]
pub extern "C" fn dmat_games_last_error() -> *const c_char {
    last_error_ptr()
}

/// The C name of a status code, e.g. "DMAT_GAMES_STATUS_OK";
/// "DMAT_GAMES_STATUS_UNKNOWN" for a number that is none. Static; never NULL.
#[unsafe(no_mangle)]
pub extern "C" fn dmat_games_status_name(status: raw::DmatGamesStatus) -> *const c_char {
    DmatGamesStatus::from_u32(status)
        .map_or(c"DMAT_GAMES_STATUS_UNKNOWN", DmatGamesStatus::name)
        .as_ptr()
}

/// The name of game `index` (0..4: sumo-ants, sumo-humans,
/// you-shall-not-pass, kick-and-defend), or NULL past the last. Static.
#[unsafe(no_mangle)]
pub extern "C" fn dmat_games_game_name(index: usize) -> *const c_char {
    match GameId::ALL.get(index) {
        Some(GameId::SumoAnts) => c"sumo-ants".as_ptr(),
        Some(GameId::SumoHumans) => c"sumo-humans".as_ptr(),
        Some(GameId::YouShallNotPass) => c"you-shall-not-pass".as_ptr(),
        Some(GameId::KickAndDefend) => c"kick-and-defend".as_ptr(),
        None => std::ptr::null(),
    }
}

/// The default options: the game's own starts, every core, the rules' 500 steps.
#[unsafe(no_mangle)]
pub extern "C" fn dmat_games_default_options() -> DmatGamesOptions {
    DmatGamesOptions {
        starts: DmatGamesStarts::Default as u32,
        threads: 0,
        max_steps: 0,
    }
}

fn parse_starts(id: GameId, code: u32) -> Result<Starts, CallError> {
    Ok(match code {
        0 => id.default_starts(),
        1 => Starts::Original,
        2 => Starts::Fixed,
        _ => fail!(
            InvalidArgument,
            "options.starts is {code}: expected DMAT_GAMES_STARTS_DEFAULT (0), _ORIGINAL (1) or \
             _FIXED (2)"
        ),
    })
}

/// Opens `games` games of the named game (see dmat_games_game_name()),
/// each reset with seed 0; reset them with your seeds before playing.
/// Nullable: options (the defaults). On success *out holds the batch, to
/// free with dmat_games_free(); on failure it is left alone.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_games_open(
    game: *const c_char,
    games: usize,
    options: *const DmatGamesOptions,
    out: *mut *mut DmatGames,
) -> raw::DmatGamesStatus {
    status_call("dmat_games_open", || {
        // SAFETY: the header's contract: a NUL-terminated string.
        let name = unsafe { c_str(game, "game") }?;
        let id: GameId = match name.parse() {
            Ok(id) => id,
            Err(e) => fail!(InvalidArgument, "game: {e}"),
        };
        if out.is_null() {
            fail!(NullPointer, "out is NULL");
        }
        // SAFETY: NULL or a valid DmatGamesOptions (the contract).
        let opts = unsafe { options.as_ref() }
            .copied()
            .unwrap_or_else(|| dmat_games_default_options());
        let starts = parse_starts(id, opts.starts)?;
        let max_steps = if opts.max_steps == 0 {
            MAX_STEPS
        } else {
            opts.max_steps as usize
        };
        let batch = Batch::new(id, games, starts, max_steps, opts.threads as usize)?;
        let h: Box<Handle> = Box::new(Mutex::new(batch));
        // SAFETY: checked non-NULL; writable by the contract.
        unsafe { out.write(Box::into_raw(h).cast()) };
        Ok(())
    }) as u32
}

/// Frees a batch. NULL does nothing. The handle must not be used after.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_games_free(games: *mut DmatGames) {
    value_call("dmat_games_free", (), || {
        if !games.is_null() {
            // SAFETY: by the contract, from dmat_games_open() and not freed yet.
            drop(unsafe { Box::from_raw(games.cast::<Handle>()) });
        }
    })
}

/// The batch's shape into *out.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_games_info(
    games: *const DmatGames,
    out: *mut DmatGamesInfo,
) -> raw::DmatGamesStatus {
    status_call("dmat_games_info", || {
        // SAFETY: the handle contract.
        let b = lock(unsafe { handle(games) }?)?;
        if out.is_null() {
            fail!(NullPointer, "out is NULL");
        }
        let g = b.game();
        let info = DmatGamesInfo {
            games: b.len(),
            obs_dim: [g.obs_dim(0), g.obs_dim(1)],
            act_dim: [g.act_dim(0), g.act_dim(1)],
            max_steps: b.max_steps(),
        };
        // SAFETY: checked non-NULL; writable by the contract.
        unsafe { out.write(info) };
        Ok(())
    }) as u32
}

/// Agent `agent`'s (0 or 1) action bounds into low and high (act_dim each).
/// The games clip actions to them.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_games_action_bounds(
    games: *const DmatGames,
    agent: u32,
    low: *mut f32,
    low_len: usize,
    high: *mut f32,
    high_len: usize,
) -> raw::DmatGamesStatus {
    status_call("dmat_games_action_bounds", || {
        // SAFETY: the handle contract.
        let b = lock(unsafe { handle(games) }?)?;
        if agent > 1 {
            fail!(InvalidArgument, "agent is {agent}: expected 0 or 1");
        }
        let g = b.game();
        let (lo, hi) = g.action_bounds(agent as usize);
        let d = g.act_dim(agent as usize);
        let what = format!("act_dim[{agent}]");
        // SAFETY: the buffer contract of the header.
        let (lo_out, hi_out) = unsafe {
            (
                Out::new(low, low_len, d, "low", &what)?,
                Out::new(high, high_len, d, "high", &what)?,
            )
        };
        expect_disjoint(&[("low", lo_out.range()), ("high", hi_out.range())])?;
        lo_out.write(&lo.iter().map(|&v| v as f32).collect::<Vec<_>>());
        hi_out.write(&hi.iter().map(|&v| v as f32).collect::<Vec<_>>());
        Ok(())
    }) as u32
}

/// Resets game i with seeds[i] (games values) where mask[i] != 0 — every
/// game when mask is NULL — and writes every game's current observations
/// into obs0 (games x obs_dim[0]) and obs1 (games x obs_dim[1]). The same
/// seed gives the same episode as games::Game::reset in Rust, bit for
/// bit. Nullable: mask (with mask_len 0).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_games_reset(
    games: *mut DmatGames,
    seeds: *const u64,
    seeds_len: usize,
    mask: *const u8,
    mask_len: usize,
    obs0: *mut f32,
    obs0_len: usize,
    obs1: *mut f32,
    obs1_len: usize,
) -> raw::DmatGamesStatus {
    status_call("dmat_games_reset", || {
        // SAFETY: the handle contract.
        let mut b = lock(unsafe { handle(games) }?)?;
        let n = b.len();
        // SAFETY: the buffer contract of the header.
        let seeds = unsafe { input(seeds, seeds_len, "seeds") }?;
        expect_len("seeds", seeds.len(), n, "games")?;
        // SAFETY: as above.
        let mask = unsafe { optional_input(mask, mask_len, "mask") }?;
        if let Some(m) = mask {
            expect_len("mask", m.len(), n, "games")?;
        }
        let (d0, d1) = (b.game().obs_dim(0), b.game().obs_dim(1));
        // SAFETY: as above.
        let (o0, o1) = unsafe {
            (
                Out::new(
                    obs0,
                    obs0_len,
                    n * d0,
                    "obs0",
                    &format!("games {n} x obs_dim[0] {d0}"),
                )?,
                Out::new(
                    obs1,
                    obs1_len,
                    n * d1,
                    "obs1",
                    &format!("games {n} x obs_dim[1] {d1}"),
                )?,
            )
        };
        expect_disjoint(&[
            ("obs0", o0.range()),
            ("obs1", o1.range()),
            ("seeds", range_of(seeds)),
            ("mask", mask.map_or((0, 0), range_of)),
        ])?;
        let [a, v] = b.reset(seeds, mask);
        o0.write(&a);
        o1.write(&v);
        Ok(())
    }) as u32
}

/// Steps every game once with its rows of act0 (games x act_dim[0]) and
/// act1 (games x act_dim[1]) and writes the results into *out (see
/// DmatGamesStep). Refused with DMAT_GAMES_STATUS_EPISODE_OVER, nothing
/// stepped, when any game's episode has ended: reset those first (their
/// mask in dmat_games_reset()).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_games_step(
    games: *mut DmatGames,
    act0: *const f32,
    act0_len: usize,
    act1: *const f32,
    act1_len: usize,
    out: *const DmatGamesStep,
) -> raw::DmatGamesStatus {
    status_call("dmat_games_step", || {
        // SAFETY: the handle contract.
        let mut b = lock(unsafe { handle(games) }?)?;
        let n = b.len();
        let g = b.game();
        let (a0, a1, d0, d1) = (g.act_dim(0), g.act_dim(1), g.obs_dim(0), g.obs_dim(1));
        // SAFETY: the buffer contract of the header.
        let (act0, act1) = unsafe {
            (
                input(act0, act0_len, "act0")?,
                input(act1, act1_len, "act1")?,
            )
        };
        expect_len(
            "act0",
            act0.len(),
            n * a0,
            &format!("games {n} x act_dim[0] {a0}"),
        )?;
        expect_len(
            "act1",
            act1.len(),
            n * a1,
            &format!("games {n} x act_dim[1] {a1}"),
        )?;
        // SAFETY: NULL or a valid DmatGamesStep (the contract).
        let Some(o) = (unsafe { out.as_ref() }) else {
            fail!(NullPointer, "out is NULL");
        };
        let two = format!("games {n} x 2");
        // SAFETY: the buffer contract of DmatGamesStep.
        let outs = unsafe {
            (
                Out::new(
                    o.obs0,
                    o.obs0_len,
                    n * d0,
                    "out.obs0",
                    &format!("games {n} x obs_dim[0] {d0}"),
                )?,
                Out::new(
                    o.obs1,
                    o.obs1_len,
                    n * d1,
                    "out.obs1",
                    &format!("games {n} x obs_dim[1] {d1}"),
                )?,
                Out::new(
                    o.outcome_reward,
                    o.outcome_reward_len,
                    2 * n,
                    "out.outcome_reward",
                    &two,
                )?,
                Out::new(
                    o.shaping_reward,
                    o.shaping_reward_len,
                    2 * n,
                    "out.shaping_reward",
                    &two,
                )?,
                Out::optional(
                    o.shaping_parts,
                    o.shaping_parts_len,
                    2 * PARTS * n,
                    "out.shaping_parts",
                    &format!("games {n} x 2 x {PARTS}"),
                )?,
                Out::new(o.terminated, o.terminated_len, n, "out.terminated", "games")?,
                Out::new(o.truncated, o.truncated_len, n, "out.truncated", "games")?,
                Out::new(o.winner, o.winner_len, n, "out.winner", "games")?,
            )
        };
        expect_disjoint(&[
            ("act0", range_of(act0)),
            ("act1", range_of(act1)),
            ("out.obs0", outs.0.range()),
            ("out.obs1", outs.1.range()),
            ("out.outcome_reward", outs.2.range()),
            ("out.shaping_reward", outs.3.range()),
            (
                "out.shaping_parts",
                outs.4.as_ref().map_or((0, 0), Out::range),
            ),
            ("out.terminated", outs.5.range()),
            ("out.truncated", outs.6.range()),
            ("out.winner", outs.7.range()),
        ])?;
        expect_finite("act0", act0, a0)?;
        expect_finite("act1", act1, a1)?;
        let s = b.step(act0, act1)?;
        outs.0.write(&s.obs[0]);
        outs.1.write(&s.obs[1]);
        outs.2.write(&s.outcome_reward);
        outs.3.write(&s.shaping_reward);
        if let Some(p) = outs.4 {
            p.write(&s.shaping_parts);
        }
        outs.5.write(&s.terminated);
        outs.6.write(&s.truncated);
        outs.7.write(&s.winner);
        Ok(())
    }) as u32
}
