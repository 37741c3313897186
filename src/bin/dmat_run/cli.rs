//! Command line.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// Evaluate the robustness of two-agent policies: play victim bundles
/// against their attackers in a dmat game, under observation attacks.
#[derive(Debug, Parser)]
#[command(name = "dmat-run", version)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Win, tie and loss rates of each victim under each attack (the
    /// paper's Table 1): Markdown on stdout, CSV, JSON and a PNG in --out.
    Table(TableArgs),
    /// Environment steps per second of clean play and under each attack
    /// (every victim, both agents' networks, the attack and the physics;
    /// one runtime open per thread included): Markdown on stdout, bench.csv
    /// in --out. Takes the same options as `table`; use a small --episodes.
    Bench(TableArgs),
}

#[derive(Debug, Args)]
#[command(args_override_self = true)]
pub struct TableArgs {
    /// The game: sumo-ants, sumo-humans, you-shall-not-pass, kick-and-defend.
    #[arg(long)]
    pub game: String,
    /// Victim bundle folders, comma-separated. Each victim (agent 1) plays
    /// against its own bundle's attacker (agent 0).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub victims: Vec<PathBuf>,
    /// Writes a synthetic bundle sized for the game (random networks) into
    /// this folder and evaluates it as one more victim: for trying the
    /// pipeline before trained bundles exist.
    #[arg(long, value_name = "DIR")]
    pub synthetic_bundles: Option<PathBuf>,
    /// Attacks, comma-separated: clean, random, mad, rs, rs+mad, vdiff, fla.
    /// Clean play is always evaluated (it is the reference of the differences).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "clean,random,mad,rs,rs+mad,vdiff,fla"
    )]
    pub attacks: Vec<String>,
    /// Episodes per victim and attack (the same seeded episodes for every attack).
    #[arg(long, default_value_t = 500)]
    pub episodes: usize,
    /// Attack budget ε, in units of the victim's obs_scale (l∞ ball).
    #[arg(long, default_value_t = 1.5, allow_hyphen_values = true)]
    pub eps: f32,
    /// PGD steps K of the gradient attacks.
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    /// Horizon h of `fla`; default: each bundle's trained horizon (1 if it names none).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Base seed: episode k starts from a seed derived from it and k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder for table.csv, table.json, table.md and table.png.
    #[arg(long, default_value = "target/dmat-run")]
    pub out: PathBuf,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}
