// Temporary timing scratch (to be deleted).
use dmat::onnx::proto::*;
use dmat::session::Net;
use ndarray::{Array2, ArrayD, IxDyn};
use std::time::Instant;

fn node(op: &str, i: &[&str], o: &[&str], a: Vec<AttributeProto>) -> NodeProto {
    NodeProto { input: i.iter().map(|s| s.to_string()).collect(), output: o.iter().map(|s| s.to_string()).collect(), name: o[0].into(), op_type: op.into(), attribute: a, ..Default::default() }
}
fn tb() -> AttributeProto { AttributeProto { name: "transB".into(), r#type: attribute_type::INT, i: 1, ..Default::default() } }
fn mlp(i: usize, h: usize, o: usize) -> ModelProto {
    let w1: Vec<f32> = (0..h * i).map(|k| ((k * 7919) % 13) as f32 * 0.01 - 0.06).collect();
    let w2: Vec<f32> = (0..o * h).map(|k| ((k * 104729) % 11) as f32 * 0.01 - 0.05).collect();
    ModelProto { ir_version: 8, opset_import: vec![OperatorSetIdProto { domain: String::new(), version: 17 }],
        graph: Some(GraphProto { name: "mlp".into(),
            node: vec![node("Gemm", &["x", "W1", "b1"], &["h"], vec![tb()]), node("Tanh", &["h"], &["t"], vec![]), node("Gemm", &["t", "W2", "b2"], &["y"], vec![tb()])],
            initializer: vec![TensorProto::from_f32("W1", &[h, i], &w1), TensorProto::from_f32("b1", &[h], &vec![0.1; h]), TensorProto::from_f32("W2", &[o, h], &w2), TensorProto::from_f32("b2", &[o], &vec![0.0; o])],
            input: vec![ValueInfoProto::float_tensor("x", &[None, Some(i as i64)])], output: vec![ValueInfoProto::float_tensor("y", &[None, Some(o as i64)])], ..Default::default() }),
        ..Default::default() }
}
fn time(label: &str, iters: usize, mut f: impl FnMut()) {
    for _ in 0..iters / 10 { f(); }
    let mut best = f64::MAX;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..iters { f(); }
        best = best.min(t.elapsed().as_secs_f64() / iters as f64 * 1e6);
    }
    println!("{label:55} {best:8.2} µs/run (best of 5)");
}
fn main() {
    for (i, h, o, n) in [(3, 0, 2, 1), (8, 64, 4, 1), (8, 64, 4, 256), (100, 64, 8, 1)] {
        let model = if h == 0 { mlp(i, 4, o) } else { mlp(i, h, o) };
        let mut net = Net::from_model(&model, "t", 1).unwrap();
        let x = Array2::<f32>::from_shape_fn((n, i), |(a, b)| (a + b) as f32 * 0.01);
        let xd = x.view().into_dyn();
        time(&format!("Net::run {i}->{h}->{o} batch {n} (borrowed)"), 20000, || { std::hint::black_box(net.run(&[xd.clone()]).unwrap()); });
        let xt = x.t().to_owned(); let xv = xt.t();
        time(&format!("Net::run {i}->{h}->{o} batch {n} (non-contig copy)"), 20000, || { std::hint::black_box(net.run(&[xv.into_dyn()]).unwrap()); });
    }
    let _ = ArrayD::<f32>::zeros(IxDyn(&[1]));
}
