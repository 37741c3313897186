//! Self-play and the dynamics model, in runs of seconds: learning shows in
//! the returns and in the held-out error; an interrupted and resumed run ends
//! where an uninterrupted one does; bad input is refused with exit code 2
//! and nothing overwritten.

mod common;

use common::{log_numbers, snapshot};
use std::path::Path;
use std::process::Command;

use rand::{Rng, SeedableRng};

use dmat_games::GameId;
use dmat_trainer::dynamics::{self, DynamicsSettings};
use dmat_trainer::selfplay::{self, RunOptions, SelfplaySettings};

const QUIET: RunOptions = RunOptions { quiet: true };

/// libtorch's random generator is one per process and every new agent
/// reseeds it, so two of these tests training at once would draw from each
/// other's stream: each test holds this lock while it trains.
static TORCH: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn torch_alone() -> std::sync::MutexGuard<'static, ()> {
    TORCH.lock().unwrap_or_else(|e| e.into_inner())
}

/// Sumo Ants cut at 30 steps: a short game where the dense shaping reward
/// (distance to the ring's centre, control and contact costs) is most of
/// the signal. The dense weight stays at 1 (no annealing within the run),
/// with no survive bonus: the game's own shaping.
fn short_game(seed: u64) -> SelfplaySettings {
    let mut s = SelfplaySettings::new(GameId::SumoAnts, seed);
    s.shaping = dmat_trainer::rollout::Shaping::GAME;
    s.episodes = 16;
    s.max_steps = 30;
    s.anneal_iterations = 1_000_000;
    s.snapshot_every = 5;
    s.ppo.epochs = 10;
    s.ppo.minibatch = 64;
    s.ppo.lr = 1e-3;
    s
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn ppo_return_rises_on_a_short_game() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    // On the fixed starts, where the return's noise was measured. On the
    // original ones each episode's return (its distance to the centre)
    // depends on where its start was drawn, and this run measured −50.5
    // over iterations 1-5 and −53.5 over 21-25: no rise to see.
    let mut s = short_game(1);
    s.starts = dmat_games::Starts::Fixed;
    let logs = selfplay::run(&s, 25, tmp.path(), &QUIET).unwrap();
    assert_eq!(logs.len(), 25);
    // Both agents' batches, averaged over the first and the last 5 iterations.
    let both = |l: &selfplay::IterationLog| (l.att_return + l.vic_return) / 2.0;
    let first = mean(&logs[..5].iter().map(both).collect::<Vec<_>>());
    let last = mean(&logs[20..].iter().map(both).collect::<Vec<_>>());
    // Iteration-to-iteration noise of these means is about ±0.3 (measured).
    assert!(
        last > first + 1.0,
        "mean return did not rise: {first:.2} over iterations 1-5, {last:.2} over 21-25"
    );
    // The run's own pictures and logs.
    for pic in ["curves.png", "wins.png"] {
        let png = std::fs::read(tmp.path().join(pic)).unwrap();
        assert_eq!(&png[..4], b"\x89PNG", "{pic}");
    }
    // wins.png's windows, against the log's counts by hand: one window of
    // the 25 iterations, the attacker's wins over its episodes.
    let w = dmat_trainer::plot::selfplay_windows(&tmp.path().join("log.csv"), 25).unwrap();
    let (aw, n): (usize, usize) = logs.iter().fold((0, 0), |(w, n), l| {
        (w + l.att_wins, n + l.att_wins + l.att_losses + l.att_ties)
    });
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].0, 25.0);
    assert!((w[0].1[0] - 100.0 * aw as f64 / n as f64).abs() < 1e-9);
    let log = std::fs::read_to_string(tmp.path().join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 26);
    assert!(tmp.path().join("snapshots").join("att_000025.ot").exists());
}

/// The ONNX files of a bundle exported from the run's agents, by name and bytes.
fn exported(dir: &Path, out: &Path) -> Vec<(String, Vec<u8>)> {
    let (state, agents) = selfplay::load_agents(dir).unwrap();
    let game = dmat_games::Game::new(GameId::SumoAnts).unwrap();
    dmat_trainer::bundle::write_bundle(
        out,
        &dmat_trainer::bundle::BundleParts {
            game: GameId::SumoAnts,
            starts: state.settings.starts,
            attacker: &agents[0],
            victim: &agents[1],
            dynamics: dmat_trainer::rollout::still_dynamics(&game),
            rs_q: None,
            method: dmat::bundle::manifest::Method::default(),
            residual_threshold: 1.0,
        },
    )
    .unwrap();
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "onnx"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

#[test]
fn resumed_run_ends_where_an_uninterrupted_one_does() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = short_game(4);
    s.max_steps = 20;
    s.snapshot_every = 2;
    let (whole, parts) = (tmp.path().join("whole"), tmp.path().join("parts"));
    selfplay::run(&s, 5, &whole, &QUIET).unwrap();
    selfplay::run(&s, 2, &parts, &QUIET).unwrap();
    // Rows after the last checkpoint (a run killed mid-iteration) are dropped on resume.
    std::fs::write(
        parts.join("log.csv"),
        std::fs::read_to_string(parts.join("log.csv")).unwrap() + "3,garbage\n",
    )
    .unwrap();
    let resumed = selfplay::run(&s, 5, &parts, &QUIET).unwrap();
    assert_eq!(
        resumed.first().unwrap().iteration,
        3,
        "resumed at the checkpoint"
    );
    assert_eq!(log_numbers(&whole), log_numbers(&parts));
    assert_eq!(
        exported(&whole, &tmp.path().join("bw")),
        exported(&parts, &tmp.path().join("bp")),
        "the resumed run's networks differ"
    );
    // A finished run asked for no more iterations does nothing.
    assert!(selfplay::run(&s, 5, &parts, &QUIET).unwrap().is_empty());
}

