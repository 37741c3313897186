//! The Python Sumo Ants of tests/own_agents/sumo_sim.py (a simulator
//! written anew on MuJoCo's Python bindings, the "simulator of your own"
//! the own-agents guide and its test log from) against this crate's game:
//! from the same start and with the same actions, every observation, step
//! for step, and the end of every episode agree. Both load the same
//! libmujoco, so the physics is the same to the bit; the observation and
//! rules are each side's own code.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

use dmat_games::{Game, GameId, Outcome, model::game_xml};

/// The folder holding MuJoCo's Python package (the wheel scripts/setup.sh
/// installs; `MUJOCO_DYNAMIC_LINK_DIR` is its `link` folder).
fn mujoco_python() -> PathBuf {
    let link = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        .expect("MUJOCO_DYNAMIC_LINK_DIR: run eval \"$(bash scripts/setup.sh)\" first");
    Path::new(&link).parent().unwrap().to_path_buf()
}

#[test]
fn the_python_simulator_plays_the_game_step_for_step() {
    let id = GameId::SumoAnts;
    let mut g = Game::new(id).unwrap();
    let mut cases = Vec::new();
    let mut want = Vec::new();
    for seed in 0..6u64 {
        let start = g.reset(seed);
        let (qpos, qvel, radius) = (g.qpos().to_vec(), g.qvel().to_vec(), g.ring_radius());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Strong random pushes (beyond the bounds: clipped by both), so
        // some episodes end by the rules within the steps played.
        let mut actions = Vec::new();
        let mut obs = vec![start[0].clone(), start[1].clone()];
        let mut end = Value::Null;
        for t in 0..300 {
            let a: [Vec<f64>; 2] =
                [0, 1].map(|_| (0..8).map(|_| rng.random_range(-1.5..1.5)).collect());
            let r = g.step(&a[0], &a[1]).unwrap();
            actions.push(json!([a[0], a[1]]));
            obs.extend(r.obs.clone());
            if r.outcome != Outcome::Running {
                end = json!({"step": t + 1, "winner": match r.outcome {
                    Outcome::Win(w) => w as i64,
                    _ => -1,
                }});
                break;
            }
        }
        cases.push(json!({"qpos": qpos, "qvel": qvel, "radius": radius, "actions": actions}));
        want.push((obs, end));
    }
    let ended = want.iter().filter(|(_, e)| !e.is_null()).count();
    assert!(
        ended >= 2,
        "only {ended} of 6 episodes ended: the test needs decided ones"
    );
    let tmp = tempfile::tempdir().unwrap();
    let xml = tmp.path().join("sumo-ants.xml");
    std::fs::write(&xml, game_xml(id, Default::default())).unwrap();
    let input = tmp.path().join("cases.json");
    std::fs::write(&input, Value::from(cases).to_string()).unwrap();
    let sim_dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/own_agents");
    let script = r#"
import json, sys
import numpy as np
from sumo_sim import SumoAnts
sim = SumoAnts(open(sys.argv[1]).read())
out = []
for case in json.load(open(sys.argv[2])):
    o = list(sim.set_state(np.array(case["qpos"]), np.array(case["qvel"]), case["radius"]))
    end = None
    for t, (a0, a1) in enumerate(case["actions"]):
        oa, ov, r, done = sim.step(a0, a1)
        o += [oa, ov]
        if done:
            end = {"step": t + 1, "winner": sim.winner}
            break
    out.append({"obs": [x.tolist() for x in o], "end": end})
print(json.dumps(out))
"#;
    let o = std::process::Command::new("python3")
        .args(["-c", script, xml.to_str().unwrap(), input.to_str().unwrap()])
        .env(
            "PYTHONPATH",
            format!("{sim_dir}:{}", mujoco_python().display()),
        )
        .output()
        .expect("python3 runs");
    assert!(
        o.status.success(),
        "python: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let got: Vec<Value> = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(got.len(), want.len());
    for (k, (g, (obs, end))) in got.iter().zip(&want).enumerate() {
        let py: Vec<Vec<f64>> = serde_json::from_value(g["obs"].clone()).unwrap();
        assert_eq!(py.len(), obs.len(), "episode {k}: steps");
        for (i, (p, r)) in py.iter().zip(obs).enumerate() {
            assert_eq!(p.len(), r.len(), "episode {k} row {i}: sizes");
            for (j, (x, y)) in p.iter().zip(r).enumerate() {
                assert!(
                    (x - f64::from(*y)).abs() <= 1e-6 * (1.0 + x.abs()),
                    "episode {k}, row {i} (step {}, agent {}), entry {j}: Python {x}, Rust {y}",
                    i / 2,
                    i % 2
                );
            }
        }
        assert_eq!(&g["end"], end, "episode {k}: the end");
    }
}
