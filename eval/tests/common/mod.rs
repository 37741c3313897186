//! Helpers shared by the `dmat-run` end-to-end tests: bundles with
//! scripted policies, and running the binary.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use dmat::bundle::manifest::{Manifest, NetworkId, NetworkSpec};
use dmat::onnx::mlp::{self, Activation, Linear, Mlp};
use dmat::synth::{SynthSpec, write_bundle};
use dmat_games::{Game, GameId};

/// A scripted policy, written as a one-layer network.
#[derive(Clone, Copy)]
pub enum Policy {
    /// All weights and biases zero: the action is always 0 (the agent never moves).
    Still,
    /// Weights only on the victim's opponent block: its action is a
    /// function of what it sees of the opponent, and of nothing else.
    BlockDriven,
    /// The synthetic bundle's random network.
    Random,
}

fn linear_policy(obs: usize, act: usize, weight: impl Fn(usize, usize) -> f32) -> Mlp {
    Mlp {
        norm: None,
        layers: vec![Linear {
            in_dim: obs,
            out_dim: act,
            weight: (0..act * obs).map(|k| weight(k / obs, k % obs)).collect(),
            bias: vec![0.0; act],
        }],
        hidden_activation: Activation::Tanh,
        output_activation: Activation::Tanh,
    }
}

/// The synthetic bundle's spec sized for `id`'s game, networks from `seed`.
pub fn spec(id: GameId, seed: u64) -> SynthSpec {
    let game = Game::new(id).unwrap();
    SynthSpec {
        obs_att: game.obs_dim(0),
        obs_vic: game.obs_dim(1),
        act_att: game.act_dim(0),
        act_vic: game.act_dim(1),
        hidden: 16,
        dyn_hidden: 16,
        block: game.opponent_block(1),
        self_block: Some(game.attacker_self_block(1)),
        with_rs_q: true,
        seed,
    }
}

/// A bundle for `id` in `dir`: the synthetic bundle's networks sized for the
/// game, with the attacker's and victim's policies replaced as asked.
pub fn bundle(dir: &Path, id: GameId, attacker: Policy, victim: Policy) -> PathBuf {
    let game = Game::new(id).unwrap();
    let spec = spec(id, 3);
    let mut m: Manifest = write_bundle(dir, &spec).unwrap().manifest;
    let block: Vec<usize> = m.opponent_indices();
    for (net_id, agent, policy) in [
        (NetworkId::AttackerPolicy, 0, attacker),
        (NetworkId::VictimPolicy, 1, victim),
    ] {
        let (obs, act) = (game.obs_dim(agent), game.act_dim(agent));
        let net = match policy {
            Policy::Random => continue,
            Policy::Still => linear_policy(obs, act, |_, _| 0.0),
            Policy::BlockDriven => {
                linear_policy(obs, act, |o, i| match block.iter().position(|&b| b == i) {
                    Some(k) => {
                        if (o + k) % 2 == 0 {
                            2.0
                        } else {
                            -2.0
                        }
                    }
                    None => 0.0,
                })
            }
        };
        let file = format!("{}.onnx", net_id.name());
        let entry: NetworkSpec =
            NetworkSpec::write_model(dir, &file, &mlp::policy_model(&net)).unwrap();
        m.networks.set(net_id, Some(entry));
    }
    m.game = id.name().into();
    m.write(dir).unwrap();
    dir.to_path_buf()
}

pub fn run(args: &[&str]) -> Output {
    run_env(args, &[])
}

/// The subcommands that play episodes (and so take `--actions`).
const PLAYING: [&str; 6] = ["table", "bench", "ablate", "detect", "trace", "results"];

/// Runs dmat-run. The end-to-end tests were written for deterministic
/// mean play (scripted policies whose outcome the rules fix), so a playing
/// subcommand given no `--actions` gets `--actions mean`; sampled play
/// (`dmat-run`'s default) has tests of its own that say so.
pub fn run_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut args: Vec<&str> = args.to_vec();
    if args.iter().any(|a| PLAYING.contains(a)) && !args.iter().any(|a| a.starts_with("--actions"))
    {
        args.extend(["--actions", "mean"]);
    }
    Command::new(env!("CARGO_BIN_EXE_dmat-run"))
        .args(&args)
        .envs(env.iter().copied())
        .output()
        .expect("dmat-run starts")
}

/// Runs dmat-run, asserting success; returns stdout.
pub fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert!(
        o.status.success(),
        "dmat-run {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs `dmat-run table` on `victims` (asserting success), writing its
/// table.csv, table.json and table.md into `out`.
pub fn table(
    game: GameId,
    victims: &[&Path],
    attacks: &str,
    episodes: usize,
    extra: &[&str],
    out: &Path,
) {
    let victims: Vec<String> = victims.iter().map(|p| p.display().to_string()).collect();
    let (victims, episodes) = (victims.join(","), episodes.to_string());
    let mut args = vec![
        "table",
        "--game",
        game.name(),
        "--victims",
        &victims,
        "--attacks",
        attacks,
        "--episodes",
        &episodes,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&args);
}

/// Runs dmat-run expecting exit code 2 with `needle` in the message, and
/// nothing written into `out` (no table, no file at all).
pub fn refused(args: &[&str], out: &Path, needle: &str) {
    let o = run(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(
        err.contains(needle),
        "{args:?}: expected `{needle}` in: {err}"
    );
    let written = std::fs::read_dir(out).map(|d| d.count()).unwrap_or(0);
    assert_eq!(written, 0, "{args:?} wrote into {}", out.display());
}

/// A `results` collection of Sumo Ants bundles: the victim that sees only
/// the opponent (ppo, dmat-h0), the synthetic random network (selfplay,
/// dmat-h1) and a still victim (sappo).
pub fn collection(dir: &Path) {
    for (name, victim) in [
        ("selfplay", Policy::Random),
        ("ppo", Policy::BlockDriven),
        ("sappo", Policy::Still),
        ("dmat-h0", Policy::BlockDriven),
        ("dmat-h1", Policy::Random),
    ] {
        bundle(&dir.join(name), GameId::SumoAnts, Policy::Random, victim);
    }
}