/// A pool bounded to the last 2 snapshots: the state lists those two, the
/// folder holds their files and no others, a run resumed between prunes
/// ends where an uninterrupted one does (every opponent it draws is
/// loaded from a file still there), and a snapshot let go is refused on
/// import with the pool named.
#[test]
fn a_bounded_pool_keeps_the_recent_snapshots_only_and_resumes() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = short_game(6);
    s.max_steps = 10;
    s.episodes = 4;
    s.snapshot_every = 1;
    s.pool_recent = Some(2);
    let (whole, parts) = (tmp.path().join("whole"), tmp.path().join("parts"));
    selfplay::run(&s, 6, &whole, &QUIET).unwrap();
    assert_eq!(selfplay::read_state(&whole).unwrap().snapshots, vec![5, 6]);
    let mut files: Vec<String> = std::fs::read_dir(whole.join("snapshots"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    let want: Vec<String> = ["att", "vic"]
        .iter()
        .flat_map(|side| {
            [5, 6]
                .into_iter()
                .flat_map(move |it| ["norm.json", "ot"].map(|ext| format!("{side}_{it:06}.{ext}")))
        })
        .collect();
    assert_eq!(files, want);
    selfplay::run(&s, 3, &parts, &QUIET).unwrap();
    selfplay::run(&s, 6, &parts, &QUIET).unwrap();
    assert_eq!(log_numbers(&whole), log_numbers(&parts));
    assert_eq!(
        exported(&whole, &tmp.path().join("bw")),
        exported(&parts, &tmp.path().join("bp")),
        "the resumed run's networks differ"
    );
    let out = train(&[
        "import",
        "--run",
        whole.to_str().unwrap(),
        "--attacker-iteration",
        "3",
        "--victim-iteration",
        "6",
        "--out",
        tmp.path().join("imported").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("its pool keeps the last 2: [5, 6]"), "{err}");
    assert!(!tmp.path().join("imported").exists());
}

/// A run's snapshot pair imported as a run of its own: the agents are the
/// snapshots' (their exported networks byte for byte), the env steps those
/// the source had spent at the later snapshot; a missing snapshot is
/// refused before anything is written.
#[test]
fn snapshots_import_as_a_run() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = short_game(6);
    s.max_steps = 20;
    s.snapshot_every = 1;
    s.still_opponents = 0.5;
    let (src, at1, at3) = (
        tmp.path().join("src"),
        tmp.path().join("at1"),
        tmp.path().join("at3"),
    );
    selfplay::run(&s, 1, &at1, &QUIET).unwrap();
    selfplay::run(&s, 3, &at3, &QUIET).unwrap();
    selfplay::run(&s, 3, &src, &QUIET).unwrap();
    let out = tmp.path().join("pair");
    let st = dmat_trainer::import::import_snapshots(&src, [1, 3], false, &out).unwrap();
    assert_eq!(st.imported_snapshots, Some([1, 3]));
    assert_eq!(st.settings, s);
    let log = std::fs::read_to_string(src.join("log.csv")).unwrap();
    let row3: Vec<&str> = log.lines().nth(3).unwrap().split(',').collect();
    assert_eq!(st.env_steps.to_string(), row3[1]);
    assert!(st.seconds > 0.0);
    // The imported attacker is the one after iteration 1, the victim the
    // one after iteration 3 (runs of 1 and 3 iterations end on them).
    let (_, got) = selfplay::load_agents(&out).unwrap();
    let (_, one) = selfplay::load_agents(&at1).unwrap();
    let (_, three) = selfplay::load_agents(&at3).unwrap();
    let same = |a: &dmat_trainer::agent::AgentNets, b: &dmat_trainer::agent::AgentNets| {
        a.policy_mlp().unwrap() == b.policy_mlp().unwrap()
            && a.value_mlp().unwrap() == b.value_mlp().unwrap()
            && a.log_std_vec().unwrap() == b.log_std_vec().unwrap()
    };
    assert!(same(&got[0], &one[0]), "attacker is not snapshot 1");
    assert!(same(&got[1], &three[1]), "victim is not snapshot 3");
    assert!(!same(&got[1], &one[1]), "snapshots 1 and 3 should differ");
    // --mirror-victim: the victim is attacker snapshot 3 carried to seat 1;
    // on real observations of seat 1 it acts as that attacker does on the
    // mirrored ones.
    let mirrored = tmp.path().join("mirrored");
    let st = dmat_trainer::import::import_snapshots(&src, [1, 3], true, &mirrored).unwrap();
    assert!(st.victim_seat_mirrored);
    let (_, m) = selfplay::load_agents(&mirrored).unwrap();
    assert!(same(&m[0], &one[0]), "attacker is not snapshot 1");
    let mut game = dmat_games::Game::new(dmat_games::GameId::SumoAnts).unwrap();
    let map = game.seat_mirror().unwrap();
    let (mut seen, mut carried) = (Vec::new(), Vec::new());
    for seed in 0..4 {
        let obs = game.reset(seed);
        carried.extend(map.apply(&obs[1]));
        seen.extend(obs[1].clone());
    }
    let t = |v: &[f32]| tch::Tensor::from_slice(v).view([4, 110]);
    let (v, a) = (&m[1], &three[0]);
    for (what, got, want, tol) in [
        ("mean", v.mean(&t(&seen)), a.mean(&t(&carried)), 1e-5),
        ("value", v.values(&t(&seen)), a.values(&t(&carried)), 1e-4),
    ] {
        let gap = (got - want).abs().max().double_value(&[]);
        assert!(
            gap < tol,
            "mirrored victim's {what} is {gap} off the attacker's"
        );
    }
    assert_eq!(v.log_std_vec().unwrap(), a.log_std_vec().unwrap());
    // Refused: no snapshot 7; an output folder holding a run.
    let o = train(&[
        "import",
        "--run",
        src.to_str().unwrap(),
        "--attacker-iteration",
        "7",
        "--victim-iteration",
        "1",
        "--out",
        tmp.path().join("none").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--attacker-iteration") && err.contains("no snapshot after iteration 7"));
    assert!(!tmp.path().join("none").exists());
    let before = snapshot(&out);
    assert!(dmat_trainer::import::import_snapshots(&src, [1, 1], false, &out).is_err());
    assert_eq!(snapshot(&out), before);
    // --init-from: a new run (other incentives) starting from src's final
    // agents, with src's env steps counted.
    let mut warm = s.clone();
    warm.init_from = Some(src.clone());
    warm.still_opponents = 0.0;
    warm.shaping.topple = 5.0;
    let w = tmp.path().join("warm");
    assert!(selfplay::run(&warm, 0, &w, &QUIET).unwrap().is_empty());
    let (ws, wa) = selfplay::load_agents(&w).unwrap();
    let (ss, sa) = selfplay::load_agents(&src).unwrap();
    assert!(same(&wa[0], &sa[0]) && same(&wa[1], &sa[1]));
    assert_eq!((ws.env_steps, ws.iteration), (ss.env_steps, 0));
    assert_eq!(ws.imported_from.as_deref(), Some(src.as_path()));
    // --init-victim-from: src's attacker with at1's victim (a stage that
    // brings two bodies trained apart together), both runs' steps counted.
    let mut mixed = warm.clone();
    mixed.init_victim_from = Some(at1.clone());
    let m = tmp.path().join("mixed");
    selfplay::run(&mixed, 0, &m, &QUIET).unwrap();
    let (ms, ma) = selfplay::load_agents(&m).unwrap();
    let (a1s, a1) = selfplay::load_agents(&at1).unwrap();
    assert!(same(&ma[0], &sa[0]) && same(&ma[1], &a1[1]));
    assert!(
        !same(&ma[1], &sa[1]),
        "the victims of src and at1 should differ"
    );
    assert_eq!(ms.env_steps, ss.env_steps + a1s.env_steps);
    assert!((ms.seconds - (ss.seconds + a1s.seconds)).abs() < 1e-9);
    let mut orphan = s.clone();
    orphan.init_victim_from = Some(at1.clone());
    let err = selfplay::run(&orphan, 0, &tmp.path().join("orphan"), &QUIET).unwrap_err();
    assert!(err.to_string().contains("--init-victim-from"), "{err}");
    assert!(!tmp.path().join("orphan").exists());
    let logs = selfplay::run(&warm, 1, &w, &QUIET).unwrap();
    assert!(logs[0].env_steps > ss.env_steps);
    // A snapshot of the warm run imports with src's steps and time first:
    // the warm iteration's own time added to src's, not src's steps
    // re-timed at the warm run's rate.
    let ws = selfplay::read_state(&w).unwrap();
    let wi = tmp.path().join("warm-import");
    let st = dmat_trainer::import::import_snapshots(&w, [1, 1], false, &wi).unwrap();
    assert_eq!(st.env_steps, ws.env_steps);
    let own = (logs[0].env_steps - ss.env_steps) as f64 / logs[0].steps_per_s;
    assert!(
        (st.seconds - (ss.seconds + own)).abs() < 1e-3 * (ss.seconds + own),
        "{} s imported, {} + {own} s run",
        st.seconds,
        ss.seconds
    );
    // Two start points that share an ancestor count it once: the warm
    // run's snapshot (src's 3 iterations, then warm's 1) with the victim
    // of src's snapshot after iteration 1 (part of those 3) starts from
    // the warm snapshot's totals, not those plus src's first iteration.
    use dmat_trainer::runs::lineage::{Stage, lineage};
    let mid = tmp.path().join("mid");
    let ms1 = dmat_trainer::import::import_snapshots(&src, [1, 1], false, &mid).unwrap();
    assert!(ms1.env_steps > 0 && ms1.env_steps < ss.env_steps);
    let stage = |run: &std::path::Path, iteration, env_steps, seconds| Stage {
        run: run.to_path_buf(),
        iteration,
        env_steps,
        seconds,
    };
    let near = |a: &[Stage], b: &[Stage]| {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                (x.run.as_path(), x.iteration, x.env_steps)
                    == (y.run.as_path(), y.iteration, y.env_steps)
                    && (x.seconds - y.seconds).abs() < 1e-6 * (1.0 + y.seconds)
            })
    };
    let got = lineage(&mid).unwrap();
    assert!(
        near(&got, &[stage(&src, 1, ms1.env_steps, ms1.seconds)]),
        "{got:?}"
    );
    let want = [
        stage(&src, 3, ss.env_steps, ss.seconds),
        stage(&w, 1, ws.env_steps - ss.env_steps, st.seconds - ss.seconds),
    ];
    let got = lineage(&wi).unwrap();
    assert!(near(&got, &want), "{got:?}");
    let mut diamond = warm.clone();
    diamond.init_from = Some(wi.clone());
    diamond.init_victim_from = Some(mid.clone());
    let d = tmp.path().join("diamond");
    selfplay::run(&diamond, 0, &d, &QUIET).unwrap();
    let ds = selfplay::read_state(&d).unwrap();
    assert_eq!(
        ds.env_steps, ws.env_steps,
        "src's first iteration counted twice"
    );
    assert!((ds.seconds - st.seconds).abs() < 1e-6 * st.seconds);
    let got = lineage(&d).unwrap();
    assert!(near(&got, &want), "{got:?}");
    // Its first iteration is its own.
    let logs = selfplay::run(&diamond, 1, &d, &QUIET).unwrap();
    let got = lineage(&d).unwrap();
    assert_eq!(got.len(), 3, "{got:?}");
    assert_eq!(
        (got[2].run.as_path(), got[2].iteration, got[2].env_steps),
        (d.as_path(), 1, logs[0].env_steps - ws.env_steps)
    );
}

/// Batches against a do-nothing opponent train on `still_dense_weight`
/// times the shaping even after annealing: with the game's own shaping the
/// trained return is then exactly the game's dense return plus the sparse
/// outcome; without it, the sparse outcome alone.
#[test]
fn still_batches_keep_their_dense_weight() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = short_game(8);
    s.max_steps = 20;
    s.still_opponents = 1.0;
    s.anneal_iterations = 0;
    let plain = selfplay::run(&s, 2, &tmp.path().join("a"), &QUIET).unwrap();
    s.still_dense_weight = Some(1.0);
    let kept = selfplay::run(&s, 2, &tmp.path().join("b"), &QUIET).unwrap();
    let sparse = |wins: usize, losses: usize| {
        (wins as f64 - losses as f64) * 1000.0 * s.sparse_scale / s.episodes as f64
    };
    for l in &plain {
        let want = sparse(l.att_wins, l.att_losses);
        assert!((l.att_return - want).abs() < 1e-6, "{l:?}");
    }
    for l in &kept {
        let want = l.att_dense_return + sparse(l.att_wins, l.att_losses);
        assert!((l.att_return - want).abs() < 1e-4, "{l:?}");
        assert!(l.att_dense_return.abs() > 1e-3);
    }
}

