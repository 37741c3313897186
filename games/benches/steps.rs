//! Control steps per second of each game with zero-cost (all-zero) policies:
//! the raw MuJoCo rate of the same model (5 × `mj_step`, no observations or
//! rules), one `Game` on one thread, and a `Player` of 32 games on one
//! thread and on all cores (rayon). Throughput is in control steps.
//!
//! The raw and the one-`Game` figures replay the same episodes (seeds 0..4
//! in turn, each as long as the game lets it run under zero actions), so
//! they integrate the same states and their ratio is our layer's overhead.
//!
//! `cargo bench -p dmat-games --bench steps`

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use dmat_games::{FRAME_SKIP, Game, GameId, Outcome, Player, Turn, episode_seed};

const N: usize = 32;
const EPISODES: u64 = 4;

fn steps(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    for id in GameId::ALL {
        let mut group = c.benchmark_group(id.name());
        group.throughput(Throughput::Elements(1));

        let mut g = Game::new(id).unwrap();
        let zeros = [vec![0.0; g.act_dim(0)], vec![0.0; g.act_dim(1)]];
        let lengths: Vec<usize> = (0..EPISODES)
            .map(|seed| {
                g.reset(seed);
                let mut n = 0;
                while g.outcome() == Outcome::Running {
                    g.step(&zeros[0], &zeros[1]).unwrap();
                    n += 1;
                }
                n
            })
            .collect();

        let (mut k, mut t) = (0, 0);
        g.reset(0);
        group.bench_function("raw mj_step x5", |b| {
            b.iter(|| {
                if t == lengths[k] {
                    (k, t) = ((k + 1) % lengths.len(), 0);
                    g.reset(k as u64);
                }
                g.physics_steps(FRAME_SKIP);
                t += 1;
            })
        });

        let mut k = 0;
        g.reset(0);
        group.bench_function("game, 1 thread", |b| {
            b.iter(|| {
                let r = g.step(&zeros[0], &zeros[1]).unwrap();
                if r.outcome != Outcome::Running {
                    k = (k + 1) % EPISODES;
                    g.reset(k);
                }
                r.dense_reward
            })
        });

        group.throughput(Throughput::Elements(N as u64));
        let mut batch = 0;
        let mut v = Player::new(&g, []);
        group.bench_function("player 32, 1 thread", |b| {
            b.iter(|| {
                let turn = next_turn(&mut v, &g, &mut batch, false);
                let a = zero_actions(&g, turn.len());
                one.install(|| v.step([&a[0], &a[1]], [&turn.obs[0], &turn.obs[1]]))
                    .unwrap()
            })
        });
        let mut v = Player::new(&g, []);
        group.bench_function("player 32, all cores", |b| {
            b.iter(|| {
                let turn = next_turn(&mut v, &g, &mut batch, true);
                let a = zero_actions(&g, turn.len());
                v.step([&a[0], &a[1]], [&turn.obs[0], &turn.obs[1]])
                    .unwrap()
            })
        });
        group.finish();
    }
}

/// The player's next turn; when its 32 episodes have all ended, a fresh
/// batch (the player does not reset its games).
fn next_turn(v: &mut Player, proto: &Game, batch: &mut u64, parallel: bool) -> Turn {
    if let Some(turn) = v.turn() {
        return turn;
    }
    *batch += 1;
    *v = Player::new(proto, (0..N).map(|i| episode_seed(*batch, i, 0))).in_parallel(parallel);
    v.turn().expect("a fresh batch plays")
}

fn zero_actions(g: &Game, rows: usize) -> [Vec<f32>; 2] {
    [0, 1].map(|a| vec![0.0; rows * g.act_dim(a)])
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(20);
    targets = steps
}
criterion_main!(benches);
