//! `dynamics`: the dynamics model f_φ(s_a, s_v, a_a, a_v) → (Δs_a, Δs_v)
//! (paper §4.2, eq. 2) trained on clean rollouts of the self-play agents.
//!
//! The network sees normalised inputs (the data's mean and std, clipped
//! like the policies') and predicts Δs divided by Δs's std per dimension, so
//! every coordinate weighs alike in the loss (eq. 2's squared error, in
//! those units); the export folds the input statistics in front and the
//! output std into the last layer, so the ONNX graph maps raw observations
//! to raw Δs. Reports per epoch the held-out error beside the
//! predict-no-change baseline, and at the end the paper's Figure 5: the
//! error of the victim's V(ŝ_{t+1}) with the model against the one-step TD
//! estimate without it.

use std::path::Path;
use std::time::Instant;

use indicatif::ProgressBar;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Kind, Tensor};

use dmat::onnx::mlp::ObsNorm;
use dmat_games::episode_seed;

use crate::adam::Adam;
use crate::agent::AgentNets;
use crate::backend::RunBackend;
use crate::error::{Result, TrainError};
use crate::mlp::{matrix, to_vec};
use crate::norm::{CLIP, MIN_STD, RunningNorm};
pub use crate::plot::ValueErrorRow;
use crate::rollout::{self, RolloutConfig, Transition, rollout_runtime, still_dynamics};
use crate::run::{self, Curves, Progress, Step};
pub use crate::runs::dynamics::{
    DynamicsNet, DynamicsSettings, DynamicsState, LoggedPlay, load, load_for,
};
use crate::runs::selfplay::{SelfplayState, load_agents};
use crate::transitions::Transitions;

/// Inputs `[N, Σ sizes]` and targets Δs `[N, obs_att + obs_vic]` of transitions.
pub fn tensors(ts: &[Transition]) -> (Tensor, Tensor) {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for t in ts {
        x.extend(
            t.obs[0]
                .iter()
                .chain(&t.obs[1])
                .chain(&t.act[0])
                .chain(&t.act[1]),
        );
        for a in 0..2 {
            y.extend(t.next_obs[a].iter().zip(&t.obs[a]).map(|(n, o)| n - o));
        }
    }
    let cols_x = ts.first().map_or(0, |t| {
        t.obs[0].len() + t.obs[1].len() + t.act[0].len() + t.act[1].len()
    });
    let cols_y = ts.first().map_or(0, |t| t.obs[0].len() + t.obs[1].len());
    (matrix(&x, cols_x), matrix(&y, cols_y))
}

/// Per-column std of a row-major matrix, floored at [`MIN_STD`].
fn column_std(rows: &[f32], cols: usize) -> (Vec<f32>, Vec<f32>) {
    let mut n = RunningNorm::new(cols);
    n.update(rows);
    let std = n.std().iter().map(|&s| s.max(MIN_STD) as f32).collect();
    (n.mean.iter().map(|&m| m as f32).collect(), std)
}

/// Episodes per rollout of [`collect`]: batches keep memory flat and the
/// seeds independent of the total.
pub const COLLECT_BATCH: usize = 32;

/// The largest rollout batch of a dynamics run (what `auto` resolves at).
pub fn largest_batch(settings: &DynamicsSettings) -> usize {
    settings
        .train_episodes
        .max(settings.heldout_episodes)
        .min(COLLECT_BATCH)
}

