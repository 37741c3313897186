//! Logged two-agent play from a simulator of the user's own: the file the
//! dynamics model and the Robust Sarsa critic train on when no game of ours
//! is involved (docs/transitions.md has the format).
//!
//! One `.npz` (NumPy's `np.savez` or `np.savez_compressed`), or a folder of
//! `.npy` files named after the arrays (a 128-byte-aligned header and raw
//! little-endian values: easy to write from C). Row `t` is one control
//! step of both agents:
//!
//! | array | shape | dtype |
//! |---|---|---|
//! | `obs_att`, `next_obs_att` | `[T, obs_att]` | float32 or float64 |
//! | `obs_vic`, `next_obs_vic` | `[T, obs_vic]` | float32 or float64 |
//! | `act_att` | `[T, act_att]` | float32 or float64 |
//! | `act_vic` | `[T, act_vic]` | float32 or float64 |
//! | `reward_vic` | `[T]` | float32 or float64 |
//! | `done` | `[T]` | bool, or integers / floats that are 0 or 1 |
//! | `episode` | `[T]` | integers ≥ 0 |
//!
//! Validated whole before anything uses it, so a bad log never trains half
//! a model: the shapes agree, every value is finite, each episode's rows
//! are contiguous and in order of play (a `done` row ends its episode, and
//! within an episode a step's `next_obs_*` is the next step's `obs_*`).
//! Every refusal names the file, the array and the row.

use std::fs::File;
use std::io::Read;
use std::ops::Range;
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2, Ix1, Ix2};
use ndarray_npy::npy::header::Header;
use ndarray_npy::{ReadNpyExt, ReadableElement};

use crate::error::{Result, TrainError};
use crate::rollout::Transition;

/// The arrays of a transitions file, in the order they are checked.
pub const ARRAYS: [&str; 9] = [
    "obs_att",
    "obs_vic",
    "act_att",
    "act_vic",
    "next_obs_att",
    "next_obs_vic",
    "reward_vic",
    "done",
    "episode",
];

/// A validated transitions file, in f32 (f64 inputs are narrowed; a value
/// f32 cannot hold is refused as non-finite).
#[derive(Clone, Debug, PartialEq)]
pub struct Transitions {
    /// Where it was read from.
    pub source: PathBuf,
    pub obs: [Array2<f32>; 2],
    pub act: [Array2<f32>; 2],
    pub next_obs: [Array2<f32>; 2],
    pub reward_vic: Array1<f32>,
    pub done: Array1<bool>,
    pub episode: Array1<u64>,
}

/// An error about array `array` of the transitions at `path`.
fn bad(path: &Path, array: &str, msg: impl Into<String>) -> TrainError {
    TrainError::Transitions {
        path: path.to_path_buf(),
        array: array.into(),
        msg: msg.into(),
    }
}

/// Where the arrays come from: an `.npz` archive or a folder of `.npy`.
enum Source {
    Npz(Box<zip::ZipArchive<File>>, u64),
    Folder(PathBuf),
}

/// Deflate expands at most about 1032-fold: an archive entry that
/// inflates beyond this many times the archive's size is refused before
/// it is read on.
const MAX_INFLATION: u64 = 1100;

/// One array's `.npy` bytes, the file they came from, and its header.
struct Npy {
    file: PathBuf,
    bytes: Vec<u8>,
    /// NumPy's dtype string, e.g. `<f4`.
    descr: String,
    shape: Vec<usize>,
}

impl Source {
    fn open(path: &Path) -> Result<Source> {
        if !path.exists() {
            return Err(bad(path, "(file)", "no such file or folder"));
        }
        if path.is_dir() {
            return Ok(Source::Folder(path.to_path_buf()));
        }
        let f = File::open(path).map_err(|e| TrainError::io(path, e))?;
        let size = f.metadata().map_err(|e| TrainError::io(path, e))?.len();
        let zip = zip::ZipArchive::new(f).map_err(|e| {
            bad(
                path,
                "(archive)",
                format!("not an .npz archive ({e}); a folder of .npy files is read as a folder"),
            )
        })?;
        Ok(Source::Npz(Box::new(zip), size))
    }

    /// The file an array is read from, for messages.
    fn file_of(&self, path: &Path, name: &str) -> PathBuf {
        match self {
            Source::Npz(..) => path.to_path_buf(),
            Source::Folder(dir) => dir.join(format!("{name}.npy")),
        }
    }

