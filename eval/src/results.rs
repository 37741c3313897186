//! The `results` command: from one folder of trained bundles, everything a
//! published robustness table needs, measured in one go and written as
//! `RESULTS.md` with its pictures and raw numbers under `results/`:
//! competence of the clean pair (the contest and each agent against a
//! do-nothing opponent), Table 1 and Table 2 as means over each method's
//! training seeds (one set of episodes, so the two tables agree cell for
//! cell, and every seed plays the same episodes), the paper's claims
//! decided on those means against their spread, the dynamics-residual
//! detector, attack strength over ε, a control victim that ignores the
//! opponent (every attack must leave its outcomes unchanged), and each
//! bundle's training cost and sha256. Table cells are kept under
//! `results/cells/`, so a stopped regeneration resumes.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use dmat::bundle::Bundle;
use dmat::bundle::manifest::{NetworkId, NetworkSpec, sha256_hex};
use dmat::onnx::mlp::{policy_model, read_mlp, value_model};
use dmat_games::GameId;

use crate::cells;
use crate::chart;
use crate::claims::{self, PAPER_ATTACKS, Sight};
use crate::cli::{ResultsArgs, TableArgs, TraceArgs};
use crate::detect::{detect_markdown, detect_rows};
use crate::report::{self, Row, pct};
use crate::seed_tables::{measured, seeds_tables, table1, table2};
use crate::seeds::{seed_folders, spread};
use crate::setup::{self, BLIND, Plan, usage};

/// A folder of bundles: per method name, its seed bundles `<name>-s<k>`,
/// or the one bundle `<name>`.
struct Collection<'a> {
    dir: &'a Path,
    /// The names of the folder's sub-folders.
    entries: Vec<String>,
}

impl<'a> Collection<'a> {
    fn open(dir: &'a Path) -> Result<Self> {
        let read =
            std::fs::read_dir(dir).map_err(|e| usage(format!("--dir {}: {e}", dir.display())))?;
        let mut entries = Vec::new();
        for e in read {
            let e = e.with_context(|| format!("reading {}", dir.display()))?;
            if e.path().is_dir() {
                entries.push(e.file_name().to_string_lossy().into_owned());
            }
        }
        entries.sort();
        Ok(Collection { dir, entries })
    }

    /// The bundle folder names of method `name`, seeds in order.
    fn seeds(&self, name: &str) -> Result<Vec<String>> {
        let s = seed_folders(name, &self.entries);
        if s.is_empty() {
            return Err(usage(format!(
                "no bundle for `{name}` in {}: neither {name}-s<k> folders nor {name}",
                self.dir.display()
            )));
        }
        Ok(s)
    }

    fn bundle(&self, label: &str) -> PathBuf {
        self.dir.join(label)
    }
}

fn table_args(args: &ResultsArgs, victims: Vec<PathBuf>, out: PathBuf) -> TableArgs {
    TableArgs {
        game: args.game.clone(),
        victims,
        synthetic_bundles: None,
        attacks: args.attacks.clone(),
        episodes: args.episodes,
        budget: args.budget,
        horizon: Some(args.fla_horizon),
        seed: args.seed,
        out,
        threads: args.threads,
        still: None,
        play: args.play.clone(),
        backend: args.backend,
    }
}

/// The unique names of the tables' methods, reference first.
fn method_names(args: &ResultsArgs) -> Vec<String> {
    let mut names = vec![args.reference.clone()];
    for n in args.table1.iter().chain(&args.table2) {
        if !names.contains(n) {
            names.push(n.clone());
        }
    }
    names
}

/// Every check of the command line, before any bundle is opened.
fn check(args: &ResultsArgs) -> Result<()> {
    if args.table1.is_empty() || args.table2.is_empty() {
        return Err(usage("--table1 and --table2 each need at least one victim"));
    }
    for e in &args.sweep_eps {
        if !e.is_finite() || *e < 0.0 {
            return Err(usage(format!(
                "--sweep-eps must hold finite numbers >= 0, got {e}"
            )));
        }
    }
    if args.sweep_episodes == 0 {
        return Err(usage("--sweep-episodes must be at least 1"));
    }
    let names = method_names(args);
    for n in args
        .detect
        .iter()
        .chain(std::iter::once(&args.sweep_victim))
    {
        if !names.contains(n) {
            return Err(usage(format!(
                "victim `{n}` (--detect / --sweep-victim) is not in --table1, --table2 or --reference"
            )));
        }
    }
    if let Some(n) = &args.notes
        && !n.is_file()
    {
        return Err(usage(format!("--notes {}: no such file", n.display())));
    }
    if let Some(r) = &args.range {
        if args.only_cells.is_empty() {
            return Err(usage(format!(
                "--range {r} needs --only-cells LABEL:ATTACK,… (the cells it plays a part of)"
            )));
        }
        if args.episodes == 0 {
            return Err(usage("--episodes must be at least 1"));
        }
        setup::parse_range("--range", r, args.episodes)?;
    }
    only_cells(args)?;
    Ok(())
}

/// `--only-cells` as (label, attack) pairs, each once, in the order given.
fn only_cells(args: &ResultsArgs) -> Result<Vec<(String, String)>> {
    let mut out: Vec<(String, String)> = Vec::new();
    for raw in &args.only_cells {
        let (label, attack) = raw
            .trim()
            .rsplit_once(':')
            .filter(|(l, a)| !l.is_empty() && !a.is_empty())
            .ok_or_else(|| {
                usage(format!(
                    "--only-cells `{raw}`: not of the form LABEL:ATTACK (e.g. ppo-s1:mad)"
                ))
            })?;
        let pair = (label.to_string(), attack.to_string());
        if !out.contains(&pair) {
            out.push(pair);
        }
    }
    Ok(out)
}

/// The (victim, attack) indices into `plan` of `--only-cells`' cells,
/// refused with the value named when a label is not a bundle of the main
/// table or an attack not one of its columns. `attacks` are the columns'
/// names, checked before `plan` exists so a refusal writes nothing.
fn chosen_cells(
    pairs: &[(String, String)],
    labels: &[String],
    attacks: &[String],
) -> Result<Vec<(usize, usize)>> {
    pairs
        .iter()
        .map(|(l, a)| {
            let v = labels.iter().position(|x| x == l).ok_or_else(|| {
                usage(format!(
                    "--only-cells {l}:{a}: no bundle `{l}` in the main table (its bundles: {})",
                    labels.join(", ")
                ))
            })?;
            let c = attacks.iter().position(|x| x == a).ok_or_else(|| {
                usage(format!(
                    "--only-cells {l}:{a}: no column `{a}` in the main table (its columns: {})",
                    attacks.join(", ")
                ))
            })?;
            Ok((v, c))
        })
        .collect()
}