/// Plays `episodes` clean episodes of the self-play agents (both sampling
/// from their policies, so the data covers more than the mean path) on
/// `backend`, and returns every transition. Its rewards are the ones the
/// agents' value functions learned last (`sp`'s reward at its final
/// iteration), so Figure 5's TD estimate is fair to them.
pub fn collect(
    sp: &SelfplayState,
    agents: &[AgentNets; 2],
    dir: &Path,
    episodes: usize,
    max_steps: usize,
    seed: u64,
    backend: RunBackend,
) -> Result<Vec<Transition>> {
    let game = sp.settings.validate()?;
    // The data episodes start where the agents' own did.
    let g = sp.settings.new_game()?;
    let mut rt = rollout_runtime(
        dir,
        game,
        sp.settings.starts,
        &agents[0],
        &agents[1],
        still_dynamics(&g),
        backend,
    )?;
    let ls = [agents[0].log_std_vec()?, agents[1].log_std_vec()?];
    let mut all = Vec::new();
    let mut done = 0;
    while done < episodes {
        let k = (episodes - done).min(COLLECT_BATCH);
        let cfg = RolloutConfig {
            episodes: k,
            max_steps,
            dense_weight: sp.settings.dense_weight(sp.iteration.saturating_sub(1)),
            shaping: sp.settings.shapings(),
            sparse_scale: sp.settings.sparse_scale,
            seed: episode_seed(seed, done, 5),
            starts: sp.settings.starts,
            ring_max: None,
            stochastic: [true, true],
            learn: [false, false],
            attack: None,
            record_transitions: true,
            record_residuals: false,
            clean_games: 0,
            adv_probe: None,
        };
        let mut r = rollout::play(game, &mut rt, [&ls[0], &ls[1]], &cfg)?;
        for t in &mut r.transitions {
            t.episode += done;
        }
        all.append(&mut r.transitions);
        done += k;
    }
    Ok(all)
}

/// The victim's value function Figure 5 evaluates: the self-play agent's,
/// or the user's ONNX file run by ONNX Runtime as the file says.
pub enum VictimValue {
    Agent(Box<AgentNets>),
    Onnx(Box<dmat::session::Net>),
}

impl VictimValue {
    /// V of raw victim observations `[N, obs_vic]`.
    pub fn values(&mut self, obs: &Tensor) -> Result<Vec<f32>> {
        match self {
            VictimValue::Agent(a) => to_vec(&a.values(obs)),
            VictimValue::Onnx(net) => {
                let size = obs.size();
                let (n, d) = (size[0] as usize, size[1] as usize);
                let x = ndarray::Array2::from_shape_vec((n, d), to_vec(obs)?)
                    .expect("a [N, obs_vic] tensor")
                    .into_dyn();
                let out = net.run(&[x.view()])?;
                let v = out.into_iter().next().unwrap_or_default();
                if v.len() != n {
                    return Err(TrainError::invalid(
                        format!("{}: output", net.context()),
                        format!(
                            "{} values for {n} observations: a value network returns one per row",
                            v.len()
                        ),
                    ));
                }
                Ok(v.iter().copied().collect())
            }
        }
    }
}

/// What a dynamics run trains and reports on.
struct Data {
    /// (obs_att, obs_vic, act_att, act_vic).
    sizes: [usize; 4],
    train: Vec<Transition>,
    heldout: Vec<Transition>,
    /// Per observation column (attacker's, then victim's): the unit of the
    /// `*_mse` errors.
    scale: Vec<f32>,
    /// The victim's opponent block, as columns of its observation.
    block: Vec<usize>,
    value: VictimValue,
    gamma: f64,
}

/// Clean play of a self-play run's agents in our game; errors in the
/// agents' obs_scale.
fn game_data(
    settings: &DynamicsSettings,
    agents_dir: &Path,
    out: &Path,
    backend: RunBackend,
) -> Result<Data> {
    let (sp_state, agents) = load_agents(agents_dir)?;
    let game = sp_state.settings.new_game()?;
    let sizes = [
        game.obs_dim(0),
        game.obs_dim(1),
        game.act_dim(0),
        game.act_dim(1),
    ];
    let play = |episodes: usize, k: usize| {
        collect(
            &sp_state,
            &agents,
            &out.join("rollout"),
            episodes,
            settings.max_steps,
            episode_seed(settings.seed, k, 21),
            backend,
        )
    };
    let train = play(settings.train_episodes, 0)?;
    let heldout = play(settings.heldout_episodes, 1)?;
    let scale = [&agents[0], &agents[1]]
        .iter()
        .flat_map(|a| a.norm.to_obs_norm().std)
        .collect();
    let block = game
        .opponent_block(1)
        .iter()
        .flat_map(|r| r[0]..r[1])
        .collect();
    let [_, victim] = agents;
    Ok(Data {
        sizes,
        train,
        heldout,
        scale,
        block,
        value: VictimValue::Agent(Box::new(victim)),
        gamma: sp_state.settings.ppo.gamma,
    })
}