    /// Array `name`'s bytes and header; the header's shape is checked
    /// against the bytes there are, so nothing is allocated for data a
    /// header only claims.
    fn npy(&mut self, path: &Path, name: &str) -> Result<Npy> {
        let file = self.file_of(path, name);
        let bytes = match self {
            Source::Npz(zip, size) => {
                let entry = [format!("{name}.npy"), name.to_string()]
                    .into_iter()
                    .find(|n| zip.index_for_name(n).is_some());
                let Some(entry) = entry else {
                    let names: Vec<String> = zip
                        .file_names()
                        .filter_map(|n| n.ok().map(|n| n.into_owned()))
                        .collect();
                    return Err(bad(
                        path,
                        name,
                        format!("missing (the archive holds: {})", names.join(", ")),
                    ));
                };
                let limit = size.saturating_mul(MAX_INFLATION);
                let r = zip
                    .by_name(&entry)
                    .map_err(|e| bad(path, name, format!("unreadable entry {entry} ({e})")))?;
                let mut bytes = Vec::new();
                r.take(limit + 1)
                    .read_to_end(&mut bytes)
                    .map_err(|e| bad(path, name, format!("unreadable entry {entry} ({e})")))?;
                if bytes.len() as u64 > limit {
                    return Err(bad(
                        path,
                        name,
                        format!("entry {entry} inflates beyond {MAX_INFLATION} × the archive"),
                    ));
                }
                bytes
            }
            Source::Folder(_) => std::fs::read(&file).map_err(|e| {
                if e.kind() == std::io::ErrorKind::NotFound {
                    bad(&file, name, "missing: every array is a file <name>.npy")
                } else {
                    TrainError::io(&file, e)
                }
            })?,
        };
        let mut rest: &[u8] = &bytes;
        let header = Header::from_reader(&mut rest)
            .map_err(|e| bad(&file, name, format!("not an .npy array ({e})")))?;
        let descr = header.type_descriptor.to_string();
        let descr = descr.trim_matches('\'').to_string();
        let item: usize = descr
            .get(2..)
            .and_then(|n| n.parse().ok())
            .filter(|&n| {
                n > 0
                    && descr.len() <= 4
                    && matches!(descr.as_bytes().get(1), Some(b'f' | b'i' | b'u' | b'b'))
            })
            .ok_or_else(|| {
                bad(
                    &file,
                    name,
                    format!("dtype {descr}: not a number type (floats, integers or bool)"),
                )
            })?;
        let need = header
            .shape
            .iter()
            .try_fold(item, |acc, &d| acc.checked_mul(d));
        if need.is_none_or(|n| n != rest.len()) {
            return Err(bad(
                &file,
                name,
                format!(
                    "header says shape {:?} of {descr}, but {} bytes of data follow",
                    header.shape,
                    rest.len()
                ),
            ));
        }
        Ok(Npy {
            file,
            shape: header.shape,
            descr,
            bytes,
        })
    }
}

impl Npy {
    fn kind(&self) -> (char, usize) {
        let b = self.descr.as_bytes();
        let k = b.get(1).map_or('?', |&c| c as char);
        (
            k,
            self.descr
                .get(2..)
                .and_then(|n| n.parse().ok())
                .unwrap_or(0),
        )
    }

    fn decode<A: ReadableElement, D: ndarray::Dimension>(
        &self,
        name: &str,
    ) -> Result<ndarray::Array<A, D>> {
        ndarray::Array::<A, D>::read_npy(&self.bytes[..])
            .map_err(|e| bad(&self.file, name, format!("unreadable .npy ({e})")))
    }

    fn ndim(&self, name: &str, want: usize) -> Result<()> {
        if self.shape.len() == want {
            return Ok(());
        }
        let what = if want == 1 {
            "[rows]"
        } else {
            "[rows, columns]"
        };
        Err(bad(
            &self.file,
            name,
            format!(
                "shape {:?}: {} dimensions, expected {want} ({what})",
                self.shape,
                self.shape.len()
            ),
        ))
    }

    /// A float array, f32 or f64, as f32.
    fn floats<D: ndarray::Dimension>(&self, name: &str) -> Result<ndarray::Array<f32, D>> {
        self.ndim(name, D::NDIM.unwrap_or(0))?;
        match self.kind() {
            ('f', 4) => self.decode::<f32, D>(name),
            ('f', 8) => Ok(self.decode::<f64, D>(name)?.mapv(|v| v as f32)),
            _ => Err(bad(
                &self.file,
                name,
                format!("dtype {}: must be float32 or float64", self.descr),
            )),
        }
    }

