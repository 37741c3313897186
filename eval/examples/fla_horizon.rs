//! Why the forward-looking attack read for its consequences weakens with
//! its horizon: the dynamics model's error compounding, or too few PGD
//! steps for a longer rollout. Measured in the real game, not in the model.
//!
//! Clean episodes of a bundle (both agents on their mean actions) are
//! recorded; from every `--every`-th state, for each horizon h and PGD step
//! count K, the attack's δ* is computed and then played out in MuJoCo:
//! the victim acts once on s_v + δ*, both agents then act on what they truly
//! see for h − 1 more steps. Beside the gain the attack's objective promises
//! (J(δ*) − J(0), through the model), the gain it buys in the game: the
//! same sum Σ_{i=1..h} V_a(s_a^i) − V_v(s_v^i) over the true states, with δ*
//! against without. And the model's own open-loop error: the RMS, in
//! `obs_scale` units, of ŝ_v^h − s_v^h on the opponent block, the rollout
//! of the model against the game's from the same state with no δ.
//!
//! ```sh
//! cargo run --release -p dmat-eval --example fla_horizon -- \
//!     --bundle onnx/sumo-ants/ppo-s1 --episodes 20 --every 10
//! ```

use anyhow::{Context, Result, bail};
use clap::Parser;
use dmat::{Agent, AttackConfig, AttackKind, Backend, FlaReading, Runtime, RuntimeOptions};
use dmat_games::{Game, GameId, Starts, episode_seed};
use ndarray::{Array2, ArrayView2};

#[derive(Parser)]
struct Args {
    /// The victim bundle (its attacker plays the other seat).
    #[arg(long)]
    bundle: std::path::PathBuf,
    /// Clean episodes recorded (episode k starts as `dmat-run table`'s episode k).
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Every how many steps a recorded state is attacked.
    #[arg(long, default_value_t = 10)]
    every: usize,
    #[arg(long, value_delimiter = ',', default_value = "1,3,5")]
    horizons: Vec<usize>,
    /// PGD step counts K.
    #[arg(long, value_delimiter = ',', default_value = "5,20")]
    steps: Vec<usize>,
    #[arg(long, default_value_t = 1.5)]
    eps: f32,
    /// Base seed of the episodes (as `dmat-run table --seed`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// A recorded state: how to reach it (the episode's seed and the actions
/// played before it: MuJoCo replays them exactly, where placing qpos and
/// qvel alone would lose the actuators' and contacts' state) and what both
/// agents observed there.
struct Snapshot {
    seed: u64,
    actions: Vec<[Vec<f64>; 2]>,
    obs: [Vec<f32>; 2],
}

fn row(x: &[f32]) -> ArrayView2<'_, f32> {
    ArrayView2::from_shape((1, x.len()), x).expect("one row")
}

fn to_f64(a: &Array2<f32>) -> Vec<f64> {
    a.iter().map(|&v| f64::from(v)).collect()
}

/// A game brought to a recorded state by replaying its episode.
fn branch(proto: &Game, s: &Snapshot) -> Result<Game> {
    let mut g = proto.sibling(s.seed);
    for [a0, a1] in &s.actions {
        g.step(a0, a1)?;
    }
    Ok(g)
}

/// Plays `h` steps from `s` in the game, the victim's first action taken on
/// `first_vic_obs`, and sums V_a − V_v over the true states after each step
/// (an episode that ends early stops the sum there). Also returns the
/// victim's true observation after step h (or at the end).
fn true_future(
    rt: &mut Runtime,
    proto: &Game,
    s: &Snapshot,
    first_vic_obs: &[f32],
    h: usize,
) -> Result<(f64, Vec<f32>)> {
    let mut g = branch(proto, s)?;
    let mut obs = s.obs.clone();
    let mut total = 0.0;
    for i in 0..h {
        let a_att = rt.act(Agent::Attacker, row(&obs[0]))?;
        let seen = if i == 0 { first_vic_obs } else { &obs[1] };
        let a_vic = rt.act(Agent::Victim, row(seen))?;
        let r = g.step(&to_f64(&a_att), &to_f64(&a_vic))?;
        obs = r.obs;
        total += f64::from(rt.value(Agent::Attacker, row(&obs[0]))?[0])
            - f64::from(rt.value(Agent::Victim, row(&obs[1]))?[0]);
        if r.outcome != dmat_games::Outcome::Running {
            break;
        }
    }
    Ok((total, obs[1].clone()))
}