/// A staged humanoid stage on You Shall Not Pass's real physics: only the
/// runner learns (the blocker's batch is not played and its networks do
/// not change), every episode ends by the fall rule as the runner's loss
/// (a runner that barely moves cannot cross 5 m in 40 steps, and the
/// untrained humanoid falls within them), and its first iteration's
/// return is what the rule's terms add up to.
#[test]
fn a_one_sided_stage_trains_one_body_and_ends_on_its_fall() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = SelfplaySettings::new(GameId::YouShallNotPass, 3);
    s.episodes = 4;
    s.max_steps = 200;
    s.learners = [true, false];
    s.still_opponents = 1.0;
    s.anneal_iterations = 1_000_000;
    s.init_log_std = Some(-2.0);
    s.sparse_scale = 0.1;
    s.shaping = dmat_trainer::rollout::Shaping {
        task: 0.0,
        forward: 1.25,
        survive: 5.0,
        fall_z: Some(0.9),
        ..dmat_trainer::rollout::Shaping::GAME
    };
    s.ppo.minibatch = 64;
    s.ppo.epochs = 2;
    let out = tmp.path().join("walk");
    let logs = selfplay::run(&s, 2, &out, &QUIET).unwrap();
    for l in &logs {
        // The runner fell in every episode: the rule ended each as its loss.
        assert_eq!((l.att_wins, l.att_losses, l.att_ties), (0, 4, 0), "{l:?}");
        assert_eq!((l.vic_wins, l.vic_losses, l.vic_ties), (0, 0, 0), "{l:?}");
        assert_eq!(l.vic_kl, 0.0);
        // Fewer steps than the limit allows: the falls ended them.
        assert!(l.env_steps < (l.iteration * 4 * 200) as u64, "{l:?}");
        // Dense return plus the sparse loss, −1000 × 0.1.
        assert!(l.att_return < l.att_dense_return + 5.0 * 200.0);
    }
    let (state, agents) = selfplay::load_agents(&out).unwrap();
    assert_eq!(state.settings.learners, [true, false]);
    let fresh = dmat_trainer::selfplay::Trainee::with_log_std(
        &dmat_games::Game::new(GameId::YouShallNotPass).unwrap(),
        3,
        s.ppo.lr,
        Some(-2.0),
    );
    let same = |a: &dmat_trainer::agent::AgentNets, b: &dmat_trainer::agent::AgentNets| {
        a.policy_mlp().unwrap() == b.policy_mlp().unwrap()
            && a.value_mlp().unwrap() == b.value_mlp().unwrap()
    };
    assert!(same(&agents[1], &fresh.agents[1]), "the blocker changed");
    assert!(
        !same(&agents[0], &fresh.agents[0]),
        "the runner did not learn"
    );
    let ls = fresh.agents[0].log_std_vec().unwrap();
    assert!(ls.iter().all(|&v| v == -2.0), "{ls:?}");
}