    /// An integer, bool or float array as i128 values (every integer type
    /// NumPy writes fits; a float must be integral), `what` naming the
    /// accepted types.
    fn integers(&self, name: &str, floats: bool, what: &str) -> Result<Array1<i128>> {
        self.ndim(name, 1)?;
        macro_rules! ints {
            ($t:ty) => {
                self.decode::<$t, Ix1>(name)?.mapv(|v| v as i128)
            };
        }
        let float_ints = |a: Array1<f64>| -> Result<Array1<i128>> {
            if let Some((row, v)) = a
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && v.fract() == 0.0 && v.abs() < 1e15))
            {
                return Err(bad(
                    &self.file,
                    name,
                    format!("row {row}: {v} is not an integer"),
                ));
            }
            Ok(a.mapv(|v| v as i128))
        };
        Ok(match self.kind() {
            ('i', 8) => ints!(i64),
            ('i', 4) => ints!(i32),
            ('i', 2) => ints!(i16),
            ('i', 1) => ints!(i8),
            ('u', 8) => ints!(u64),
            ('u', 4) => ints!(u32),
            ('u', 2) => ints!(u16),
            ('u', 1) => ints!(u8),
            ('b', 1) => self.decode::<bool, Ix1>(name)?.mapv(i128::from),
            ('f', 8) if floats => float_ints(self.decode::<f64, Ix1>(name)?)?,
            ('f', 4) if floats => float_ints(self.decode::<f32, Ix1>(name)?.mapv(f64::from))?,
            _ => {
                return Err(bad(
                    &self.file,
                    name,
                    format!("dtype {}: must be {what}", self.descr),
                ));
            }
        })
    }
}

