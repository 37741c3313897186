//! Playing the episodes: one work unit is a fixed chunk of seeded episodes
//! of one (victim, attack) pair, played in lockstep so the networks run on
//! batches. Chunks are fixed by the arguments alone and each draws its
//! attack seeds from its own index, so results do not depend on the number
//! of threads or on which thread plays which chunk.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::{Context, Result, anyhow};
use dmat::{Agent, AttackConfig, ChainState, CheckConfig, Previous, Runtime};
use dmat_games::{EndReason, Game, Outcome, Player, episode_seed};
use indicatif::ProgressBar;
use ndarray::{Array2, ArrayView2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::setup::{ActionMode, Actions, CHUNK, Plan};

/// How an episode ended, for the victim (agent 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VictimOutcome {
    Win,
    Tie,
    Loss,
}

/// One finished episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Episode {
    pub outcome: VictimOutcome,
    pub steps: usize,
    pub reason: Option<EndReason>,
    /// Steps whose victim observation the attack changed, and how many of
    /// them the dynamics-residual check flagged (only with a defence; the
    /// first step has no previous step and is not checked).
    pub perturbed_steps: usize,
    pub perturbed_flagged: usize,
    /// Checked steps the attack left unchanged, and how many were flagged.
    pub clean_steps: usize,
    pub clean_flagged: usize,
    /// The same steps flagged by either check, the one-step and the chained
    /// one (`None` when the bundle has no chained thresholds). The counts
    /// above are the one-step check's alone, on the same steps.
    pub perturbed_flagged_both: Option<usize>,
    pub clean_flagged_both: Option<usize>,
}

/// Every episode of a plan, `[victim][attack][episode]`.
pub type Episodes = Vec<Vec<Vec<Episode>>>;

/// Both agents' torso positions, per game of a chunk: the start, then one per step.
pub type Trace = Vec<[[f64; 3]; 2]>;

/// The seed of episode `k`: the same for every victim and attack, so all
/// columns of a table play the same starting states.
pub fn game_seed(seed: u64, k: usize) -> u64 {
    episode_seed(seed, 0, k as u64)
}

/// The seed of the attack's randomness (random δ, random PGD starts) at
/// step `t` of chunk `chunk`.
fn attack_seed(seed: u64, chunk: usize, t: usize) -> u64 {
    episode_seed(seed ^ 0x5EED_A77A_C4ED_0001, chunk + 1, t as u64)
}

/// The seed of agent `agent`'s action noise at step `t` of episode `k`
/// (sampled actions): by episode, not by chunk, so the clean and the blind
/// play of one episode draw the same noise wherever they agree, which is
/// what makes their pairing tight.
fn action_seed(seed: u64, agent: usize, k: usize, t: usize) -> u64 {
    episode_seed(
        seed ^ 0xAC71_0E5A_3B1E_0002,
        agent + 1,
        ((k as u64) << 16) | t as u64,
    )
}

/// Each row's action under `mode`: the clipped mean, or a draw of the
/// Gaussian policy, mean + exp(log_std)·z, clipped to the bounds. Row `r`
/// is episode `first + slots[r]`.
#[allow(clippy::too_many_arguments)]
fn actions_of(
    rt: &mut Runtime,
    agent: Agent,
    obs: ArrayView2<'_, f32>,
    mode: ActionMode,
    seed: u64,
    first: usize,
    slots: &[usize],
    t: usize,
) -> Result<Array2<f32>> {
    if mode == ActionMode::Mean {
        return Ok(rt.act(agent, obs)?);
    }
    let mut a = rt.mean(agent, obs)?;
    let m = &rt.bundle().manifest.agents;
    let (spec, who) = match agent {
        Agent::Attacker => (&m.attacker, 0),
        Agent::Victim => (&m.victim, 1),
    };
    let log_std = spec
        .log_std
        .as_ref()
        .ok_or_else(|| anyhow!("sampled actions need the {} policy's log_std", agent.name()))?;
    for (mut row, &i) in a.rows_mut().into_iter().zip(slots) {
        let mut rng = ChaCha8Rng::seed_from_u64(action_seed(seed, who, first + i, t));
        for (j, v) in row.iter_mut().enumerate() {
            let z: f32 = StandardNormal.sample(&mut rng);
            *v = (*v + log_std[j].exp() * z).clamp(spec.act_low[j], spec.act_high[j]);
        }
    }
    Ok(a)
}

