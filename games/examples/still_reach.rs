//! Whether a Sumo humanoid *can* beat one that does nothing, by the rules
//! alone (`cargo run --release -p dmat-games --example still_reach
//! [EPISODES] [SEED]`, 500 episodes of `dmat-run`'s seed 0 by default).
//!
//! A humanoid whose motors do nothing collapses: its torso reaches the fall
//! height (0.5) within about a second, and the episode ends there — a tie
//! unless the two bodies have touched before. Until they touch, the two
//! bodies share nothing but the floor, so the do-nothing body's collapse
//! is the same whatever the learner does, and can be played without it (the
//! learner is lifted 100 m away). A win then needs some geom of the learner
//! to reach some geom of the collapsing body no later than its fall. No
//! point of the learner's geoms is further from its torso than the reach
//! `r` (the longest chain of body offsets, each hinge's anchor counted
//! twice, plus the geom's offset, bounding sphere and margin), so its torso
//! must have moved, horizontally, at least `|c − p₀| − ρ − r` by then (c a
//! geom's centre and ρ its bounding radius, p₀ the learner's start). Each
//! episode's least average speed is the smallest such distance over the
//! time it took; the share of episodes whose speed is at most v bounds the
//! win rate of any learner that cannot average more than v from a
//! standstill (it ignores falling, balance and the learner's own height:
//! every one of those only makes the bound higher than what can be won).
//! The bound is given twice: for a touch with any part of the body (legs
//! stretched out included), and with the upper body alone (chest, head,
//! arms, hands: what reaches out while the learner stays on its feet).

use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};

use dmat_games::model::game_xml;
use dmat_games::{FRAME_SKIP, Game, GameError, GameId, Integrator, Starts, TIMESTEP, episode_seed};

/// The game's fall height for humanoids (torso z at or below it).
const FALL_Z: f64 = 0.5;

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// The geoms of the lower body: a touch with these is a kick or a fall
/// onto the opponent; the upper body's (chest, head, arms, hands) can touch
/// while the torso stands upright.
const LOWER_BODY: [&str; 5] = ["lwaist", "pelvis", "thigh", "shin", "foot"];

/// `agent`'s geoms (the upper body's only, with `upper`).
fn geoms(m: &MjModel, agent: usize, upper: bool) -> Vec<usize> {
    let prefix = format!("agent{agent}/");
    (0..m.ngeom() as usize)
        .filter(|&g| {
            m.id_to_name(MjtObjBase::mjOBJ_GEOM, g).is_some_and(|s| {
                s.starts_with(&prefix) && !(upper && LOWER_BODY.iter().any(|p| s.contains(p)))
            })
        })
        .collect()
}

/// The furthest any point of `geoms` can be from the origin of `torso`,
/// the body they hang from, over every pose.
fn reach(m: &MjModel, geoms: &[usize], torso: usize) -> f64 {
    let parent = m.body_parentid();
    let (jadr, jnum) = (m.body_jntadr(), m.body_jntnum());
    geoms
        .iter()
        .map(|&g| {
            let mut b = m.geom_bodyid()[g] as usize;
            let mut chain = 0.0;
            while b != torso {
                chain += norm(&m.body_pos()[b]);
                for j in 0..jnum[b].max(0) as usize {
                    chain += 2.0 * norm(&m.jnt_pos()[jadr[b] as usize + j]);
                }
                b = parent[b] as usize;
                assert!(b != 0, "geom {g} is not under body {torso}");
            }
            chain + norm(&m.geom_pos()[g]) + m.geom_rbound()[g] + m.geom_margin()[g]
        })
        .fold(0.0, f64::max)
}

