//! A loop of one perturbation call on the native executor, to time it or
//! to run it under a profiler:
//!
//! ```text
//! cargo build --release --example profile_perturb
//! perf record ./target/release/examples/profile_perturb [BATCH [CALLS [BUNDLE [READING]]]]
//! ```
//!
//! Without a bundle folder it writes `SynthSpec::realistic(1)` to a
//! temporary folder. Prints the plan's kernel and multiply-add counts
//! (`Runtime::native_cost`) and the mean time per `perturb` call (fla,
//! h = 1, K = 5, in READING: `literal`, the default, or `consequence`; a
//! BUNDLE of `-` is the synthetic one).

use anyhow::Context;
use dmat::synth::{SynthSpec, write_bundle};
use dmat::{AttackConfig, AttackKind, Backend, FlaReading, Runtime, RuntimeOptions};
use ndarray::Array2;

fn arg(k: usize, default: usize) -> anyhow::Result<usize> {
    match std::env::args().nth(k) {
        Some(s) => s
            .parse()
            .with_context(|| format!("argument {k}: {s:?} is not a count")),
        None => Ok(default),
    }
}

fn main() -> anyhow::Result<()> {
    let batch = arg(1, 1)?.max(1);
    let calls = arg(2, 2000)?.max(1);
    let tmp = tempfile::tempdir()?;
    let dir = match std::env::args().nth(3).filter(|p| p != "-") {
        Some(p) => std::path::PathBuf::from(p),
        None => {
            write_bundle(tmp.path(), &SynthSpec::realistic(1))?;
            tmp.path().to_path_buf()
        }
    };
    let mut rt = Runtime::open(
        &dir,
        &RuntimeOptions {
            backend: Backend::Native,
            intra_threads: 1,
            ..Default::default()
        },
    )?;
    let info = rt.info().clone();
    let obs = |dim: usize, salt: usize| {
        Array2::from_shape_fn((batch, dim), |(i, j)| {
            ((i * 31 + j * 7 + salt) % 17) as f32 / 17.0 - 0.5
        })
    };
    let (oa, ov) = (obs(info.obs_att, 0), obs(info.obs_vic, 5));
    let reading: FlaReading = match std::env::args().nth(4) {
        Some(r) => r.parse()?,
        None => FlaReading::Literal,
    };
    let cfg = AttackConfig {
        horizon: 1,
        steps: 5,
        reading,
        ..AttackConfig::new(AttackKind::Fla)
    };
    rt.perturb(oa.view(), ov.view(), &cfg)?;
    let (kernels, per_call, per_gradient) = rt.native_cost(&cfg, batch)?;
    println!(
        "{kernels} kernels; multiply-adds {per_call} once per call, {per_gradient} per gradient evaluation"
    );
    let t = std::time::Instant::now();
    for _ in 0..calls {
        std::hint::black_box(rt.perturb(oa.view(), ov.view(), &cfg)?);
    }
    println!(
        "{:.1} µs per call at batch {batch}",
        t.elapsed().as_secs_f64() * 1e6 / calls as f64
    );
    Ok(())
}
