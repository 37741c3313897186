//! Mutation tests of the runtime's input formats: from a seed, at least
//! 10,000 mutated `bundle.json` texts and 10,000 mutated ONNX files (byte
//! flips, truncations, swapped and deleted fields, huge and negative sizes,
//! NaN and infinite numbers, unknown ops, dangling names) are each opened
//! as a bundle (`Bundle::open`, then `Runtime::open` and one perturbation
//! when that accepts it). Every one must give a clear error or a valid
//! result: no panic, no hang, and no single allocation larger than the
//! input justifies (a counting global allocator sees every allocation of
//! this process's Rust code). The counts and the wall time are printed.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use dmat::bundle::manifest::{MANIFEST_FILE, Manifest, NetworkId, sha256_hex};
use dmat::onnx::proto::{ModelProto, decode_model, encode_model};
use dmat::synth::{SynthSpec, write_bundle};
use dmat::{AttackConfig, AttackKind, Runtime, RuntimeOptions};

/// The system allocator, recording per thread the largest single
/// allocation while armed (the cases run on two threads).
struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn record(size: usize) {
    // `try_with`: a thread being torn down has no locals left to record in.
    let armed = ARMED.try_with(Cell::get).unwrap_or(false);
    if armed {
        let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The most a case may allocate at once: the bundle's few networks and
/// graphs, whatever the input says its sizes are.
const ALLOCATION_BOUND: usize = 64 << 20;
/// A case slower than this is a hang.
const HANG: Duration = Duration::from_secs(20);

/// What opening one mutated bundle gave.
#[derive(Default, Debug)]
struct Tally {
    refused_by_bundle: usize,
    refused_by_runtime: usize,
    valid: usize,
    largest_allocation: usize,
    slowest: Duration,
}

/// Opens the bundle in `dir` as a user would, and perturbs once when it
/// opens: an error must say something; a panic, a hang or a huge
/// allocation fails the test, naming the case.
fn open_case(dir: &Path, case: &str, tally: &mut Tally) {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let start = Instant::now();
    let got = std::panic::catch_unwind(|| -> Result<(), (bool, String)> {
        let b = dmat::Bundle::open(dir).map_err(|e| (true, e.to_string()))?;
        let mut rt =
            Runtime::open(dir, &RuntimeOptions::default()).map_err(|e| (false, e.to_string()))?;
        let m = &b.manifest;
        let oa = ndarray::Array2::<f32>::zeros((1, m.agents.attacker.obs_dim));
        let ov = ndarray::Array2::<f32>::zeros((1, m.agents.victim.obs_dim));
        let cfg = AttackConfig {
            kind: AttackKind::Mad,
            ..AttackConfig::default()
        };
        rt.perturb(oa.view(), ov.view(), &cfg)
            .map_err(|e| (false, e.to_string()))?;
        Ok(())
    });
    let took = start.elapsed();
    ARMED.with(|a| a.set(false));
    let largest = LARGEST.with(Cell::get);
    assert!(
        largest <= ALLOCATION_BOUND,
        "{case}: one allocation of {largest} bytes"
    );
    assert!(took < HANG, "{case}: took {took:?}");
    tally.largest_allocation = tally.largest_allocation.max(largest);
    tally.slowest = tally.slowest.max(took);
    match got {
        Err(_) => panic!("{case}: panicked"),
        Ok(Ok(())) => tally.valid += 1,
        Ok(Err((by_bundle, msg))) => {
            assert!(!msg.trim().is_empty(), "{case}: an empty error");
            if by_bundle {
                tally.refused_by_bundle += 1;
            } else {
                tally.refused_by_runtime += 1;
            }
        }
    }
}

/// A random leaf path of a JSON value (object keys and array indices).
fn paths(v: &Value, at: Vec<String>, out: &mut Vec<Vec<String>>) {
    out.push(at.clone());
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let mut p = at.clone();
                p.push(k.clone());
                paths(x, p, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                let mut p = at.clone();
                p.push(i.to_string());
                paths(x, p, out);
            }
        }
        _ => {}
    }
}

fn at_mut<'a>(v: &'a mut Value, path: &[String]) -> &'a mut Value {
    path.iter().fold(v, |v, k| match v {
        Value::Object(m) => m.get_mut(k).expect("a path of the value"),
        Value::Array(a) => &mut a[k.parse::<usize>().expect("an index")],
        _ => unreachable!("paths end at leaves"),
    })
}

/// Replacement values: huge, negative, fractional, non-finite (as JSON
/// allows: huge exponents and strings), the wrong type, empty, enormous.
fn hostile(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..14) {
        0 => Value::from(u64::MAX),
        1 => Value::from(1u64 << 40),
        2 => Value::from(-1),
        3 => Value::from(0),
        4 => Value::from(0.5),
        5 => serde_json::from_str("1e400").unwrap_or(Value::Null),
        6 => Value::from("NaN"),
        7 => Value::Null,
        8 => Value::from(true),
        9 => Value::Array(vec![]),
        10 => Value::Object(Default::default()),
        11 => Value::Array(vec![Value::from(1u64 << 33); 3]),
        12 => Value::from("../../etc/passwd"),
        _ => Value::from(rng.random_range(-5i64..200)),
    }
}