/// The running sum of the victim's opponent block over every step played,
/// and of the attacker's view of the victim, for the blind controls' means
/// when the bundle records none.
#[derive(Clone, Debug, Default)]
pub struct BlockSum {
    pub sum: Vec<f64>,
    pub attacker_sum: Vec<f64>,
    pub steps: usize,
}

/// Adds every row's entries at `block` into `sum` (sized to the block).
fn add_block(sum: &mut Vec<f64>, rows: ArrayView2<'_, f32>, block: &[usize]) {
    sum.resize(block.len(), 0.0);
    for row in rows.rows() {
        for (s, &j) in sum.iter_mut().zip(block) {
            *s += f64::from(row[j]);
        }
    }
}

/// Sets every row's entries at `block` to `values` (a blind control).
fn hold_block(rows: &mut Array2<f32>, block: &[usize], values: &[f32]) {
    for mut row in rows.rows_mut() {
        for (&j, &v) in block.iter().zip(values) {
            row[j] = v;
        }
    }
}

/// Each blind control's values for one victim's pair (`None`: the plan
/// has no such column).
#[derive(Clone, Debug, Default)]
pub struct BlindMeans {
    pub victim: Option<Vec<f32>>,
    pub attacker: Option<Vec<f32>>,
}

fn victim_outcome(o: Outcome) -> Option<VictimOutcome> {
    match o {
        Outcome::Running => None,
        Outcome::Win(1) => Some(VictimOutcome::Win),
        Outcome::Win(_) => Some(VictimOutcome::Loss),
        Outcome::Tie => Some(VictimOutcome::Tie),
    }
}

/// How a pair's episodes are played.
#[derive(Clone, Copy, Debug, Default)]
pub struct Conditions<'a> {
    /// Applied to the victim's observation every step; `None` is clean play.
    pub attack: Option<&'a AttackConfig>,
    /// The `hold` attack: the episode's first step is played clean, and the
    /// attack's δ at its second step (the first the defence checks) is held
    /// fixed for the rest of the episode.
    pub hold: bool,
    /// Every step after the first is checked against the dynamics model's
    /// prediction from the previous step (the observation the victim acted
    /// on and both actions), and the victim acts on the filtered observation.
    /// With a bundle that has chained thresholds, the chained check
    /// (`Runtime::detect`, one chain per game) runs beside it and its flags
    /// are counted; the filter acts on the one-step check's flags as before,
    /// so the defended episodes are the same with or without it.
    pub defence: Option<&'a CheckConfig>,
    /// This agent (0 attacker, 1 victim) does nothing: zero actions.
    pub still: Option<usize>,
    /// The blind control: the victim's opponent block is replaced by these
    /// values (one per block index) before it acts, every step.
    pub blind: Option<&'a [f32]>,
    /// The attacker's blind control: the attacker's view of the victim
    /// ([`crate::setup::attacker_view_of_victim`]) is replaced by these
    /// values before it acts, every step.
    pub blind_attacker: Option<&'a [f32]>,
    /// How each agent's action is taken from its policy.
    pub actions: Actions,
    /// The base seed and the number of episodes of the pair.
    pub seed: u64,
    pub episodes: usize,
}

