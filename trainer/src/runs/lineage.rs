//! The training history behind a self-play run's agents: every run they
//! came through, each with the env steps and wall time it spent itself.
//!
//! A staged humanoid recipe trains each body in runs of its own and brings
//! them together later, so two start points can share an ancestor (a
//! runner snapshot at 500 and another at 400 of the same run). Summing the
//! two start points' totals would count the shared part twice; the union
//! of their histories, keeping each run's longest prefix, counts it once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use dmat_games::Game;

use crate::agent::AgentNets;
use crate::error::{Result, TrainError};
use crate::runs::selfplay::{RunPaths, SelfplaySettings, load_agents, read_state};

/// One run of a history, with what it spent itself (not its ancestors).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stage {
    /// The run folder, as the run that started from it recorded it.
    pub run: PathBuf,
    /// The iterations of it that the history uses (a snapshot taken part
    /// way counts only the iterations up to it).
    pub iteration: usize,
    pub env_steps: u64,
    pub seconds: f64,
}

/// Deeper than any real recipe; a guard against folders that name each
/// other as their start.
const MAX_DEPTH: usize = 64;

/// Every run behind `run`'s agents, ancestors first, `run` itself last (an
/// imported snapshot pair adds no run of its own: its history is its
/// source's, cut at the later snapshot).
pub fn lineage(run: &Path) -> Result<Vec<Stage>> {
    let mut h = History::default();
    h.add(run, None, 0)?;
    Ok(h.stages())
}

/// The history a run of `settings` starts from: the union of its start
/// points' (`init_from`, `init_victim_from`); empty for fresh agents.
pub fn inherited(settings: &SelfplaySettings, at: Option<[usize; 2]>) -> Result<Vec<Stage>> {
    Ok(History::of_starts(settings, at, 0)?.stages())
}

/// The env steps and wall time of the runs a run starts from (the union
/// of `init_from`'s and `init_victim_from`'s histories, so a run both
/// grew from counts once; none for fresh agents), which its own count
/// continues. `at`: the iterations those runs were at when this one took
/// their agents ([`crate::runs::selfplay::SelfplayState::init_iterations`];
/// `None`, where they are now): a start point that went on training after
/// counts only up to there.
pub fn starting_totals(settings: &SelfplaySettings, at: Option<[usize; 2]>) -> Result<(u64, f64)> {
    Ok(totals(&inherited(settings, at)?))
}

/// The iterations `settings`' start points are at now (`init_from`'s,
/// `init_victim_from`'s or 0), what a new run records as where it took
/// their agents.
pub fn start_iterations(settings: &SelfplaySettings) -> Result<Option<[usize; 2]>> {
    let Some(src) = &settings.init_from else {
        return Ok(None);
    };
    let victim = match &settings.init_victim_from {
        Some(v) => read_state(v)?.iteration,
        None => 0,
    };
    Ok(Some([read_state(src)?.iteration, victim]))
}

/// The agents a run starts from (`init_from`'s, the victim replaced by
/// `init_victim_from`'s) with [`starting_totals`]; `None` for a run of
/// fresh agents.
pub fn starting_agents(settings: &SelfplaySettings) -> Result<Option<(u64, f64, [AgentNets; 2])>> {
    let Some(src) = &settings.init_from else {
        return Ok(None);
    };
    let (st, mut agents) = load_agents(src)?;
    let mut sources = vec![("--init-from", src, st)];
    if let Some(vsrc) = &settings.init_victim_from {
        let (vst, [_, victim]) = load_agents(vsrc)?;
        agents[1] = victim;
        sources.push(("--init-victim-from", vsrc, vst));
    }
    let target = settings.new_game()?;
    // Seat 0 comes from --init-from, seat 1 from --init-victim-from if given.
    for (seat, (flag, path, st)) in [(0, &sources[0]), (1, &sources[sources.len() - 1])] {
        if st.settings.game != settings.game {
            let source = st.settings.new_game()?;
            agents[seat] = carried(&agents[seat], &source, &target, seat).map_err(|why| {
                TrainError::invalid(
                    *flag,
                    format!("{} is a {} run: {why}", path.display(), st.settings.game),
                )
            })?;
        }
    }
    let (steps, seconds) = starting_totals(settings, None)?;
    Ok(Some((steps, seconds, agents)))
}

/// `seat`'s agent of a `source` game run carried to `target`'s
/// observation ([`AgentNets::transplanted`]): only between the same bodies
/// (every segment of the agent's own body, and its actions, the same).
fn carried(
    agent: &AgentNets,
    source: &Game,
    target: &Game,
    seat: usize,
) -> std::result::Result<AgentNets, String> {
    let own = |g: &Game| -> Vec<(&'static str, usize)> {
        g.segments(seat)
            .iter()
            .take_while(|s| s.name != "opponent_qpos")
            .map(|s| (s.name, s.range.len()))
            .collect()
    };
    if own(source) != own(target) || source.act_dim(seat) != target.act_dim(seat) {
        return Err(format!(
            "its agent {seat} has another body than {}'s",
            target.id()
        ));
    }
    agent
        .transplanted(source.segments(seat), target.segments(seat))
        .map_err(|e| e.to_string())
}