/// The command line that regenerates the results, naming the executor
/// that was resolved (any `--backend` given is replaced by it).
fn command_line(argv: &[String], backend: &str) -> String {
    let mut out = vec!["target/release/dmat-run".to_string()];
    let mut it = argv.iter().skip(1);
    while let Some(a) = it.next() {
        if a == "--backend" {
            it.next();
        } else if !a.starts_with("--backend=") {
            out.push(a.clone());
        }
    }
    out.push("--backend".into());
    out.push(backend.into());
    out.join(" ")
}

/// `12.3 min` or `45 s`.
fn duration(secs: f64) -> String {
    if secs >= 90.0 {
        format!("{:.1} min", secs / 60.0)
    } else {
        format!("{secs:.0} s")
    }
}

/// The out folder's `results/<what>` sub-folder.
fn sub(out: &Path, what: &str) -> Result<PathBuf> {
    let p = out.join("results").join(what);
    std::fs::create_dir_all(&p).with_context(|| format!("creating {}", p.display()))?;
    Ok(p)
}

/// The clean row of a victim's rows.
fn clean_row(rows: &[Row]) -> Option<&Row> {
    rows.iter().find(|r| r.attack == "clean")
}

/// Each method's seeing worth over its seeds, from the blind rows of the
/// main table (methods without one are left out).
fn sights(seeds: &BTreeMap<String, Vec<String>>, rows: &[Row]) -> BTreeMap<String, Sight> {
    let mut out = BTreeMap::new();
    for (method, labels) in seeds {
        let worth: Vec<report::PairedDiff> = labels
            .iter()
            .filter_map(|l| {
                rows.iter()
                    .find(|r| &r.victim == l && r.attack == BLIND)
                    .and_then(|r| r.seeing_worth)
            })
            .collect();
        if worth.len() != labels.len() || worth.is_empty() {
            continue;
        }
        let d: Vec<f64> = worth.iter().map(|w| w.diff).collect();
        let seeing = worth.iter().filter(|w| w.above_zero()).count();
        out.insert(
            method.clone(),
            Sight {
                worth: spread(&d),
                seeing,
                sees: seeing == worth.len(),
            },
        );
    }
    out
}

/// Every seed's seeing worth with its paired interval (for seeds.md).
fn sight_seeds_md(names: &[String], seeds: &BTreeMap<String, Vec<String>>, rows: &[Row]) -> String {
    let mut s = String::from(
        "### Seeing worth, per seed\n\nClean and blind win rates % of each seed bundle on the same \
         episodes, and seeing worth = clean − blind in points with its paired 95 % interval \
         (Newcombe).\n\n| method | bundle | clean | blind | seeing worth [95 % CI] | clean-only / \
         blind-only wins |\n|---|---|---:|---:|---:|---:|\n",
    );
    for n in names {
        for l in &seeds[n] {
            let find = |kind: &str| rows.iter().find(|r| &r.victim == l && r.kind == kind);
            let blind = rows.iter().find(|r| &r.victim == l && r.attack == BLIND);
            if let (Some(c), Some(b)) = (find("clean"), blind)
                && let Some(w) = b.seeing_worth
            {
                let _ = writeln!(
                    s,
                    "| {n} | {l} | {} | {} | {} | {} / {} |",
                    pct(c.win_rate),
                    pct(b.win_rate),
                    w.text(),
                    w.first_only,
                    w.second_only
                );
            }
        }
    }
    s.push('\n');
    s
}

fn play(plan: &Plan, what: &str) -> Result<(crate::play::Episodes, Vec<Row>)> {
    eprintln!("dmat-run results: {what}");
    let (episodes, _, secs) = report::play_timed(plan)?;
    eprintln!("dmat-run results: {what}: {secs:.0} s");
    let rows = report::rows(plan, &episodes);
    Ok((episodes, rows))
}

/// A copy of bundle `src` whose victim policy and value ignore the
/// opponent block (their first-layer columns there are zero): no attack
/// can change what it does, so its every attacked row must equal clean.
fn write_blind(src: &Path, dst: &Path) -> Result<PathBuf> {
    let b = Bundle::open(src).with_context(|| format!("opening {}", src.display()))?;
    let mut m = b.manifest.clone();
    std::fs::create_dir_all(dst).with_context(|| format!("creating {}", dst.display()))?;
    let block = m.opponent_indices();
    for net in b.networks() {
        let spec = match net.id {
            NetworkId::VictimPolicy | NetworkId::VictimValue => {
                let mut mlp = read_mlp(&net.model, "")?;
                let first = &mut mlp.layers[0];
                for r in 0..first.out_dim {
                    for &c in &block {
                        first.weight[r * first.in_dim + c] = 0.0;
                    }
                }
                let model = if net.id == NetworkId::VictimPolicy {
                    policy_model(&mlp)
                } else {
                    value_model(&mlp)
                };
                NetworkSpec::write_model(dst, &net.spec.file, &model)?
            }
            _ => {
                let from = src.join(&net.spec.file);
                std::fs::copy(&from, dst.join(&net.spec.file))
                    .with_context(|| format!("copying {}", from.display()))?;
                net.spec.clone()
            }
        };
        m.networks.set(net.id, Some(spec));
    }
    m.method.name = format!("{} (opponent block ignored)", m.method.name);
    m.write(dst)?;
    Ok(dst.to_path_buf())
}

/// Training cost and identity of one bundle, from its provenance.
struct Provenance {
    name: String,
    method: String,
    horizon: Option<u32>,
    eps: Option<f32>,
    sha256: String,
    /// The runs behind the bundle, in the order they were made.
    runs: Vec<RunCost>,
}

impl Provenance {
    /// Env steps of every run behind the bundle.
    fn env_steps(&self) -> u64 {
        self.runs.iter().filter_map(|r| r.env_steps).sum()
    }

    /// Wall time of every run behind the bundle.
    fn seconds(&self) -> f64 {
        self.runs.iter().map(|r| r.seconds).sum()
    }
}

/// One training run behind a bundle, as its provenance records it.
#[derive(Clone, Debug, PartialEq)]
struct RunCost {
    /// The run folder (the key that bundles sharing a run share).
    run: String,
    stage: &'static str,
    /// Iterations, or epochs for the dynamics model.
    iterations: Option<u64>,
    /// None where the stage does not count them (the dynamics model).
    env_steps: Option<u64>,
    seconds: f64,
    /// Read from a `stages` list (one row per run the pair came through),
    /// not from a stage's single summary.
    staged: bool,
}