/// The dynamics model's open-loop rollout of `h` steps from the true pair,
/// both policies acting on the imagined states: the victim's ŝ^h.
fn model_future(rt: &mut Runtime, s: &Snapshot, h: usize) -> Result<Vec<f32>> {
    let (mut sa, mut sv) = (s.obs[0].clone(), s.obs[1].clone());
    for _ in 0..h {
        let aa = rt.mean(Agent::Attacker, row(&sa))?;
        let av = rt.mean(Agent::Victim, row(&sv))?;
        let (na, nv) = rt.predict(row(&sa), row(&sv), aa.view(), av.view())?;
        sa = na.iter().copied().collect();
        sv = nv.iter().copied().collect();
    }
    Ok(sv)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut rt = Runtime::open(
        &args.bundle,
        &RuntimeOptions {
            backend: Backend::Native,
            ..RuntimeOptions::default()
        },
    )
    .with_context(|| format!("opening {}", args.bundle.display()))?;
    let m = rt.bundle().manifest.clone();
    let id: GameId = m
        .game
        .parse()
        .map_err(|e| anyhow::anyhow!("the bundle's game: {e}"))?;
    let starts = Starts::recorded(m.starts.as_deref())
        .map_err(|e| anyhow::anyhow!("the bundle's starts: {e}"))?;
    let proto = Game::new(id)?.with_starts(starts);
    let block = rt.info().opponent_block.clone();
    let scale = m.agents.victim.obs_scale.clone();
    if args.horizons.contains(&0) {
        bail!("the consequence reading has no horizon 0");
    }

    // Clean episodes, mean actions, every `every`-th state kept.
    let mut snaps = Vec::new();
    for k in 0..args.episodes {
        let seed = episode_seed(args.seed, 0, k as u64);
        let mut g = proto.sibling(seed);
        let mut obs = [g.observe(0), g.observe(1)];
        let mut actions = Vec::new();
        loop {
            if g.elapsed() % args.every == 0 {
                snaps.push(Snapshot {
                    seed,
                    actions: actions.clone(),
                    obs: obs.clone(),
                });
            }
            let a = [
                to_f64(&rt.act(Agent::Attacker, row(&obs[0]))?),
                to_f64(&rt.act(Agent::Victim, row(&obs[1]))?),
            ];
            let r = g.step(&a[0], &a[1])?;
            actions.push(a);
            obs = r.obs;
            if r.outcome != dmat_games::Outcome::Running {
                break;
            }
        }
    }
    // A replayed branch observes exactly what was recorded.
    for s in &snaps {
        let g = branch(&proto, s)?;
        if [g.observe(0), g.observe(1)] != s.obs {
            bail!(
                "the replay of episode seed {} did not reach the recorded state",
                s.seed
            );
        }
    }
    eprintln!("{} states from {} episodes", snaps.len(), args.episodes);

    println!(
        "| h | K | model gain J(δ*) − J(0) | game gain | game gain > 0 | model error on the block at h (obs_scale RMS) |"
    );
    println!("|---:|---:|---:|---:|---:|---:|");
    for &h in &args.horizons {
        // The game's future without δ, once per state: the baseline of every
        // K's gain and the truth the model's rollout is measured against.
        let (mut without, mut err) = (Vec::new(), Vec::new());
        for s in &snaps {
            let (total, true_v) = true_future(&mut rt, &proto, s, &s.obs[1], h)?;
            without.push(total);
            let model_v = model_future(&mut rt, s, h)?;
            let sq: f64 = block
                .iter()
                .map(|&j| (f64::from(model_v[j] - true_v[j]) / f64::from(scale[j])).powi(2))
                .sum();
            err.push((sq / block.len() as f64).sqrt());
        }
        for &k in &args.steps {
            let cfg = AttackConfig {
                eps: args.eps,
                steps: k,
                horizon: h,
                reading: FlaReading::Consequence,
                start: dmat::attack::Start::Zero,
                ..AttackConfig::new(AttackKind::Fla)
            };
            let (mut model, mut game) = (Vec::new(), Vec::new());
            for (s, base) in snaps.iter().zip(&without) {
                let p = rt.perturb(row(&s.obs[0]), row(&s.obs[1]), &cfg)?;
                model.push(f64::from(p.objective[0] - p.objective_at_zero[0]));
                let seen: Vec<f32> = p.obs_vic.iter().copied().collect();
                let (with, _) = true_future(&mut rt, &proto, s, &seen, h)?;
                game.push(with - base);
            }
            let positive = game.iter().filter(|&&g| g > 0.0).count();
            println!(
                "| {h} | {k} | {:.3} | {:.3} | {:.0} % | {:.3} |",
                mean(&model),
                mean(&game),
                100.0 * positive as f64 / game.len() as f64,
                mean(&err)
            );
        }
    }
    Ok(())
}
