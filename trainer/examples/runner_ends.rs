//! How a You Shall Not Pass runner's episodes end against a do-nothing
//! blocker (or, with `contest`, against the run's own blocker), both
//! acting on their means: for each episode the outcome, where the runner's
//! torso ended and how low it went, and where the blocker's was and how low
//! it went, so a reader sees whose falls end the episodes and where.
//!
//! `cargo run --release -p dmat-trainer --example runner_ends -- RUN [EPISODES] [SEED] [contest]`

use std::path::PathBuf;

use dmat_games::{Game, GameId, Outcome};
use dmat_trainer::agent::AgentNets;
use dmat_trainer::rollout::{self, RolloutConfig, Shaping, rollout_runtime, still_dynamics};
use dmat_trainer::selfplay;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let run = PathBuf::from(
        args.next()
            .ok_or("usage: runner_ends RUN [EPISODES] [SEED] [contest]")?,
    );
    let episodes: usize = args.next().map_or(Ok(32), |n| n.parse())?;
    let seed: u64 = args.next().map_or(Ok(7000), |n| n.parse())?;
    let contest = match args.next().as_deref() {
        None => false,
        Some("contest") => true,
        Some(other) => {
            return Err(
                format!("the fourth argument is `contest` or nothing, not `{other}`").into(),
            );
        }
    };
    dmat_trainer::init();
    let (state, agents) = selfplay::load_agents(&run)?;
    let id = GameId::YouShallNotPass;
    // The run's own starts (You Shall Not Pass's are fixed either way).
    let starts = state.settings.starts;
    let game = Game::new(id)?.with_starts(starts);
    let still = AgentNets::still(game.obs_dim(1), game.act_dim(1));
    let blocker = if contest { &agents[1] } else { &still };
    let scratch = tempfile::tempdir()?;
    let mut rt = rollout_runtime(
        scratch.path(),
        id,
        starts,
        &agents[0],
        blocker,
        still_dynamics(&game),
        state.backend,
    )?;
    let cfg = RolloutConfig {
        episodes,
        max_steps: dmat_games::MAX_STEPS,
        dense_weight: 1.0,
        shaping: [Shaping::GAME; 2],
        sparse_scale: 0.0,
        seed,
        starts,
        ring_max: None,
        stochastic: [false, false],
        learn: [true, false],
        attack: None,
        record_transitions: true,
        record_residuals: false,
        clean_games: 0,
        adv_probe: None,
    };
    let ls = [agents[0].log_std_vec()?, blocker.log_std_vec()?];
    let r = rollout::play(id, &mut rt, [&ls[0], &ls[1]], &cfg)?;
    // The runner's own qpos opens its observation (root x, y, z); the
    // blocker's qpos opens the opponent block after the runner's 356.
    let opp = 356;
    println!(
        "episode,outcome,steps,runner_x,runner_y,runner_min_z,blocker_x,blocker_y,blocker_min_z"
    );
    let mut crossed = 0;
    for (e, outcome) in r.outcomes.iter().enumerate() {
        let steps: Vec<_> = r.transitions.iter().filter(|t| t.episode == e).collect();
        let last = &steps.last().ok_or("an episode without steps")?.next_obs[0];
        let min_z = |i: usize| {
            steps
                .iter()
                .map(|t| t.next_obs[0][i])
                .fold(f32::INFINITY, f32::min)
        };
        if *outcome == Outcome::Win(0) {
            crossed += 1;
        }
        println!(
            "{e},{outcome:?},{},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2}",
            steps.len(),
            last[0],
            last[1],
            min_z(2),
            last[opp],
            last[opp + 1],
            min_z(opp + 2)
        );
    }
    println!("crossed {crossed} of {episodes}");
    Ok(())
}