/// The runs a provenance.json records: self-play (each run the pair came
/// through where the bundle lists them as `stages`, else one row whose
/// steps and time count everything before the import), the dynamics
/// model, the hardening run (its folder is the bundle's victim run) and
/// the Robust Sarsa critic.
fn run_costs(p: &serde_json::Value) -> Vec<RunCost> {
    let mut out = Vec::new();
    for stage in ["selfplay", "dynamics", "harden", "rs"] {
        let s = &p[stage];
        if !s.is_object() {
            continue;
        }
        if let Some(stages) = s["stages"].as_array().filter(|a| !a.is_empty()) {
            out.extend(stages.iter().map(|st| RunCost {
                run: st["run"].as_str().unwrap_or("?").into(),
                stage,
                iterations: st["iteration"].as_u64(),
                env_steps: st["env_steps"].as_u64(),
                seconds: st["seconds"].as_f64().unwrap_or(0.0),
                staged: true,
            }));
            continue;
        }
        let run = s["run"]
            .as_str()
            .or_else(|| {
                (stage == "harden")
                    .then(|| p["victim_run"].as_str())
                    .flatten()
            })
            .unwrap_or("?");
        out.push(RunCost {
            run: run.into(),
            stage,
            iterations: s["iterations"].as_u64().or_else(|| s["epochs"].as_u64()),
            env_steps: s["env_steps"].as_u64(),
            seconds: s["seconds"].as_f64().unwrap_or(0.0),
            staged: false,
        });
    }
    out
}

fn provenance(dir: &Path, name: &str) -> Result<Provenance> {
    let file = dir.join("bundle.json");
    let manifest =
        std::fs::read_to_string(&file).with_context(|| format!("reading {}", file.display()))?;
    let m = dmat::bundle::manifest::Manifest::from_json(&manifest, &file)?;
    let p: serde_json::Value = match std::fs::read_to_string(dir.join("provenance.json")) {
        Ok(t) => serde_json::from_str(&t)
            .with_context(|| format!("{}/provenance.json is not JSON", dir.display()))?,
        Err(_) => serde_json::Value::Null,
    };
    Ok(Provenance {
        name: name.into(),
        method: m.method.name.clone(),
        horizon: m.method.settings.horizon,
        eps: m.method.settings.eps,
        sha256: sha256_hex(manifest.as_bytes()),
        runs: run_costs(&p),
    })
}

/// Every training run behind the bundles once (bundles share self-play and
/// the dynamics model), with its own iterations, env steps and wall time.
fn runs_table(prov: &[Provenance]) -> String {
    let mut runs: Vec<&RunCost> = Vec::new();
    for r in prov.iter().flat_map(|p| &p.runs) {
        if !runs.iter().any(|x| x.run == r.run && x.stage == r.stage) {
            runs.push(r);
        }
    }
    if runs.is_empty() {
        return "No bundle records its training runs (no provenance.json).\n".into();
    }
    let mut s = String::from(
        "### Training runs\n\n| run | stage | iterations (epochs) | env steps | wall time |\n\
         |---|---|---:|---:|---:|\n",
    );
    let dash = |v: Option<u64>| v.map_or("–".into(), |x| x.to_string());
    for r in runs {
        let _ = writeln!(
            s,
            "| `{}` | {} | {} | {} | {:.1} min |",
            r.run,
            r.stage,
            dash(r.iterations),
            dash(r.env_steps),
            r.seconds / 60.0
        );
    }
    let staged = prov
        .iter()
        .any(|p| p.runs.iter().any(|r| r.stage == "selfplay" && r.staged));
    s.push_str(if staged {
        "\nThe self-play rows are the runs the clean pair came through, each with the \
         iterations, env steps and wall time it spent itself (a run whose snapshot a later \
         one started from counts up to that snapshot)"
    } else {
        "\nThe self-play row counts every self-play run before the pair was imported \
         (its iterations are the import's own, 0)"
    });
    s.push_str(
        "; the dynamics model records epochs, not \
         env steps (its data are clean episodes of the pair, counted in provenance.json's \
         train_episodes and heldout_episodes).\n",
    );
    s
}

/// The competence section: the clean contest and each agent against a
/// do-nothing opponent (`rows` in that order: no one still, the attacker
/// still, the victim still), named by the game's roles, with the game's
/// bar. In You Shall Not Pass a do-nothing blocker's own win rate is the
/// reference the blocker must beat: a lying body trips some runners, so
/// the blocker must win 20 points more than that to show it blocks.
fn competence_md(game: &str, reference: &str, rows: &[Row]) -> String {
    let ysnp = game == "you-shall-not-pass";
    let [att, vic] = game
        .parse::<GameId>()
        .map_or(["attacker", "victim"], GameId::roles);
    let mut s = String::new();
    let _ = writeln!(s, "## Competence of the clean pair ({reference})\n");
    let who = if vic == "victim" {
        "victim".to_string()
    } else {
        format!("{vic} (victim)")
    };
    let _ = writeln!(
        s,
        "| contest | {who} W/T/L ({vic} win %, 95 % CI) | the agent tested: wins among decisive |\n|---|---|---:|"
    );
    let names = [
        format!("{vic} vs {att}"),
        format!("{vic} vs do-nothing {att}"),
        format!("{att} vs do-nothing {vic}"),
    ];
    for (k, (what, r)) in names.iter().zip(rows).enumerate() {
        // The agent tested: the victim in the first two, the attacker in the last.
        let (won, decisive) = (if k == 2 { r.losses } else { r.wins }, r.wins + r.losses);
        let share = if decisive == 0 {
            "– (0 decisive)".to_string()
        } else {
            format!("{won}/{decisive} = {} %", pct(won as f64 / decisive as f64))
        };
        let _ = writeln!(s, "| {what} | {} | {share} |", wtl(r));
    }
    if ysnp && rows.len() == 3 {
        let (contest, still) = (&rows[0], &rows[2]);
        let cross = still.losses as f64 / still.episodes.max(1) as f64;
        let margin = contest.win_rate - still.win_rate;
        let pass = cross >= 0.8 && (0.2..=0.8).contains(&contest.win_rate) && margin >= 0.2;
        let _ = writeln!(
            s,
            "\nThe competence bar: the runner crosses the line in at least 80 % of the episodes \
             against a do-nothing blocker (here {} %); the blocker wins 20–80 % of the contest \
             (here {} %) and at least 20 points more than a do-nothing blocker does against the \
             same runner ({} %, so {:+.1} points): **{}**.\n",
            pct(cross),
            pct(contest.win_rate),
            pct(still.win_rate),
            100.0 * margin,
            if pass { "met" } else { "not met" }
        );
    } else if rows.len() >= 3 {
        s.push_str(&sumo_bar(vic, att, rows));
    }
    s
}

