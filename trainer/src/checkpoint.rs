//! Checkpoints: a folder replaced atomically (written beside, then renamed
//! over), so an interrupted run always finds the last complete one, and a
//! JSON state whose settings must equal the resumed run's, so a checkpoint
//! of another run (game, seed, method) is refused instead of continued.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{Result, TrainError};

/// The state file inside every checkpoint folder.
pub const STATE_FILE: &str = "state.json";

/// Replaces `dir` by what `write` puts into a fresh folder beside it.
pub fn replace_dir(dir: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = with_suffix(dir, "tmp");
    let old = with_suffix(dir, "old");
    for p in [&tmp, &old] {
        if p.exists() {
            std::fs::remove_dir_all(p).map_err(|e| TrainError::io(p, e))?;
        }
    }
    std::fs::create_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
    if let Err(e) = write(&tmp) {
        // A failed write leaves nothing behind (the folder it replaces is untouched).
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if dir.exists() {
        std::fs::rename(dir, &old).map_err(|e| TrainError::io(dir, e))?;
    }
    std::fs::rename(&tmp, dir).map_err(|e| TrainError::io(&tmp, e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| TrainError::io(&old, e))?;
    }
    Ok(())
}

fn with_suffix(dir: &Path, suffix: &str) -> PathBuf {
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{suffix}"));
    dir.with_file_name(name)
}

/// Writes `state` as the checkpoint's state file.
pub fn write_state<S: Serialize>(dir: &Path, state: &S) -> Result<()> {
    let p = dir.join(STATE_FILE);
    let mut json = serde_json::to_string_pretty(state)
        .map_err(|e| TrainError::invalid("checkpoint state", e.to_string()))?;
    json.push('\n');
    std::fs::write(&p, json).map_err(|e| TrainError::io(&p, e))
}

/// The state file of the checkpoint in `dir` as JSON, with its kind (a
/// state without `kind` is self-play's, as the first runs wrote it); `None`
/// when there is no checkpoint.
fn read_value(dir: &Path) -> Result<Option<(serde_json::Value, String)>> {
    let p = dir.join(STATE_FILE);
    if !dir.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p)
        .map_err(|e| TrainError::checkpoint(dir, format!("no readable {STATE_FILE}: {e}")))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| TrainError::checkpoint(&p, format!("corrupt: {e}")))?;
    let kind = value
        .get("kind")
        .and_then(|k| k.as_str())
        .unwrap_or("selfplay")
        .to_string();
    Ok(Some((value, kind)))
}

/// The kind (`selfplay`, `dynamics`, `harden`, `rs`) of the checkpoint in
/// `dir`; `None` when there is none.
pub fn kind(dir: &Path) -> Result<Option<String>> {
    Ok(read_value(dir)?.map(|(_, k)| k))
}

/// Reads the state of the `kind` checkpoint in `dir`; `None` when there is
/// none. A checkpoint of another kind is refused by name.
pub fn read_state<S: DeserializeOwned>(dir: &Path, kind: &str) -> Result<Option<S>> {
    let Some((value, found)) = read_value(dir)? else {
        return Ok(None);
    };
    if found != kind {
        return Err(TrainError::checkpoint(
            dir,
            format!("a `{found}` checkpoint where a `{kind}` one is needed"),
        ));
    }
    serde_json::from_value(value)
        .map(Some)
        .map_err(|e| TrainError::checkpoint(&dir.join(STATE_FILE), format!("corrupt: {e}")))
}

/// The checkpoint of the `kind` run in `out` to resume, if any: refused when
/// `same` says it was made with other settings, and when there is none but
/// `out` already holds a log (someone else's run: nothing is overwritten).
pub fn resume<S: DeserializeOwned>(
    out: &Path,
    kind: &str,
    same: impl Fn(&S) -> bool,
) -> Result<Option<S>> {
    let ckpt = out.join("checkpoint");
    match read_state::<S>(&ckpt, kind)? {
        Some(s) if !same(&s) => Err(TrainError::checkpoint(
            &ckpt,
            "made with other settings; use another --out or the same settings",
        )),
        Some(s) => Ok(Some(s)),
        None if out.join("log.csv").exists() => Err(TrainError::invalid(
            "--out",
            format!(
                "{} holds a log but no checkpoint: not overwriting it",
                out.display()
            ),
        )),
        None => Ok(None),
    }
}

/// Keeps the header and the first `rows` rows of a CSV log (rows after the
/// last checkpoint are replayed by the resumed run); creates it if missing.
pub fn truncate_log(path: &Path, rows: usize, header: &str) -> Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(TrainError::io(path, e)),
    };
    let mut kept: Vec<&str> = text.lines().take(rows + 1).collect();
    if kept.is_empty() {
        kept.push(header);
    }
    let mut s = kept.join("\n");
    s.push('\n');
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    }
    std::fs::write(path, s).map_err(|e| TrainError::io(path, e))
}

/// Appends one row to a CSV log.
pub fn append_log(path: &Path, row: &str) -> Result<()> {
    use std::io::Write as _;
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(|e| TrainError::io(path, e))?;
    writeln!(f, "{row}").map_err(|e| TrainError::io(path, e))
}