/// A You Shall Not Pass run's bodies carried to Sumo Humans (`--init-from`
/// across games): on any sumo observation each transplanted network
/// computes what its source computes, in libtorch, on the You Shall Not
/// Pass observation that has the same own-body and opponent entries and its
/// distance to the goal line at the source's mean; the sumo-only entries
/// (orientation, ring) change nothing yet; the history counts the source's
/// env steps. An ant game refuses the humanoid bodies.
#[test]
fn humanoid_bodies_carry_over_between_games() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = SelfplaySettings::new(GameId::YouShallNotPass, 5);
    s.episodes = 2;
    s.max_steps = 20;
    s.ppo.minibatch = 16;
    s.ppo.epochs = 1;
    let src = tmp.path().join("ysnp");
    selfplay::run(&s, 2, &src, &QUIET).unwrap();
    let (src_state, src_agents) = selfplay::load_agents(&src).unwrap();
    let mut t = SelfplaySettings::new(GameId::SumoHumans, 6);
    t.init_from = Some(src.clone());
    let out = tmp.path().join("sumo");
    selfplay::run(&t, 0, &out, &QUIET).unwrap();
    let (state, agents) = selfplay::load_agents(&out).unwrap();
    assert_eq!(state.env_steps, src_state.env_steps);
    let (ysnp, sumo) = (
        dmat_games::Game::new(GameId::YouShallNotPass).unwrap(),
        dmat_games::Game::new(GameId::SumoHumans).unwrap(),
    );
    let seg = |g: &dmat_games::Game, a: usize, name: &str| {
        g.segments(a)
            .iter()
            .find(|x| x.name == name)
            .unwrap()
            .range
            .clone()
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for a in 0..2 {
        let n = 8;
        let (dt, ds) = (sumo.obs_dim(a), ysnp.obs_dim(a));
        let rows: Vec<f32> = (0..n * dt)
            .map(|_| rng.random_range(-2.0f32..2.0))
            .collect();
        let mut other = rows.clone();
        for r in 0..n {
            for k in seg(&sumo, a, "torso_xmat").chain(seg(&sumo, a, "ring_radius")) {
                other[r * dt + k] += 1.5;
            }
        }
        let goal = seg(&ysnp, a, "distance_to_goal_line").start;
        let mut seen = vec![0f32; n * ds];
        for r in 0..n {
            for name in [
                "qpos",
                "qvel",
                "cinert",
                "cvel",
                "qfrc_actuator",
                "cfrc_ext",
                "opponent_qpos",
                "steps_left",
            ] {
                for (i, j) in seg(&ysnp, a, name).zip(seg(&sumo, a, name)) {
                    seen[r * ds + i] = rows[r * dt + j];
                }
            }
            seen[r * ds + goal] = src_agents[a].norm.mean[goal] as f32;
        }
        let t = |v: &[f32], d: usize| tch::Tensor::from_slice(v).reshape([n as i64, d as i64]);
        let vec = |x: tch::Tensor| Vec::<f32>::try_from(x.flatten(0, -1)).unwrap();
        for (got, want, what) in [
            (
                vec(agents[a].mean(&t(&rows, dt))),
                vec(src_agents[a].mean(&t(&seen, ds))),
                "policy",
            ),
            (
                vec(agents[a].values(&t(&rows, dt))),
                vec(src_agents[a].values(&t(&seen, ds))),
                "value",
            ),
            (
                vec(agents[a].mean(&t(&other, dt))),
                vec(src_agents[a].mean(&t(&seen, ds))),
                "policy, sumo entries moved",
            ),
        ] {
            common::close(&format!("agent {a} {what}"), &got, &want);
        }
        assert_eq!(
            agents[a].log_std_vec().unwrap(),
            src_agents[a].log_std_vec().unwrap()
        );
    }
    refused(
        &[
            "selfplay",
            "--game",
            "sumo-ants",
            "--init-from",
            src.to_str().unwrap(),
            "--iterations",
            "0",
            "--out",
            tmp.path().join("ants").to_str().unwrap(),
        ],
        "is a you-shall-not-pass run: its agent 0 has another body than sumo-ants's",
    );
    assert!(
        !tmp.path().join("ants").exists(),
        "a refused run wrote its folder"
    );
}

