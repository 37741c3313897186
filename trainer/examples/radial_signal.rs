//! How much RADIAL-PPO's adversarial term can change a PPO update: on one
//! batch of the victim's own play (16 episodes, as a hardening iteration
//! plays them), per ε, the interval bounds of the policy mean against the
//! action noise, the share of samples whose worst-case term depends on the
//! parameters at all, and the angle between its gradient and PPO's.
//!
//! Adam normalises each parameter's step by its own gradient scale, so a
//! term whose gradient points along PPO's does not change the update,
//! whatever κ multiplies it: the update of PPO + κ·radial is then PPO's.
//!
//! ```sh
//! # the start of every hardening run, on seed 3's first batch; then the end of radial-s3
//! cargo run --release -p dmat-trainer --example radial_signal -- runs/sumo-ants/selfplay 3 0.075,1.5
//! cargo run --release -p dmat-trainer --example radial_signal -- runs/sumo-ants/radial-s3 3 1.5
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use tch::{Kind, Tensor};

use dmat_games::{Game, episode_seed};
use dmat_trainer::backend::RunBackend;
use dmat_trainer::harden::{far_bound, load_pair, mean_bounds, opponent_unit, radial_loss};
use dmat_trainer::ppo::{self, Minibatch, PpoConfig};
use dmat_trainer::rollout::{self, RolloutConfig, Shaping, rollout_runtime, still_dynamics};

/// The policy's gradient of `loss` (the log-std is not a policy-mean parameter here).
fn grad(params: &[(String, Tensor)], loss: &Tensor) -> Tensor {
    for (_, p) in params {
        let mut g = p.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    loss.backward();
    Tensor::cat(
        &params
            .iter()
            .map(|(_, p)| {
                let g = p.grad();
                if g.defined() {
                    g.flatten(0, -1).copy()
                } else {
                    p.zeros_like().flatten(0, -1)
                }
            })
            .collect::<Vec<_>>(),
        0,
    )
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: radial_signal RUN SEED EPS,EPS,...";
    let run = PathBuf::from(args.next().context(usage)?);
    let seed: u64 = args.next().context(usage)?.parse().context("SEED")?;
    let eps: Vec<f64> = args
        .next()
        .unwrap_or_else(|| "0.075,1.5".into())
        .split(',')
        .map(|e| e.parse().context("an ε"))
        .collect::<Result<_>>()?;
    let pair = load_pair(&run)?;
    let game = Game::new(pair.game)?.with_starts(pair.starts());
    let dir = tempfile::tempdir()?;
    let mut rt = rollout_runtime(
        dir.path(),
        pair.game,
        pair.starts(),
        &pair.attacker,
        &pair.victim,
        still_dynamics(&game),
        RunBackend::Native,
    )?;
    let cfg = RolloutConfig {
        episodes: 16,
        max_steps: dmat_games::MAX_STEPS,
        dense_weight: 0.0,
        shaping: [Shaping::GAME; 2],
        sparse_scale: 0.01,
        seed: episode_seed(episode_seed(seed, 0, 31), 0, 3),
        starts: pair.starts(),
        ring_max: None,
        stochastic: [false, true],
        learn: [false, true],
        attack: None,
        record_transitions: false,
        record_residuals: false,
        clean_games: 0,
        adv_probe: None,
    };
    let ls = [pair.attacker.log_std_vec()?, pair.victim.log_std_vec()?];
    let r = rollout::play(pair.game, &mut rt, [&ls[0], &ls[1]], &cfg)?;
    let ppo_cfg = PpoConfig::default();
    let b = ppo::batch(&pair.victim, &r.segments[1], &ppo_cfg)?;
    let adv = (&b.adv - b.adv.mean(Kind::Float)) / (b.adv.std(true) + 1e-8);
    let mb = Minibatch {
        obs: b.obs.shallow_clone(),
        act: b.act.shallow_clone(),
        adv,
        old_logp: b.old_logp.shallow_clone(),
        adv_obs: None,
    };
    let victim = &pair.victim;
    let params: Vec<(String, Tensor)> = victim
        .named_parameters()
        .into_iter()
        .filter(|(n, _)| n.starts_with("policy"))
        .collect();
    let logp = victim.log_prob(&mb.obs, &mb.act);
    let g_ppo = grad(
        &params,
        &ppo::clipped_surrogate(&logp, &mb.old_logp, &mb.adv, ppo_cfg.clip),
    );
    let sigma = victim.log_std.exp();
    let unit = opponent_unit(victim, &game);
    println!(
        "{}: {} samples of seed {seed}'s first batch; σ mean {:.3}",
        run.display(),
        b.len,
        sigma.mean(Kind::Float).double_value(&[])
    );
    println!(
        "| ε | bound width / σ (median) | A < 0: action outside the bounds | A ≥ 0: far-bound ratio > 1e-6 | ‖g radial‖ / ‖g PPO‖ | cos(g radial, g PPO) |"
    );
    println!("|---:|---:|---:|---:|---:|---:|");
    for &e in &eps {
        let radius = &unit * e;
        let (lo, hi) = tch::no_grad(|| mean_bounds(victim, &mb.obs, &radius));
        let width = ((&hi - &lo) / &sigma).median().double_value(&[]);
        let neg = mb.adv.lt(0.0);
        let outside = mb
            .act
            .lt_tensor(&lo)
            .logical_or(&mb.act.gt_tensor(&hi))
            .any_dim(1, false);
        let count = |t: &Tensor| t.sum(Kind::Int64).int64_value(&[]);
        let frac =
            |m: &Tensor, of: &Tensor| format!("{} of {}", count(&m.logical_and(of)), count(of));
        let far = far_bound(&lo, &hi, &mb.act);
        let far_ratio = (dmat_trainer::agent::gaussian_log_prob(&far, &victim.log_std, &mb.act)
            - &mb.old_logp)
            .exp();
        let g_rad = grad(&params, &radial_loss(victim, &mb, &radius, ppo_cfg.clip));
        let (n_r, n_p) = (
            g_rad.norm().double_value(&[]),
            g_ppo.norm().double_value(&[]),
        );
        let cos = if n_r > 0.0 {
            format!(
                "{:.3}",
                (&g_rad * &g_ppo).sum(Kind::Double).double_value(&[]) / (n_r * n_p)
            )
        } else {
            "– (no gradient)".into()
        };
        println!(
            "| {e} | {width:.1} | {} | {} | {:.3} | {cos} |",
            frac(&outside, &neg),
            frac(&far_ratio.gt(1e-6), &neg.logical_not()),
            n_r / n_p
        );
    }
    Ok(())
}