/// Env steps and wall time of a history.
pub fn totals(stages: &[Stage]) -> (u64, f64) {
    stages
        .iter()
        .fold((0, 0.0), |(n, s), st| (n + st.env_steps, s + st.seconds))
}

/// Runs by folder (canonical where it exists), each keeping its longest
/// prefix: a run's own steps only grow with its iterations, so the longest
/// prefix contains every shorter one.
#[derive(Default)]
struct History {
    order: Vec<PathBuf>,
    runs: BTreeMap<PathBuf, Stage>,
}

impl History {
    /// The union of the histories of a run's start points.
    fn of_starts(
        settings: &SelfplaySettings,
        at: Option<[usize; 2]>,
        depth: usize,
    ) -> Result<History> {
        let mut h = History::default();
        for (k, src) in [&settings.init_from, &settings.init_victim_from]
            .into_iter()
            .enumerate()
        {
            if let Some(src) = src {
                // Cut where the run took its agents, if this start point
                // trained on after (up to now is the whole run).
                let upto = match at {
                    Some(a) if a[k] < read_state(src)?.iteration => Some(a[k]),
                    _ => None,
                };
                h.add(src, upto, depth)?;
            }
        }
        Ok(h)
    }

    fn totals(&self) -> (u64, f64) {
        self.runs
            .values()
            .fold((0, 0.0), |(n, s), st| (n + st.env_steps, s + st.seconds))
    }

    fn stages(self) -> Vec<Stage> {
        let mut runs = self.runs;
        self.order
            .iter()
            .filter_map(|k| runs.remove(k))
            .filter(|s| s.iteration > 0 || s.env_steps > 0)
            .collect()
    }

    /// Adds `run`'s history; `upto` cuts its own part after that iteration.
    fn add(&mut self, run: &Path, upto: Option<usize>, depth: usize) -> Result<()> {
        if depth > MAX_DEPTH {
            return Err(TrainError::checkpoint(
                run,
                format!("more than {MAX_DEPTH} runs deep: do its start points name each other?"),
            ));
        }
        let st = read_state(run)?;
        if let (Some(src), Some(snaps)) = (&st.imported_from, st.imported_snapshots) {
            // `import --run`: the source's history up to the later snapshot.
            return self.add(src, Some(snaps[0].max(snaps[1])), depth + 1);
        }
        let mut parents = History::of_starts(&st.settings, st.init_iterations, depth + 1)?;
        let base = parents.totals();
        for k in parents.order {
            let s = parents.runs.remove(&k).expect("every ordered run is kept");
            self.merge(k, s);
        }
        let (steps, seconds, iteration) = match upto {
            // A snapshot's totals come from the log, as `import` counted them.
            Some(k) => {
                let (n, s) = log_totals(
                    &RunPaths {
                        root: run.to_path_buf(),
                    }
                    .log(),
                    k,
                    base,
                )?;
                (n, s, k)
            }
            // The whole run. A bundle's import (`import --bundle`) has no
            // history to follow: the totals its manifest recorded are its own.
            None => (st.env_steps, st.seconds, st.iteration),
        };
        let own = Stage {
            run: run.to_path_buf(),
            iteration,
            env_steps: steps.checked_sub(base.0).ok_or_else(|| {
                TrainError::checkpoint(
                    run,
                    format!(
                        "records {steps} env steps, fewer than the {} of the runs it started from",
                        base.0
                    ),
                )
            })?,
            seconds: (seconds - base.1).max(0.0),
        };
        self.merge(key(run), own);
        Ok(())
    }

    fn merge(&mut self, k: PathBuf, s: Stage) {
        match self.runs.get_mut(&k) {
            Some(have) => {
                if s.env_steps > have.env_steps || s.iteration > have.iteration {
                    *have = s;
                }
            }
            None => {
                self.order.push(k.clone());
                self.runs.insert(k, s);
            }
        }
    }
}

fn key(run: &Path) -> PathBuf {
    run.canonicalize().unwrap_or_else(|_| run.to_path_buf())
}

/// Env steps after `iteration` and the wall time up to it, from a run's log
/// whose first row continues from `base` (steps, seconds).
pub(crate) fn log_totals(log: &Path, iteration: usize, base: (u64, f64)) -> Result<(u64, f64)> {
    let bad = |why: String| TrainError::checkpoint(log, why);
    let text = std::fs::read_to_string(log).map_err(|e| bad(format!("cannot read: {e}")))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| bad(format!("no `{name}` column")))
    };
    let (ci, cs, cr) = (col("iteration")?, col("env_steps")?, col("steps_per_s")?);
    let (mut steps, mut seconds) = base;
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> Result<f64> {
            f.get(c)
                .and_then(|v| v.parse::<f64>().ok())
                .ok_or_else(|| bad(format!("line {}: column {} is not a number", n + 2, c + 1)))
        };
        let it = num(ci)? as usize;
        if it > iteration {
            break;
        }
        let total = num(cs)? as u64;
        let rate = num(cr)?;
        if rate > 0.0 {
            seconds += total.saturating_sub(steps) as f64 / rate;
        }
        steps = total;
        if it == iteration {
            return Ok((steps, seconds));
        }
    }
    Err(bad(format!("no row for iteration {iteration}")))
}
