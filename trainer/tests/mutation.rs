//! Mutation tests of the transitions format: from a seed, at least 10,000
//! mutated logs (byte flips and truncations of `.npy` files and of `.npz`
//! archives, rewritten headers with huge, zero, negative-looking and
//! mismatched shapes, other dtypes and Fortran order, NaN and infinite
//! values, swapped, missing and duplicated arrays, shuffled episodes) are
//! each read by `Transitions::read`. Every one must give a clear error or a
//! valid log: no panic, no hang, and no single allocation larger than the
//! input justifies (a counting global allocator sees every allocation).
//! The counts and the wall time are printed.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use ndarray::{Array1, Array2};
use ndarray_npy::WriteNpyExt;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use dmat_trainer::transitions::{ARRAYS, Transitions};

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn record(size: usize) {
    if ARMED.try_with(Cell::get).unwrap_or(false) {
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

const HANG: Duration = Duration::from_secs(20);

/// The valid base log: 3 episodes (5, 7 and 4 steps), sizes 6 / 5 / 2 / 3,
/// as the nine arrays' `.npy` bytes.
fn base() -> Vec<(&'static str, Vec<u8>)> {
    let lens = [5usize, 7, 4];
    let rows: usize = lens.iter().sum();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut obs = [
        Array2::<f32>::zeros((rows, 6)),
        Array2::<f32>::zeros((rows, 5)),
    ];
    let mut next = obs.clone();
    let mut episode = Array1::<i64>::zeros(rows);
    let mut done = Array1::<bool>::from_elem(rows, false);
    let mut r = 0;
    for (e, &n) in lens.iter().enumerate() {
        let states: Vec<[Vec<f32>; 2]> = (0..=n)
            .map(|_| {
                [0, 1].map(|a| {
                    (0..[6, 5][a])
                        .map(|_| rng.random_range(-2.0..2.0))
                        .collect()
                })
            })
            .collect();
        for t in 0..n {
            for a in 0..2 {
                obs[a]
                    .row_mut(r)
                    .assign(&Array1::from(states[t][a].clone()));
                next[a]
                    .row_mut(r)
                    .assign(&Array1::from(states[t + 1][a].clone()));
            }
            episode[r] = e as i64 * 10;
            done[r] = e != 1 && t + 1 == n;
            r += 1;
        }
    }
    let act = |d: usize, rng: &mut ChaCha8Rng| {
        Array2::from_shape_fn((rows, d), |_| rng.random_range(-1.0f32..1.0))
    };
    let (aa, av) = (act(2, &mut rng), act(3, &mut rng));
    let reward = Array1::from_shape_fn(rows, |i| (i % 3) as f64 - 1.0);
    let mut out = Vec::new();
    let mut put = |name: &'static str, write: &dyn Fn(&mut Vec<u8>)| {
        let mut b = Vec::new();
        write(&mut b);
        out.push((name, b));
    };
    put("obs_att", &|b| obs[0].write_npy(b).unwrap());
    put("obs_vic", &|b| obs[1].write_npy(b).unwrap());
    put("act_att", &|b| aa.write_npy(b).unwrap());
    put("act_vic", &|b| av.write_npy(b).unwrap());
    put("next_obs_att", &|b| next[0].write_npy(b).unwrap());
    put("next_obs_vic", &|b| next[1].write_npy(b).unwrap());
    put("reward_vic", &|b| reward.write_npy(b).unwrap());
    put("done", &|b| done.write_npy(b).unwrap());
    put("episode", &|b| episode.write_npy(b).unwrap());
    out
}

/// The header text of `.npy` bytes (after magic, version and length).
fn header_end(b: &[u8]) -> Option<usize> {
    let len = u16::from_le_bytes([*b.get(8)?, *b.get(9)?]) as usize;
    Some(10 + len)
}

/// A new `.npy` with the same data and a rewritten header dict.
fn with_header(b: &[u8], dict: &str) -> Vec<u8> {
    let end = header_end(b).unwrap_or(b.len()).min(b.len());
    let mut h = dict.to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((h.len() as u16).to_le_bytes());
    out.extend(h.as_bytes());
    out.extend(&b[end..]);
    out
}

fn mutate_npy(b: &mut Vec<u8>, rng: &mut ChaCha8Rng) -> &'static str {
    if b.is_empty() {
        b.push(rng.random());
    }
    match rng.random_range(0..8) {
        0 => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(0..b.len());
                b[i] = rng.random();
            }
            "byte flips"
        }
        1 => {
            let end = header_end(b).unwrap_or(0).min(b.len());
            let i = rng.random_range(0..end.max(1));
            b[i] = rng.random();
            "a header byte"
        }
        2 => {
            b.truncate(rng.random_range(0..b.len()));
            "truncation"
        }
        3 => {
            let shapes = [
                "(1099511627776, 1099511627776)",
                "(18446744073709551615,)",
                "(0, 5)",
                "(16,)",
                "(16, 5, 2)",
                "()",
                "(4, 4)",
                "(-1, 5)",
                "(16, 0)",
            ];
            let descr = [
                "<f4", "<f8", ">f4", "<i8", "|b1", "<f2", "<U3", "|O", "<c8", "|u1",
            ];
            *b = with_header(
                b,
                &format!(
                    "{{'descr': '{}', 'fortran_order': {}, 'shape': {}, }}",
                    descr[rng.random_range(0..descr.len())],
                    ["False", "True"][rng.random_range(0..2)],
                    shapes[rng.random_range(0..shapes.len())]
                ),
            );
            "a rewritten header"
        }
        4 | 5 => {
            let end = header_end(b).unwrap_or(b.len()).min(b.len());
            if b.len() >= end + 4 {
                let k = 4 * rng.random_range(0..(b.len() - end) / 4);
                let v = [f32::NAN, f32::INFINITY, -f32::INFINITY, 3e38][rng.random_range(0..4)];
                b[end + k..end + k + 4].copy_from_slice(&v.to_le_bytes());
            }
            "a non-finite value"
        }
        6 => {
            b.extend((0..rng.random_range(1..64)).map(|_| rng.random::<u8>()));
            "trailing bytes"
        }
        _ => {
            b.clear();
            "an empty file"
        }
    }
}

