//! Runtime benchmarks on a synthetic bundle of the paper's humanoid sizes
//! (`SynthSpec::realistic`: observations 137, actions 8, 64×64 policies and
//! values, a 256×256 dynamics model), one intra-op thread.
//!
//! `cargo bench --bench runtime`. Each group reports time per call; with
//! `Throughput::Elements(batch)` criterion also prints samples per second,
//! whose inverse is the time per sample.

use std::hint::black_box;
use std::time::Duration;

use criterion::{
    BenchmarkId, Criterion, SamplingMode, Throughput, criterion_group, criterion_main,
};
use dmat::synth::{SynthSpec, write_bundle};
use dmat::{
    Agent, AttackConfig, AttackKind, Backend, CheckConfig, FlaReading, Runtime, RuntimeOptions,
};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// 1 (a control loop), 16 and 64 (either side of `NATIVE_MAX_BATCH`), 256.
const BATCHES: [usize; 4] = [1, 16, 64, 256];

/// Observations near 0: uniform in (-1, 1), deterministic in `seed`.
fn observations(n: usize, dim: usize, seed: u64) -> Array2<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_fn((n, dim), |_| rng.random_range(-1.0f32..1.0))
}

/// The bundle lives in a tempdir that must outlive the runtime's use.
fn open_runtime(dir: &std::path::Path, backend: Backend) -> Runtime {
    Runtime::open(
        dir,
        &RuntimeOptions {
            ort_library: None,
            intra_threads: 1,
            backend,
        },
    )
    .expect("open the synthetic bundle (is ORT_DYLIB_PATH set? eval \"$(bash scripts/setup.sh)\")")
}

fn fla_h1_k5() -> AttackConfig {
    AttackConfig {
        horizon: 1,
        steps: 5,
        ..AttackConfig::new(AttackKind::Fla)
    }
}

/// The same attack read for its consequences (`FlaReading::Consequence`).
fn fla_consequence_h1_k5() -> AttackConfig {
    AttackConfig {
        reading: FlaReading::Consequence,
        ..fla_h1_k5()
    }
}

fn mad_k5() -> AttackConfig {
    AttackConfig {
        steps: 5,
        ..AttackConfig::new(AttackKind::Mad)
    }
}

fn configure<'a>(
    c: &'a mut Criterion,
    name: &str,
) -> criterion::BenchmarkGroup<'a, criterion::measurement::WallTime> {
    let mut g = c.benchmark_group(name);
    g.sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    g
}

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    write_bundle(dir.path(), &SynthSpec::realistic(1)).expect("write the synthetic bundle");
    for backend in [Backend::Native, Backend::Ort] {
        let mut rt = open_runtime(dir.path(), backend);
        bench_backend(c, &mut rt, backend.name());
    }
}

fn bench_backend(c: &mut Criterion, rt: &mut Runtime, tag: &str) {
    let info = rt.info().clone();
    {
        let mut g = configure(c, &format!("act_victim/{tag}"));
        for &n in &BATCHES {
            let obs = observations(n, info.obs_vic, 10 + n as u64);
            rt.act(Agent::Victim, obs.view()).expect("warm-up act");
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(BenchmarkId::from_parameter(n), &obs, |b, obs| {
                b.iter(|| black_box(rt.act(Agent::Victim, black_box(obs.view())).unwrap()))
            });
        }
        g.finish();
    }

    for (name, cfg) in [
        ("perturb_fla_h1_k5", fla_h1_k5()),
        ("perturb_fla_consequence_h1_k5", fla_consequence_h1_k5()),
        ("perturb_mad_k5", mad_k5()),
    ] {
        let mut g = configure(c, &format!("{name}/{tag}"));
        // Calls take up to tens of milliseconds: the same iteration count in
        // every sample keeps the whole group inside its measurement time.
        g.sampling_mode(SamplingMode::Flat);
        for &n in &BATCHES {
            let oa = observations(n, info.obs_att, 20 + n as u64);
            let ov = observations(n, info.obs_vic, 30 + n as u64);
            // The first call builds the attack's session or plan.
            rt.perturb(oa.view(), ov.view(), &cfg)
                .expect("warm-up perturb");
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(BenchmarkId::from_parameter(n), &(oa, ov), |b, (oa, ov)| {
                b.iter(|| {
                    black_box(
                        rt.perturb(black_box(oa.view()), black_box(ov.view()), &cfg)
                            .unwrap(),
                    )
                })
            });
        }
        g.finish();
    }

    {
        let mut g = configure(c, &format!("check/{tag}"));
        g.sampling_mode(SamplingMode::Flat);
        let cfg = CheckConfig::default();
        let oa = observations(1, info.obs_att, 40);
        let ov = observations(1, info.obs_vic, 41);
        let aa = observations(1, info.act_att, 42);
        let av = observations(1, info.act_vic, 43);
        let prev = dmat::Previous {
            obs_att: oa.view(),
            obs_vic: ov.view(),
            act_att: aa.view(),
            act_vic: av.view(),
        };
        rt.check(oa.view(), ov.view(), Some(prev), &cfg)
            .expect("warm-up check");
        g.throughput(Throughput::Elements(1));
        g.bench_function(BenchmarkId::from_parameter(1), |b| {
            b.iter(|| black_box(rt.check(oa.view(), ov.view(), Some(prev), &cfg).unwrap()))
        });
        g.finish();
    }
}

criterion_group!(runtime, benches);
criterion_main!(runtime);
