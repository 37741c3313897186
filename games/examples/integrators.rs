//! Measures the integrators at the games' 0.003 s × 5 frames: control steps
//! per second on one core, and stability (an episode is unstable when any
//! qvel entry or observation becomes non-finite or a qvel entry exceeds 200),
//! with random actions uniform in the bounds and, harder, bang-bang actions
//! (each entry ±1 at random), plus how the episodes ended.
//!
//! `cargo run --release -p dmat-games --example integrators [episodes]`

use std::time::Instant;

use dmat_games::{Game, GameId, Integrator, Outcome};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let episodes: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(10);
    println!(
        "| game | actions | integrator | control steps/s | episodes | unstable | wins 0 / wins 1 / ties | mean length |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for id in GameId::ALL {
        for (mode, bang) in [("uniform", false), ("bang-bang", true)] {
            for integ in Integrator::ALL {
                let mut game = Game::with_integrator(id, integ)?;
                let mut rng = ChaCha8Rng::seed_from_u64(1);
                let (mut steps, mut unstable, mut w0, mut w1, mut ties) = (0usize, 0, 0, 0, 0);
                let n = [game.act_dim(0), game.act_dim(1)];
                let mut a = [vec![0.0; n[0]], vec![0.0; n[1]]];
                let start = Instant::now();
                for ep in 0..episodes {
                    game.reset(ep);
                    let mut bad = false;
                    loop {
                        for v in a.iter_mut().flatten() {
                            *v = if bang {
                                if rng.random::<bool>() { 1.0 } else { -1.0 }
                            } else {
                                rng.random_range(-1.0..1.0)
                            };
                        }
                        let r = game.step(&a[0], &a[1])?;
                        steps += 1;
                        let fast = game
                            .qvel()
                            .iter()
                            .any(|v| !v.is_finite() || v.abs() > 200.0);
                        bad |= fast || r.obs.iter().flatten().any(|v| !v.is_finite());
                        match r.outcome {
                            Outcome::Running => continue,
                            Outcome::Win(0) => w0 += 1,
                            Outcome::Win(_) => w1 += 1,
                            Outcome::Tie => ties += 1,
                        }
                        break;
                    }
                    unstable += bad as usize;
                }
                let secs = start.elapsed().as_secs_f64();
                println!(
                    "| {id} | {mode} | {} | {:.0} | {episodes} | {unstable} | {w0} / {w1} / {ties} | {:.0} |",
                    integ.mjcf_name(),
                    steps as f64 / secs,
                    steps as f64 / episodes as f64
                );
            }
        }
    }
    Ok(())
}