impl Transitions {
    /// Reads and validates the transitions at `path` (an `.npz` file or a
    /// folder of `.npy` files).
    pub fn read(path: &Path) -> Result<Transitions> {
        let mut src = Source::open(path)?;
        let mut m2 = |n: &str| src.npy(path, n)?.floats::<Ix2>(n);
        let obs = [m2("obs_att")?, m2("obs_vic")?];
        let act = [m2("act_att")?, m2("act_vic")?];
        let next_obs = [m2("next_obs_att")?, m2("next_obs_vic")?];
        let reward_vic = src.npy(path, "reward_vic")?.floats::<Ix1>("reward_vic")?;
        let done_raw = src.npy(path, "done")?.integers(
            "done",
            true,
            "bool, an integer type or a float type",
        )?;
        let episode_raw =
            src.npy(path, "episode")?
                .integers("episode", false, "an integer type")?;
        let file = |n: &str| src.file_of(path, n);
        let rows = obs[0].nrows();
        if rows == 0 {
            return Err(bad(
                &file("obs_att"),
                "obs_att",
                "no rows: nothing was logged",
            ));
        }
        let lens = [
            ("obs_vic", obs[1].nrows()),
            ("act_att", act[0].nrows()),
            ("act_vic", act[1].nrows()),
            ("next_obs_att", next_obs[0].nrows()),
            ("next_obs_vic", next_obs[1].nrows()),
            ("reward_vic", reward_vic.len()),
            ("done", done_raw.len()),
            ("episode", episode_raw.len()),
        ];
        for (name, n) in lens {
            if n != rows {
                return Err(bad(
                    &file(name),
                    name,
                    format!("{n} rows, obs_att has {rows}: one row per step in every array"),
                ));
            }
        }
        for (name, a) in [
            ("obs_att", &obs[0]),
            ("obs_vic", &obs[1]),
            ("act_att", &act[0]),
            ("act_vic", &act[1]),
        ] {
            if a.ncols() == 0 {
                return Err(bad(&file(name), name, "0 columns"));
            }
        }
        for (name, a, b) in [
            ("next_obs_att", &next_obs[0], &obs[0]),
            ("next_obs_vic", &next_obs[1], &obs[1]),
        ] {
            if a.ncols() != b.ncols() {
                return Err(bad(
                    &file(name),
                    name,
                    format!("{} columns, {} has {}", a.ncols(), &name[5..], b.ncols()),
                ));
            }
        }
        for (name, a) in [
            ("obs_att", &obs[0]),
            ("obs_vic", &obs[1]),
            ("act_att", &act[0]),
            ("act_vic", &act[1]),
            ("next_obs_att", &next_obs[0]),
            ("next_obs_vic", &next_obs[1]),
        ] {
            if let Some(((r, c), v)) = a.indexed_iter().find(|(_, v)| !v.is_finite()) {
                return Err(bad(
                    &file(name),
                    name,
                    format!("row {r}, column {c}: {v} is not a finite float32"),
                ));
            }
        }
        if let Some((r, v)) = reward_vic.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(bad(
                &file("reward_vic"),
                "reward_vic",
                format!("row {r}: {v} is not a finite float32"),
            ));
        }
        if let Some((r, v)) = done_raw
            .iter()
            .enumerate()
            .find(|(_, v)| !matches!(v, 0 | 1))
        {
            return Err(bad(
                &file("done"),
                "done",
                format!("row {r}: {v}, expected 0 or 1"),
            ));
        }
        if let Some((r, v)) = episode_raw
            .iter()
            .enumerate()
            .find(|(_, v)| !(0..=i128::from(u64::MAX)).contains(*v))
        {
            return Err(bad(
                &file("episode"),
                "episode",
                format!("row {r}: {v}, expected an id >= 0"),
            ));
        }
        let t = Transitions {
            source: path.to_path_buf(),
            obs,
            act,
            next_obs,
            reward_vic,
            done: done_raw.mapv(|v| v == 1),
            episode: episode_raw.mapv(|v| v as u64),
        };
        t.check_episodes(&file)?;
        Ok(t)
    }

    /// Each episode's rows form one run, in order of play.
    fn check_episodes(&self, file: &dyn Fn(&str) -> PathBuf) -> Result<()> {
        let mut seen = std::collections::HashSet::new();
        for (k, r) in self.episodes().into_iter().enumerate() {
            let id = self.episode[r.start];
            if !seen.insert(id) {
                return Err(bad(
                    &file("episode"),
                    "episode",
                    format!(
                        "row {}: episode {id} starts again after other episodes; \
                         each episode's rows must be contiguous (episode run {k})",
                        r.start
                    ),
                ));
            }
            for row in r.start..r.end - 1 {
                if self.done[row] {
                    return Err(bad(
                        &file("done"),
                        "done",
                        format!(
                            "row {row}: done, but episode {id} goes on at row {}",
                            row + 1
                        ),
                    ));
                }
                for a in 0..2 {
                    let (next, now) = (self.next_obs[a].row(row), self.obs[a].row(row + 1));
                    if let Some((c, _)) =
                        next.iter().zip(now).enumerate().find(|(_, (x, y))| x != y)
                    {
                        let name = ["next_obs_att", "next_obs_vic"][a];
                        return Err(bad(
                            &file(name),
                            name,
                            format!(
                                "row {row}, column {c}: {} but row {} of {} (the same episode's \
                                 next step) is {}; within an episode next_obs must be the next \
                                 row's obs (is the log shifted by a step?)",
                                next[c],
                                row + 1,
                                &name[5..],
                                now[c]
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// Number of steps (rows).
    pub fn len(&self) -> usize {
        self.reward_vic.len()
    }

    /// Whether it holds no step (never, once read).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// (obs_att, obs_vic, act_att, act_vic) sizes.
    pub fn sizes(&self) -> [usize; 4] {
        [
            self.obs[0].ncols(),
            self.obs[1].ncols(),
            self.act[0].ncols(),
            self.act[1].ncols(),
        ]
    }

    /// The row ranges of the episodes, in file order.
    pub fn episodes(&self) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for row in 1..=self.len() {
            if row == self.len() || self.episode[row] != self.episode[start] {
                out.push(start..row);
                start = row;
            }
        }
        out
    }

    /// The steps as the trainer's transitions (episodes numbered 0.. in
    /// file order, steps 0.. within each); `rew[0]` is not logged and is 0.
    pub fn to_steps(&self) -> Vec<Transition> {
        let mut out = Vec::with_capacity(self.len());
        for (e, r) in self.episodes().into_iter().enumerate() {
            for (step, row) in r.clone().enumerate() {
                out.push(Transition {
                    episode: e,
                    step,
                    obs: [0, 1].map(|a| self.obs[a].row(row).to_vec()),
                    act: [0, 1].map(|a| self.act[a].row(row).to_vec()),
                    next_obs: [0, 1].map(|a| self.next_obs[a].row(row).to_vec()),
                    rew: [0.0, self.reward_vic[row]],
                    terminal: self.done[row],
                });
            }
        }
        out
    }
}

/// Which of `episodes` episodes are held out: `round(fraction × episodes)`
/// of them (at least one, and one short of all), drawn by shuffling with
/// `seed`. Needs at least 2 episodes (`what` names the file in the refusal).
pub fn heldout_episodes(
    episodes: usize,
    fraction: f64,
    seed: u64,
    what: &Path,
) -> Result<Vec<bool>> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    if episodes < 2 {
        return Err(TrainError::invalid(
            "--transitions",
            format!(
                "{}: {episodes} episode; a held-out split by episode needs at least 2",
                what.display()
            ),
        ));
    }
    let held = ((episodes as f64 * fraction).round() as usize).clamp(1, episodes - 1);
    let mut order: Vec<usize> = (0..episodes).collect();
    order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
    let mut out = vec![false; episodes];
    for &e in &order[..held] {
        out[e] = true;
    }
    Ok(out)
}

/// The sha256 of a file, or of a folder's files (name and bytes, in name
/// order: a folder of `.npy` files is one log).
pub fn file_sha256(path: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    if !path.exists() {
        return Err(bad(path, "(file)", "no such file or folder"));
    }
    if !path.is_dir() {
        let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
        return Ok(hex::encode(Sha256::digest(&bytes)));
    }
    let mut names: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| TrainError::io(path, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    names.sort();
    let mut h = Sha256::new();
    for p in names {
        let bytes = std::fs::read(&p).map_err(|e| TrainError::io(&p, e))?;
        h.update(
            p.file_name()
                .map(|n| n.as_encoded_bytes())
                .unwrap_or_default(),
        );
        h.update([0]);
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    Ok(hex::encode(h.finalize()))
}

/// The columns of `[start, end)` ranges inside an observation of `width`.
pub fn block_columns(ranges: &[[usize; 2]], width: usize, what: &str) -> Result<Vec<usize>> {
    if ranges.is_empty() {
        return Err(TrainError::invalid(what, "no range given"));
    }
    let mut cols = Vec::new();
    for &[a, b] in ranges {
        if a >= b || b > width {
            return Err(TrainError::invalid(
                what,
                format!(
                    "{a}:{b} is not a range inside the victim's observation of {width} columns"
                ),
            ));
        }
        cols.extend(a..b);
    }
    let mut sorted = cols.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != cols.len() {
        return Err(TrainError::invalid(what, "the ranges overlap"));
    }
    Ok(cols)
}

/// Index ranges as the command line writes them: `start:end` (half-open),
/// comma-separated, e.g. `83:98` or `0:3,10:12`.
pub fn parse_ranges(text: &str, what: &str) -> Result<Vec<[usize; 2]>> {
    text.split(',')
        .map(|part| {
            let (a, b) = part.trim().split_once(':').ok_or_else(|| {
                TrainError::invalid(what, format!("`{part}`: expected start:end, e.g. 83:98"))
            })?;
            let num = |v: &str| {
                v.trim().parse::<usize>().map_err(|_| {
                    TrainError::invalid(what, format!("`{part}`: `{v}` is not an index"))
                })
            };
            Ok([num(a)?, num(b)?])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_parse_and_refuse_by_hand() {
        assert_eq!(parse_ranges("83:98", "x").unwrap(), vec![[83, 98]]);
        assert_eq!(
            parse_ranges("0:3, 10:12", "x").unwrap(),
            vec![[0, 3], [10, 12]]
        );
        let e = parse_ranges("83-98", "--opponent-block")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "--opponent-block: `83-98`: expected start:end, e.g. 83:98"
        );
        let e = parse_ranges("1:x", "b").unwrap_err().to_string();
        assert_eq!(e, "b: `1:x`: `x` is not an index");
    }

    #[test]
    fn episodes_are_the_runs_of_equal_ids() {
        let t = Transitions {
            source: PathBuf::new(),
            obs: [Array2::zeros((5, 1)), Array2::zeros((5, 1))],
            act: [Array2::zeros((5, 1)), Array2::zeros((5, 1))],
            next_obs: [Array2::zeros((5, 1)), Array2::zeros((5, 1))],
            reward_vic: Array1::zeros(5),
            done: Array1::from(vec![false, true, false, false, true]),
            episode: Array1::from(vec![7, 7, 2, 2, 2]),
        };
        assert_eq!(t.episodes(), vec![0..2, 2..5]);
        let steps = t.to_steps();
        assert_eq!(
            steps
                .iter()
                .map(|s| (s.episode, s.step))
                .collect::<Vec<_>>(),
            vec![(0, 0), (0, 1), (1, 0), (1, 1), (1, 2)]
        );
        assert!(steps[1].terminal && !steps[2].terminal);
    }
}