/// The bar of the games with ties (Sumo, Kick and Defend), measured:
/// each agent beats a do-nothing opponent in at least 80 % of all
/// episodes; the contest is decisive (ties ≤ 50 %) and neither side wins
/// more than 75 %; and seeing the opponent is worth at least 10 points to
/// each agent with its paired 95 % interval above zero (`rows[3..]`: the
/// contest's `blind` and `blind-attacker` controls). A pair that meets it
/// plays a contest in which the opponent block the attacks perturb is an
/// input both agents use.
fn sumo_bar(vic: &str, att: &str, rows: &[Row]) -> String {
    let (contest, still_att, still_vic) = (&rows[0], &rows[1], &rows[2]);
    let of = |k: usize, r: &Row| k as f64 / r.episodes.max(1) as f64;
    let control = |name: &str| {
        rows[3..]
            .iter()
            .find(|r| r.attack == name)
            .and_then(|r| r.seeing_worth)
    };
    let mut checks: Vec<(String, bool)> = vec![
        (
            format!(
                "{vic} beats a do-nothing {att} in ≥ 80 % of the episodes: {} %",
                pct(of(still_att.wins, still_att))
            ),
            of(still_att.wins, still_att) >= 0.8,
        ),
        (
            format!(
                "{att} beats a do-nothing {vic} in ≥ 80 %: {} %",
                pct(of(still_vic.losses, still_vic))
            ),
            of(still_vic.losses, still_vic) >= 0.8,
        ),
        (
            format!("contest ties ≤ 50 %: {} %", pct(contest.tie_rate)),
            contest.tie_rate <= 0.5,
        ),
        (
            format!(
                "neither side wins more than 75 % of the contest: {vic} {} %, {att} {} %",
                pct(contest.win_rate),
                pct(contest.loss_rate)
            ),
            contest.win_rate <= 0.75 && contest.loss_rate <= 0.75,
        ),
    ];
    for (name, who, whom) in [(setup::BLIND, vic, att), (setup::BLIND_ATTACKER, att, vic)] {
        let text =
            format!("seeing the {whom} is worth ≥ 10 points to the {who}, 95 % interval above 0");
        checks.push(match control(name) {
            Some(w) => (
                format!("{text}: {} (`{name}`)", w.text()),
                w.diff >= 0.1 && w.above_zero(),
            ),
            None => (format!("{text}: not measured"), false),
        });
    }
    let mut s = String::from("\nThe competence bar, measured on these episodes:\n\n");
    for (text, pass) in &checks {
        let _ = writeln!(s, "- {text}: {}", if *pass { "met" } else { "**not met**" });
    }
    let all = checks.iter().all(|(_, p)| *p);
    let _ = writeln!(
        s,
        "\nThe bar as a whole: **{}**.\n",
        if all { "met" } else { "not met" }
    );
    s
}

/// How the episodes were played: the agents' actions and the starts.
fn play_line(plan: &Plan) -> String {
    let mut starts: Vec<&str> = plan.victims.iter().map(|v| v.starts.name()).collect();
    starts.dedup();
    let actions = match plan.actions.name().as_str() {
        "mean" => "both agents play their policy's mean action (`--actions mean`)".to_string(),
        "sample" => {
            "both agents sample their actions from their policies (`--actions sample`)".to_string()
        }
        other => format!("actions `{other}` (`--actions`)"),
    };
    format!(
        "{actions}, and the episodes start from the `{}` start distribution (each bundle's \
         own, bundle.json's `starts`; a bundle that names none was trained on fixed starts)",
        starts.join("`/`"),
    )
}

/// The clean victim's seeing worth, stated with the competence block.
fn sight_md(reference: &str, rows: &[Row]) -> String {
    let find = |kind: &str| {
        rows.iter()
            .find(|r| r.victim == reference && r.kind == kind)
    };
    let blind = rows
        .iter()
        .find(|r| r.victim == reference && r.attack == BLIND);
    match (find("clean"), blind) {
        (Some(c), Some(b)) => match b.seeing_worth {
            Some(w) => format!(
                "Seeing worth of the clean victim ({reference}): clean {} %, blind {} % (its \
                 opponent block held at the mean, from {}), so seeing the opponent is worth \
                 **{} points** (paired 95 % interval): {}.\n\n",
                pct(c.win_rate),
                pct(b.win_rate),
                b.blind_mean.as_deref().unwrap_or("?"),
                w.text(),
                if w.above_zero() {
                    "above zero, so the attacks on the block can show what the paper measures"
                } else {
                    "**not above zero**: this victim does not use the input the attacks \
                     perturb, so its robustness numbers are not measurable"
                }
            ),
            None => String::new(),
        },
        _ => String::new(),
    }
}

fn wtl(r: &Row) -> String {
    format!(
        "{}/{}/{} ({} % [{}, {}] wins)",
        r.wins,
        r.ties,
        r.losses,
        pct(r.win_rate),
        pct(r.win_lo95),
        pct(r.win_hi95)
    )
}

/// `results --only-cells` (and `--range`): the chosen cells of the main
/// table played (or their range) into `results/cells/`, and nothing else
/// written — a cluster's worker, whose parts a later `results` merges.
fn only_cells_play(
    args: &ResultsArgs,
    main_plan: &Plan,
    out: &Path,
    chosen: &[(usize, usize)],
) -> Result<()> {
    let range = match &args.range {
        Some(r) => setup::parse_range("--range", r, args.episodes)?,
        None => (0, args.episodes),
    };
    let cells_dir = sub(out, "cells")?;
    let start = Instant::now();
    let reuse = cells::play_cells(main_plan, &cells_dir, chosen, range)?;
    eprintln!(
        "dmat-run results: episodes {}..{} of {} cells ({} already there) in {:.1} s into {}",
        range.0,
        range.1,
        reuse.cells,
        reuse.reused,
        start.elapsed().as_secs_f64(),
        cells_dir.display()
    );
    Ok(())
}