/// One mutated log, written as a folder or an archive into `dir`; returns
/// its path and what was done.
fn mutated(
    base: &[(&'static str, Vec<u8>)],
    dir: &Path,
    rng: &mut ChaCha8Rng,
) -> (std::path::PathBuf, String) {
    let mut files: Vec<(String, Vec<u8>)> = base
        .iter()
        .map(|(n, b)| (n.to_string(), b.clone()))
        .collect();
    let mut what = Vec::new();
    for _ in 0..rng.random_range(1..3) {
        match rng.random_range(0..10) {
            0 => {
                let (i, j) = (
                    rng.random_range(0..files.len()),
                    rng.random_range(0..files.len()),
                );
                let tmp = files[i].1.clone();
                files[i].1 = files[j].1.clone();
                files[j].1 = tmp;
                what.push(format!("swapped {} and {}", files[i].0, files[j].0));
            }
            1 => {
                let i = rng.random_range(0..files.len());
                what.push(format!("no {}", files[i].0));
                files.remove(i);
            }
            _ => {
                let i = rng.random_range(0..files.len());
                let w = mutate_npy(&mut files[i].1, rng);
                what.push(format!("{}: {w}", files[i].0));
            }
        }
    }
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).unwrap();
    let kind = rng.random_range(0..3);
    let path = if kind == 0 {
        let d = dir.join("log");
        std::fs::create_dir_all(&d).unwrap();
        for (n, b) in &files {
            std::fs::write(d.join(format!("{n}.npy")), b).unwrap();
        }
        d
    } else {
        let p = dir.join("log.npz");
        let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        let method = if kind == 1 {
            zip::CompressionMethod::Stored
        } else {
            zip::CompressionMethod::Deflated
        };
        let opts = zip::write::SimpleFileOptions::default().compression_method(method);
        for (n, b) in &files {
            z.start_file(format!("{n}.npy"), opts).unwrap();
            z.write_all(b).unwrap();
        }
        let mut bytes = z.finish().unwrap().into_inner();
        if rng.random_range(0..4) == 0 {
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..bytes.len());
                bytes[i] = rng.random();
            }
            what.push("archive byte flips".into());
        }
        std::fs::write(&p, &bytes).unwrap();
        p
    };
    (path, what.join("; "))
}

