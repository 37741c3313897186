//! What it takes to beat a Sumo ant that does nothing: the forces, applied
//! to its torso, that slide it, topple it, or press it below the fall
//! height, against its weight (`cargo run --release -p dmat-games --example
//! still_forces`). An opponent of the same weight on the same floor can
//! push horizontally with at most friction × its own weight, so a force
//! needed above that is one no push alone gives.

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};

use dmat_games::model::game_xml;
use dmat_games::{GameId, Integrator};

const G: f64 = 9.81;

fn settle(m: &MjModel) -> MjData<&MjModel> {
    let mut d = MjData::new(m);
    for _ in 0..300 {
        d.step();
    }
    d
}

/// Ramps a force `dir · k · weight` on agent 1's torso, k from 0 to `top`
/// over 3 s, and returns (k at which `moved` first holds, min torso z).
fn ramp(
    m: &MjModel,
    torso: usize,
    weight: f64,
    dir: [f64; 3],
    top: f64,
    moved: impl Fn(&[f64; 3], &[f64; 3], f64) -> bool,
) -> (Option<f64>, f64) {
    let mut d = settle(m);
    let start = d.xpos()[torso];
    let steps = (3.0 / m.opt().timestep) as usize;
    let mut zmin = f64::INFINITY;
    for s in 0..steps {
        let k = top * s as f64 / steps as f64;
        d.xfrc_applied_mut()[torso] = [
            dir[0] * k * weight,
            dir[1] * k * weight,
            dir[2] * k * weight,
            0.0,
            0.0,
            0.0,
        ];
        d.step();
        let now = d.xpos()[torso];
        let up = d.xmat()[torso][8];
        zmin = zmin.min(now[2]);
        if moved(&start, &now, up) {
            return (Some(k), zmin);
        }
    }
    (None, zmin)
}

fn main() {
    let m = MjModel::from_xml_string(&game_xml(GameId::SumoAnts, Integrator::default()))
        .expect("model");
    let torso = (0..m.ffi().nbody as usize)
        .find(|&b| m.id_to_name(MjtObjBase::mjOBJ_BODY, b) == Some("agent1/torso"))
        .expect("agent1/torso");
    let mass = m.body_subtreemass()[torso];
    let weight = mass * G;
    let d = settle(&m);
    println!(
        "ant mass {mass:.3} kg, weight {weight:.2} N, resting torso z {:.3}",
        d.xpos()[torso][2]
    );
    let (k, z) = ramp(&m, torso, weight, [1.0, 0.0, 0.0], 3.0, |a, b, _| {
        (b[0] - a[0]).abs() > 0.05
    });
    println!(
        "horizontal at the torso: slides 5 cm at {} × weight (min z {z:.3})",
        k.map_or("never (≤ 3)".into(), |k| format!("{k:.2}"))
    );
    let (k, z) = ramp(&m, torso, weight, [0.0, 0.0, -1.0], 10.0, |_, b, _| {
        b[2] <= 0.3
    });
    println!(
        "straight down: torso at the fall height 0.3 at {} × weight (min z {z:.3})",
        k.map_or("never (≤ 10)".into(), |k| format!("{k:.2}"))
    );
    let (k, z) = ramp(&m, torso, weight, [0.0, 0.0, 1.0], 3.0, |a, b, _| {
        b[2] - a[2] > 0.05
    });
    println!(
        "straight up: lifted 5 cm at {} × weight (min z {z:.3})",
        k.map_or("never (≤ 3)".into(), |k| format!("{k:.2}"))
    );
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let (k, z) = ramp(&m, torso, weight, [s, 0.0, s], 3.0, |a, b, up| {
        (b[0] - a[0]).abs() > 0.05 || up < 0.5
    });
    println!(
        "45° up and out: moves 5 cm or tips at {} × weight (min z {z:.3})",
        k.map_or("never (≤ 3)".into(), |k| format!("{k:.2}"))
    );
}