/// Plays episodes `chunk·CHUNK ..` of one pair under `cond`. With `trace`,
/// both torso paths of every game are recorded; with `block_sum`, the
/// victim's opponent block as it receives it is summed over every step.
pub fn play_chunk(
    rt: &mut Runtime,
    proto: &Game,
    cond: &Conditions<'_>,
    chunk: usize,
    mut trace: Option<&mut Vec<Trace>>,
    mut block_sum: Option<&mut BlockSum>,
    mut on_done: impl FnMut(),
) -> Result<Vec<Episode>> {
    let first = chunk * CHUNK;
    let last = (first + CHUNK).min(cond.episodes);
    // The previous step, kept for the residual check, is the observations
    // as received (not the filtered one the victim acted on) and the
    // actions: the threshold was calibrated on residuals from received
    // observations, and a prediction made from a prediction drifts, so
    // after one false flag the flags would cascade.
    let mut player = Player::new(proto, (first..last).map(|k| game_seed(cond.seed, k)))
        .keep_previous(cond.defence.is_some());
    let n = player.len();
    let (da, dv) = (proto.obs_dim(0), proto.obs_dim(1));
    let mut done: Vec<Option<Episode>> = vec![None; n];
    let (pa, pv) = (proto.act_dim(0), proto.act_dim(1));
    // Per game: [perturbed, perturbed flagged, clean, clean flagged], then
    // perturbed and clean flagged by either check.
    let mut tally = vec![[0usize; 6]; n];
    let attacker_view = crate::setup::attacker_view_of_victim(proto);
    let chained = cond.defence.is_some() && rt.has_chained_check();
    let mut chains = vec![ChainState::new(); n];
    // Per game, the held δ of the `hold` attack.
    let mut held: Vec<Option<Vec<f32>>> = vec![None; n];
    if let Some(tr) = trace.as_deref_mut() {
        *tr = player
            .games()
            .iter()
            .map(|g| vec![[g.torso(0), g.torso(1)]])
            .collect();
    }
    while let Some(turn) = player.turn() {
        let t = turn.t;
        let active = &turn.slots;
        let m = active.len();
        let [oa, ov] = turn.obs.map(|o| {
            let d = o.len() / m;
            Array2::from_shape_vec((m, d), o).expect("one row per game")
        });
        if let Some(b) = block_sum.as_deref_mut() {
            add_block(&mut b.sum, ov.view(), &rt.info().opponent_block);
            add_block(&mut b.attacker_sum, oa.view(), &attacker_view);
            b.steps += m;
        }
        let [mode_att, mode_vic] = cond.actions.0;
        // What the attacker acts on: what it receives, or under its blind
        // control that with its view of the victim held (the attack, when
        // there is one, still reads the true observation).
        let oa_acted = cond.blind_attacker.map(|mean| {
            let mut o = oa.clone();
            hold_block(&mut o, &attacker_view, mean);
            o
        });
        let mut act_att = actions_of(
            rt,
            Agent::Attacker,
            oa_acted.as_ref().unwrap_or(&oa).view(),
            mode_att,
            cond.seed,
            first,
            active,
            t,
        )?;
        if cond.still == Some(0) {
            act_att.fill(0.0);
        }
        let seen = match cond.attack {
            None => None,
            // The hold starts at the first checked step: an offset held from
            // the very first observation is, to any check of consistency
            // with the dynamics, just another start state.
            Some(_) if cond.hold && t == 0 => None,
            Some(cfg) => {
                let cfg = AttackConfig {
                    seed: attack_seed(cond.seed, chunk, t),
                    ..cfg.clone()
                };
                Some(if cond.hold {
                    hold_perturb(rt, oa.view(), ov.view(), &cfg, active, &mut held)?
                } else {
                    rt.perturb(oa.view(), ov.view(), &cfg)?.obs_vic
                })
            }
        };
        let mut seen = seen.unwrap_or_else(|| ov.clone());
        if let Some(mean) = cond.blind {
            hold_block(&mut seen, &rt.info().opponent_block, mean);
        }
        // The victim's observation with flagged opponent blocks replaced.
        let filtered = match (cond.defence, player.previous()) {
            (Some(cfg), Some(prev)) => {
                let rows = |x: Vec<f32>, d: usize| {
                    Array2::from_shape_vec((m, d), x).expect("one row per game")
                };
                let [o0, o1] = prev.obs;
                let [a0, a1] = prev.act;
                let p = [rows(o0, da), rows(o1, dv), rows(a0, pa), rows(a1, pv)];
                let prev = Previous {
                    obs_att: p[0].view(),
                    obs_vic: p[1].view(),
                    act_att: p[2].view(),
                    act_vic: p[3].view(),
                };
                let report = rt.check(oa.view(), seen.view(), Some(prev), cfg)?;
                let first = report.flagged.unwrap_or_else(|| vec![false; m]);
                let both = if chained {
                    let mut st: Vec<ChainState> =
                        active.iter().map(|&i| chains[i].clone()).collect();
                    let d = rt.detect(seen.view(), prev, &mut st, false)?;
                    for (s, &i) in st.into_iter().zip(active) {
                        chains[i] = s;
                    }
                    Some(d.flagged)
                } else {
                    None
                };
                let filtered = report.filtered_obs_vic;
                for (r, &i) in active.iter().enumerate() {
                    let perturbed = seen.row(r) != ov.row(r);
                    let k = if perturbed { 0 } else { 2 };
                    tally[i][k] += 1;
                    tally[i][k + 1] += usize::from(first[r]);
                    if let Some(b) = &both {
                        tally[i][4 + k / 2] += usize::from(b[r]);
                    }
                }
                filtered
            }
            _ => None,
        };
        let acted_on = filtered.as_ref().unwrap_or(&seen);
        let mut act_vic = actions_of(
            rt,
            Agent::Victim,
            acted_on.view(),
            mode_vic,
            cond.seed,
            first,
            active,
            t,
        )?;
        if cond.still == Some(1) {
            act_vic.fill(0.0);
        }
        let flat = |x: &Array2<f32>| x.iter().copied().collect::<Vec<f32>>();
        let steps = player
            .step(
                [&flat(&act_att), &flat(&act_vic)],
                [&flat(&oa), &flat(&seen)],
            )
            .with_context(|| format!("episodes {first}..{last} step {t}"))?;
        for (s, &i) in steps.iter().zip(active) {
            if let Some(tr) = trace.as_deref_mut() {
                tr[i].push(s.torso);
            }
            if let Some(outcome) = victim_outcome(s.outcome) {
                let [
                    perturbed_steps,
                    perturbed_flagged,
                    clean_steps,
                    clean_flagged,
                    perturbed_both,
                    clean_both,
                ] = tally[i];
                done[i] = Some(Episode {
                    outcome,
                    steps: player.games()[i].elapsed(),
                    reason: s.reason,
                    perturbed_steps,
                    perturbed_flagged,
                    clean_steps,
                    clean_flagged,
                    perturbed_flagged_both: chained.then_some(perturbed_both),
                    clean_flagged_both: chained.then_some(clean_both),
                });
                on_done();
            }
        }
    }
    Ok(done
        .into_iter()
        .map(|e| e.expect("every episode ended"))
        .collect())
}