/// The least average horizontal speed (m/s) at which the learner's torso
/// could reach the do-nothing body before its fall, and that fall's
/// control step (None: it stood to the limit).
fn least_speed(
    m: &MjModel,
    data: &mut MjData<Arc<MjModel>>,
    g: &Game,
    learner: usize,
    still_torso: usize,
    still_geoms: &[usize],
    r: f64,
) -> (f64, Option<usize>) {
    data.qpos_mut().copy_from_slice(g.qpos());
    data.qvel_mut().copy_from_slice(g.qvel());
    let start = g.torso(learner);
    // The learner, lifted out of reach, falls where it touches nothing.
    let q = g.qpos_range(learner).start;
    data.qpos_mut()[q + 2] += 100.0;
    data.ctrl_mut().fill(0.0);
    data.forward();
    let mut best = f64::INFINITY;
    for step in 1..=dmat_games::MAX_STEPS {
        for frame in 1..=FRAME_SKIP {
            data.step();
            let t = ((step - 1) * FRAME_SKIP + frame) as f64 * TIMESTEP;
            let need = still_geoms
                .iter()
                .map(|&k| {
                    let c = data.geom_xpos()[k];
                    (c[0] - start[0]).hypot(c[1] - start[1])
                        - m.geom_rbound()[k]
                        - m.geom_margin()[k]
                        - r
                })
                .fold(f64::INFINITY, f64::min);
            best = best.min(need.max(0.0) / t);
        }
        if data.xpos()[still_torso][2] <= FALL_Z {
            return (best, Some(step));
        }
    }
    (best, None)
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() -> Result<(), GameError> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(500);
    let seed: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(0);
    let id = GameId::SumoHumans;
    let m = Arc::new(
        MjModel::from_xml_string(&game_xml(id, Integrator::default())).map_err(|e| {
            GameError::Model {
                game: id.name(),
                message: format!("{e:?}"),
            }
        })?,
    );
    let body = |name: &str| {
        (0..m.ffi().nbody as usize)
            .find(|&b| m.id_to_name(MjtObjBase::mjOBJ_BODY, b) == Some(name))
            .expect("torso body")
    };
    let torsos = [body("agent0/torso"), body("agent1/torso")];
    let mut data = MjData::new(m.clone());
    let mut game = Game::new(id)?.with_starts(Starts::Original);
    let mut apart: Vec<f64> = (0..n)
        .map(|k| {
            game.reset(episode_seed(seed, 0, k as u64));
            let (a, b) = (game.torso(0), game.torso(1));
            (a[0] - b[0]).hypot(a[1] - b[1])
        })
        .collect();
    apart.sort_by(f64::total_cmp);
    println!(
        "{n} original starts of seed {seed} (dmat-run's episode seeds): the torsos start {:.2} / {:.2} / {:.2} m apart (least / median / most)\n",
        apart[0],
        quantile(&apart, 0.5),
        apart[n - 1]
    );
    println!(
        "| learner, touching with | its reach (m) | do-nothing body falls at step (10/50/90 %) | least average speed to touch it in time, m/s (10/30/50/70/90 %) | winnable at ≤ 0.5 / 1 / 1.5 / 2 / 3 m/s |"
    );
    println!("|---|---:|---|---|---|");
    for (learner, upper) in [(0, false), (0, true), (1, false), (1, true)] {
        let still = 1 - learner;
        let r = reach(&m, &geoms(&m, learner, upper), torsos[learner]);
        let still_geoms = geoms(&m, still, false);
        let mut speeds = Vec::with_capacity(n);
        let mut falls = Vec::with_capacity(n);
        for k in 0..n {
            game.reset(episode_seed(seed, 0, k as u64));
            let (v, fall) = least_speed(
                &m,
                &mut data,
                &game,
                learner,
                torsos[still],
                &still_geoms,
                r,
            );
            speeds.push(v);
            falls.push(fall.map_or(f64::INFINITY, |s| s as f64));
        }
        speeds.sort_by(f64::total_cmp);
        falls.sort_by(f64::total_cmp);
        let share = |v: f64| 100.0 * speeds.iter().filter(|&&s| s <= v).count() as f64 / n as f64;
        let part = if upper { "its upper body" } else { "any part" };
        println!(
            "| agent {learner}, {part} | {r:.2} | {} / {} / {} | {} | {} |",
            quantile(&falls, 0.1),
            quantile(&falls, 0.5),
            quantile(&falls, 0.9),
            [0.1, 0.3, 0.5, 0.7, 0.9]
                .map(|q| format!("{:.2}", quantile(&speeds, q)))
                .join(" / "),
            [0.5, 1.0, 1.5, 2.0, 3.0]
                .map(|v| format!("{:.1} %", share(v)))
                .join(" / "),
        );
    }
    Ok(())
}
