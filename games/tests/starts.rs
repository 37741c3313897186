//! The start distributions of [`Starts`] (`games/src/game.rs`; the original
//! games' ranges, as gym_compete draws them), checked against
//! the rule: the ranges below are written here from that rule, not read from
//! the crate, and "touching" is measured by MuJoCo's signed geom distance
//! (`mj_geomDistance`) on a model compiled here, not by the contact list
//! the crate's rejection uses.

use std::sync::Arc;

use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};

use dmat_games::model::game_xml;
use dmat_games::{Game, GameError, GameId, Integrator, Outcome, Starts};

/// Seeds per game for the distribution checks (a few seconds in debug).
const SEEDS: u64 = 2000;

/// The model's qpos0 and, per geom, who owns it, from a model of our own:
/// agent geoms by their `agent0/`, `agent1/` name prefix, the ball's by name.
struct Oracle {
    data: MjData<Arc<MjModel>>,
    qpos0: Vec<f64>,
    agents: [Vec<usize>; 2],
    ball: Vec<usize>,
}

impl Oracle {
    fn new(id: GameId) -> Oracle {
        let m = MjModel::from_xml_string(&game_xml(id, Integrator::default())).unwrap();
        let mut agents = [Vec::new(), Vec::new()];
        let mut ball = Vec::new();
        for g in 0..m.ngeom() as usize {
            let name = m.id_to_name(MjtObjBase::mjOBJ_GEOM, g).unwrap_or("");
            if name.starts_with("agent0/") {
                agents[0].push(g);
            } else if name.starts_with("agent1/") {
                agents[1].push(g);
            } else if name == "ball" {
                ball.push(g);
            }
        }
        assert!(!agents[0].is_empty() && agents[0].len() == agents[1].len());
        assert_eq!(ball.len(), usize::from(id == GameId::KickAndDefend));
        let qpos0 = m.qpos0().to_vec();
        Oracle {
            data: MjData::new(Arc::new(m)),
            qpos0,
            agents,
            ball,
        }
    }

    /// Smallest signed distance between agent 0's and agent 1's geoms, and
    /// between any agent geom and the ball (capped at 1; 1 without a ball),
    /// in the state of `g`. Negative or zero: touching.
    fn gaps(&mut self, g: &Game) -> (f64, f64) {
        self.data.qpos_mut().copy_from_slice(g.qpos());
        self.data.qvel_mut().copy_from_slice(g.qvel());
        self.data.forward();
        let mut agents = 1.0f64;
        for &a in &self.agents[0] {
            for &b in &self.agents[1] {
                agents = agents.min(self.data.geom_distance(a, b, 1.0, None));
            }
        }
        let mut ball = 1.0f64;
        for &k in &self.ball {
            for &a in self.agents[0].iter().chain(&self.agents[1]) {
                ball = ball.min(self.data.geom_distance(a, k, 1.0, None));
            }
        }
        (agents, ball)
    }
}

/// Torso height and orientation (w x y z) of each agent in the model.
fn model_pose(id: GameId, agent: usize) -> (f64, [f64; 4]) {
    let z = if id == GameId::SumoAnts { 0.75 } else { 1.32 };
    let quat = if agent == 0 {
        [1.0, 0.0, 0.0, 0.0]
    } else {
        [0.0, 0.0, 0.0, 1.0]
    };
    (z, quat)
}

/// Min and max of a value over the seeds, for the coverage checks.
#[derive(Clone, Copy)]
struct Span(f64, f64);

impl Span {
    fn new() -> Span {
        Span(f64::INFINITY, f64::NEG_INFINITY)
    }
    fn add(&mut self, v: f64) {
        self.0 = self.0.min(v);
        self.1 = self.1.max(v);
    }
    /// The values stayed in [lo, hi] and came within 10% of both ends.
    fn covers(&self, lo: f64, hi: f64, what: &str) {
        let slack = 0.1 * (hi - lo);
        assert!(
            self.0 >= lo && self.1 <= hi,
            "{what}: drawn in [{}, {}], outside [{lo}, {hi}]",
            self.0,
            self.1
        );
        assert!(
            self.0 <= lo + slack && self.1 >= hi - slack,
            "{what}: drawn in [{}, {}], does not cover [{lo}, {hi}]",
            self.0,
            self.1
        );
    }
}