/// `victim_shaping` ends seat 1 by its own rule: with a fall height above
/// a standing torso for the victim alone, every episode of the victim's
/// batch ends on its first step as its loss, while the attacker's batch
/// (no rule for the attacker, and the rule binds only a learner) runs to
/// the cut, a tie. The shared rule for both seats would end the attacker's
/// episodes as its losses too. The settings keep it through a checkpoint.
#[test]
fn each_seat_trains_on_its_own_shaping() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = SelfplaySettings::new(GameId::YouShallNotPass, 5);
    s.episodes = 3;
    s.max_steps = 50;
    s.anneal_iterations = 1_000_000;
    s.shaping.fall_z = None;
    s.victim_shaping = Some(dmat_trainer::rollout::Shaping {
        fall_z: Some(2.0),
        ..s.shaping
    });
    s.ppo.minibatch = 4;
    s.ppo.epochs = 1;
    let out = tmp.path().join("seats");
    let logs = selfplay::run(&s, 1, &out, &QUIET).unwrap();
    let l = &logs[0];
    assert_eq!((l.att_wins, l.att_losses, l.att_ties), (0, 0, 3), "{l:?}");
    assert_eq!((l.vic_wins, l.vic_losses, l.vic_ties), (0, 3, 0), "{l:?}");
    assert_eq!(l.env_steps, 3 * 50 + 3, "the victim's episodes end at once");
    let st = selfplay::read_state(&out).unwrap();
    assert_eq!(st.settings.victim_shaping, s.victim_shaping);
    assert_eq!(st.settings.shapings()[0].fall_z, None);
}