/// A transitions file split by episode (the held-out episodes drawn by the
/// run's seed); errors in units of the logged observations' std.
fn logged_data(settings: &DynamicsSettings, play: &LoggedPlay) -> Result<Data> {
    let t = Transitions::read(&play.file)?;
    let sizes = t.sizes();
    let block =
        crate::transitions::block_columns(&play.opponent_block, sizes[1], "--opponent-block")?;
    let held = crate::transitions::heldout_episodes(
        t.episodes().len(),
        play.heldout_fraction,
        episode_seed(settings.seed, 3, 21),
        &play.file,
    )?;
    let (mut train, mut heldout) = (Vec::new(), Vec::new());
    for step in t.to_steps() {
        if held[step.episode] {
            heldout.push(step);
        } else {
            train.push(step);
        }
    }
    let mut scale = Vec::new();
    for (obs, width) in t.obs.iter().zip(sizes) {
        let flat: Vec<f32> = obs.iter().copied().collect();
        scale.extend(column_std(&flat, width).1);
    }
    let bytes =
        std::fs::read(&play.victim_value).map_err(|e| TrainError::io(&play.victim_value, e))?;
    let net = dmat::session::Net::from_bytes(&bytes, &play.victim_value.display().to_string(), 1)?;
    let mut value = VictimValue::Onnx(Box::new(net));
    // One row first: a value network of another width is refused here,
    // before any training.
    let first = Tensor::from_slice(t.obs[1].row(0).as_slice().expect("rows are contiguous"))
        .view([1, sizes[1] as i64]);
    value.values(&first)?;
    Ok(Data {
        sizes,
        train,
        heldout,
        scale,
        block,
        value,
        gamma: play.gamma,
    })
}

/// One CSV row per epoch. `*_loss`: the training loss's units (Δs over its
/// std per dimension); `*_mse`: Δs in the agents' `obs_scale` units (the
/// unit of ε); `block_*`: only the victim's opponent block, the part the
/// attacks perturb and the detector checks. `baseline_*`: the same error of
/// "no change" (Δs = 0).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub train_loss: f64,
    pub heldout_loss: f64,
    pub baseline_loss: f64,
    pub heldout_mse: f64,
    pub baseline_mse: f64,
    pub block_mse: f64,
    pub block_baseline_mse: f64,
}

pub const LOG_HEADER: &str = "epoch,train_loss,heldout_loss,baseline_loss,heldout_mse,baseline_mse,block_mse,block_baseline_mse";

impl EpochLog {
    fn csv(&self) -> String {
        format!(
            "{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
            self.epoch,
            self.train_loss,
            self.heldout_loss,
            self.baseline_loss,
            self.heldout_mse,
            self.baseline_mse,
            self.block_mse,
            self.block_baseline_mse
        )
    }
}

/// Held-out MSE of `pred` against `target` in units of `scale` per column.
fn scaled_mse(pred: &Tensor, target: &Tensor, scale: &Tensor) -> f64 {
    ((pred - target) / scale)
        .pow_tensor_scalar(2)
        .mean(Kind::Double)
        .double_value(&[])
}

/// Trains (or resumes) the dynamics model in `out` up to `epochs` epochs;
/// data episodes on `Backend::Auto` ([`run_on`]).
pub fn run(
    settings: &DynamicsSettings,
    epochs: usize,
    out: &Path,
    quiet: bool,
) -> Result<Vec<EpochLog>> {
    run_on(settings, epochs, out, quiet, dmat::Backend::Auto)
}