/// The parts of an original start that are the same for every game: torso
/// height and orientation as in the model, hinges and velocities within
/// ±0.1 of the model's, the ball on the floor at rest; nothing touching.
fn check_common(id: GameId, g: &Game, oracle: &mut Oracle, seed: u64) {
    let (qpos, qvel) = (g.qpos(), g.qvel());
    for a in 0..2 {
        let r = g.qpos_range(a);
        let (z, quat) = model_pose(id, a);
        assert_eq!(qpos[r.start + 2], z, "{id} seed {seed} agent {a}: height");
        assert_eq!(qpos[r.start + 3..r.start + 7], quat, "{id} seed {seed}");
        let hinges = r.start + 7..r.end;
        for (q, (v, v0)) in hinges
            .clone()
            .zip(qpos[hinges.clone()].iter().zip(&oracle.qpos0[hinges]))
        {
            assert!(
                (v - v0).abs() <= 0.1,
                "{id} seed {seed}: hinge qpos {q} = {v}"
            );
        }
        for v in g.qvel_range(a) {
            assert!(qvel[v].abs() <= 0.1, "{id} seed {seed}: qvel {v}");
        }
    }
    if let Some((qr, vr)) = g.ball_ranges() {
        assert_eq!(qpos[qr.start + 2], 0.15, "{id} seed {seed}: ball height");
        assert_eq!(qpos[qr.start + 3..qr.end], [1.0, 0.0, 0.0, 0.0]);
        assert!(qvel[vr].iter().all(|&v| v == 0.0), "{id} seed {seed}");
    }
    let (agents, ball) = oracle.gaps(g);
    assert!(agents > 0.0, "{id} seed {seed}: the agents start touching");
    assert!(
        ball > 0.0,
        "{id} seed {seed}: an agent starts touching the ball"
    );
}

#[test]
fn starts_names_round_trip_and_every_game_defaults_to_the_originals() {
    for s in Starts::ALL {
        assert_eq!(s.name().parse::<Starts>().unwrap(), s);
        assert_eq!(s.to_string(), s.name());
    }
    assert_eq!(
        Starts::ALL.map(|s| s.name()),
        ["fixed", "original"],
        "the names written in run settings and manifests"
    );
    let e = "random".parse::<Starts>().unwrap_err();
    assert_eq!(
        e,
        GameError::UnknownStarts {
            name: "random".into()
        }
    );
    let msg = e.to_string();
    assert!(msg.contains("fixed") && msg.contains("original"), "{msg}");
    // A record without `starts` predates the choice: fixed.
    assert_eq!(Starts::recorded(None), Ok(Starts::Fixed));
    assert_eq!(Starts::recorded(Some("original")), Ok(Starts::Original));
    assert_eq!(Starts::recorded(Some("random")), Err(e));
    for id in GameId::ALL {
        assert_eq!(id.default_starts(), Starts::Original);
        let g = Game::new(id).unwrap();
        assert_eq!(g.starts(), Starts::Original, "{id}");
        let f = g.with_starts(Starts::Fixed);
        assert_eq!(f.starts(), Starts::Fixed, "{id}");
        assert_eq!(f.sibling(3).starts(), Starts::Fixed, "{id}: sibling");
        let i = Game::with_integrator(id, Integrator::Euler).unwrap();
        assert_eq!(i.starts(), Starts::Original, "{id}");
    }
}

/// The original rule for agent `a`'s torso in a ring of radius `r`: its x
/// range in its own half, and |y|'s limit at `x` (g = 0.3 + R_min/2).
fn sumo_half(a: usize, r: f64, gap: f64, x: f64) -> (f64, f64, f64) {
    let (lo, hi) = if a == 0 {
        (-r + gap, -0.3)
    } else {
        (0.3, r - gap)
    };
    (lo, hi, (r * r - x * x).sqrt() - gap)
}

#[test]
fn original_sumo_starts_are_in_their_halves_of_the_ring_and_cover_them() {
    // The original rule: g = 0.3 + R_min/2; x0 ∈ [−R + g, −0.3], x1 ∈ [0.3, R − g],
    // y ∈ ±(√(R² − x²) − g); R ~ U[R_min, R_max].
    for (id, r_min, r_max) in [(GameId::SumoAnts, 2.5, 4.5), (GameId::SumoHumans, 1.5, 3.5)] {
        let gap = 0.3 + r_min / 2.0;
        let mut g = Game::new(id).unwrap();
        let mut oracle = Oracle::new(id);
        // Position within each interval, as a fraction of it (the
        // intervals change with R and x).
        let mut u = [Span::new(); 2];
        let mut v = [Span::new(); 2];
        let mut radius = Span::new();
        for seed in 0..SEEDS {
            g.reset(seed);
            let r = g.ring_radius();
            radius.add(r);
            for a in 0..2 {
                let [x, y, _] = g.torso(a);
                let (lo, hi, lim) = sumo_half(a, r, gap, x);
                assert!(
                    (lo..=hi).contains(&x) && y.abs() <= lim,
                    "{id} seed {seed} R {r}: agent {a} at ({x}, {y})"
                );
                u[a].add((x - lo) / (hi - lo));
                v[a].add((y + lim) / (2.0 * lim));
            }
            check_common(id, &g, &mut oracle, seed);
        }
        radius.covers(r_min, r_max, &format!("{id} R"));
        for a in 0..2 {
            u[a].covers(0.0, 1.0, &format!("{id} agent {a} x"));
            v[a].covers(0.0, 1.0, &format!("{id} agent {a} y"));
        }
    }
}