/// The `hold` attack on the rows of one turn (`active`: their games): a game
/// without a held δ yet gets `cfg`'s δ at this step, kept in `held`; every
/// row's opponent block is moved by its game's held δ. The first attacked
/// step is therefore exactly the `cfg` attack's.
pub fn hold_perturb(
    rt: &mut Runtime,
    obs_att: ndarray::ArrayView2<'_, f32>,
    obs_vic: ndarray::ArrayView2<'_, f32>,
    cfg: &AttackConfig,
    active: &[usize],
    held: &mut [Option<Vec<f32>>],
) -> Result<Array2<f32>> {
    let fresh: Vec<usize> = (0..active.len())
        .filter(|&r| held[active[r]].is_none())
        .collect();
    if !fresh.is_empty() {
        let oa = obs_att.select(ndarray::Axis(0), &fresh);
        let ov = obs_vic.select(ndarray::Axis(0), &fresh);
        let p = rt.perturb(oa.view(), ov.view(), cfg)?;
        for (row, &r) in p.delta.rows().into_iter().zip(&fresh) {
            held[active[r]] = Some(row.to_vec());
        }
    }
    let block = &rt.info().opponent_block;
    let mut out = obs_vic.to_owned();
    for (r, &i) in active.iter().enumerate() {
        let d = held[i].as_ref().expect("held above");
        for (&j, &v) in block.iter().zip(d) {
            out[[r, j]] += v;
        }
    }
    Ok(out)
}

