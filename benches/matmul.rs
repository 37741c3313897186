//! The matrix-product crates measured for the native executor, on the
//! shapes of the runtime's networks: `matrixmultiply` and `gemm` called
//! directly, and the executor's own product (a one-Gemm graph planned by
//! `dmat::exec::Plan`: `gemm` with the operand packed at plan time, one-row
//! products on the operand in strips), and that product with its operands
//! read from past L2.
//!
//! `cargo bench --bench matmul`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use dmat::exec::Plan;
use dmat::graph::{Dim, Graph, Op};
use ndarray::{ArrayD, IxDyn};

/// `(m, k, n)`: the dynamics model's first and hidden layers and a policy's
/// first layer of `SynthSpec::realistic`, at batch 1, 16 and 256.
const SHAPES: [(usize, usize, usize); 9] = [
    (1, 137, 64),
    (1, 290, 256),
    (1, 256, 256),
    (16, 137, 64),
    (16, 290, 256),
    (16, 256, 256),
    (256, 137, 64),
    (256, 290, 256),
    (256, 256, 256),
];

fn data(n: usize, seed: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (((i * 7919 + seed * 104_729) % 1013) as f32) / 1013.0 - 0.5)
        .collect()
}

fn benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("matmul");
    g.sample_size(20)
        .measurement_time(Duration::from_millis(800))
        .warm_up_time(Duration::from_millis(200));
    for &(m, k, n) in &SHAPES {
        let a = data(m * k, 1);
        let b = data(k * n, 2);
        let mut out = vec![0f32; m * n];
        let id = format!("{m}x{k}x{n}");
        g.bench_function(BenchmarkId::new("matrixmultiply", &id), |bch| {
            bch.iter(|| {
                // SAFETY: the slices hold m·k, k·n and m·n elements, row-major.
                unsafe {
                    matrixmultiply::sgemm(
                        m,
                        k,
                        n,
                        1.0,
                        a.as_ptr(),
                        k as isize,
                        1,
                        b.as_ptr(),
                        n as isize,
                        1,
                        0.0,
                        out.as_mut_ptr(),
                        n as isize,
                        1,
                    )
                };
                black_box(&out);
            })
        });
        g.bench_function(BenchmarkId::new("gemm", &id), |bch| {
            bch.iter(|| {
                // SAFETY: as above.
                unsafe {
                    gemm::gemm(
                        m,
                        n,
                        k,
                        out.as_mut_ptr(),
                        1,
                        n as isize,
                        false,
                        a.as_ptr(),
                        1,
                        k as isize,
                        b.as_ptr(),
                        1,
                        n as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    )
                };
                black_box(&out);
            })
        });
        // The executor: x · W with W a constant, as a network's layer.
        let mut plan = layer(m, k, n, &a, b.clone());
        g.bench_function(BenchmarkId::new("dmat-exec", &id), |bch| {
            bch.iter(|| {
                plan.run_all();
                black_box(plan.output(0));
            })
        });
    }
    g.finish();

    // The batch-1 weights of a perturbation past L2: eight 256 × 256 layers
    // (2 MiB) run in turn, so each product reads its operand from L3, as the
    // dynamics model's layers and their transposes (1.7 MB) are read in an
    // fla perturbation. Compare with `dmat-exec/1x256x256` above (from L2).
    let mut g = c.benchmark_group("matmul_past_l2");
    g.sample_size(20)
        .measurement_time(Duration::from_millis(800))
        .warm_up_time(Duration::from_millis(200));
    let (k, n) = (256, 256);
    let a = data(k, 1);
    let mut plans: Vec<Plan> = (0..8)
        .map(|s| layer(1, k, n, &a, data(k * n, 2 + s)))
        .collect();
    g.bench_function(
        BenchmarkId::new("dmat-exec", "1x256x256, 8 in turn"),
        |bch| {
            let mut i = 0;
            bch.iter(|| {
                let plan = &mut plans[i % 8];
                plan.run_all();
                black_box(plan.output(0));
                i += 1;
            })
        },
    );
    g.finish();
}

/// The executor's `x · W` with `W` a constant, as a network's layer; the
/// input marked varying, so every run recomputes the product.
fn layer(m: usize, k: usize, n: usize, a: &[f32], b: Vec<f32>) -> Plan {
    let mut graph = Graph::new();
    let x = graph.input("x", vec![Dim::Batch, Dim::Fixed(k)]);
    let w = graph.constant(ArrayD::from_shape_vec(IxDyn(&[k, n]), b).unwrap());
    let y = graph.add(Op::MatMul, &[x, w]).unwrap();
    graph.output("y", y);
    let mut plan = Plan::new(&graph, m, &[0]).unwrap();
    plan.set_input(0, a).unwrap();
    plan
}

criterion_group!(matmul, benches);
criterion_main!(matmul);