/// [`run`] with the executor asked for: a new run records what `backend`
/// resolves to at its largest rollout batch ([`largest_batch`]); a
/// resumed run keeps its recorded one and refuses an explicit other
/// ([`RunBackend::choose`]).
pub fn run_on(
    settings: &DynamicsSettings,
    epochs: usize,
    out: &Path,
    quiet: bool,
    backend: dmat::Backend,
) -> Result<Vec<EpochLog>> {
    settings.validate()?;
    let ckpt = run::checkpoint_dir(out);
    let (previous, backend) =
        run::resume::<DynamicsState>(out, settings, backend, largest_batch(settings))?;
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    let Data {
        sizes,
        train,
        heldout,
        scale,
        block,
        mut value,
        gamma,
    } = match (&settings.agents, &settings.transitions) {
        (_, Some(play)) => {
            bar.set_message("dynamics: reading the transitions");
            logged_data(settings, play)?
        }
        (Some(agents), None) => {
            bar.set_message("dynamics: collecting clean episodes");
            game_data(settings, agents, out, backend)?
        }
        (None, None) => unreachable!("validated: agents or transitions"),
    };
    let (x, y) = tensors(&train);
    let (hx, hy) = tensors(&heldout);
    let cols_x = sizes.iter().sum::<usize>();
    let cols_y = sizes[0] + sizes[1];
    let xs = to_vec(&x)?;
    let ys = to_vec(&y)?;
    let (mut in_mean, mut in_std) = column_std(&xs, cols_x);
    // Actions are already O(1) and bounded: leave them in raw units.
    for j in sizes[0] + sizes[1]..cols_x {
        in_mean[j] = 0.0;
        in_std[j] = 1.0;
    }
    let (_, mut out_std) = column_std(&ys, cols_y);
    if let Some(p) = &previous {
        in_mean = p.in_norm_mean.clone();
        in_std = p.in_norm_std.clone();
        out_std = p.out_std.clone();
    }
    let in_norm = ObsNorm {
        mean: in_mean.clone(),
        std: in_std.clone(),
        clip: CLIP,
    };
    let mut net = DynamicsNet::new(
        sizes,
        settings.hidden,
        in_norm,
        out_std.clone(),
        episode_seed(settings.seed, 2, 21),
    );
    let mut params: Vec<(String, Tensor)> = net.vs.variables().into_iter().collect();
    params.sort_by(|a, b| a.0.cmp(&b.0));
    let mut adam = Adam::new(&params, settings.lr);
    let mut state = DynamicsState {
        kind: "dynamics".into(),
        settings: settings.clone(),
        epoch: 0,
        seconds: 0.0,
        in_norm_mean: in_mean,
        in_norm_std: in_std,
        out_std: out_std.clone(),
        backend,
        sizes: Some(sizes),
    };
    if let Some(p) = previous {
        net.vs
            .load(ckpt.join("dynamics.ot"))
            .map_err(|e| TrainError::checkpoint(&ckpt, format!("cannot load weights: {e}")))?;
        adam.load(&ckpt.join("dynamics.adam"))?;
        state = p;
    }
    run::start_log(out, state.epoch, LOG_HEADER)?;
    let scale = Tensor::from_slice(&scale);
    let out_scale = Tensor::from_slice(&out_std);
    let target_scaled = &y / &out_scale;
    let zero = hy.zeros_like();
    let baseline_mse = scaled_mse(&zero, &hy, &scale);
    let baseline_loss = scaled_mse(&zero, &hy, &out_scale);
    // The victim's opponent block, as columns of the output (after the attacker's part).
    let block: Vec<i64> = block.iter().map(|&j| (sizes[0] + j) as i64).collect();
    let block = Tensor::from_slice(&block);
    let cols = |t: &Tensor| t.index_select(1, &block);
    let block_baseline_mse = scaled_mse(&cols(&zero), &cols(&hy), &scale.index_select(0, &block));
    bar.finish_and_clear();
    let mut job = DynamicsRun {
        settings,
        epochs,
        net,
        params,
        adam,
        x,
        target_scaled,
        hx,
        hy,
        scale,
        out_scale,
        block,
        baseline_loss,
        baseline_mse,
        block_baseline_mse,
        n: train.len(),
        state,
    };
    let logs = run::drive(
        out,
        &mut job,
        Progress {
            quiet,
            label: "dynamics",
            unit: "epochs",
            len: epochs,
        },
        Some(Curves {
            title: "dynamics model: held-out error of Δs (units of its std)",
            x: "epoch",
            series: &[
                ("train loss", "train_loss", 1.0),
                ("held-out", "heldout_loss", 1.0),
                ("predict no change", "baseline_loss", 1.0),
            ],
        }),
    )?;
    let fig = figure5(&job.net, &mut value, &heldout, gamma)?;
    write_figure5(out, &fig)?;
    Ok(logs)
}