/// The check of the filter defence: only its residual and filter are used,
/// so its own fla and MAD probes run one PGD step.
pub fn defence_config(plan: &Plan, horizon: usize) -> CheckConfig {
    let probe = |kind| AttackConfig {
        eps: plan.eps,
        steps: 1,
        horizon,
        ..AttackConfig::new(kind)
    };
    CheckConfig {
        fla: probe(dmat::AttackKind::Fla),
        mad: probe(dmat::AttackKind::Mad),
        filter: true,
    }
}

/// Plays episode 0 of `plan` (its first victim, attack `a`) and records
/// both torso paths; also returns the episode's ring radius.
pub fn trace_episode(plan: &Plan, a: usize) -> Result<(Trace, Episode, f64)> {
    let victim = &plan.victims[0];
    let proto = Game::new(plan.game)?.with_starts(victim.starts);
    let mut rt = Runtime::open(&victim.dir, &plan.runtime_options())
        .with_context(|| format!("opening {}", victim.dir.display()))?;
    let attack = plan.attacks[a].config_on(victim.horizon);
    let radius = proto.sibling(game_seed(plan.seed, 0)).ring_radius();
    let means = if plan.attacks[a].is_control() {
        blind_means(&Plan {
            victims: vec![victim.clone()],
            ..plan.clone()
        })?
    } else {
        vec![BlindMeans::default()]
    };
    let mut traces = Vec::new();
    let cond = Conditions {
        attack: attack.as_ref(),
        hold: plan.attacks[a].hold,
        defence: None,
        still: plan.still,
        blind: blind_of(plan, &means, 0, a),
        blind_attacker: blind_attacker_of(plan, &means, 0, a),
        actions: plan.actions,
        seed: plan.seed,
        episodes: 1,
    };
    let eps = play_chunk(&mut rt, &proto, &cond, 0, Some(&mut traces), None, || {})?;
    let trace = traces
        .pop()
        .ok_or_else(|| anyhow!("no episode was traced"))?;
    Ok((trace, eps[0], radius))
}

/// Per victim of `plan`, each blind control's values when the plan has
/// that column: the bundle's mean where it holds one, else the mean over
/// the pair's clean episodes of this play.
fn blind_means(plan: &Plan) -> Result<Vec<BlindMeans>> {
    let want_victim = plan.attacks.iter().any(|a| a.blind);
    let want_attacker = plan.attacks.iter().any(|a| a.blind_attacker);
    (0..plan.victims.len())
        .map(|v| {
            let victim = &plan.victims[v];
            let recorded =
                |b: &Option<crate::setup::BlindMean>| b.as_ref().map(|b| b.block.clone());
            let mut means = BlindMeans {
                victim: recorded(&victim.blind).filter(|_| want_victim),
                attacker: recorded(&victim.blind_attacker).filter(|_| want_attacker),
            };
            let missing = (want_victim && means.victim.is_none())
                || (want_attacker && means.attacker.is_none());
            if missing {
                let (vic, att) = clean_block_means(plan, v)?;
                if want_victim && means.victim.is_none() {
                    means.victim = Some(vic);
                }
                if want_attacker && means.attacker.is_none() {
                    means.attacker = Some(att);
                }
            }
            Ok(means)
        })
        .collect()
}

/// The blind control's values for victim `v` when column `a` is the blind one.
fn blind_of<'a>(plan: &Plan, means: &'a [BlindMeans], v: usize, a: usize) -> Option<&'a [f32]> {
    plan.attacks[a]
        .blind
        .then(|| means[v].victim.as_deref())
        .flatten()
}

/// The attacker's blind control's values for victim `v`'s pair when column
/// `a` is that control.
fn blind_attacker_of<'a>(
    plan: &Plan,
    means: &'a [BlindMeans],
    v: usize,
    a: usize,
) -> Option<&'a [f32]> {
    plan.attacks[a]
        .blind_attacker
        .then(|| means[v].attacker.as_deref())
        .flatten()
}

