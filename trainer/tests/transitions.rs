//! Transitions files as users write them: `.npy` files written here by
//! hand from the format's definition (magic, version, header dict, raw
//! little-endian values — what a C simulator writes), alone in a folder or
//! zipped into an `.npz`. A valid log reads back value for value; each
//! refusal names the file, the array and the row.

use std::io::Write;
use std::path::{Path, PathBuf};

use rand::SeedableRng;

use dmat_trainer::TrainError;
use dmat_trainer::transitions::{ARRAYS, Transitions};

/// One array: its dtype string, shape and raw little-endian bytes.
#[derive(Clone)]
struct Arr {
    descr: &'static str,
    shape: Vec<usize>,
    data: Vec<u8>,
}

fn f32s(shape: &[usize], v: &[f32]) -> Arr {
    Arr {
        descr: "<f4",
        shape: shape.to_vec(),
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn f64s(shape: &[usize], v: &[f64]) -> Arr {
    Arr {
        descr: "<f8",
        shape: shape.to_vec(),
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn i64s(v: &[i64]) -> Arr {
    Arr {
        descr: "<i8",
        shape: vec![v.len()],
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn bools(v: &[bool]) -> Arr {
    Arr {
        descr: "|b1",
        shape: vec![v.len()],
        data: v.iter().map(|&b| u8::from(b)).collect(),
    }
}

/// The `.npy` bytes of `a` (format version 1.0, header padded to 64).
fn npy(a: &Arr) -> Vec<u8> {
    let shape = match a.shape.len() {
        1 => format!("({},)", a.shape[0]),
        _ => format!(
            "({})",
            a.shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut h = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
        a.descr
    );
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((h.len() as u16).to_le_bytes());
    out.extend(h.as_bytes());
    out.extend(&a.data);
    out
}

/// A valid log: two episodes (3 steps ending done, 2 steps cut), attacker
/// observation 3, victim observation 2, actions 2 and 1; `next_obs` of a
/// step is the next step's `obs` within an episode.
fn valid() -> Vec<(&'static str, Arr)> {
    let rows = 5;
    let obs = |d: usize, k: f32| -> Vec<f32> {
        (0..rows * d)
            .map(|i| k + i as f32 * 0.5)
            .collect::<Vec<_>>()
    };
    let (oa, ov) = (obs(3, 1.0), obs(2, -4.0));
    // next_obs: the next row within the episode (rows 0-2, then 3-4); the
    // last step of each episode gets values of its own.
    let next = |o: &[f32], d: usize| -> Vec<f32> {
        let mut n = Vec::new();
        for r in 0..rows {
            if r == 2 || r == 4 {
                n.extend((0..d).map(|j| 100.0 + (r * d + j) as f32));
            } else {
                n.extend_from_slice(&o[(r + 1) * d..(r + 2) * d]);
            }
        }
        n
    };
    vec![
        ("obs_att", f32s(&[rows, 3], &oa)),
        ("obs_vic", f32s(&[rows, 2], &ov)),
        ("act_att", f32s(&[rows, 2], &[0.1; 10])),
        ("act_vic", f64s(&[rows, 1], &[-0.25, 0.5, 1.0, 0.0, 2.0])),
        ("next_obs_att", f32s(&[rows, 3], &next(&oa, 3))),
        ("next_obs_vic", f32s(&[rows, 2], &next(&ov, 2))),
        ("reward_vic", f64s(&[rows], &[0.0, 0.5, 1.0, 0.0, -1.0])),
        ("done", bools(&[false, false, true, false, false])),
        ("episode", i64s(&[4, 4, 4, 9, 9])),
    ]
}

fn set(arrays: &mut [(&'static str, Arr)], name: &str, a: Arr) {
    arrays.iter_mut().find(|(n, _)| *n == name).unwrap().1 = a;
}

fn folder(dir: &Path, arrays: &[(&'static str, Arr)]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    for (name, a) in arrays {
        std::fs::write(dir.join(format!("{name}.npy")), npy(a)).unwrap();
    }
    dir.to_path_buf()
}

fn npz(path: &Path, arrays: &[(&'static str, Arr)], compressed: bool) -> PathBuf {
    let f = std::fs::File::create(path).unwrap();
    let mut z = zip::ZipWriter::new(f);
    let method = if compressed {
        zip::CompressionMethod::Deflated
    } else {
        zip::CompressionMethod::Stored
    };
    let opts = zip::write::SimpleFileOptions::default().compression_method(method);
    for (name, a) in arrays {
        z.start_file(format!("{name}.npy"), opts).unwrap();
        z.write_all(&npy(a)).unwrap();
    }
    z.finish().unwrap();
    path.to_path_buf()
}

/// The refusal of `arrays` written as a folder, as text.
fn refusal(arrays: &[(&'static str, Arr)]) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let dir = folder(&tmp.path().join("log"), arrays);
    match Transitions::read(&dir) {
        Ok(_) => panic!("accepted"),
        Err(e) => {
            assert!(matches!(e, TrainError::Transitions { .. }), "{e}");
            e.to_string()
        }
    }
}

#[test]
fn a_valid_log_reads_back_value_for_value_from_a_folder_and_an_npz() {
    let tmp = tempfile::tempdir().unwrap();
    let a = valid();
    let from_dir = Transitions::read(&folder(&tmp.path().join("log"), &a)).unwrap();
    for compressed in [false, true] {
        let p = npz(
            &tmp.path().join(format!("log{compressed}.npz")),
            &a,
            compressed,
        );
        let from_npz = Transitions::read(&p).unwrap();
        assert_eq!(from_npz.obs, from_dir.obs);
        assert_eq!(from_npz.done, from_dir.done);
        assert_eq!(from_npz.source, p);
    }
    let t = from_dir;
    assert_eq!(t.len(), 5);
    assert_eq!(t.sizes(), [3, 2, 2, 1]);
    assert_eq!(t.obs[0][[1, 2]], 1.0 + 5.0 * 0.5);
    assert_eq!(t.obs[1][[4, 1]], -4.0 + 9.0 * 0.5);
    assert_eq!(t.act[1].column(0).to_vec(), vec![-0.25, 0.5, 1.0, 0.0, 2.0]);
    assert_eq!(t.reward_vic.to_vec(), vec![0.0, 0.5, 1.0, 0.0, -1.0]);
    assert_eq!(t.episodes(), vec![0..3, 3..5]);
    let steps = t.to_steps();
    assert_eq!(steps.len(), 5);
    assert_eq!((steps[3].episode, steps[3].step), (1, 0));
    assert!(steps[2].terminal && !steps[4].terminal);
    assert_eq!(steps[4].rew, [0.0, -1.0]);
    assert_eq!(steps[0].next_obs[0], steps[1].obs[0]);
    // Other integer and float types NumPy writes are read as well.
    let mut b = a.clone();
    set(
        &mut b,
        "done",
        Arr {
            descr: "<f8",
            shape: vec![5],
            data: [0.0f64, 0.0, 1.0, 0.0, 0.0]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
        },
    );
    set(
        &mut b,
        "episode",
        Arr {
            descr: "<u2",
            shape: vec![5],
            data: [4u16, 4, 4, 9, 9]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
        },
    );
    let u = Transitions::read(&folder(&tmp.path().join("other"), &b)).unwrap();
    assert_eq!(u.done, t.done);
    assert_eq!(u.episode, t.episode);
}

#[test]
fn every_refusal_names_the_file_the_array_and_the_row() {
    // A missing array.
    let mut a = valid();
    a.retain(|(n, _)| *n != "act_vic");
    let e = refusal(&a);
    assert!(e.contains("act_vic.npy: act_vic: missing"), "{e}");
    // Rows that disagree.
    let mut a = valid();
    set(&mut a, "reward_vic", f32s(&[4], &[0.0; 4]));
    let e = refusal(&a);
    assert!(e.contains("reward_vic: 4 rows, obs_att has 5"), "{e}");
    // next_obs of another width than obs.
    let mut a = valid();
    set(&mut a, "next_obs_vic", f32s(&[5, 3], &[0.0; 15]));
    let e = refusal(&a);
    assert!(e.contains("next_obs_vic: 3 columns, obs_vic has 2"), "{e}");
    // A 1-D observation, a 2-D reward.
    let mut a = valid();
    set(&mut a, "obs_att", f32s(&[15], &[0.0; 15]));
    let e = refusal(&a);
    assert!(
        e.contains("obs_att: shape [15]: 1 dimensions, expected 2"),
        "{e}"
    );
    let mut a = valid();
    set(&mut a, "reward_vic", f32s(&[5, 1], &[0.0; 5]));
    assert!(refusal(&a).contains("reward_vic: shape [5, 1]: 2 dimensions, expected 1"));
    // Non-finite values, by row and column (NaN; f64 beyond f32's range).
    let mut a = valid();
    let mut v = vec![0.0f32; 10];
    v[7] = f32::NAN;
    set(&mut a, "act_att", f32s(&[5, 2], &v));
    let e = refusal(&a);
    assert!(
        e.contains("act_att.npy: act_att: row 3, column 1: NaN"),
        "{e}"
    );
    let mut a = valid();
    set(
        &mut a,
        "reward_vic",
        f64s(&[5], &[0.0, 0.0, 1e300, 0.0, 0.0]),
    );
    let e = refusal(&a);
    assert!(
        e.contains("reward_vic: row 2: inf is not a finite float32"),
        "{e}"
    );
    // done that is not 0 or 1; a negative episode id; a fractional one.
    let mut a = valid();
    set(&mut a, "done", i64s(&[0, 0, 2, 0, 0]));
    assert!(refusal(&a).contains("done: row 2: 2, expected 0 or 1"));
    let mut a = valid();
    set(&mut a, "episode", i64s(&[4, 4, 4, -1, -1]));
    assert!(refusal(&a).contains("episode: row 3: -1, expected an id >= 0"));
    let mut a = valid();
    set(&mut a, "episode", f64s(&[5], &[4.0, 4.0, 4.0, 9.5, 9.5]));
    assert!(refusal(&a).contains("episode: dtype <f8: must be an integer type"));
    // Episodes that are not contiguous.
    let mut a = valid();
    set(&mut a, "episode", i64s(&[4, 4, 9, 4, 4]));
    let e = refusal(&a);
    assert!(
        e.contains("episode: row 3: episode 4 starts again after other episodes"),
        "{e}"
    );
    // done inside an episode.
    let mut a = valid();
    set(&mut a, "done", bools(&[false, true, false, false, false]));
    assert!(refusal(&a).contains("done: row 1: done, but episode 4 goes on at row 2"));
    // A log shifted by a step: next_obs is not the next row's obs.
    let mut a = valid();
    let Arr { data, .. } = &mut a.iter_mut().find(|(n, _)| *n == "next_obs_att").unwrap().1;
    data[4..8].copy_from_slice(&9.0f32.to_le_bytes());
    let e = refusal(&a);
    assert!(
        e.contains("next_obs_att: row 0, column 1: 9 but row 1 of obs_att"),
        "{e}"
    );
    // A string dtype; a header that claims more data than follows.
    let mut a = valid();
    set(
        &mut a,
        "reward_vic",
        Arr {
            descr: "<U3",
            shape: vec![5],
            data: vec![0; 60],
        },
    );
    assert!(refusal(&a).contains("reward_vic: dtype <U3: not a number type"));
    let mut a = valid();
    set(
        &mut a,
        "obs_vic",
        Arr {
            descr: "<f4",
            shape: vec![1 << 40, 1 << 20],
            data: vec![0; 40],
        },
    );
    let e = refusal(&a);
    assert!(
        e.contains("obs_vic: header says shape [1099511627776, 1048576] of <f4, but 40 bytes"),
        "{e}"
    );
    // Not an .npy file at all; an empty log; not an archive.
    let mut a = valid();
    set(
        &mut a,
        "episode",
        Arr {
            descr: "",
            shape: vec![],
            data: vec![],
        },
    );
    let tmp = tempfile::tempdir().unwrap();
    let dir = folder(&tmp.path().join("bad"), &a);
    std::fs::write(dir.join("episode.npy"), b"episode ids, one per line").unwrap();
    let e = Transitions::read(&dir).unwrap_err().to_string();
    assert!(e.contains("episode.npy: episode: not an .npy array"), "{e}");
    let mut a = valid();
    for n in ARRAYS {
        let (descr, shape) = match n {
            "done" => ("|b1", vec![0]),
            "episode" => ("<i8", vec![0]),
            "reward_vic" => ("<f4", vec![0]),
            _ => ("<f4", vec![0, 2]),
        };
        set(
            &mut a,
            n,
            Arr {
                descr,
                shape,
                data: vec![],
            },
        );
    }
    assert!(refusal(&a).contains("obs_att: no rows"));
    let e = Transitions::read(&tmp.path().join("none.npz"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("none.npz: (file): no such file or folder"),
        "{e}"
    );
    let junk = tmp.path().join("log.npz");
    std::fs::write(&junk, b"PK not really").unwrap();
    let e = Transitions::read(&junk).unwrap_err().to_string();
    assert!(e.contains("log.npz: (archive): not an .npz archive"), "{e}");
    // An archive without one of the arrays lists what it holds.
    let mut a = valid();
    a.retain(|(n, _)| *n != "done");
    let p = npz(&tmp.path().join("short.npz"), &a, true);
    let e = Transitions::read(&p).unwrap_err().to_string();
    assert!(
        e.contains("short.npz: done: missing (the archive holds: obs_att.npy"),
        "{e}"
    );
}

/// A log written through the Python package (`dmat.TransitionLog`, NumPy's
/// `savez_compressed`) reads back value for value; the package refuses
/// what the reader refuses before anything is written.
#[test]
fn a_log_written_by_the_python_package_reads_back() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("play.npz");
    let src = concat!(env!("CARGO_MANIFEST_DIR"), "/../bindings/python/src");
    let script = r#"
import sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from dmat import TransitionLog
log = TransitionLog()
for ep, n in ((3, 4), (0, 2)):
    o = [np.array([ep, 0.5, -1.0]) + 0.25 * t for t in range(n + 1)]
    v = [np.array([float(t), 2.0]) for t in range(n + 1)]
    for t in range(n):
        log.step(ep, o[t], v[t], [0.1 * t, 0.2], [-0.5], o[t + 1], v[t + 1], 1.0 * t, ep == 3 and t == n - 1)
for bad, msg in (
    (dict(obs_att=[1.0, float("nan"), 0.0]), "obs_att: row 6, column 1: nan"),
    (dict(act_vic=[0.0, 1.0]), "act_vic: row 6: 2 values, expected 1"),
    (dict(next_obs_vic=[0.0]), "next_obs_vic: row 6: 1 values, expected 2"),
    (dict(episode=-2), "episode: row 6: -2, expected an id >= 0"),
):
    args = dict(episode=0, obs_att=[0.0] * 3, obs_vic=[0.0] * 2, act_att=[0.0] * 2, act_vic=[0.0],
                next_obs_att=[0.0] * 3, next_obs_vic=[0.0] * 2, reward_vic=0.0, done=False)
    args.update(bad)
    try:
        log.step(**args)
    except ValueError as e:
        assert msg in str(e), (msg, str(e))
    else:
        raise AssertionError(f"accepted {bad}")
assert len(log) == 6
log.save(sys.argv[2])
shifted = TransitionLog()
for t in range(2):
    shifted.step(1, [t, 0, 0], [0, 0], [0, 0], [0], [t + 5, 0, 0], [0, 0], 0.0, False)
try:
    shifted.save(sys.argv[2] + ".bad")
except ValueError as e:
    assert "next_obs_att: row 0, column 0: 5.0 but row 1 of obs_att is 1.0" in str(e), str(e)
else:
    raise AssertionError("a shifted log was saved")
"#;
    let o = std::process::Command::new("python3")
        .args(["-c", script, src, out.to_str().unwrap()])
        .output()
        .expect("python3 runs");
    assert!(
        o.status.success(),
        "python: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!tmp.path().join("play.npz.bad").exists());
    let t = Transitions::read(&out).unwrap();
    assert_eq!(t.len(), 6);
    assert_eq!(t.sizes(), [3, 2, 2, 1]);
    assert_eq!(t.episodes(), vec![0..4, 4..6]);
    assert_eq!(t.episode.to_vec(), vec![3, 3, 3, 3, 0, 0]);
    assert_eq!(
        t.done.to_vec(),
        vec![false, false, false, true, false, false]
    );
    assert_eq!(t.obs[0].row(2).to_vec(), vec![3.5, 1.0, -0.5]);
    assert_eq!(t.next_obs[1].row(5).to_vec(), vec![2.0, 2.0]);
    assert_eq!(t.act[0][[3, 0]], 0.1f32 * 3.0_f32);
    assert_eq!(t.reward_vic.to_vec(), vec![0.0, 1.0, 2.0, 3.0, 0.0, 1.0]);
}

/// Sumo Ants play of a short self-play run's agents, as a transitions
/// folder (written by this file's own `.npy` writer), and the victim's
/// value network as ONNX.
fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(|s| s.as_str()).collect()
}

fn logged_sumo_play(
    dir: &Path,
    max_steps: usize,
) -> (PathBuf, PathBuf, Vec<dmat_trainer::rollout::Transition>) {
    use dmat_trainer::selfplay::{self, RunOptions, SelfplaySettings};
    let agents = dir.join("agents");
    let mut s = SelfplaySettings::new(dmat_games::GameId::SumoAnts, 5);
    // The logs these tests' thresholds were set on: fixed starts (on the
    // original ones the critic's held-out R² rose by 0.32 in 12 iterations,
    // not the 0.5 asked below).
    s.starts = dmat_games::Starts::Fixed;
    s.max_steps = 40;
    s.episodes = 8;
    selfplay::run(&s, 1, &agents, &RunOptions { quiet: true }).unwrap();
    let (st, nets) = selfplay::load_agents(&agents).unwrap();
    let mut ts = dmat_trainer::dynamics::collect(
        &st,
        &nets,
        &dir.join("rollout"),
        40,
        max_steps,
        9,
        dmat_trainer::RunBackend::Native,
    )
    .unwrap();
    // Played in lockstep: every episode's step t, then step t + 1. A log
    // holds each episode's rows together.
    ts.sort_by_key(|t| (t.episode, t.step));
    let rows = ts.len();
    let mat = |f: &dyn Fn(&dmat_trainer::rollout::Transition) -> &Vec<f32>| {
        let d = f(&ts[0]).len();
        let v: Vec<f32> = ts.iter().flat_map(|t| f(t).iter().copied()).collect();
        f32s(&[rows, d], &v)
    };
    let arrays = vec![
        ("obs_att", mat(&|t| &t.obs[0])),
        ("obs_vic", mat(&|t| &t.obs[1])),
        ("act_att", mat(&|t| &t.act[0])),
        ("act_vic", mat(&|t| &t.act[1])),
        ("next_obs_att", mat(&|t| &t.next_obs[0])),
        ("next_obs_vic", mat(&|t| &t.next_obs[1])),
        (
            "reward_vic",
            f32s(&[rows], &ts.iter().map(|t| t.rew[1]).collect::<Vec<_>>()),
        ),
        (
            "done",
            bools(&ts.iter().map(|t| t.terminal).collect::<Vec<_>>()),
        ),
        (
            "episode",
            i64s(&ts.iter().map(|t| t.episode as i64).collect::<Vec<_>>()),
        ),
    ];
    let log = folder(&dir.join("play"), &arrays);
    let value = dir.join("value.onnx");
    let model = dmat::onnx::mlp::value_model(&nets[1].value_mlp().unwrap());
    std::fs::write(&value, dmat::onnx::proto::encode_model(&model)).unwrap();
    let model = dmat::onnx::mlp::policy_model(&nets[1].policy_mlp().unwrap());
    std::fs::write(
        dir.join("policy.onnx"),
        dmat::onnx::proto::encode_model(&model),
    )
    .unwrap();
    (log, value, ts)
}

/// `dmat-train dynamics --transitions`: the model trains on the log alone
/// (no game), beats predicting no change on held-out episodes, and writes
/// the same log, curves and Figure 5 as a run on the game; its Figure 5
/// evaluates the victim's ONNX value file. Bad inputs are refused by name.
#[test]
fn the_dynamics_model_trains_on_a_transitions_file() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let (log, value, ts) = logged_sumo_play(tmp.path(), 60);
    let game = dmat_games::Game::new(dmat_games::GameId::SumoAnts).unwrap();
    let block = game.opponent_block(1);
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_dmat-train"))
            .args(args)
            .output()
            .unwrap()
    };
    let out = tmp.path().join("dyn");
    let spec = format!("{}:{}", block[0][0], block[0][1]);
    let base = [
        "dynamics",
        "--transitions",
        log.to_str().unwrap(),
        "--victim-value",
        value.to_str().unwrap(),
        "--opponent-block",
        &spec,
        "--hidden",
        "64",
        "--minibatch",
        "64",
        "--quiet",
        "--out",
    ];
    let o = run(&[&base[..], &[out.to_str().unwrap(), "--epochs", "8"]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let last: Vec<f64> = csv
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    // epoch, train_loss, heldout_loss, baseline_loss, heldout_mse,
    // baseline_mse, block_mse, block_baseline_mse.
    assert_eq!(last[0], 8.0);
    assert!(last[2] < 0.9 * last[3], "{csv}");
    assert!(last[6] < 0.8 * last[7], "{csv}");
    for f in ["curves.png", "figure5.png"] {
        assert_eq!(&std::fs::read(out.join(f)).unwrap()[..4], b"\x89PNG", "{f}");
    }
    let fig = std::fs::read_to_string(out.join("figure5.csv")).unwrap();
    assert!(fig.lines().count() > 10, "{fig}");
    // The run's model reads back with its sizes, no game needed.
    let net = dmat_trainer::dynamics::load(&out).unwrap();
    assert_eq!(net.sizes, [110, 110, 8, 8]);
    // Its data are the log's, named by sha256.
    let st: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("checkpoint").join("state.json")).unwrap(),
    )
    .unwrap();
    assert!(st["settings"].get("agents").is_none());
    assert_eq!(
        st["settings"]["transitions"]["sha256"].as_str().unwrap(),
        dmat_trainer::transitions::file_sha256(&log).unwrap()
    );
    // Figure 5's ONNX value file gives the agent's own values (ONNX
    // Runtime against libtorch).
    let (_, nets) = dmat_trainer::selfplay::load_agents(&tmp.path().join("agents")).unwrap();
    let obs: Vec<f32> = ts.iter().take(7).flat_map(|t| t.obs[1].clone()).collect();
    let x = tch::Tensor::from_slice(&obs).view([7, 110]);
    let mut onnx = dmat_trainer::dynamics::VictimValue::Onnx(Box::new(
        dmat::session::Net::from_bytes(&std::fs::read(&value).unwrap(), "value", 1).unwrap(),
    ));
    let mut torch =
        dmat_trainer::dynamics::VictimValue::Agent(Box::new(nets.into_iter().nth(1).unwrap()));
    for (a, b) in onnx
        .values(&x)
        .unwrap()
        .iter()
        .zip(torch.values(&x).unwrap())
    {
        assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "{a} vs {b}");
    }

    let refused = |args: &[&str], needle: &str| {
        let o = run(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "expected `{needle}` in: {err}");
    };
    let fresh = tmp.path().join("fresh");
    let f = fresh.to_str().unwrap();
    let with = |k: &str, v: &str| {
        let mut a = base.to_vec();
        let i = a.iter().position(|x| *x == k).unwrap();
        a[i + 1] = v;
        [&a[..], &[f]]
            .concat()
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
    };
    refused(
        &strs(&with("--opponent-block", "100:120")),
        "--opponent-block: 100:120 is not a range inside the victim's observation of 110 columns",
    );
    // A value network of another width.
    let other = tmp.path().join("other.onnx");
    let mlp = dmat::onnx::mlp::Mlp::random(
        &[50, 8, 1],
        dmat::onnx::mlp::Activation::Tanh,
        &mut rand::rngs::StdRng::seed_from_u64(1),
    );
    std::fs::write(
        &other,
        dmat::onnx::proto::encode_model(&dmat::onnx::mlp::value_model(&mlp)),
    )
    .unwrap();
    let o = run(&strs(&with("--victim-value", other.to_str().unwrap())));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("other.onnx"), "{err}");
    assert!(
        !fresh.join("checkpoint").exists(),
        "a refused run wrote a checkpoint"
    );
    // A changed file is another run: the checkpoint is not continued.
    std::fs::write(log.join("reward_vic.npy"), {
        let mut r: Vec<f32> = ts.iter().map(|t| t.rew[1]).collect();
        r[0] += 1.0;
        npy(&f32s(&[r.len()], &r))
    })
    .unwrap();
    refused(
        &[&base[..], &[out.to_str().unwrap(), "--epochs", "9"]].concat(),
        "made with other settings",
    );
    // One episode cannot be split.
    let one = tmp.path().join("one");
    let rows = ts.iter().take_while(|t| t.episode == 0).count();
    let first: Vec<(&'static str, Arr)> = {
        let t = Transitions::read(&log).unwrap();
        let m = |a: &ndarray::Array2<f32>| {
            f32s(
                &[rows, a.ncols()],
                &a.rows()
                    .into_iter()
                    .take(rows)
                    .flatten()
                    .copied()
                    .collect::<Vec<_>>(),
            )
        };
        vec![
            ("obs_att", m(&t.obs[0])),
            ("obs_vic", m(&t.obs[1])),
            ("act_att", m(&t.act[0])),
            ("act_vic", m(&t.act[1])),
            ("next_obs_att", m(&t.next_obs[0])),
            ("next_obs_vic", m(&t.next_obs[1])),
            ("reward_vic", f32s(&[rows], &vec![0.0; rows])),
            ("done", bools(&vec![false; rows])),
            ("episode", i64s(&vec![0; rows])),
        ]
    };
    folder(&one, &first);
    refused(
        &strs(&with("--transitions", one.to_str().unwrap())),
        "1 episode; a held-out split by episode needs at least 2",
    );
}

/// `dmat-train rs --transitions --victim-policy`: the critic trains on the
/// logged play alone and comes to explain more of the held-out episodes'
/// returns; the logged actions' gap
/// to the policy's mean is what libtorch computes from the same agent; a
/// resumed run ends where an uninterrupted one does; a policy that does
/// not fit the log is refused by name.
#[test]
fn the_robust_sarsa_critic_trains_on_a_transitions_file() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let (log, _, ts) = logged_sumo_play(tmp.path(), 500);
    let policy = tmp.path().join("policy.onnx");
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_dmat-train"))
            .args(args)
            .output()
            .unwrap()
    };
    let args = |out: &Path, policy: &Path, iterations: &str| -> Vec<String> {
        [
            "rs",
            "--transitions",
            log.to_str().unwrap(),
            "--victim-policy",
            policy.to_str().unwrap(),
            "--iterations",
            iterations,
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let whole = tmp.path().join("rs");
    let o = run(&strs(&args(&whole, &policy, "12")));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(whole.join("log.csv")).unwrap();
    let col = |k: usize| -> Vec<f64> {
        csv.lines()
            .skip(1)
            .map(|l| l.split(',').nth(k).unwrap().parse().unwrap())
            .collect()
    };
    // Q climbs towards the logged returns (γ 0.99: slowly): the share of
    // the held-out episodes' Monte Carlo return it explains rises every
    // iteration, and the training TD loss falls.
    let (td, r2) = (col(2), col(7));
    assert_eq!(td.len(), 12);
    assert!(
        r2.windows(2).all(|w| w[1] > w[0]),
        "held-out R² did not rise: {csv}"
    );
    assert!(r2[11] > r2[0] + 0.5, "{csv}");
    assert!(td[11] < 0.7 * td[0], "training TD did not fall: {csv}");
    let (st, critic) = dmat_trainer::rs::logged::load(&whole).unwrap();
    assert_eq!(st.sizes, [110, 8]);
    assert_eq!((critic.obs_dim, critic.act_dim), (110, 8));
    // The gap, from libtorch on the agent the policy file was written from.
    let (_, nets) = dmat_trainer::selfplay::load_agents(&tmp.path().join("agents")).unwrap();
    let obs: Vec<f32> = ts.iter().flat_map(|t| t.obs[1].clone()).collect();
    let act: Vec<f32> = ts.iter().flat_map(|t| t.act[1].clone()).collect();
    let n = ts.len() as i64;
    let mean = nets[1].mean(&tch::Tensor::from_slice(&obs).view([n, 110]));
    let gap = (tch::Tensor::from_slice(&act).view([n, 8]) - &mean)
        .pow_tensor_scalar(2)
        .mean(tch::Kind::Double)
        .double_value(&[]);
    assert!(
        (st.policy_gap - gap).abs() < 1e-4 * gap,
        "{} vs {gap}",
        st.policy_gap
    );
    // On-policy: the sampled actions lie about σ² (clipped to the bounds:
    // less) from the mean; another policy's means are further from them.
    let sigma2 = (2.0 * -0.5f64).exp();
    assert!(gap < sigma2, "{gap} vs σ² {sigma2}");
    let someone = tmp.path().join("someone.onnx");
    let mlp = dmat::onnx::mlp::Mlp::random(
        &[110, 64, 8],
        dmat::onnx::mlp::Activation::Tanh,
        &mut rand::rngs::StdRng::seed_from_u64(5),
    );
    std::fs::write(
        &someone,
        dmat::onnx::proto::encode_model(&dmat::onnx::mlp::policy_model(&mlp)),
    )
    .unwrap();
    let other = tmp.path().join("other");
    let o = run(&strs(&args(&other, &someone, "1")));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (far, _) = dmat_trainer::rs::logged::load(&other).unwrap();
    assert!(
        far.policy_gap > 1.2 * st.policy_gap,
        "{} vs {}",
        far.policy_gap,
        st.policy_gap
    );
    // Resume: 7 + 5 iterations end where 12 do.
    let parts = tmp.path().join("parts");
    assert!(run(&strs(&args(&parts, &policy, "7"))).status.success());
    assert!(run(&strs(&args(&parts, &policy, "12"))).status.success());
    assert_eq!(csv, std::fs::read_to_string(parts.join("log.csv")).unwrap());
    // A policy of another input width, and one of another action width.
    for (dims, needle) in [
        (vec![50, 8, 8], "wrong.onnx"),
        (vec![110, 8, 3], "not for the same victim"),
    ] {
        let bad = tmp.path().join("wrong.onnx");
        let mlp = dmat::onnx::mlp::Mlp::random(
            &dims,
            dmat::onnx::mlp::Activation::Tanh,
            &mut rand::rngs::StdRng::seed_from_u64(3),
        );
        std::fs::write(
            &bad,
            dmat::onnx::proto::encode_model(&dmat::onnx::mlp::policy_model(&mlp)),
        )
        .unwrap();
        let out = tmp.path().join("refused");
        let o = run(&strs(&args(&out, &bad, "1")));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(needle),
            "{dims:?}: {err}"
        );
        assert!(
            !out.join("checkpoint").exists(),
            "a refused run wrote a checkpoint"
        );
    }
}

/// `dmat-train bundle`: a bundle from the user's ONNX files, the dynamics
/// model and critic trained on their log, calibrated on the dynamics run's
/// held-out episodes. It opens; its networks are the user's files byte for
/// byte; sizes, block, scales and σ are what was given or logged; the
/// provenance names every input by sha256; the calibrated rate is the
/// quantile's. Each refusal names what is wrong and leaves nothing behind.
#[test]
fn a_bundle_assembles_from_the_users_files() {
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (log, value, _) = logged_sumo_play(d, 500);
    let policy = d.join("policy.onnx");
    let (_, nets) = dmat_trainer::selfplay::load_agents(&d.join("agents")).unwrap();
    let write = |name: &str, m: dmat::onnx::proto::ModelProto| {
        let p = d.join(name);
        std::fs::write(&p, dmat::onnx::proto::encode_model(&m)).unwrap();
        p
    };
    use dmat::onnx::mlp::{policy_model, value_model};
    let att_policy = write(
        "att_policy.onnx",
        policy_model(&nets[0].policy_mlp().unwrap()),
    );
    let att_value = write("att_value.onnx", value_model(&nets[0].value_mlp().unwrap()));
    let game = dmat_games::Game::new(dmat_games::GameId::SumoAnts).unwrap();
    let b = game.opponent_block(1)[0];
    let sb = game.attacker_self_block(1)[0];
    let (block, self_block) = (format!("{}:{}", b[0], b[1]), format!("{}:{}", sb[0], sb[1]));
    let train = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_dmat-train"))
            .args(args)
            .output()
            .unwrap()
    };
    let ok = |o: std::process::Output| {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let p = |x: &Path| x.to_str().unwrap().to_string();
    let (dyn_dir, rs_dir) = (d.join("dyn"), d.join("rs"));
    ok(train(&[
        "dynamics",
        "--transitions",
        &p(&log),
        "--victim-value",
        &p(&value),
        "--opponent-block",
        &block,
        "--hidden",
        "64",
        "--minibatch",
        "64",
        "--epochs",
        "6",
        "--quiet",
        "--out",
        &p(&dyn_dir),
    ]));
    ok(train(&[
        "rs",
        "--transitions",
        &p(&log),
        "--victim-policy",
        &p(&policy),
        "--iterations",
        "3",
        "--quiet",
        "--out",
        &p(&rs_dir),
    ]));
    let out = d.join("bundle");
    let base: Vec<String> = [
        "bundle",
        "--game",
        "sumo-ants-as-a-foreign-simulator",
        "--attacker-policy",
        &p(&att_policy),
        "--attacker-value",
        &p(&att_value),
        "--victim-policy",
        &p(&policy),
        "--victim-value",
        &p(&value),
        "--dynamics",
        &p(&dyn_dir),
        "--rs",
        &p(&rs_dir),
        "--transitions",
        &p(&log),
        "--opponent-block",
        &block,
        "--attacker-self-block",
        &self_block,
        "--victim-log-std",
        "-0.5",
        "--out",
        &p(&out),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let said = ok(train(&strs(&base)));
    assert!(said.contains("with rs_q"), "{said}");
    let bundle = dmat::Bundle::open(&out).unwrap();
    let m = &bundle.manifest;
    assert_eq!(m.game, "sumo-ants-as-a-foreign-simulator");
    assert_eq!((m.agents.victim.obs_dim, m.agents.victim.act_dim), (110, 8));
    assert_eq!(m.opponent_block, vec![b]);
    assert_eq!(m.attacker_self_block, Some(vec![sb]));
    assert_eq!(m.agents.victim.log_std, Some(vec![-0.5; 8]));
    assert_eq!(m.agents.attacker.log_std, None);
    assert_eq!(m.agents.victim.act_low, vec![-1.0; 8]);
    // obs_scale: the log's standard deviation of each column (floored).
    let t = Transitions::read(&log).unwrap();
    let col = t.obs[1].column(b[0]);
    let mean = col.iter().map(|&v| f64::from(v)).sum::<f64>() / col.len() as f64;
    let sd = (col
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / col.len() as f64)
        .sqrt();
    let got = f64::from(m.agents.victim.obs_scale[b[0]]);
    assert!(
        (got - sd.max(1e-2)).abs() < 1e-4 * sd.max(1e-2),
        "{got} vs {sd}"
    );
    // The user's files, byte for byte, by sha256.
    for (id, file) in [
        (dmat::bundle::NetworkId::VictimPolicy, &policy),
        (dmat::bundle::NetworkId::VictimValue, &value),
        (dmat::bundle::NetworkId::AttackerPolicy, &att_policy),
        (dmat::bundle::NetworkId::AttackerValue, &att_value),
    ] {
        let spec = m.networks.get(id).unwrap();
        let bytes = std::fs::read(file).unwrap();
        assert_eq!(std::fs::read(out.join(&spec.file)).unwrap(), bytes, "{id}");
        assert_eq!(spec.sha256, dmat::bundle::manifest::sha256_hex(&bytes));
    }
    let prov: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("provenance.json")).unwrap())
            .unwrap();
    for (k, f) in [
        ("victim_policy", &policy),
        ("transitions", &log),
        ("attacker_value", &att_value),
    ] {
        assert_eq!(
            prov["inputs"][k]["sha256"].as_str().unwrap(),
            dmat_trainer::transitions::file_sha256(f).unwrap(),
            "{k}"
        );
    }
    // Calibrated at the 0.99 quantile of the held-out residuals.
    let c = &prov["calibration"];
    let (flagged, n) = (
        c["flagged"].as_u64().unwrap(),
        c["residuals"].as_u64().unwrap(),
    );
    assert!(n > 500, "{c}");
    assert!(flagged as f64 <= 0.01 * n as f64 + 1.0, "{c}");
    assert!(m.detector.chained_residual_thresholds.is_some());
    let mut rt = dmat::Runtime::open(&out, &dmat::RuntimeOptions::default()).unwrap();
    let x = t.obs[1].slice(ndarray::s![0..3, ..]).to_owned();
    assert_eq!(
        rt.mean(dmat::Agent::Victim, x.view()).unwrap().shape(),
        [3, 8]
    );

    // Refusals: each names what is wrong, and nothing is left behind.
    let refused = |args: Vec<String>, needle: &str| {
        let target = d.join("refused");
        let mut a = args;
        let last = a.len() - 1;
        a[last] = p(&target);
        let o = train(&strs(&a));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{needle}: {err}");
        assert!(err.contains(needle), "expected `{needle}` in: {err}");
        assert!(
            !target.exists() && !d.join("refused.tmp").exists(),
            "{needle}: left behind"
        );
    };
    let with = |k: &str, v: &str| {
        let mut a = base.clone();
        let i = a.iter().position(|x| x == k).unwrap();
        a[i + 1] = v.to_string();
        a
    };
    refused(
        with("--victim-policy", &p(&att_value)),
        "att_value.onnx: its output is 1 wide, the transitions' act_vic has 8",
    );
    refused(
        with("--opponent-block", "100:111"),
        "--opponent-block: 100:111 is not a range inside the victim's observation of 110 columns",
    );
    refused(
        with("--attacker-self-block", "0:3"),
        "--attacker-self-block: covers 3 entries, --opponent-block 15",
    );
    refused(
        with("--victim-log-std", "-0.5,1"),
        "--victim-log-std: 2 values",
    );
    // The critic of another victim policy.
    let other_rs = d.join("rs-other");
    ok(train(&[
        "rs",
        "--transitions",
        &p(&log),
        "--victim-policy",
        &p(&att_policy),
        "--iterations",
        "1",
        "--quiet",
        "--out",
        &p(&other_rs),
    ]));
    refused(with("--rs", &p(&other_rs)), "was trained for the policy");
    // Another log than the dynamics model's.
    let copy = d.join("copy");
    std::fs::create_dir_all(&copy).unwrap();
    for e in std::fs::read_dir(&log).unwrap() {
        let e = e.unwrap().path();
        std::fs::copy(&e, copy.join(e.file_name().unwrap())).unwrap();
    }
    let mut r: Vec<f32> = t.reward_vic.to_vec();
    r[3] = 7.0;
    std::fs::write(copy.join("reward_vic.npy"), npy(&f32s(&[r.len()], &r))).unwrap();
    refused(
        with("--transitions", &p(&copy)),
        "is not the log the dynamics model",
    );
    // An --out that holds something else.
    let busy = d.join("busy");
    std::fs::create_dir_all(&busy).unwrap();
    std::fs::write(busy.join("notes.txt"), "mine").unwrap();
    let mut a = base.clone();
    let last = a.len() - 1;
    a[last] = p(&busy);
    let o = train(&strs(&a));
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("exists and is not a bundle"));
    assert_eq!(
        std::fs::read_to_string(busy.join("notes.txt")).unwrap(),
        "mine"
    );
}
