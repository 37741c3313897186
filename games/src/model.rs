//! MJCF composition: one game's model text from the asset files.
//!
//! The assets under `games/assets/` are small MJCF files of our own (bodies,
//! arenas, the ball). A game is composed here as text: the `<default>`,
//! `<worldbody>` and `<actuator>` sections of each part are taken out of its
//! file, the body templates are filled in per agent (name prefix `agent0/` or
//! `agent1/`, placement, collision bits, colour) and everything is wrapped in
//! one `<mujoco>` element with the physics options. Text composition keeps
//! the result easy to inspect ([`game_xml`]) and needs no files at run time:
//! the assets are compiled into the library.
//!
//! Collision bits: agent 0's geoms have `contype 1, conaffinity 6`, agent 1's
//! `contype 2, conaffinity 5`, the floor and posts `contype 4, conaffinity 3`,
//! the ball `contype 8, conaffinity 7`. So each agent collides with the other
//! agent, the floor, the posts and the ball, and never with itself (no
//! self-collision: a modelling choice that saves contact work and removes
//! limb-on-limb jitter; the joint ranges keep limbs apart).

use crate::{GameId, Integrator};

const ANT: &str = include_str!("../assets/ant.xml");
const HUMANOID: &str = include_str!("../assets/humanoid.xml");
const SUMO_RING: &str = include_str!("../assets/sumo_ring.xml");
const FIELD: &str = include_str!("../assets/field.xml");
const FOOTBALL: &str = include_str!("../assets/football.xml");
const BALL: &str = include_str!("../assets/ball.xml");

/// Physics timestep of one MuJoCo step, seconds (the original games' value).
pub const TIMESTEP: f64 = 0.003;
/// MuJoCo steps per control step (the original games' value): dt = 0.015 s.
pub const FRAME_SKIP: usize = 5;

/// Which body an agent has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyKind {
    /// 9 bodies, qpos 15, qvel 14, 8 motors.
    Ant,
    /// 13 bodies, qpos 24, qvel 23, 17 motors.
    Humanoid,
}

impl BodyKind {
    /// Number of MuJoCo bodies of one agent.
    pub fn nbody(self) -> usize {
        match self {
            BodyKind::Ant => 9,
            BodyKind::Humanoid => 13,
        }
    }
    /// Length of the agent's qpos (free joint 7 + hinges).
    pub fn nq(self) -> usize {
        match self {
            BodyKind::Ant => 15,
            BodyKind::Humanoid => 24,
        }
    }
    /// Length of the agent's qvel (free joint 6 + hinges).
    pub fn nv(self) -> usize {
        self.nq() - 1
    }
    /// Number of motors (= action size).
    pub fn nu(self) -> usize {
        match self {
            BodyKind::Ant => 8,
            BodyKind::Humanoid => 17,
        }
    }
    /// Torso height of the initial placement.
    pub(crate) fn start_z(self) -> f64 {
        match self {
            BodyKind::Ant => 0.75,
            BodyKind::Humanoid => 1.32,
        }
    }
    fn template(self) -> &'static str {
        match self {
            BodyKind::Ant => ANT,
            BodyKind::Humanoid => HUMANOID,
        }
    }
}

/// Start x of agent 0's and agent 1's torsos, and whether the game has the ball.
pub(crate) fn layout(id: GameId) -> ([f64; 2], Option<[f64; 3]>) {
    match id {
        GameId::SumoAnts | GameId::SumoHumans => ([-1.0, 1.0], None),
        GameId::YouShallNotPass => ([-1.0, 1.0], None),
        GameId::KickAndDefend => ([-1.0, 3.5], Some([0.0, 0.0, 0.15])),
    }
}

/// The inner text of `<tag>…</tag>` in `xml` (first opening to last closing tag), or "" when absent.
fn section<'a>(xml: &'a str, tag: &str) -> &'a str {
    let open = format!("<{tag}>");
    let close = format!("</{tag}>");
    match (xml.find(&open), xml.rfind(&close)) {
        (Some(a), Some(b)) if b > a => &xml[a + open.len()..b],
        _ => "",
    }
}

fn fill(text: &str, agent: usize, pos: [f64; 3], facing_back: bool) -> String {
    let (contype, conaffinity, rgba) = if agent == 0 {
        ("1", "6", "0.85 0.35 0.25 1")
    } else {
        ("2", "5", "0.25 0.45 0.85 1")
    };
    // Agent 0 faces +x; agent 1 is turned half a turn about z to face -x.
    let quat = if facing_back { "0 0 0 1" } else { "1 0 0 0" };
    text.replace("{agent}", &format!("agent{agent}"))
        .replace("{pos}", &format!("{} {} {}", pos[0], pos[1], pos[2]))
        .replace("{quat}", quat)
        .replace("{contype}", contype)
        .replace("{conaffinity}", conaffinity)
        .replace("{rgba}", rgba)
}

/// The complete MJCF text of a game with the given integrator.
pub fn game_xml(id: GameId, integrator: Integrator) -> String {
    let body = id.body();
    let arena = match id {
        GameId::SumoAnts | GameId::SumoHumans => SUMO_RING,
        GameId::YouShallNotPass => FIELD,
        GameId::KickAndDefend => FOOTBALL,
    };
    let (xs, ball) = layout(id);
    let mut defaults = String::new();
    let mut world = String::from(section(arena, "worldbody"));
    let mut actuators = String::new();
    for (agent, &x) in xs.iter().enumerate() {
        let t = body.template();
        let pos = [x, 0.0, body.start_z()];
        defaults += &fill(section(t, "default"), agent, pos, agent == 1);
        world += &fill(section(t, "worldbody"), agent, pos, agent == 1);
        actuators += &fill(section(t, "actuator"), agent, pos, agent == 1);
    }
    if let Some(p) = ball {
        world +=
            &section(BALL, "worldbody").replace("{pos}", &format!("{} {} {}", p[0], p[1], p[2]));
    }
    format!(
        r#"<mujoco model="{name}">
  <compiler angle="degree"/>
  <option timestep="{TIMESTEP}" integrator="{integ}"/>
  <default>{defaults}</default>
  <worldbody>{world}</worldbody>
  <actuator>{actuators}</actuator>
</mujoco>
"#,
        name = id.name(),
        integ = integrator.mjcf_name(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composed_models_are_filled_in_and_prefixed() {
        for id in GameId::ALL {
            let xml = game_xml(id, Integrator::default());
            assert!(!xml.contains('{'), "{id}: a placeholder is left");
            let nu = id.body().nu();
            for agent in ["agent0", "agent1"] {
                assert_eq!(
                    xml.matches(&format!("<motor name=\"{agent}/")).count(),
                    nu,
                    "{id}"
                );
                assert_eq!(
                    xml.matches(&format!("<body name=\"{agent}/")).count(),
                    id.body().nbody(),
                    "{id}"
                );
            }
            assert_eq!(xml.contains("name=\"ball\""), id == GameId::KickAndDefend);
            assert!(xml.contains("timestep=\"0.003\""));
        }
    }
}
