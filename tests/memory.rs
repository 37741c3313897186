//! Memory of a warm runtime: what it holds with every attack planned, and
//! that 10,000 perturbation calls do not make it grow (every buffer of the
//! native executor is allocated when a plan is made, none per call).
//!
//! Alone in its test binary so no other test's allocations show in the
//! process's resident size.

use dmat::synth::{SynthSpec, write_bundle};
use dmat::{AttackConfig, AttackKind, Backend, CheckConfig, Runtime, RuntimeOptions};
use ndarray::Array2;

/// Bytes the allocator has handed out and not taken back (heap and mmap'ed
/// blocks), from glibc's `mallinfo2`: what a leak or a per-call buffer
/// would grow. (The resident size also counts stack pages, and an
/// unoptimised build's deepest frames are touched late, once.)
fn heap_in_use() -> usize {
    // SAFETY: mallinfo2 only reads the allocator's statistics.
    let m = unsafe { libc::mallinfo2() };
    m.uordblks + m.hblkhd
}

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
    let calls = 10_000;
    let call = |rt: &mut Runtime, i: usize| {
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
    };
    for i in 0..configs.len() {
        call(&mut rt, i);
    }
    let warm = rss();
    let heap = heap_in_use();
    let planned = rt.native_bytes();
    let (mut peak, mut heap_peak) = (warm, heap);
    for i in 0..calls {
        call(&mut rt, i);
        if i % 1000 == 999 {
            peak = peak.max(rss());
            heap_peak = heap_peak.max(heap_in_use());
        }
    }
    let after = rss();
    println!(
        "resident: {:.1} MiB before open, {:.1} MiB warm (native plans {:.1} MiB); \
         over {calls} perturb calls: resident peak {:.1} MiB, end {:.1} MiB; \
         heap in use {heap} bytes warm, peak {heap_peak}",
        before_open as f64 / 1048576.0,
        warm as f64 / 1048576.0,
        planned as f64 / 1048576.0,
        peak as f64 / 1048576.0,
        after as f64 / 1048576.0,
    );
    assert_eq!(rt.native_bytes(), planned, "the plans grew");
    // Nothing kept per call. An optimised build keeps the heap in use at
    // exactly its warm byte count (measured over 30 000 calls); this
    // unoptimised one takes a single step of about 20 KB in its first few
    // thousand calls. A leak of 4 bytes a call would pass 32 KiB.
    assert!(
        heap_peak <= heap + 32 * 1024,
        "heap in use grew from {heap} to {heap_peak} bytes over {calls} calls"
    );
}