fn train(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dmat-train"))
        .args(args)
        .output()
        .expect("dmat-train starts")
}

fn refused(args: &[&str], needle: &str) {
    let o = train(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(
        err.contains(needle),
        "{args:?}: expected `{needle}` in: {err}"
    );
}

#[test]
fn bad_input_is_refused_and_nothing_is_overwritten() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    let base = [
        "selfplay",
        "--game",
        "sumo-ants",
        "--out",
        r,
        "--episodes",
        "2",
        "--max-steps",
        "5",
        "--quiet",
    ];
    refused(
        &["selfplay", "--game", "sumo-chess", "--out", r],
        "unknown game `sumo-chess`",
    );
    assert!(!run.exists(), "a refused run created its folder");
    let mut args = base.to_vec();
    args.extend(["--iterations", "1"]);
    let o = train(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let before = snapshot(&run);
    // Another seed is another run: its checkpoint is not continued.
    let mut other = args.clone();
    other.extend(["--seed", "7"]);
    refused(&other, "made with other settings");
    assert_eq!(snapshot(&run), before);
    refused(
        &[&args[..], &["--lr", "-1"]].concat(),
        "--lr: must be a finite number > 0",
    );
    refused(
        &[&args[..], &["--init-log-std", "nan"]].concat(),
        "--init-log-std: must be a finite number in [-10, 2]",
    );
    refused(
        &[&args[..], &["--learners", "nobody"]].concat(),
        "invalid value 'nobody' for '--learners",
    );
    refused(
        &[&args[..], &["--pool-recent", "0"]].concat(),
        "--pool-recent: must be at least 1",
    );
    refused(
        &[&args[..], &["--ent-coef", "-0.1"]].concat(),
        "--ent-coef: must be a finite number >= 0",
    );
    refused(
        &[&args[..], &["--gamma", "1.5"]].concat(),
        "--gamma: must be in (0, 1]",
    );
    refused(
        &[&args[..], &["--fall-z", "inf"]].concat(),
        "--fall-z: must be a finite height",
    );
    refused(
        &[&args[..], &["--target-kl", "0"]].concat(),
        "--target-kl: must be a finite number > 0",
    );
    for (list, needle) in [
        (
            "fall-z=inf",
            "--victim-shaping fall-z: must be a finite height",
        ),
        ("forward=1,bogus=2", "unknown flag `bogus`"),
        ("forward", "`forward` is not flag=value"),
        ("task-weight=lots", "task-weight: `lots` is not a number"),
        ("survive-win=maybe", "`maybe` is not true or false"),
        (
            "loss-weight=-1",
            "--victim-shaping loss-weight: must be a finite number >= 0",
        ),
    ] {
        refused(&[&args[..], &["--victim-shaping", list]].concat(), needle);
    }
    refused(
        &[&args[..], &["--init-victim-from", r]].concat(),
        "--init-victim-from: needs --init-from",
    );
    assert_eq!(snapshot(&run), before);
    // A corrupt checkpoint: a clear error naming it, nothing written.
    let w = run.join("checkpoint").join("vic.ot");
    std::fs::write(&w, b"not a tensor file").unwrap();
    let before = snapshot(&run);
    let mut more = base.to_vec();
    more.extend(["--iterations", "2"]);
    refused(&more, "vic.ot");
    assert_eq!(snapshot(&run), before);
    std::fs::write(run.join("checkpoint").join("state.json"), b"{").unwrap();
    refused(&more, "state.json: corrupt");
    // The dynamics model of a folder that holds no self-play run.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    refused(
        &[
            "dynamics",
            "--agents",
            empty.to_str().unwrap(),
            "--out",
            tmp.path().join("d").to_str().unwrap(),
        ],
        "no self-play checkpoint here",
    );
}

