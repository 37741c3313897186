//! How often an original start has to be drawn again because the bodies
//! touch, and how close the accepted starts come (the measurement quoted on
//! `dmat_games::Starts`):
//! `cargo run --release -p dmat-games --example starts [SEEDS]` (10,000 by default).
//!
//! The closest approach is MuJoCo's signed geom distance (`mj_geomDistance`)
//! between agent 0's and agent 1's geoms, and between an agent's geoms and
//! the ball, on a model compiled here: a check of the start that does not
//! go through the contact list the game's rejection uses.

use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};

use dmat_games::model::game_xml;
use dmat_games::{Game, GameError, GameId, Integrator, START_TRIES, Starts};

/// Smallest signed distance between geoms of two different owners (agent 0,
/// agent 1, the ball; the ball only against the agents), capped at 1.
fn closest(data: &mut MjData<Arc<MjModel>>, owners: &[Option<usize>], g: &Game) -> f64 {
    data.qpos_mut().copy_from_slice(g.qpos());
    data.qvel_mut().copy_from_slice(g.qvel());
    data.forward();
    let mut d = 1.0f64;
    for (a, oa) in owners.iter().enumerate() {
        for (b, ob) in owners.iter().enumerate().skip(a + 1) {
            if let (Some(x), Some(y)) = (oa, ob)
                && x != y
                && (*x < 2 || *y < 2)
            {
                d = d.min(data.geom_distance(a, b, 1.0, None));
            }
        }
    }
    d
}

fn main() -> Result<(), GameError> {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000);
    println!(
        "| game | starts | seeds | resets with a redraw | redraws | most draws | fell back | touching starts | closest start (m) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for id in GameId::ALL {
        let m = MjModel::from_xml_string(&game_xml(id, Integrator::default())).map_err(|e| {
            GameError::Model {
                game: id.name(),
                message: format!("{e:?}"),
            }
        })?;
        // Owner of each geom by name: 0, 1 (agents), 2 (ball), none.
        let owners: Vec<Option<usize>> = (0..m.ngeom() as usize)
            .map(|k| match m.id_to_name(MjtObjBase::mjOBJ_GEOM, k) {
                Some(s) if s.starts_with("agent0/") => Some(0),
                Some(s) if s.starts_with("agent1/") => Some(1),
                Some("ball") => Some(2),
                _ => None,
            })
            .collect();
        let mut data = MjData::new(Arc::new(m));
        for starts in Starts::ALL {
            let mut g = Game::new(id)?.with_starts(starts);
            let (mut redrawn, mut redraws, mut most, mut fell_back) = (0, 0, 0, 0);
            let (mut touching, mut nearest) = (0, f64::INFINITY);
            for seed in 0..n {
                g.reset(seed);
                let d = g.start_draws();
                if d > START_TRIES {
                    fell_back += 1;
                }
                if d > 1 {
                    redrawn += 1;
                    redraws += d - 1;
                }
                most = most.max(d);
                let gap = closest(&mut data, &owners, &g);
                if gap <= 0.0 {
                    touching += 1;
                }
                nearest = nearest.min(gap);
            }
            println!(
                "| {id} | {starts} | {n} | {redrawn} | {redraws} | {most} | {fell_back} | {touching} | {nearest:.1e} |"
            );
        }
    }
    Ok(())
}
