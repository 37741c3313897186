//! Memory of a warm runtime: what it holds with every attack planned, and
//! that 10,000 perturbation calls do not make it grow (every buffer of the
//! native executor is allocated when a plan is made, none per call).
//!
//! Alone in its test binary so no other test's allocations show in the
//! process's resident size.

use dmat::synth::{SynthSpec, write_bundle};
use dmat::{AttackConfig, AttackKind, Backend, CheckConfig, Runtime, RuntimeOptions};
use ndarray::Array2;

/// Resident set size of this process, from `/proc/self/statm`, in bytes.
fn rss() -> usize {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: usize = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096
}

#[test]
fn a_warm_runtime_does_not_grow_over_ten_thousand_calls() {
    let dir = tempfile::tempdir().unwrap();
    write_bundle(dir.path(), &SynthSpec::realistic(3)).unwrap();
    let before_open = rss();
    let mut rt = Runtime::open(
        dir.path(),
        &RuntimeOptions {
            backend: Backend::Native,
            ..RuntimeOptions::default()
        },
    )
    .unwrap();
    let info = rt.info().clone();
    let oa = Array2::from_shape_fn((1, info.obs_att), |(_, j)| (j % 7) as f32 * 0.1 - 0.3);
    let ov = Array2::from_shape_fn((1, info.obs_vic), |(_, j)| (j % 5) as f32 * 0.1 - 0.2);
    let mut configs: Vec<AttackConfig> =
        AttackKind::ALL.into_iter().map(AttackConfig::new).collect();
    configs.push(AttackConfig {
        horizon: 3,
        ..AttackConfig::new(AttackKind::Fla)
    });
    // Warm: every attack planned at batch 1, a check run.
    for cfg in &configs {
        rt.perturb(oa.view(), ov.view(), cfg).unwrap();
    }
    rt.check(oa.view(), ov.view(), None, &CheckConfig::default())
        .unwrap();
    let warm = rss();
    let planned = rt.native_bytes();
    let calls = 10_000;
    let mut peak = warm;
    for i in 0..calls {
        let cfg = &configs[i % configs.len()];
        let cfg = AttackConfig {
            seed: i as u64,
            steps: if cfg.kind == AttackKind::Fla {
                1
            } else {
                cfg.steps
            },
            ..cfg.clone()
        };
        std::hint::black_box(rt.perturb(oa.view(), ov.view(), &cfg).unwrap());
        if i % 1000 == 999 {
            peak = peak.max(rss());
        }
    }
    let after = rss();
    println!(
        "resident: {:.1} MiB before open, {:.1} MiB warm (native plans {:.1} MiB); \
         after {calls} perturb calls {:.1} MiB (peak {:.1} MiB)",
        before_open as f64 / 1048576.0,
        warm as f64 / 1048576.0,
        planned as f64 / 1048576.0,
        after as f64 / 1048576.0,
        peak as f64 / 1048576.0
    );
    assert_eq!(rt.native_bytes(), planned, "the plans grew");
    // A page or two of allocator slack, nothing proportional to the calls.
    assert!(
        peak <= warm + 256 * 1024,
        "resident size grew from {warm} to {peak} bytes over {calls} calls"
    );
}
