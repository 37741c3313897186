//! The main job until `dmat-run` exists: generate the synthetic test bundle,
//! open it, and show what the runtime computes for one batch — actions,
//! each attack's perturbation of the victim's opponent block, and a check.
//!
//! `cargo run --release --example demo [-- <bundle-dir>]`

use anyhow::{Context, Result};
use dmat::synth::{SynthSpec, write_bundle};
use dmat::{Agent, AttackConfig, AttackKind, CheckConfig, Previous, Runtime, RuntimeOptions};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn fmt_row(v: impl IntoIterator<Item = f32>) -> String {
    let parts: Vec<String> = v.into_iter().map(|x| format!("{x:+.3}")).collect();
    format!("[{}]", parts.join(" "))
}

fn main() -> Result<()> {
    let dir = match std::env::args().nth(1) {
        Some(d) => std::path::PathBuf::from(d),
        None => std::env::temp_dir().join("dmat-demo-bundle"),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let spec = SynthSpec::realistic(1);
    write_bundle(&dir, &spec).context("writing the synthetic bundle")?;
    let mut rt = Runtime::open(&dir, &RuntimeOptions::default()).context("opening the bundle")?;
    let info = rt.info().clone();
    println!("bundle {} (synthetic, seed 1)", dir.display());
    println!(
        "  attacker obs {} act {}; victim obs {} act {}; opponent block {} entries {:?}…; rs_q {}",
        info.obs_att,
        info.act_att,
        info.obs_vic,
        info.act_vic,
        info.opponent_block.len(),
        &info.opponent_block[..4],
        info.has_rs_q
    );

    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let n = 2;
    let mut obs = |d: usize| Array2::from_shape_fn((n, d), |_| rng.random_range(-1.0f32..1.0));
    let (oa, ov) = (obs(info.obs_att), obs(info.obs_vic));
    let act_a = rt.act(Agent::Attacker, oa.view())?;
    let act_v = rt.act(Agent::Victim, ov.view())?;
    println!("\nactions (batch of {n}, sample 0)");
    println!("  attacker {}", fmt_row(act_a.row(0).iter().copied()));
    println!("  victim   {}", fmt_row(act_v.row(0).iter().copied()));
    println!(
        "  values   attacker {:+.4}  victim {:+.4}",
        rt.value(Agent::Attacker, oa.view())?[0],
        rt.value(Agent::Victim, ov.view())?[0]
    );

    println!(
        "\nattacks (ε 1.5 in obs_scale units, 5 PGD steps; δ on the first 6 block entries of sample 0)"
    );
    println!("  {:<8} {:>12} {:>12}  δ", "attack", "J(0)", "J(δ)");
    for kind in AttackKind::ALL {
        let cfg = AttackConfig {
            seed: 3,
            ..AttackConfig::new(kind)
        };
        let p = rt.perturb(oa.view(), ov.view(), &cfg)?;
        let j0 = p
            .objective_at_zero
            .first()
            .map_or("-".into(), |v| format!("{v:+.4}"));
        let j1 = p
            .objective
            .first()
            .map_or("-".into(), |v| format!("{v:+.4}"));
        println!(
            "  {:<8} {:>12} {:>12}  {}",
            kind.name(),
            j0,
            j1,
            fmt_row(p.delta.row(0).iter().take(6).copied())
        );
    }

    let (na, nv) = rt.predict(oa.view(), ov.view(), act_a.view(), act_v.view())?;
    let fla = rt.perturb(na.view(), nv.view(), &AttackConfig::default())?;
    let prev = Previous {
        obs_att: oa.view(),
        obs_vic: ov.view(),
        act_att: act_a.view(),
        act_vic: act_v.view(),
    };
    println!(
        "\ncheck of the next step: sample 0 as the dynamics model predicts it, sample 1 under fla(1)"
    );
    let mut observed = nv.clone();
    observed.row_mut(1).assign(&fla.obs_vic.row(1));
    let rep = rt.check(
        na.view(),
        observed.view(),
        Some(prev),
        &CheckConfig::default(),
    )?;
    let thr = rt.bundle().manifest.detector.residual_threshold;
    for s in 0..n {
        println!(
            "  sample {s}: fla drop {:.4}, MAD action deviation {:.4}, residual {:.3} (threshold {thr}) flagged {}",
            rep.fla_drop[s],
            rep.mad_deviation[s],
            rep.residual.as_ref().map_or(0.0, |r| r[s]),
            rep.flagged.as_ref().is_some_and(|f| f[s]),
        );
    }
    Ok(())
}