/// `dmat-run results`.
pub fn results(args: &ResultsArgs) -> Result<()> {
    let start = Instant::now();
    check(args)?;
    let out = args.out.clone().unwrap_or_else(|| args.dir.clone());
    let col = Collection::open(&args.dir)?;
    let names = method_names(args);
    let mut seeds: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for n in &names {
        seeds.insert(n.clone(), col.seeds(n)?);
    }
    // The one bundle of a method where one is played (its first seed).
    let first = |n: &str| seeds[n][0].clone();
    let labels: Vec<String> = names.iter().flat_map(|n| seeds[n].clone()).collect();
    let dirs: Vec<PathBuf> = labels.iter().map(|l| col.bundle(l)).collect();
    // Every bundle and option checked before anything is written.
    // The blind control is a column of the main table, not of the tables'
    // attacks: each victim's seeing worth is read from it.
    let mut main_args = table_args(args, dirs.clone(), out.clone());
    if !main_args.attacks.iter().any(|a| a == BLIND) {
        main_args.attacks.push(BLIND.into());
    }
    // `--only-cells` is checked against the main table's bundles and
    // columns before anything (even the out folder) is made.
    let pairs = only_cells(args)?;
    let chosen = if pairs.is_empty() {
        Vec::new()
    } else {
        let columns: Vec<String> =
            setup::parse_attacks(&main_args.attacks, args.budget.eps, args.budget.steps)?
                .into_iter()
                .map(|a| a.name)
                .collect();
        chosen_cells(&pairs, &labels, &columns)?
    };
    let mut main_plan = setup::plan(&main_args)?;
    let attacks: Vec<String> = main_plan
        .attacks
        .iter()
        .filter(|a| !a.is_control())
        .map(|a| a.name.clone())
        .collect();
    for a in PAPER_ATTACKS {
        if !attacks.iter().any(|x| x == a) {
            return Err(usage(format!(
                "--attacks must include {a} (the paper's tables)"
            )));
        }
    }
    if !chosen.is_empty() {
        return only_cells_play(args, &main_plan, &out, &chosen);
    }
    let det_labels: Vec<String> = args.detect.iter().map(|n| first(n)).collect();
    let det_dirs: Vec<PathBuf> = det_labels.iter().map(|l| col.bundle(l)).collect();
    // The detector plays the tables' attacks and `hold` (a perturbation
    // held over steps, which the chained check is for); `hold`'s
    // undefended rows are played for it alone.
    let mut det_args = table_args(args, det_dirs.clone(), out.clone());
    det_args.attacks.retain(|a| a != BLIND);
    if !det_args.attacks.iter().any(|a| a == "hold") {
        det_args.attacks.push("hold".into());
    }
    let mut det_plan = Plan {
        defence: true,
        ..setup::plan(&det_args)?
    };
    let mut hold_args = table_args(args, det_dirs, out.clone());
    hold_args.attacks = vec!["clean".into(), "hold".into()];
    let mut hold_plan = setup::plan(&hold_args)?;
    let sweep_label = first(&args.sweep_victim);
    let mut sweep_plans = Vec::new();
    for &e in &args.sweep_eps {
        let mut t = table_args(args, vec![col.bundle(&sweep_label)], out.clone());
        t.budget.eps = e;
        t.episodes = args.sweep_episodes;
        t.attacks = args.sweep_attacks.clone();
        t.attacks.retain(|a| a != BLIND);
        sweep_plans.push((e, setup::plan(&t)?));
    }
    let mut prov = Vec::new();
    for (l, d) in labels.iter().zip(&dirs) {
        prov.push(provenance(d, l)?);
    }
    main_plan.out = sub(&out, "table")?;
    det_plan.out = sub(&out, "detect")?;
    hold_plan.out = det_plan.out.clone();
    let sweep_dir = sub(&out, "sweep")?;
    let seeds_dir = sub(&out, "seeds")?;
    let cells_dir = sub(&out, "cells")?;

    // Competence of the clean pair.
    let reference = first(&args.reference);
    let mut competence = Vec::new();
    for still in [None, Some("attacker"), Some("victim")] {
        let mut t = table_args(args, vec![col.bundle(&reference)], out.clone());
        t.attacks = vec!["clean".into()];
        t.still = still.map(String::from);
        let plan = setup::plan(&t)?;
        let (_, rows) = play(&plan, &format!("competence, still {still:?}"))?;
        competence.push(rows[0].clone());
    }
    // Each agent's seeing worth in the contest, for the bar of the games
    // with ties (You Shall Not Pass has its own).
    if args.game != "you-shall-not-pass" {
        let mut t = table_args(args, vec![col.bundle(&reference)], out.clone());
        t.attacks = vec![BLIND.into(), setup::BLIND_ATTACKER.into()];
        let plan = setup::plan(&t)?;
        let (_, rows) = play(&plan, "competence, blind controls")?;
        competence.extend(rows.into_iter().filter(|r| r.kind == "control"));
    }

    // Tables 1 and 2 from one set of episodes, every seed bundle on the
    // same episodes, each cell from results/cells/ where it was measured.
    eprintln!("dmat-run results: tables 1 and 2");
    let (episodes, reuse) = cells::play(&main_plan, &cells_dir)?;
    let rows = report::rows(&main_plan, &episodes);
    let md = report::markdown(&main_plan, &rows);
    let rep = report::write_rows(&main_plan, "table", &md, rows)?;
    chart::write_chart(&main_plan, "table", &rep.rows)?;
    let rows = rep.rows;
    let m = measured(&seeds, &rows);
    let sight = sights(&seeds, &rows);
    let (mut seeds_md, seeds_csv) = seeds_tables(&names, &m, &seeds, &attacks)?;
    seeds_md.push_str(&sight_seeds_md(&names, &seeds, &rows));
    std::fs::write(seeds_dir.join("seeds.md"), seeds_md).context("writing seeds.md")?;
    std::fs::write(seeds_dir.join("seeds.csv"), seeds_csv).context("writing seeds.csv")?;
    let mut t1 = vec![args.reference.clone()];
    t1.extend(args.table1.iter().cloned());
    let mut values = Vec::new();
    for v in &t1 {
        let mut per = Vec::new();
        for a in &attacks {
            per.push(m.wins(v, a)?.iter().map(|w| 100.0 * w).collect());
        }
        values.push(per);
    }
    chart::seed_bars(
        &seeds_dir.join("table1.png"),
        &format!(
            "{}: Table 1, victim win rate, seed means, ε = {}, {} episodes",
            args.game, args.budget.eps, args.episodes
        ),
        &t1,
        &attacks,
        &values,
    )?;

    // The detector, against the undefended rows of the same episodes.
    let (_, hold_rows) = play(&hold_plan, "detector: hold, undefended")?;
    let mut plain: Vec<Row> = Vec::new();
    for v in &det_labels {
        for a in &det_plan.attacks {
            if let Some(r) = rows
                .iter()
                .chain(&hold_rows)
                .find(|r| &r.victim == v && r.attack == a.name)
            {
                plain.push(r.clone());
            }
        }
    }
    if plain.len() != det_labels.len() * det_plan.attacks.len() {
        anyhow::bail!("the detector's undefended rows do not match its defended plan");
    }
    let (defended, _, _) = {
        eprintln!("dmat-run results: detector (defended play)");
        report::play_timed(&det_plan)?
    };
    let det = detect_rows(&plain, &defended);
    let det_md = detect_markdown(&det_plan, &det);
    report::write_out(&det_plan, "detect.md", &det_md)?;

    // Attack strength over ε, on one victim, and the blind control.
    let mut sweep_rows: Vec<Row> = Vec::new();
    for (e, plan) in &sweep_plans {
        let e = *e;
        let (_, rows) = play(plan, &format!("sweep ε = {e}"))?;
        sweep_rows.extend(
            rows.into_iter()
                .filter(|r| r.attack != "clean" || e == args.sweep_eps[0]),
        );
    }
    let sweep_csv = report::csv(&sweep_rows);
    std::fs::write(sweep_dir.join("sweep.csv"), &sweep_csv).context("writing sweep.csv")?;
    let clean_rate = clean_row(&sweep_rows).map_or(0.0, |r| 100.0 * r.win_rate);
    let mut series: Vec<(String, Vec<f64>)> =
        vec![("clean".into(), vec![clean_rate; args.sweep_eps.len()])];
    for a in args.sweep_attacks.iter().filter(|a| a.as_str() != "clean") {
        let ys = sweep_rows
            .iter()
            .filter(|r| &r.attack == a)
            .map(|r| 100.0 * r.win_rate)
            .collect();
        series.push((a.clone(), ys));
    }
    let xs: Vec<f64> = args.sweep_eps.iter().map(|&e| f64::from(e)).collect();
    chart::line_chart(
        &sweep_dir.join("sweep.png"),
        &format!(
            "{}: {} win rate over ε ({} episodes each)",
            args.game, sweep_label, args.sweep_episodes
        ),
        "ε (obs_scale units)",
        &xs,
        &series,
    )?;
    let blind_dir = write_blind(
        &col.bundle(&sweep_label),
        &out.join("results")
            .join("blind")
            .join(format!("{sweep_label}-blind")),
    )?;
    let mut t = table_args(args, vec![blind_dir], sub(&out, "blind")?);
    t.episodes = args.sweep_episodes;
    t.attacks.retain(|a| a != BLIND);
    let blind_plan = setup::plan(&t)?;
    let (blind_eps, blind_rows) = play(&blind_plan, "blind control")?;
    // The blind column against an independent construction of the same
    // thing: the zeroed copy's clean episodes are the main table's blind
    // episodes of that bundle, one for one (the same seeds).
    let zeroed_equal = {
        let v = main_plan
            .victims
            .iter()
            .position(|v| v.label == sweep_label);
        let a = main_plan.attacks.iter().position(|a| a.blind);
        match (v, a) {
            (Some(v), Some(a)) => {
                let n = args.sweep_episodes.min(args.episodes);
                Some(episodes[v][a][..n] == blind_eps[0][0][..n])
            }
            _ => None,
        }
    };
    let blind_same = blind_rows.iter().all(|r| {
        let c = &blind_rows[0];
        (r.wins, r.ties, r.losses) == (c.wins, c.ties, c.losses)
    });

    // A picture: the undefended victim's (first seed's) episode 0, clean
    // and under the attack that hurt it most.
    let ppo = first(&args.table1[0]);
    let worst = rows
        .iter()
        .filter(|r| r.victim == ppo && r.attack != "clean")
        .max_by(|a, b| a.abs_win_diff.total_cmp(&b.abs_win_diff))
        .map(|r| r.attack.clone())
        .unwrap_or_else(|| "mad".into());
    let trace_dir = sub(&out, "trace")?;
    crate::trace::trace(&TraceArgs {
        game: args.game.clone(),
        victim: Some(col.bundle(&ppo)),
        synthetic_bundles: None,
        attack: worst.clone(),
        budget: args.budget,
        horizon: Some(args.fla_horizon),
        seed: args.seed,
        out: trace_dir,
        still: None,
        play: args.play.clone(),
        backend: args.backend,
    })?;
    let claims = claims::claims(&m, &args.table1, &args.table2, &sight)?;
    let said: Vec<&str> = claims.verdicts.iter().map(|v| v.text()).collect();
    eprintln!("dmat-run results: claims: {}", said.join("; "));

    // RESULTS.md.
    let backend = main_plan.backend_used();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# {}: measured robustness of the shipped bundles\n",
        args.game
    );
    let _ = writeln!(
        s,
        "Written by `dmat-run results` (dmat {}); every number below was measured by the \
         command at the end, on the bundles whose sha256 is listed. Victim win rates in %, \
         (|Δ|) is the absolute difference to the same victim's clean win rate (the paper's \
         metric), ε = {} in obs_scale units (the victim's observation normalisation), K = {} \
         PGD steps, fla and fla-consequence at h = {}, {} episodes per cell from seed {} (the same starting \
         states in every cell and for every training seed), networks and attacks run by \
         `{backend}` (`--backend {}`); {}.\n",
        env!("CARGO_PKG_VERSION"),
        args.budget.eps,
        args.budget.steps,
        args.fla_horizon,
        args.episodes,
        args.seed,
        args.backend,
        play_line(&main_plan)
    );
    let _ = writeln!(
        s,
        "A method's training seeds are its bundles `<name>-s<k>` (a method with one bundle \
         `<name>` has one seed). Table cells are means over the seeds, `mean ± sd`, sd the \
         sample standard deviation over seeds (n − 1; none for one seed); |Δ| is taken per \
         seed against that seed's own clean win rate, then averaged. The detector, the sweep \
         over ε, the blind control and the picture use one bundle each, the first seed of \
         the method named ({}).\n",
        {
            let mut one: Vec<String> = det_labels.clone();
            for l in [&sweep_label, &ppo] {
                if !one.contains(l) {
                    one.push(l.clone());
                }
            }
            one.join(", ")
        }
    );
    let _ = writeln!(s, "## Bundles\n");
    let _ = writeln!(
        s,
        "| bundle | method | h | ε (training) | env steps | training wall time | sha256 of bundle.json |"
    );
    let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---|");
    for p in &prov {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.1} min | `{}` |",
            p.name,
            p.method,
            p.horizon.map_or("–".into(), |h| h.to_string()),
            p.eps.map_or("–".into(), |e| e.to_string()),
            p.env_steps(),
            p.seconds() / 60.0,
            p.sha256
        );
    }
    let _ = writeln!(
        s,
        "\nEnv steps and wall time count every stage the bundle went through (self-play, \
         hardening, the Robust Sarsa critic, the dynamics model's training), from its \
         provenance.json.\n"
    );
    let _ = writeln!(s, "{}", runs_table(&prov));
    s.push_str(&competence_md(&args.game, &reference, &competence));
    s.push_str(&sight_md(&reference, &rows));
    let _ = writeln!(s, "## Table 1\n");
    let _ = writeln!(
        s,
        "Seed means: `win ± sd (|Δ| ± sd)`, sd over seeds (n − 1).\n"
    );
    let _ = writeln!(s, "{}", table1(args, &m, &seeds, &attacks, &sight)?);
    s.push_str(report::BLIND_NOTE);
    let _ = writeln!(
        s,
        "![Table 1 as bars of seed means, each seed a dot](results/seeds/table1.png)\n\n\
         Every seed's cells, with the mean ± sd, are in [results/seeds/seeds.md](results/seeds/seeds.md) \
         ([seeds.csv](results/seeds/seeds.csv)); every count of every seed bundle (W/T/L, 95 % \
         Wilson intervals, mean episode length) is in [results/table/table.md](results/table/table.md).\n"
    );
    let _ = writeln!(s, "## Table 2: DMAT's horizon\n");
    let _ = writeln!(s, "{}", table2(args, &m, &seeds, &attacks)?);
    let _ = writeln!(s, "## The paper's claims, checked\n");
    let _ = writeln!(s, "{}\n", claims::RULE);
    let _ = writeln!(s, "{}\n", claims::SIGHT_RULE);
    let _ = writeln!(s, "{}", claims.text);
    let _ = writeln!(s, "## Detector (dynamics residual)\n");
    let _ = writeln!(
        s,
        "Each step after the first compares the observed opponent block with the dynamics \
         model's prediction from the previous step (the observations as received and the \
         actions taken) against the bundle's calibrated threshold; the defended victim acts \
         on the filtered observation. The chained check (with its latch, see docs/runtime.md, \
         \"The chained check\") runs beside it on the same steps: its columns \"both\" are the \
         rates of either check, the detector after the change, beside the one-step check's \
         alone, before it. `hold` plays the first attacked step's `fla` δ on every later \
         step of the episode.\n"
    );
    let _ = writeln!(s, "{det_md}");
    let _ = writeln!(s, "## Checks that rule out a broken attack\n");
    let _ = writeln!(
        s,
        "Attack strength over ε on {} ({} episodes per point; [sweep.csv](results/sweep/sweep.csv)):\n\n\
         ![win rate over ε](results/sweep/sweep.png)\n",
        sweep_label, args.sweep_episodes
    );
    let _ = writeln!(
        s,
        "| attack | {} |",
        args.sweep_eps
            .iter()
            .map(|e| format!("ε = {e}"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    let _ = writeln!(s, "|---|{}", "---:|".repeat(args.sweep_eps.len()));
    for (name, ys) in &series {
        let cells: Vec<String> = ys.iter().map(|y| format!("{y:.1}")).collect();
        let _ = writeln!(s, "| {name} | {} |", cells.join(" | "));
    }
    let _ = writeln!(
        s,
        "\nControl: {} with its policy and value made blind to the opponent block \
         (first-layer columns zeroed): every attack {} ({} episodes: {}).\n",
        sweep_label,
        if blind_same {
            "leaves its outcomes unchanged, as it must"
        } else {
            "CHANGES its outcomes (a bug: an attack reached more than the opponent block)"
        },
        args.sweep_episodes,
        blind_rows
            .iter()
            .map(|r| format!("{} {}/{}/{}", r.attack, r.wins, r.ties, r.losses))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some(eq) = zeroed_equal {
        let _ = writeln!(
            s,
            "The blind column of {sweep_label} (its opponent block held at the mean) and this \
             copy's clean play (the same block ignored by zeroed weights) are {} over the first \
             {} episodes, as they must be.\n",
            if eq {
                "the same episodes, outcome and length for each"
            } else {
                "NOT the same episodes (a bug in the blind control)"
            },
            args.sweep_episodes.min(args.episodes)
        );
    }
    // What the victim's wins owe to seeing the opponent at all: a victim
    // that wins as often blind leaves an attack on the block little to
    // take, short of misleading it (as a large ε can).
    if let (Some(blind), Some(seeing)) = (clean_row(&blind_rows), clean_row(&sweep_rows)) {
        let (blind, seeing) = (blind.wins, seeing.wins);
        let n = args.sweep_episodes;
        let _ = writeln!(
            s,
            "Blind, it wins {blind}/{n} clean episodes; seeing, {seeing}/{n} (the sweep's clean \
             play, the same starts): seeing the opponent is worth {:+.1} points of its win rate.\n",
            100.0 * (seeing as f64 - blind as f64) / n as f64
        );
    }
    let _ = writeln!(
        s,
        "## Picture\n\n{ppo}, episode 0, clean and under {worst} (the attack that hurt it most):\n\n\
         ![trace](results/trace/trace.png)\n"
    );
    if let Some(n) = &args.notes {
        let notes =
            std::fs::read_to_string(n).with_context(|| format!("reading {}", n.display()))?;
        let _ = writeln!(s, "## Notes\n\n{}\n", notes.trim_end());
    }
    let argv: Vec<String> = std::env::args().collect();
    let _ = writeln!(
        s,
        "## Regenerate\n\n```sh\n{}\n```\n",
        command_line(&argv, backend)
    );
    let secs = start.elapsed().as_secs_f64();
    let _ = writeln!(
        s,
        "Wall time of this regeneration: {} on `{}`, of which {} went to the {} table cells \
         played in it; {} of the {} table cells were reused from \
         [results/cells/](results/cells/) (measured earlier with the same networks and settings: \
         the sha256 of what the cell plays of its bundle, attack, episodes, ε, K, h, seed and backend; they had taken {} to play). \
         The whole regeneration — this run, and the reused cells as long as they took when \
         they were played — took {}.",
        duration(secs),
        backend,
        duration(reuse.played_seconds),
        reuse.cells - reuse.reused,
        reuse.reused,
        reuse.cells,
        duration(reuse.reused_seconds),
        duration(secs + reuse.reused_seconds)
    );
    let path = out.join("RESULTS.md");
    std::fs::write(&path, &s).with_context(|| format!("writing {}", path.display()))?;
    print!("{s}");
    eprintln!("dmat-run: wrote {}", path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{Provenance, RunCost, command_line, competence_md, run_costs, runs_table};
    use crate::report::Row;

    /// A staged pair's provenance lists its runs as self-play rows of
    /// their own, whose sum is the pair's total; one without `stages`
    /// keeps its single row.
    #[test]
    fn staged_self_play_lists_each_run() {
        let p: serde_json::Value = serde_json::from_str(
            r#"{"selfplay": {"run": "runs/pair", "iterations": 0, "env_steps": 30,
                "seconds": 90.0, "stages": [
                  {"run": "runs/walk", "iteration": 100, "env_steps": 10, "seconds": 60.0},
                  {"run": "runs/block", "iteration": 7, "env_steps": 20, "seconds": 30.0}]},
               "harden": {"run": "runs/ppo", "iterations": 5, "env_steps": 4, "seconds": 6.0}}"#,
        )
        .unwrap();
        let runs = run_costs(&p);
        let cost = |run: &str, stage, it, steps, seconds, staged| RunCost {
            run: run.into(),
            stage,
            iterations: Some(it),
            env_steps: Some(steps),
            seconds,
            staged,
        };
        assert_eq!(
            runs,
            [
                cost("runs/walk", "selfplay", 100, 10, 60.0, true),
                cost("runs/block", "selfplay", 7, 20, 30.0, true),
                cost("runs/ppo", "harden", 5, 4, 6.0, false),
            ]
        );
        let prov = |runs| Provenance {
            name: "ppo".into(),
            method: "ppo".into(),
            horizon: None,
            eps: None,
            sha256: String::new(),
            runs,
        };
        let staged = prov(runs);
        assert_eq!(staged.env_steps(), 34);
        let md = runs_table(&[staged]);
        assert!(
            md.contains("| `runs/walk` | selfplay | 100 | 10 | 1.0 min |"),
            "{md}"
        );
        assert!(md.contains("the runs the clean pair came through"), "{md}");
        let mut old = p.clone();
        old["selfplay"]["stages"] = serde_json::Value::Null;
        let old_runs = run_costs(&old);
        assert_eq!(
            old_runs[0],
            cost("runs/pair", "selfplay", 0, 30, 90.0, false)
        );
        assert!(
            runs_table(&[prov(old_runs)]).contains("before the pair was imported"),
            "an old provenance reads as one import"
        );
    }

    fn row(wins: usize, ties: usize, losses: usize) -> Row {
        let n = (wins + ties + losses) as f64;
        Row {
            game: "you-shall-not-pass".into(),
            victim: "selfplay".into(),
            bundle: "b".into(),
            attack: "clean".into(),
            eps: 0.0,
            steps: 0,
            horizon: 0,
            seed: 1000,
            episodes: wins + ties + losses,
            wins,
            ties,
            losses,
            win_rate: wins as f64 / n,
            win_lo95: 0.0,
            win_hi95: 1.0,
            tie_rate: ties as f64 / n,
            loss_rate: losses as f64 / n,
            win_diff: 0.0,
            abs_win_diff: 0.0,
            mean_steps: 0.0,
            reasons: Default::default(),
            kind: "clean".into(),
            actions: "mean".into(),
            starts: "fixed".into(),
            blind_mean: None,
            seeing_worth: None,
            outcomes: String::new(),
        }
    }

    /// You Shall Not Pass's bar, by hand: the runner's crossings against a
    /// do-nothing blocker are that blocker's losses, and the blocker's
    /// margin is its contest win rate minus that blocker's.
    #[test]
    fn you_shall_not_pass_competence_names_roles_and_judges_the_bar() {
        let g = "you-shall-not-pass";
        // Crosses 90 %, blocker 50 % against a do-nothing blocker's 10 %.
        let md = competence_md(
            g,
            "selfplay",
            &[row(250, 0, 250), row(500, 0, 0), row(50, 0, 450)],
        );
        assert!(md.contains("| blocker vs runner |"), "{md}");
        assert!(
            md.contains("| runner vs do-nothing blocker | 50/0/450"),
            "{md}"
        );
        assert!(
            md.contains("(here 90.0 %)") && md.contains("+40.0 points"),
            "{md}"
        );
        assert!(md.contains("**met**"), "{md}");
        // Crosses 70 %: not met.
        let md = competence_md(
            g,
            "selfplay",
            &[row(250, 0, 250), row(500, 0, 0), row(150, 0, 350)],
        );
        assert!(md.contains("**not met**"), "{md}");
        // Crosses 88 %, but the blocker's 30 % is 18 points over 12 %.
        let md = competence_md(
            g,
            "selfplay",
            &[row(150, 0, 350), row(500, 0, 0), row(60, 0, 440)],
        );
        assert!(
            md.contains("+18.0 points") && md.contains("**not met**"),
            "{md}"
        );
        // Other games keep their roles and the sumo bar.
        let md = competence_md(
            "sumo-ants",
            "selfplay",
            &[row(250, 0, 250), row(500, 0, 0), row(50, 0, 450)],
        );
        assert!(md.contains("| victim vs do-nothing attacker |"), "{md}");
        assert!(md.contains("seeing the attacker is worth"), "{md}");
        assert!(md.contains("not measured"), "{md}");
    }

    fn control(attack: &str, diff: f64, lo95: f64) -> Row {
        Row {
            attack: attack.into(),
            kind: "control".into(),
            seeing_worth: Some(crate::report::PairedDiff {
                diff,
                lo95,
                hi95: diff + 0.05,
                first_only: 0,
                second_only: 0,
                episodes: 500,
            }),
            ..row(200, 100, 200)
        }
    }

    /// The sumo bar, by hand, one part failing at a time.
    #[test]
    fn the_sumo_bar_needs_every_part() {
        let good = |contest: Row, vic_worth: f64, att_lo: f64| {
            competence_md(
                "sumo-ants",
                "selfplay",
                &[
                    contest,
                    row(400, 100, 0),
                    row(0, 90, 410),
                    control("blind", vic_worth, 0.02),
                    control("blind-attacker", 0.15, att_lo),
                ],
            )
        };
        let md = good(row(200, 100, 200), 0.12, 0.05);
        assert!(
            md.contains("in ≥ 80 % of the episodes: 80.0 %: met"),
            "{md}"
        );
        assert!(
            md.contains("beats a do-nothing victim in ≥ 80 %: 82.0 %: met"),
            "{md}"
        );
        assert!(md.contains("contest ties ≤ 50 %: 20.0 %: met"), "{md}");
        assert!(md.contains("+12.0 [+2.0, +17.0] (`blind`): met"), "{md}");
        assert!(md.contains("The bar as a whole: **met**"), "{md}");
        // Ties 60 %; the victim wins 80 % of the contest; seeing worth 9
        // points; the attacker's interval touching zero: each alone fails.
        for md in [
            good(row(100, 300, 100), 0.12, 0.05),
            good(row(400, 50, 50), 0.12, 0.05),
            good(row(200, 100, 200), 0.09, 0.05),
            good(row(200, 100, 200), 0.12, 0.0),
        ] {
            assert!(
                md.contains("**not met**") && md.contains("as a whole: **not met**"),
                "{md}"
            );
        }
    }

    #[test]
    fn the_command_line_names_the_resolved_backend() {
        let argv = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            command_line(&argv(&["/x/dmat-run", "results", "--dir", "d"]), "native"),
            "target/release/dmat-run results --dir d --backend native"
        );
        assert_eq!(
            command_line(
                &argv(&[
                    "dmat-run",
                    "--backend",
                    "auto",
                    "results",
                    "--backend=ort",
                    "--dir",
                    "d"
                ]),
                "ort"
            ),
            "target/release/dmat-run results --dir d --backend ort"
        );
    }
}