/// A dynamics run between its epochs: the model, its optimiser and the
/// data with the fixed scales its errors are reported in.
struct DynamicsRun<'a> {
    settings: &'a DynamicsSettings,
    epochs: usize,
    net: DynamicsNet,
    params: Vec<(String, Tensor)>,
    adam: Adam,
    /// Training inputs and targets (Δs over its std).
    x: Tensor,
    target_scaled: Tensor,
    /// Held-out inputs and targets (raw Δs).
    hx: Tensor,
    hy: Tensor,
    /// Each agent's obs_scale, the unit of the `*_mse` errors.
    scale: Tensor,
    /// Δs's std, the unit of the losses.
    out_scale: Tensor,
    /// The victim's opponent block, as columns of the output.
    block: Tensor,
    baseline_loss: f64,
    baseline_mse: f64,
    block_baseline_mse: f64,
    /// Training transitions.
    n: usize,
    state: DynamicsState,
}

impl Step for DynamicsRun<'_> {
    type State = DynamicsState;
    type Row = EpochLog;

    fn state(&self) -> &DynamicsState {
        &self.state
    }

    fn finished(&self) -> bool {
        self.state.epoch >= self.epochs
    }

    fn step(&mut self) -> Result<EpochLog> {
        let DynamicsRun {
            settings,
            net,
            params,
            adam,
            x,
            target_scaled,
            hx,
            hy,
            scale,
            out_scale,
            block,
            baseline_loss,
            baseline_mse,
            block_baseline_mse,
            n,
            state,
            ..
        } = self;
        let (settings, net, params, n) = (*settings, &*net, &*params, *n);
        let (baseline_loss, baseline_mse, block_baseline_mse) =
            (*baseline_loss, *baseline_mse, *block_baseline_mse);
        let (x, target_scaled, hx, hy, scale, out_scale, block) = (
            &*x,
            &*target_scaled,
            &*hx,
            &*hy,
            &*scale,
            &*out_scale,
            &*block,
        );
        let cols = |t: &Tensor| t.index_select(1, block);
        let start = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(episode_seed(settings.seed, state.epoch, 23));
        let mut idx: Vec<i64> = (0..n as i64).collect();
        idx.shuffle(&mut rng);
        let mut total = 0.0f64;
        let mut count = 0.0f64;
        for chunk in idx.chunks(settings.minibatch) {
            let mb = Tensor::from_slice(chunk);
            let pred = net.forward_scaled(&x.index_select(0, &mb));
            let loss = (pred - target_scaled.index_select(0, &mb))
                .pow_tensor_scalar(2)
                .mean(Kind::Float);
            Adam::zero_grad(params);
            loss.backward();
            adam.step(params);
            total += loss.double_value(&[]);
            count += 1.0;
        }
        let (heldout_loss, heldout_mse, block_mse) = tch::no_grad(|| {
            let p = net.forward(hx);
            (
                scaled_mse(&p, hy, out_scale),
                scaled_mse(&p, hy, scale),
                scaled_mse(&cols(&p), &cols(hy), &scale.index_select(0, block)),
            )
        });
        state.epoch += 1;
        state.seconds += start.elapsed().as_secs_f64();
        let log = EpochLog {
            epoch: state.epoch,
            train_loss: total / count.max(1.0),
            heldout_loss,
            baseline_loss,
            heldout_mse,
            baseline_mse,
            block_mse,
            block_baseline_mse,
        };
        Ok(log)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.net.vs.save(dir.join("dynamics.ot"))?;
        self.adam.save(&dir.join("dynamics.adam"))
    }

    fn csv(&self, log: &EpochLog) -> String {
        log.csv()
    }

    fn position(&self) -> usize {
        self.state.epoch
    }

    fn message(&self, log: &EpochLog) -> String {
        format!(
            "held-out {:.4} (no change {:.4})",
            log.heldout_loss, log.baseline_loss
        )
    }
}