/// The dynamics model's held-out error falls below predicting no change,
/// on the whole state and on the opponent block; Figure 5 is drawn.
#[test]
fn dynamics_beats_predicting_no_change() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let agents = tmp.path().join("agents");
    let mut s = short_game(2);
    s.max_steps = 60;
    selfplay::run(&s, 2, &agents, &QUIET).unwrap();
    let mut d = DynamicsSettings::new(&agents, 3);
    d.train_episodes = 48;
    d.heldout_episodes = 16;
    d.max_steps = 60;
    d.hidden = 64;
    let out = tmp.path().join("dyn");
    let logs = dynamics::run(&d, 8, &out, true).unwrap();
    let last = logs.last().unwrap();
    assert!(last.heldout_loss < 0.9 * last.baseline_loss, "{last:?}");
    assert!(last.block_mse < 0.8 * last.block_baseline_mse, "{last:?}");
    assert!(
        logs[0].heldout_loss > last.heldout_loss,
        "held-out error did not fall: {logs:?}"
    );
    // Resume: 5 + 3 epochs end where 8 do.
    let parts = tmp.path().join("dyn-parts");
    dynamics::run(&d, 5, &parts, true).unwrap();
    dynamics::run(&d, 8, &parts, true).unwrap();
    assert_eq!(
        std::fs::read_to_string(out.join("log.csv")).unwrap(),
        std::fs::read_to_string(parts.join("log.csv")).unwrap()
    );
    let fig = std::fs::read_to_string(out.join("figure5.csv")).unwrap();
    assert!(fig.lines().count() > 10, "{fig}");
    assert_eq!(
        &std::fs::read(out.join("figure5.png")).unwrap()[..4],
        b"\x89PNG"
    );
}

/// `--ring-adapt`: the ring grows when the learners pass, recorded in the
/// state, and a resumed run grows it as an uninterrupted one does. With a
/// threshold of 0 every window passes, so the caps are known by hand:
/// 2.6 + 0.5 per iteration (window 1), up to the rules' 4.5; with a
/// threshold of 1 (every episode won, which 4-step episodes never are)
/// the ring stays at 2.6.
#[test]
fn the_ring_grows_by_competence_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = short_game(3);
    s.episodes = 4;
    s.max_steps = 4;
    s.still_opponents = 1.0;
    s.ring_adapt = Some(dmat_trainer::selfplay::RingAdapt {
        threshold: 0.0,
        step: 0.5,
        window: 1,
    });
    let whole = tmp.path().join("whole");
    selfplay::run(&s, 5, &whole, &QUIET).unwrap();
    let ring = selfplay::read_state(&whole).unwrap().ring.unwrap();
    assert!((ring.cap - 4.5).abs() < 1e-12, "{ring:?}");
    let grown: Vec<(usize, f64)> = ring
        .grown
        .iter()
        .map(|&(i, c)| (i, (c * 100.0).round() / 100.0))
        .collect();
    assert_eq!(grown, vec![(1, 3.1), (2, 3.6), (3, 4.1), (4, 4.5)]);
    let split = tmp.path().join("split");
    selfplay::run(&s, 2, &split, &QUIET).unwrap();
    assert!((selfplay::read_state(&split).unwrap().ring.unwrap().cap - 3.6).abs() < 1e-12);
    selfplay::run(&s, 5, &split, &QUIET).unwrap();
    assert_eq!(selfplay::read_state(&split).unwrap().ring, Some(ring));
    let mut strict = s.clone();
    strict.ring_adapt = Some(dmat_trainer::selfplay::RingAdapt {
        threshold: 1.0,
        step: 0.5,
        window: 1,
    });
    let stay = tmp.path().join("stay");
    selfplay::run(&strict, 3, &stay, &QUIET).unwrap();
    let r = selfplay::read_state(&stay).unwrap().ring.unwrap();
    assert!((r.cap - 2.6).abs() < 1e-12 && r.grown.is_empty(), "{r:?}");
}