#[test]
fn original_kick_and_defend_starts_are_in_their_ranges_and_cover_them() {
    let id = GameId::KickAndDefend;
    let mut g = Game::new(id).unwrap();
    let mut oracle = Oracle::new(id);
    let mut spans = [Span::new(); 6];
    for seed in 0..SEEDS {
        g.reset(seed);
        let [kx, ky, _] = g.torso(0);
        let [gx, gy, _] = g.torso(1);
        let [bx, by, _] = g.ball_pos();
        for (s, v) in spans.iter_mut().zip([kx, ky, gx, gy, bx, by]) {
            s.add(v);
        }
        check_common(id, &g, &mut oracle, seed);
        // The ball at rest cannot be moving back: the first step must not
        // end the episode, by that rule or any other.
        let z = [vec![0.0; g.act_dim(0)], vec![0.0; g.act_dim(1)]];
        let r = g.step(&z[0], &z[1]).unwrap();
        assert_eq!(r.outcome, Outcome::Running, "seed {seed}: {:?}", r.reason);
    }
    for (s, lo, hi, what) in [
        (spans[0], -3.5, -0.5, "kicker x"),
        (spans[1], -2.0, 2.0, "kicker y"),
        (spans[2], 1.6, 3.5, "keeper x"),
        (spans[3], -2.0, 2.0, "keeper y"),
        (spans[4], -2.0, 1.0, "ball x"),
        (spans[5], -4.0, 4.0, "ball y"),
    ] {
        s.covers(lo, hi, what);
    }
}

#[test]
fn no_original_start_ends_at_its_first_step() {
    for id in [GameId::SumoAnts, GameId::SumoHumans] {
        let mut g = Game::new(id).unwrap();
        for seed in 0..200 {
            g.reset(seed);
            let z = [vec![0.0; g.act_dim(0)], vec![0.0; g.act_dim(1)]];
            let r = g.step(&z[0], &z[1]).unwrap();
            assert_eq!(r.outcome, Outcome::Running, "{id} seed {seed}");
            assert!(!g.touched(), "{id} seed {seed}: touched at the first step");
        }
    }
}

#[test]
fn same_seed_same_start_bit_for_bit_and_seeds_differ() {
    for id in GameId::ALL {
        for starts in Starts::ALL {
            let mut a = Game::new(id).unwrap().with_starts(starts);
            let mut b = Game::new(id).unwrap().with_starts(starts);
            b.reset(99);
            let mut seen: Vec<Vec<u64>> = Vec::new();
            for seed in [0, 1, 2, 7, 1234, u64::MAX] {
                let oa = a.reset(seed);
                let ob = b.reset(seed);
                let c = a.sibling(seed);
                let bits = |g: &Game| -> Vec<u64> {
                    g.qpos()
                        .iter()
                        .chain(g.qvel())
                        .map(|v| v.to_bits())
                        .collect()
                };
                assert_eq!(bits(&a), bits(&b), "{id} {starts} seed {seed}");
                assert_eq!(bits(&a), bits(&c), "{id} {starts} seed {seed}: sibling");
                let obs_bits = |o: &[Vec<f32>; 2]| -> Vec<u32> {
                    o.iter().flatten().map(|v| v.to_bits()).collect()
                };
                assert_eq!(obs_bits(&oa), obs_bits(&ob), "{id} {starts} seed {seed}");
                assert!(
                    !seen.contains(&bits(&a)),
                    "{id} {starts}: seed {seed} repeats a start"
                );
                seen.push(bits(&a));
            }
        }
    }
}