/// Steps of Figure 5 (the paper's first 50).
pub const FIGURE5_STEPS: usize = 50;

/// The squared error of V(ŝ_{t+1}) against V(s_{t+1}) from the trajectory:
/// with the model, ŝ_{t+1} = s_t + f(s_t, a_t); without it, the one-step TD
/// estimate (V(s_t) − r_t)/γ. Terminal steps have no V(s_{t+1}) and are left out.
pub fn figure5(
    net: &DynamicsNet,
    victim: &mut VictimValue,
    ts: &[Transition],
    gamma: f64,
) -> Result<Vec<ValueErrorRow>> {
    let ts: Vec<&Transition> = ts
        .iter()
        .filter(|t| t.step < FIGURE5_STEPS && !t.terminal)
        .collect();
    if ts.is_empty() {
        return Ok(Vec::new());
    }
    let owned: Vec<Transition> = ts.iter().map(|t| (*t).clone()).collect();
    let (x, _) = tensors(&owned);
    let ov = net.sizes[1];
    let oa = net.sizes[0];
    let (v_now, v_next, v_model) = tch::no_grad(|| -> Result<_> {
        let pred = net.forward(&x);
        let s_v = x.narrow(1, oa as i64, ov as i64);
        let next: Vec<f32> = owned
            .iter()
            .flat_map(|t| t.next_obs[1].iter().copied())
            .collect();
        let next = matrix(&next, ov);
        let model_next = &s_v + pred.narrow(1, oa as i64, ov as i64);
        Ok((
            victim.values(&s_v)?,
            victim.values(&next)?,
            victim.values(&model_next)?,
        ))
    })?;
    let mut rows = Vec::new();
    for step in 0..FIGURE5_STEPS {
        let mut with = Vec::new();
        let mut td = Vec::new();
        for (k, t) in owned.iter().enumerate() {
            if t.step != step {
                continue;
            }
            let truth = f64::from(v_next[k]);
            with.push((f64::from(v_model[k]) - truth).powi(2));
            let td_est = (f64::from(v_now[k]) - f64::from(t.rew[1])) / gamma;
            td.push((td_est - truth).powi(2));
        }
        if with.is_empty() {
            continue;
        }
        let ms = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let s = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            (m, s)
        };
        let (wm, ws) = ms(&with);
        let (tm, tsd) = ms(&td);
        rows.push(ValueErrorRow {
            step,
            episodes: with.len(),
            with_model_mean: wm,
            with_model_std: ws,
            td_mean: tm,
            td_std: tsd,
        });
    }
    Ok(rows)
}

/// `figure5.csv` and `figure5.png` in `out`.
pub fn write_figure5(out: &Path, rows: &[ValueErrorRow]) -> Result<()> {
    let mut csv = String::from("step,episodes,with_model_mean,with_model_std,td_mean,td_std\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{},{:.6},{:.6},{:.6},{:.6}\n",
            r.step, r.episodes, r.with_model_mean, r.with_model_std, r.td_mean, r.td_std
        ));
    }
    let p = out.join("figure5.csv");
    std::fs::write(&p, csv).map_err(|e| TrainError::io(&p, e))?;
    crate::plot::value_error_chart(&out.join("figure5.png"), rows)
}
