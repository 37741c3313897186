//! Control steps per second of N games of one kind stepped together on
//! every core (rayon), each reset with the next seed when it ends: the
//! Rust side of the Python vector form's speed figure
//! (`bindings/python/bench/games_bench.py` runs both in one go).
//!
//! `cargo run --release -p dmat-games --example vector_steps -- GAME [N] [SECONDS]`
//!
//! Actions are fixed uniform draws in [-1, 1] (one table per step index,
//! cycled), so the physics is that of flailing bodies, not standing ones.

use std::time::Instant;

use dmat_games::{Game, GameId, Outcome};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let id: GameId = args.first().map_or("sumo-ants", String::as_str).parse()?;
    let n: usize = args.get(1).map_or(Ok(64), |s| s.parse())?;
    let seconds: f64 = args.get(2).map_or(Ok(5.0), |s| s.parse())?;
    let proto = Game::new(id)?;
    let (d0, d1) = (proto.act_dim(0), proto.act_dim(1));
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let table: Vec<(Vec<f64>, Vec<f64>)> = (0..64)
        .map(|_| {
            let mut draw = |d: usize| (0..d).map(|_| rng.random_range(-1.0..1.0)).collect();
            (draw(d0), draw(d1))
        })
        .collect();
    let mut games: Vec<(Game, u64)> = (0..n as u64).map(|i| (proto.sibling(i), i)).collect();
    let mut next = n as u64;
    let (mut steps, mut t) = (0usize, 0usize);
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        let (a0, a1) = &table[t % table.len()];
        games.par_iter_mut().for_each(|(g, _)| {
            g.step(a0, a1).expect("a running game steps");
        });
        for (g, seed) in &mut games {
            if g.outcome() != Outcome::Running {
                *seed = next;
                next += 1;
                g.reset(*seed);
            }
        }
        steps += n;
        t += 1;
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{{\"game\": \"{}\", \"games\": {n}, \"steps\": {steps}, \"seconds\": {secs:.3}, \"steps_per_second\": {:.1}}}",
        id.name(),
        steps as f64 / secs
    );
    Ok(())
}
