//! One episode of a game played by the Rust game with a fixed action rule,
//! printed step by step as JSON lines with every float as its bit pattern:
//! the reference `dmat.games` (Python, through libdmat_games) is checked
//! against, bit for bit (bindings/python/tests/test_games.py).
//!
//! `cargo run -p dmat-games --example episode -- GAME SEED [STARTS]`
//!
//! The action rule, the same on both sides and exact in f32: entry k of
//! agent j at step t is ((5t + 3k + 7j) mod 11 − 5) / 4, in [−1.25, 1.25]
//! (beyond the bounds now and then, so the games' clipping is played).

use dmat_games::{Game, GameId, Outcome, Starts};
use serde_json::json;

fn action(t: usize, agent: usize, dim: usize) -> Vec<f64> {
    (0..dim)
        .map(|k| ((((5 * t + 3 * k + 7 * agent) % 11) as f32 - 5.0) / 4.0) as f64)
        .collect()
}

fn bits32(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn bits64(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(game), Some(seed)) = (args.first(), args.get(1)) else {
        return Err("usage: episode GAME SEED [STARTS]".into());
    };
    let id: GameId = game.parse()?;
    let seed: u64 = seed.parse()?;
    let mut g = Game::new(id)?;
    if let Some(s) = args.get(2) {
        g = g.with_starts(s.parse::<Starts>()?);
    }
    let [o0, o1] = g.reset(seed);
    println!(
        "{}",
        json!({"t": 0, "obs0": bits32(&o0), "obs1": bits32(&o1)})
    );
    let mut t = 0;
    while g.outcome() == Outcome::Running {
        let s = g.step(&action(t, 0, g.act_dim(0)), &action(t, 1, g.act_dim(1)))?;
        t += 1;
        let parts: Vec<f64> = s
            .dense_parts
            .iter()
            .flat_map(|p| [p.ctrl, p.contact, p.task])
            .collect();
        let winner = match s.outcome {
            Outcome::Win(a) => a as i64,
            _ => -1,
        };
        println!(
            "{}",
            json!({
                "t": t,
                "obs0": bits32(&s.obs[0]),
                "obs1": bits32(&s.obs[1]),
                "outcome": bits64(&s.sparse_reward),
                "shaping": bits64(&s.dense_reward),
                "parts": bits64(&parts),
                "terminated": s.outcome != Outcome::Running,
                "winner": winner,
            })
        );
    }
    Ok(())
}