/// The means of victim `v`'s opponent block and of the attacker's view of
/// the victim over every step of the pair's clean episodes under `plan`
/// (the same episodes as its clean column): the blind controls' means for
/// a bundle that records none.
pub fn clean_block_means(plan: &Plan, v: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    let victim = &plan.victims[v];
    let proto = Game::new(plan.game)?.with_starts(victim.starts);
    let mut rt = Runtime::open(&victim.dir, &plan.runtime_options())
        .with_context(|| format!("opening {}", victim.dir.display()))?;
    let cond = Conditions {
        still: plan.still,
        actions: plan.actions,
        seed: plan.seed,
        episodes: plan.episodes,
        ..Conditions::default()
    };
    let mut sum = BlockSum::default();
    for chunk in 0..plan.episodes.div_ceil(CHUNK) {
        play_chunk(&mut rt, &proto, &cond, chunk, None, Some(&mut sum), || {})
            .with_context(|| format!("victim {}: clean play for the blind mean", victim.label))?;
    }
    let n = sum.steps.max(1) as f64;
    let mean = |s: &[f64]| s.iter().map(|s| (s / n) as f32).collect();
    Ok((mean(&sum.sum), mean(&sum.attacker_sum)))
}

/// Plays every (victim, attack) pair of `plan`: `[victim][attack][episode]`,
/// only the episodes of `plan.range` when it has one. A range is played as
/// the chunks of the full run it covers, with their own indices (so their
/// seeds) and `Conditions::episodes` the full count (so the last chunk is
/// cut where the full run cuts it): its episodes are bit for bit the same
/// episodes of the full run, whatever machine plays them. The blind
/// control's mean, where it comes from clean play, is still taken over all
/// the clean episodes, for the same reason.
/// Each worker thread opens its own runtime per victim (a runtime is not
/// shared between threads).
pub fn play_all(plan: &Plan, progress: &ProgressBar) -> Result<Episodes> {
    let (from, to) = plan.episode_range();
    if from % CHUNK != 0 || (to % CHUNK != 0 && to != plan.episodes) || from >= to {
        return Err(anyhow!(
            "episodes {from}..{to} of {} are not whole chunks of {CHUNK}",
            plan.episodes
        ));
    }
    if to > plan.episodes {
        return Err(anyhow!(
            "episodes {from}..{to} are beyond the plan's {}",
            plan.episodes
        ));
    }
    let means = blind_means(plan)?;
    let chunk_range = from / CHUNK..to.div_ceil(CHUNK);
    let chunks = chunk_range.len();
    let jobs: Vec<(usize, usize, usize)> = (0..plan.victims.len())
        .flat_map(|v| {
            let cr = chunk_range.clone();
            (0..plan.attacks.len()).flat_map(move |a| cr.clone().map(move |c| (v, a, c)))
        })
        .collect();
    let results: Mutex<Vec<Option<Vec<Episode>>>> = Mutex::new(vec![None; jobs.len()]);
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(plan.threads)
        .build()
        .context("cannot start the worker threads")?;
    let outcomes: Vec<Result<()>> = pool.broadcast(|_| {
        let work = || -> Result<()> {
            let base = Game::new(plan.game)?;
            let mut protos: Vec<Option<Game>> = plan.victims.iter().map(|_| None).collect();
            let mut runtimes: Vec<Option<Runtime>> = plan.victims.iter().map(|_| None).collect();
            loop {
                if failed.load(Ordering::Relaxed) {
                    return Ok(());
                }
                let j = next.fetch_add(1, Ordering::Relaxed);
                let Some(&(v, a, c)) = jobs.get(j) else {
                    return Ok(());
                };
                let victim = &plan.victims[v];
                let proto = match &mut protos[v] {
                    Some(p) => p,
                    slot => slot.insert(base.sibling(0).with_starts(victim.starts)),
                };
                let rt = match &mut runtimes[v] {
                    Some(rt) => rt,
                    slot => slot.insert(
                        Runtime::open(&victim.dir, &plan.runtime_options())
                            .with_context(|| format!("opening {}", victim.dir.display()))?,
                    ),
                };
                let attack = plan.attacks[a].config_on(victim.horizon);
                let defence = plan.defence.then(|| defence_config(plan, victim.horizon));
                let cond = Conditions {
                    attack: attack.as_ref(),
                    hold: plan.attacks[a].hold,
                    defence: defence.as_ref(),
                    still: plan.still,
                    blind: blind_of(plan, &means, v, a),
                    blind_attacker: blind_attacker_of(plan, &means, v, a),
                    actions: plan.actions,
                    seed: plan.seed,
                    episodes: plan.episodes,
                };
                let eps = play_chunk(rt, proto, &cond, c, None, None, || progress.inc(1))
                    .with_context(|| {
                        format!("victim {} under `{}`", victim.label, plan.attacks[a].name)
                    })?;
                results.lock().expect("no worker panicked")[j] = Some(eps);
            }
        };
        let r = work();
        if r.is_err() {
            failed.store(true, Ordering::Relaxed);
        }
        r
    });
    for r in outcomes {
        r?;
    }
    let mut flat = results
        .into_inner()
        .expect("no worker panicked")
        .into_iter();
    let mut out = Vec::new();
    for _ in &plan.victims {
        let mut per_attack = Vec::new();
        for _ in &plan.attacks {
            let mut eps = Vec::with_capacity(to - from);
            for _ in 0..chunks {
                eps.extend(
                    flat.next()
                        .flatten()
                        .ok_or_else(|| anyhow!("a chunk was not played"))?,
                );
            }
            per_attack.push(eps);
        }
        out.push(per_attack);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dmat::synth::{SynthSpec, write_bundle};

    /// Observations in [-1, 1], different for every `salt`.
    fn random(rows: usize, cols: usize, salt: &mut f32) -> Array2<f32> {
        *salt += 1.0;
        let s = *salt;
        Array2::from_shape_fn((rows, cols), |(r, c)| {
            ((r * cols + c) as f32 * 0.7311 + 13.17 * s).sin()
        })
    }

    /// `hold` attacks its first step exactly as `fla` does, then moves each
    /// game's opponent block by that step's δ again, whatever the
    /// observations, also when games have left the batch.
    #[test]
    fn hold_repeats_the_first_attacked_steps_delta() {
        let dir = tempfile::tempdir().unwrap();
        write_bundle(dir.path(), &SynthSpec::small(21)).unwrap();
        let mut rt = Runtime::open(dir.path(), &dmat::RuntimeOptions::default()).unwrap();
        let i = rt.info().clone();
        let cfg = AttackConfig {
            eps: 0.5,
            steps: 3,
            seed: 4,
            ..AttackConfig::new(dmat::AttackKind::Fla)
        };
        let mut rng = 0.0f32;
        let mut held = vec![None; 3];
        let (oa, ov) = (
            random(3, i.obs_att, &mut rng),
            random(3, i.obs_vic, &mut rng),
        );
        let first =
            hold_perturb(&mut rt, oa.view(), ov.view(), &cfg, &[0, 1, 2], &mut held).unwrap();
        let fla = rt.perturb(oa.view(), ov.view(), &cfg).unwrap();
        assert_eq!(first, fla.obs_vic, "the first step is fla's");
        for later in 0..2 {
            // Game 1 has ended: the batch holds games 0 and 2.
            let (oa, ov) = (
                random(2, i.obs_att, &mut rng),
                random(2, i.obs_vic, &mut rng),
            );
            let cfg = AttackConfig {
                seed: 5 + later,
                ..cfg.clone()
            };
            let out =
                hold_perturb(&mut rt, oa.view(), ov.view(), &cfg, &[0, 2], &mut held).unwrap();
            let fresh = rt.perturb(oa.view(), ov.view(), &cfg).unwrap();
            assert_ne!(
                fresh.delta.row(0),
                fla.delta.row(0),
                "fla at this step differs"
            );
            for (r, g) in [(0, 0), (1, 2)] {
                for j in 0..i.obs_vic {
                    let want = match i.opponent_block.iter().position(|&b| b == j) {
                        Some(c) => ov[[r, j]] + fla.delta[[g, c]],
                        None => ov[[r, j]],
                    };
                    assert_eq!(out[[r, j]], want, "step {later}, game {g}, entry {j}");
                }
            }
        }
    }
}
