//! Our layer's overhead over physics, measured robustly on a noisy machine:
//! the same zero-action episodes (seeds 0..4, each as long as the game lets
//! it run) are replayed alternately as raw physics (5 × `mj_step` per
//! control step, nothing else) and as `Game::step` (physics + rules +
//! observations + `cfrc_ext`), 7 rounds; the medians are reported.
//!
//! `cargo run --release -p dmat-games --example overhead`

use std::time::Instant;

use dmat_games::{FRAME_SKIP, Game, GameId, Outcome};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("| game | raw mj_step ×5 (control steps/s) | Game::step (control steps/s) | ratio |");
    println!("|---|---|---|---|");
    for id in GameId::ALL {
        let mut g = Game::new(id)?;
        let z = [vec![0.0; g.act_dim(0)], vec![0.0; g.act_dim(1)]];
        let seeds = 0..4u64;
        let lengths: Vec<usize> = seeds
            .clone()
            .map(|s| {
                g.reset(s);
                let mut n = 0;
                while g.outcome() == Outcome::Running {
                    g.step(&z[0], &z[1]).unwrap();
                    n += 1;
                }
                n
            })
            .collect();
        let total: usize = lengths.iter().sum();
        let (mut raw, mut ours) = (Vec::new(), Vec::new());
        for _ in 0..7 {
            let t = Instant::now();
            for (s, &n) in seeds.clone().zip(&lengths) {
                g.reset(s);
                for _ in 0..n {
                    g.physics_steps(FRAME_SKIP);
                }
            }
            raw.push(total as f64 / t.elapsed().as_secs_f64());
            let t = Instant::now();
            for s in seeds.clone() {
                g.reset(s);
                while g.outcome() == Outcome::Running {
                    g.step(&z[0], &z[1])?;
                }
            }
            ours.push(total as f64 / t.elapsed().as_secs_f64());
        }
        let ratios: Vec<f64> = raw.iter().zip(&ours).map(|(r, o)| o / r).collect();
        println!(
            "| {id} | {:.0} | {:.0} | {:.0} % |",
            median(raw),
            median(ours),
            100.0 * median(ratios)
        );
    }
    Ok(())
}
