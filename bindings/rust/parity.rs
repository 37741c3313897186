//! The Rust side of the parity check: reads what `bindings/c/parity` printed
//! (its inputs, and the settings of each perturbation), makes the same calls
//! through the Rust API (`dmat::Runtime`) and prints the same lines, so that
//! `scripts/test_bindings.sh` can compare C (and through it Python) with Rust
//! text for text. Floats are printed as C's `%a` prints them.
//!
//! The root crate's example `parity` (`cargo build --example parity`):
//!
//!   parity BUNDLE_DIR C_OUTPUT_FILE

use std::collections::HashMap;
use std::path::Path;

use dmat::{
    Agent, AttackConfig, AttackKind, CheckConfig, FlaReading, Previous, Runtime, RuntimeOptions,
    Start,
};
use ndarray::Array2;

/// A float as C's printf("%a", (double)x) writes it.
fn hex(x: f32) -> String {
    let bits = (x as f64).to_bits();
    let sign = if bits >> 63 == 1 { "-" } else { "" };
    if x == 0.0 {
        return format!("{sign}0x0p+0");
    }
    let exp = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let mantissa = bits & ((1u64 << 52) - 1);
    let digits = format!("{mantissa:013x}");
    let digits = digits.trim_end_matches('0');
    let dot = if digits.is_empty() { "" } else { "." };
    let esign = if exp >= 0 { "+" } else { "" };
    format!("{sign}0x1{dot}{digits}p{esign}{exp}")
}

fn parse_hex(s: &str) -> f32 {
    let (neg, s) = s.strip_prefix('-').map_or((false, s), |r| (true, r));
    let s = s.strip_prefix("0x").expect("hex float");
    let (mant, exp) = s.split_once('p').expect("hex float exponent");
    let (int, frac) = mant.split_once('.').unwrap_or((mant, ""));
    let mut v = u64::from_str_radix(int, 16).unwrap() as f64;
    for (i, c) in frac.chars().enumerate() {
        v += c.to_digit(16).unwrap() as f64 / 16f64.powi(i as i32 + 1);
    }
    let v = v * 2f64.powi(exp.parse::<i32>().unwrap());
    (if neg { -v } else { v }) as f32
}

fn line(head: &str, values: impl IntoIterator<Item = f32>) {
    let v: Vec<String> = values.into_iter().map(hex).collect();
    println!("{head} : {}", v.join(" "));
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        return Err("usage: parity_rust BUNDLE_DIR C_OUTPUT_FILE".into());
    }
    let c_output = std::fs::read_to_string(&args[2])?;
    let mut rt = Runtime::open(Path::new(&args[1]), &RuntimeOptions::default())?;
    let mut inputs: HashMap<String, Array2<f32>> = HashMap::new();
    for l in c_output.lines() {
        let (head, values) = l.split_once(" : ").ok_or("a line without ' : '")?;
        let h: Vec<&str> = head.split_whitespace().collect();
        match h[0] {
            "input" => {
                let vals: Vec<f32> = values.split_whitespace().map(parse_hex).collect();
                let (r, c): (usize, usize) = (h[2].parse()?, h[3].parse()?);
                let a = Array2::from_shape_vec((r, c), vals)?;
                line(head, a.iter().copied());
                inputs.insert(h[1].to_string(), a);
            }
            "act" | "value" => {
                let (agent, x) = match h[1] {
                    "attacker" => (Agent::Attacker, &inputs["obs_att"]),
                    _ => (Agent::Victim, &inputs["obs_vic"]),
                };
                if h[0] == "act" {
                    line(head, rt.act(agent, x.view())?.iter().copied());
                } else {
                    line(head, rt.value(agent, x.view())?);
                }
            }
            "perturb" => {
                let step = parse_hex(h[4]);
                let cfg = AttackConfig {
                    kind: h[1].parse::<AttackKind>()?,
                    eps: parse_hex(h[2]),
                    steps: h[3].parse()?,
                    step_size: if step > 0.0 { Some(step) } else { None },
                    horizon: h[5].parse()?,
                    start: match h[6] {
                        "auto" => Start::Auto,
                        "zero" => Start::Zero,
                        _ => Start::Random,
                    },
                    seed: h[7].parse()?,
                    mad_weight: parse_hex(h[8]),
                    reading: h[9].parse::<FlaReading>()?,
                };
                let p = rt.perturb(inputs["obs_att"].view(), inputs["obs_vic"].view(), &cfg)?;
                line(head, p.obs_vic.iter().copied());
            }
            _ => {} // layout, version and check lines: not inputs
        }
    }
    // The check, with the settings bindings/c/parity.c uses.
    let (poa, pov) = (&inputs["prev_obs_att"], &inputs["prev_obs_vic"]);
    let paa = rt.act(Agent::Attacker, poa.view())?;
    let pav = rt.act(Agent::Victim, pov.view())?;
    let cfg = CheckConfig {
        fla: AttackConfig {
            steps: 3,
            horizon: 2,
            ..AttackConfig::new(AttackKind::Fla)
        },
        mad: AttackConfig {
            steps: 3,
            seed: 5,
            ..AttackConfig::new(AttackKind::Mad)
        },
        filter: true,
    };
    let prev = Previous {
        obs_att: poa.view(),
        obs_vic: pov.view(),
        act_att: paa.view(),
        act_vic: pav.view(),
    };
    let rep = rt.check(
        inputs["obs_att"].view(),
        inputs["obs_vic"].view(),
        Some(prev),
        &cfg,
    )?;
    let n = rep.fla_drop.len();
    line("check fla_drop", rep.fla_drop.iter().copied());
    line("check mad_deviation", rep.mad_deviation.iter().copied());
    let residual = rep.residual.ok_or("no residual")?;
    line("check residual", residual);
    line("check has_residual", vec![1.0; n]);
    let flagged = rep.flagged.ok_or("no flags")?;
    line(
        "check flagged",
        flagged.iter().map(|&f| if f { 1.0 } else { 0.0 }),
    );
    let filtered = rep.filtered_obs_vic.ok_or("no filtered observation")?;
    line("check filtered", filtered.iter().copied());
    // The same check with fla read for its consequences: its drop only.
    let cfg = CheckConfig {
        fla: AttackConfig {
            reading: FlaReading::Consequence,
            ..cfg.fla
        },
        filter: false,
        ..cfg
    };
    let rep = rt.check(
        inputs["obs_att"].view(),
        inputs["obs_vic"].view(),
        None,
        &cfg,
    )?;
    line("check fla_drop_consequence", rep.fla_drop.iter().copied());
    Ok(())
}