/// FNV-1a over the bits of qpos, qvel and both observations after
/// `reset(seed)`, and over both observations of the next 30 steps with
/// pseudo-random actions (or until the episode ends).
fn fingerprint(g: &mut Game, seed: u64) -> (u64, u64) {
    fn fnv(h: &mut u64, bits: u64) {
        for b in bits.to_le_bytes() {
            *h ^= u64::from(b);
            *h = h.wrapping_mul(0x100_0000_01b3);
        }
    }
    let obs = g.reset(seed);
    let mut start = 0xcbf2_9ce4_8422_2325u64;
    for v in g.qpos().iter().chain(g.qvel()) {
        fnv(&mut start, v.to_bits());
    }
    for o in obs.iter().flatten() {
        fnv(&mut start, u64::from(o.to_bits()));
    }
    let mut lcg = seed;
    let mut play = 0xcbf2_9ce4_8422_2325u64;
    for _ in 0..30 {
        let a = [0, 1].map(|a| {
            (0..g.act_dim(a))
                .map(|_| {
                    lcg = lcg
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    ((lcg >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
                })
                .collect::<Vec<f64>>()
        });
        let r = g.step(&a[0], &a[1]).unwrap();
        for o in r.obs.iter().flatten() {
            fnv(&mut play, u64::from(o.to_bits()));
        }
        if r.outcome != Outcome::Running {
            break;
        }
    }
    (start, play)
}

#[test]
fn fixed_starts_are_the_starts_and_episodes_of_before_2026_12_23() {
    // Recorded with the code before Starts existed (Game::new had only the
    // fixed places), on MuJoCo 3.17.0: the same starts and the same first
    // 30 steps, bit for bit, so the runs trained on them replay the same.
    let recorded: [(GameId, u64, u64, u64); 16] = [
        (GameId::SumoAnts, 0, 0x1ec894637c2dc34f, 0xd3d3b06dec7df93e),
        (GameId::SumoAnts, 1, 0xd66259dfa1aff33d, 0x83d93411d0d29aac),
        (GameId::SumoAnts, 7, 0x9bd737c580c47992, 0x0b0b2500d0bb3d0c),
        (
            GameId::SumoAnts,
            12345,
            0xa6c4fff3270116e1,
            0x08eadae29509d833,
        ),
        (
            GameId::SumoHumans,
            0,
            0x8c606cccf5f34767,
            0xc60a1164a4e47bfe,
        ),
        (
            GameId::SumoHumans,
            1,
            0x412f5c70b11571ed,
            0xd623ae98e3621ae2,
        ),
        (
            GameId::SumoHumans,
            7,
            0x97a0ce58c7e662fc,
            0x73447bd26d8d4dea,
        ),
        (
            GameId::SumoHumans,
            12345,
            0xf0dc35f9f56f6d95,
            0xa86d661db5ad4d65,
        ),
        (
            GameId::YouShallNotPass,
            0,
            0xa797823d91513a3f,
            0x924f4e9133fe8836,
        ),
        (
            GameId::YouShallNotPass,
            1,
            0xabb0eed4ec0c05d8,
            0x489e7985c3a29d5e,
        ),
        (
            GameId::YouShallNotPass,
            7,
            0x33347665be74ae31,
            0x46561f4d92b61e53,
        ),
        (
            GameId::YouShallNotPass,
            12345,
            0x75f1af3c959a12e5,
            0xed91f692bcda63da,
        ),
        (
            GameId::KickAndDefend,
            0,
            0xd037af3f2650de24,
            0x1c07431f627c7bf1,
        ),
        (
            GameId::KickAndDefend,
            1,
            0xf8e523b56e3e8e6c,
            0x8e5e69b6c2eb81f2,
        ),
        (
            GameId::KickAndDefend,
            7,
            0x4a3202a69b05128c,
            0x9ae474f0347b95ff,
        ),
        (
            GameId::KickAndDefend,
            12345,
            0xd733843f5b3ee13b,
            0x252337ae363d48f6,
        ),
    ];
    for (id, seed, start, play) in recorded {
        let mut g = Game::new(id).unwrap().with_starts(Starts::Fixed);
        assert_eq!(
            fingerprint(&mut g, seed),
            (start, play),
            "{id} seed {seed}: not the fixed start of before"
        );
    }
    // You Shall Not Pass's original starts are fixed too: the same episodes.
    for seed in [0, 1, 7, 12345] {
        let mut g = Game::new(GameId::YouShallNotPass).unwrap();
        let (start, play) = recorded
            .iter()
            .find(|r| r.0 == GameId::YouShallNotPass && r.1 == seed)
            .map(|r| (r.2, r.3))
            .unwrap();
        assert_eq!(fingerprint(&mut g, seed), (start, play), "seed {seed}");
    }
}

#[test]
fn fixed_starts_are_the_model_places_with_noise_and_never_touch() {
    // The model's places: sumo and You Shall Not Pass x = ∓1, Kick and
    // Defend kicker −1, keeper 3.5, ball (0, 0); y 0; ±0.1 noise on the
    // torso's x and y, the hinges and the agents' velocities. They must not
    // touch either: an original start falls back to them.
    for id in GameId::ALL {
        let places = match id {
            GameId::KickAndDefend => [-1.0, 3.5],
            _ => [-1.0, 1.0],
        };
        let mut g = Game::new(id).unwrap().with_starts(Starts::Fixed);
        let mut oracle = Oracle::new(id);
        let mut dx = Span::new();
        let n = if id == GameId::SumoAnts { SEEDS } else { 300 };
        for seed in 0..n {
            g.reset(seed);
            for (a, &x) in places.iter().enumerate() {
                let t = g.torso(a);
                let d = [t[0] - x, t[1]];
                assert!(
                    d.iter().all(|v| v.abs() <= 0.1),
                    "{id} seed {seed}: agent {a} at {t:?}"
                );
                dx.add(d[0]);
            }
            if id == GameId::KickAndDefend {
                assert_eq!(g.ball_pos(), [0.0, 0.0, 0.15], "seed {seed}");
            }
            check_common(id, &g, &mut oracle, seed);
        }
        dx.covers(-0.1, 0.1, &format!("{id} fixed x noise"));
    }
}

#[test]
fn a_touching_original_draw_is_drawn_again() {
    // About 3% of sumo-ants draws touch (the measurement on Starts): some
    // seeds must have been redrawn, and their starts are whole, untouched
    // original starts.
    let id = GameId::SumoAnts;
    let mut g = Game::new(id).unwrap();
    let mut oracle = Oracle::new(id);
    let redrawn: Vec<u64> = (0..400)
        .filter(|&seed| {
            g.reset(seed);
            g.start_draws() > 1
        })
        .collect();
    assert!(!redrawn.is_empty(), "no redraw in 400 seeds");
    for &seed in &redrawn {
        g.reset(seed);
        assert!(g.start_draws() <= dmat_games::START_TRIES);
        check_common(id, &g, &mut oracle, seed);
        assert!(g.torso(0)[0] <= -0.3 && g.torso(1)[0] >= 0.3, "seed {seed}");
    }
}

#[test]
fn a_capped_ring_draws_below_its_cap_and_places_the_bodies_in_it() {
    // The ranges written here from the rule: R ~ U[R_min, min(R_max, cap)).
    for (id, r_min, r_max) in [(GameId::SumoAnts, 2.5, 4.5), (GameId::SumoHumans, 1.5, 3.5)] {
        let gap = 0.3 + r_min / 2.0;
        let full = Game::new(id).unwrap();
        assert_eq!(full.ring_range(), Some((r_min, r_max)));
        let cap = r_min + 0.4;
        let mut g = full.sibling(0).with_ring_max(Some(cap));
        // A sibling keeps the cap.
        let mut s = g.sibling(7);
        let mut radius = Span::new();
        for seed in 0..500 {
            g.reset(seed);
            let r = g.ring_radius();
            assert!((r_min..cap).contains(&r), "{id} seed {seed}: R {r}");
            radius.add(r);
            for a in 0..2 {
                let [x, y, _] = g.torso(a);
                let (lo, hi, lim) = sumo_half(a, r, gap, x);
                assert!((lo..=hi).contains(&x) && y.abs() <= lim);
            }
            s.reset(seed);
            assert_eq!(s.ring_radius(), r, "{id} seed {seed}: the sibling's ring");
        }
        radius.covers(r_min, cap, &format!("{id} capped R"));
        // A cap at or below R_min is the smallest ring; one above R_max,
        // and none, are the game's own draws, bit for bit.
        let mut low = full.sibling(0).with_ring_max(Some(r_min - 1.0));
        let mut high = full.sibling(0).with_ring_max(Some(r_max + 1.0));
        let mut none = full.sibling(0).with_ring_max(None);
        let mut plain = full.sibling(0);
        for seed in 0..50 {
            low.reset(seed);
            assert_eq!(low.ring_radius(), r_min);
            for g in [&mut high, &mut none, &mut plain] {
                g.reset(seed);
            }
            assert_eq!(high.ring_radius(), plain.ring_radius());
            assert_eq!(none.ring_radius(), plain.ring_radius());
            assert_eq!(none.torso(1), plain.torso(1));
        }
    }
    // The games without a ring have none to cap.
    let kd = Game::new(GameId::KickAndDefend)
        .unwrap()
        .with_ring_max(Some(3.0));
    assert_eq!(kd.ring_range(), None);
    assert_eq!(kd.ring_radius(), 0.0);
}