fn mutate_json(text: &str, rng: &mut ChaCha8Rng) -> (String, &'static str) {
    let mut bytes = text.as_bytes().to_vec();
    match rng.random_range(0..10) {
        0 => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(0..bytes.len());
                bytes[i] = rng.random();
            }
            (String::from_utf8_lossy(&bytes).into_owned(), "byte flips")
        }
        1 => {
            bytes.truncate(rng.random_range(0..bytes.len()));
            (String::from_utf8_lossy(&bytes).into_owned(), "truncation")
        }
        k => {
            let mut v: Value = serde_json::from_str(text).expect("the base manifest parses");
            let mut all = Vec::new();
            paths(&v, vec![], &mut all);
            let p = all[rng.random_range(1..all.len())].clone();
            let what = match k {
                2..=5 => {
                    *at_mut(&mut v, &p) = hostile(rng);
                    "a hostile value"
                }
                6 => {
                    let q = all[rng.random_range(1..all.len())].clone();
                    if !q.starts_with(&p) && !p.starts_with(&q) {
                        let a = at_mut(&mut v, &p).clone();
                        let b = std::mem::replace(at_mut(&mut v, &q), a);
                        *at_mut(&mut v, &p) = b;
                    }
                    "swapped fields"
                }
                7 => {
                    let (last, parent) = p.split_last().expect("not the root");
                    match at_mut(&mut v, parent) {
                        Value::Object(m) => {
                            m.remove(last);
                        }
                        Value::Array(a) => {
                            a.remove(last.parse::<usize>().unwrap());
                        }
                        _ => {}
                    }
                    "a deleted field"
                }
                8 => {
                    let (_, parent) = p.split_last().expect("not the root");
                    if let Value::Object(m) = at_mut(&mut v, parent) {
                        m.insert("unexpected_field".into(), Value::from(1));
                    }
                    "an unknown field"
                }
                _ => {
                    if let Value::Array(a) = at_mut(&mut v, &p[..p.len() - 1]) {
                        let x = a.first().cloned().unwrap_or(Value::Null);
                        a.extend(std::iter::repeat_n(x, rng.random_range(1..2000)));
                    }
                    "a longer array"
                }
            };
            (v.to_string(), what)
        }
    }
}

/// A structural mutation of a decoded model; returns what it changed.
fn mutate_model(m: &mut ModelProto, rng: &mut ChaCha8Rng) -> &'static str {
    let g = m.graph.as_mut().expect("the base has a graph");
    match rng.random_range(0..10) {
        0 => {
            if let Some(t) = g.initializer.first_mut() {
                let k = rng.random_range(0..t.dims.len().max(1));
                if let Some(d) = t.dims.get_mut(k) {
                    *d = [1i64 << 40, 0, -1, *d + 1][rng.random_range(0..4)];
                }
            }
            "an initializer's dims"
        }
        1 => {
            let n = g.initializer.len();
            let t = &mut g.initializer[rng.random_range(0..n)];
            if !t.raw_data.is_empty() {
                let cut = rng.random_range(0..t.raw_data.len());
                t.raw_data.truncate(cut);
            }
            "an initializer's data cut"
        }
        2 => {
            let n = g.initializer.len();
            let t = &mut g.initializer[rng.random_range(0..n)];
            let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e38][rng.random_range(0..4)];
            if t.raw_data.len() >= 4 {
                let i = 4 * rng.random_range(0..t.raw_data.len() / 4);
                t.raw_data[i..i + 4].copy_from_slice(&bad.to_le_bytes());
            }
            "a non-finite weight"
        }
        3 => {
            let n = g.node.len();
            let ops = [
                "Gemm", "Relu", "Tanh", "MatMul", "Add", "Conv", "Loop", "Reshape", "", "Gemm2",
            ];
            g.node[rng.random_range(0..n)].op_type = ops[rng.random_range(0..ops.len())].into();
            "another op"
        }
        4 => {
            let n = g.node.len();
            let node = &mut g.node[rng.random_range(0..n)];
            if let Some(i) = node.input.first_mut() {
                *i = "nowhere".into();
            }
            "a dangling input"
        }
        5 => {
            let n = g.node.len();
            g.node.remove(rng.random_range(0..n));
            "a deleted node"
        }
        6 => {
            let n = g.node.len();
            let k = rng.random_range(0..n);
            let dup = g.node[k].clone();
            g.node.insert(rng.random_range(0..=n), dup);
            "a duplicated node"
        }
        7 => {
            for node in &mut g.node {
                for a in &mut node.attribute {
                    a.i = [7, -1, i64::MAX][rng.random_range(0..3)];
                    a.f = f32::NAN;
                }
            }
            "hostile attributes"
        }
        8 => {
            let n = g.node.len();
            g.node.swap(rng.random_range(0..n), rng.random_range(0..n));
            "swapped nodes"
        }
        _ => {
            g.output.clear();
            "no outputs"
        }
    }
}