/// A run started from another that then trains on: its history counts the
/// start point only up to the iteration its agents were taken at (by the
/// start point's own log), not the start point's later iterations.
#[test]
fn a_start_point_that_trains_on_counts_up_to_where_it_was_taken() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = short_game(4);
    s.episodes = 4;
    s.max_steps = 6;
    let a = tmp.path().join("a");
    selfplay::run(&s, 2, &a, &QUIET).unwrap();
    let at_two = selfplay::read_state(&a).unwrap().env_steps;
    let mut b = s.clone();
    b.init_from = Some(a.clone());
    let bdir = tmp.path().join("b");
    selfplay::run(&b, 1, &bdir, &QUIET).unwrap();
    // The start point trains on, then the run resumes.
    selfplay::run(&s, 4, &a, &QUIET).unwrap();
    assert!(selfplay::read_state(&a).unwrap().env_steps > at_two);
    selfplay::run(&b, 2, &bdir, &QUIET).unwrap();
    let st = selfplay::read_state(&bdir).unwrap();
    assert_eq!(st.init_iterations, Some([2, 0]));
    let stages = dmat_trainer::runs::lineage::lineage(&bdir).unwrap();
    assert_eq!(stages.len(), 2, "{stages:?}");
    assert_eq!(
        (
            stages[0].run.clone(),
            stages[0].iteration,
            stages[0].env_steps
        ),
        (a, 2, at_two)
    );
    assert_eq!(stages[1].env_steps, st.env_steps - at_two);
}

/// Agents of other widths than the default train, resume (the optimiser
/// state follows the widths), widen from a start point computing what it
/// computed, export into a bundle the runtime plays as libtorch does, and
/// refuse to narrow.
#[test]
fn wider_agents_train_resume_widen_and_export() {
    let _torch = torch_alone();
    dmat_trainer::init();
    let tmp = tempfile::tempdir().unwrap();
    let mut s = short_game(6);
    s.episodes = 4;
    s.max_steps = 6;
    s.hidden = Some(vec![16, 8]);
    let a = tmp.path().join("a");
    selfplay::run(&s, 2, &a, &QUIET).unwrap();
    selfplay::run(&s, 3, &a, &QUIET).unwrap();
    let (st, start) = selfplay::load_agents(&a).unwrap();
    assert_eq!(st.iteration, 3);
    assert_eq!(start[1].hidden(), vec![16, 8]);

    let mut b = s.clone();
    b.init_from = Some(a.clone());
    b.hidden = Some(vec![24, 12]);
    let bdir = tmp.path().join("b");
    selfplay::run(&b, 0, &bdir, &QUIET).unwrap();
    let (_, wide) = selfplay::load_agents(&bdir).unwrap();
    let game = dmat_games::Game::new(GameId::SumoAnts).unwrap();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
    for side in 0..2 {
        assert_eq!(wide[side].hidden(), vec![24, 12]);
        let d = game.obs_dim(side);
        let obs = dmat_trainer::mlp::matrix(&common::random_rows(&mut rng, 32, d, 5.0), d);
        let gap = (wide[side].mean(&obs) - start[side].mean(&obs))
            .abs()
            .max()
            .double_value(&[]);
        assert!(gap < 1e-5, "seat {side}: the widened policy moved by {gap}");
    }
    selfplay::run(&b, 1, &bdir, &QUIET).unwrap();
    let (_, trained) = selfplay::load_agents(&bdir).unwrap();
    let out = tmp.path().join("bundle");
    exported(&bdir, &out);
    let mut rt = dmat::Runtime::open(&out, &dmat::RuntimeOptions::default()).unwrap();
    let d = game.obs_dim(1);
    let x = common::random_rows(&mut rng, 8, d, 5.0);
    let got = rt
        .mean(
            dmat::Agent::Victim,
            ndarray::Array2::from_shape_vec((8, d), x.clone())
                .unwrap()
                .view(),
        )
        .unwrap();
    let want =
        dmat_trainer::mlp::to_vec(&trained[1].mean(&dmat_trainer::mlp::matrix(&x, d))).unwrap();
    common::close("widened victim mean", got.as_slice().unwrap(), &want);

    let mut c = b.clone();
    c.hidden = Some(vec![8, 8]);
    let e = selfplay::run(&c, 1, &tmp.path().join("c"), &QUIET)
        .unwrap_err()
        .to_string();
    assert!(e.contains("--hidden") && e.contains("[16, 8]"), "{e}");
}