/// One thread's share of the cases: (refused, valid, largest allocation, slowest).
fn run_cases(
    base: &[(&'static str, Vec<u8>)],
    cases: usize,
    seed: u64,
    input_bytes: usize,
) -> (usize, usize, usize, Duration) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut refused, mut valid, mut largest, mut slowest) =
        (0usize, 0usize, 0usize, Duration::ZERO);
    for k in 0..cases {
        let (path, what) = mutated(base, &dir.join("case"), &mut rng);
        let size: usize = if path.is_dir() {
            std::fs::read_dir(&path)
                .unwrap()
                .map(|e| e.unwrap().metadata().unwrap().len() as usize)
                .sum()
        } else {
            std::fs::metadata(&path).unwrap().len() as usize
        };
        LARGEST.with(|l| l.set(0));
        ARMED.with(|a| a.set(true));
        let t0 = Instant::now();
        let got = std::panic::catch_unwind(|| Transitions::read(&path).map(|t| t.len()));
        let took = t0.elapsed();
        ARMED.with(|a| a.set(false));
        let big = LARGEST.with(Cell::get);
        // The bytes there are (inflated at most 1100-fold from an archive),
        // a few copies of them, and small bookkeeping.
        let bound = 8 * size.max(input_bytes) * if path.is_dir() { 1 } else { 1100 } + (1 << 20);
        assert!(
            big <= bound,
            "seed {seed} case {k} ({what}): one allocation of {big} bytes, input {size}"
        );
        assert!(took < HANG, "seed {seed} case {k} ({what}): took {took:?}");
        largest = largest.max(big);
        slowest = slowest.max(took);
        match got {
            Err(_) => panic!("seed {seed} case {k} ({what}): panicked"),
            Ok(Ok(_)) => valid += 1,
            Ok(Err(e)) => {
                let msg = e.to_string();
                assert!(
                    msg.contains(path.file_name().unwrap().to_str().unwrap()),
                    "seed {seed} case {k} ({what}): the error does not name the file: {msg}"
                );
                refused += 1;
            }
        }
    }
    (refused, valid, largest, slowest)
}

// Run by scripts/test.sh on its own, with its output shown (its counts
// and wall time are part of the test log); `cargo test -- --ignored` runs it.
#[test]
#[ignore = "run by scripts/test.sh with --nocapture, so its counts show"]
fn mutated_transitions_are_refused_or_valid_never_a_crash() {
    let cases: usize = std::env::var("DMAT_MUTATION_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000);
    let base = base();
    let input_bytes: usize = base.iter().map(|(_, b)| b.len()).sum();
    // Valid as written.
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("valid");
    std::fs::create_dir_all(&d).unwrap();
    for (n, b) in &base {
        std::fs::write(d.join(format!("{n}.npy")), b).unwrap();
    }
    let t = Transitions::read(&d).unwrap();
    assert_eq!((t.len(), t.episodes().len()), (16, 3));
    assert_eq!(ARRAYS.len(), base.len());

    let start = Instant::now();
    let halves = [cases / 2, cases - cases / 2];
    let parts: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = halves
            .iter()
            .enumerate()
            .map(|(i, &n)| {
                let base = &base;
                s.spawn(move || run_cases(base, n, 20261220 + i as u64, input_bytes))
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().expect("a worker"))
            .collect()
    });
    let refused: usize = parts.iter().map(|p| p.0).sum();
    let valid: usize = parts.iter().map(|p| p.1).sum();
    let largest = parts.iter().map(|p| p.2).max().unwrap_or(0);
    let slowest = parts.iter().map(|p| p.3).max().unwrap_or_default();
    eprintln!(
        "mutation: {cases} transitions cases in {:.1} s on two threads: {refused} refused, {valid} valid; \
         largest allocation {} KiB (input {} KiB), slowest case {:.1} ms",
        start.elapsed().as_secs_f64(),
        largest >> 10,
        input_bytes >> 10,
        slowest.as_secs_f64() * 1e3
    );
    assert_eq!(refused + valid, cases);
    assert!(
        refused > cases / 2 && valid > 0,
        "{refused} refused, {valid} valid"
    );
}