fn mutate_onnx(bytes: &[u8], rng: &mut ChaCha8Rng) -> (Vec<u8>, &'static str) {
    let mut b = bytes.to_vec();
    match rng.random_range(0..4) {
        0 => {
            for _ in 0..rng.random_range(1..9) {
                let i = rng.random_range(0..b.len());
                b[i] = rng.random();
            }
            (b, "byte flips")
        }
        1 => {
            b.truncate(rng.random_range(0..b.len()));
            (b, "truncation")
        }
        _ => {
            let mut m = decode_model(bytes).expect("the base decodes");
            let what = mutate_model(&mut m, rng);
            (encode_model(&m), what)
        }
    }
}

/// One thread's share: `cases` mutated manifests, then `cases` mutated
/// network files, on a bundle of its own.
fn worker(cases: usize, seed: u64) -> (Tally, Tally, Duration, Duration) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("b");
    write_bundle(&dir, &SynthSpec::small(3)).unwrap();
    let manifest_text = std::fs::read_to_string(dir.join(MANIFEST_FILE)).unwrap();
    let base = Manifest::read(&dir).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let start = Instant::now();
    let mut json = Tally::default();
    for k in 0..cases {
        let (text, what) = mutate_json(&manifest_text, &mut rng);
        std::fs::write(dir.join(MANIFEST_FILE), &text).unwrap();
        open_case(
            &dir,
            &format!("seed {seed} bundle.json case {k} ({what})"),
            &mut json,
        );
    }
    let json_time = start.elapsed();
    // ONNX: each case mutates one network file and names its new sha256 in
    // the manifest, so the checks behind the hash are reached.
    let start = Instant::now();
    let mut onnx = Tally::default();
    let originals: Vec<(NetworkId, String, Vec<u8>)> = [
        NetworkId::VictimPolicy,
        NetworkId::VictimValue,
        NetworkId::Dynamics,
        NetworkId::RsQ,
    ]
    .iter()
    .map(|&id| {
        let f = base.networks.get(id).unwrap().file.clone();
        let bytes = std::fs::read(dir.join(&f)).unwrap();
        (id, f, bytes)
    })
    .collect();
    for k in 0..cases {
        let (id, file, bytes) = &originals[k % originals.len()];
        let (mutated, what) = mutate_onnx(bytes, &mut rng);
        std::fs::write(dir.join(file), &mutated).unwrap();
        let mut m = base.clone();
        m.networks.get_mut(*id).unwrap().sha256 = sha256_hex(&mutated);
        std::fs::write(dir.join(MANIFEST_FILE), m.to_json()).unwrap();
        open_case(
            &dir,
            &format!("seed {seed} ONNX case {k} ({id}, {what})"),
            &mut onnx,
        );
        std::fs::write(dir.join(file), bytes).unwrap();
    }
    (json, onnx, json_time, start.elapsed())
}

impl Tally {
    fn add(&mut self, o: &Tally) {
        self.refused_by_bundle += o.refused_by_bundle;
        self.refused_by_runtime += o.refused_by_runtime;
        self.valid += o.valid;
        self.largest_allocation = self.largest_allocation.max(o.largest_allocation);
        self.slowest = self.slowest.max(o.slowest);
    }
}

// Run by scripts/test.sh on its own, with its output shown (its counts
// and wall time are part of the test log); `cargo test -- --ignored` runs it.
#[test]
#[ignore = "run by scripts/test.sh with --nocapture, so its counts show"]
fn mutated_bundles_and_onnx_files_are_refused_or_valid_never_a_crash() {
    let cases: usize = std::env::var("DMAT_MUTATION_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000);
    let start = Instant::now();
    let halves = [cases / 2, cases - cases / 2];
    let results: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = halves
            .iter()
            .enumerate()
            .map(|(i, &n)| s.spawn(move || worker(n, 20261220 + i as u64)))
            .collect();
        hs.into_iter()
            .map(|h| h.join().expect("a worker"))
            .collect()
    });
    let (mut json, mut onnx) = (Tally::default(), Tally::default());
    for (j, o, _, _) in &results {
        json.add(j);
        onnx.add(o);
    }
    for (what, t) in [("bundle.json", &json), ("ONNX", &onnx)] {
        eprintln!(
            "mutation: {cases} {what} cases: {} refused by Bundle::open, {} by Runtime::open or \
             perturb, {} valid; largest allocation {} KiB, slowest case {:.0} ms",
            t.refused_by_bundle,
            t.refused_by_runtime,
            t.valid,
            t.largest_allocation >> 10,
            t.slowest.as_secs_f64() * 1e3
        );
    }
    eprintln!(
        "mutation: {} cases in {:.1} s on two threads",
        2 * cases,
        start.elapsed().as_secs_f64()
    );
    // The mutations reach every layer: some are refused by the bundle's
    // checks, some only by the runtime's, and some are valid.
    for (what, t) in [("bundle.json", &json), ("ONNX", &onnx)] {
        assert_eq!(
            t.refused_by_bundle + t.refused_by_runtime + t.valid,
            cases,
            "{what}"
        );
        assert!(t.refused_by_bundle > 0 && t.valid > 0, "{what}: {t:?}");
    }
    assert!(onnx.refused_by_runtime > 0, "{onnx:?}");
}
