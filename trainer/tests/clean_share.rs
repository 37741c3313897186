//! dmat hardening's clean share (`harden --clean-episodes K`): in each
//! batch the first K episodes play clean, the rest under the training
//! attack. The oracle is the rollout's own record of the true
//! observations: in a clean episode the victim acted on exactly them at
//! every step, in an attacked one on something else.

use dmat::{AttackConfig, AttackKind};
use dmat_games::GameId;
use dmat_trainer::harden::{HardenMethod, HardenSettings};
use dmat_trainer::rollout::{self, RolloutConfig, rollout_runtime, still_dynamics};
use dmat_trainer::selfplay::{self, RunOptions, SelfplaySettings};

#[test]
fn the_first_episodes_of_a_batch_play_clean() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("selfplay");
    let mut s = SelfplaySettings::new(GameId::SumoAnts, 1);
    s.episodes = 4;
    s.max_steps = 12;
    s.ppo.minibatch = 32;
    selfplay::run(&s, 1, &run, &RunOptions { quiet: true }).unwrap();
    let (sp, agents) = selfplay::load_agents(&run).unwrap();
    let g = sp.settings.new_game().unwrap();
    let mut rt = rollout_runtime(
        &tmp.path().join("rt"),
        GameId::SumoAnts,
        sp.settings.starts,
        &agents[0],
        &agents[1],
        still_dynamics(&g),
        sp.backend,
    )
    .unwrap();
    let ls = [
        agents[0].log_std_vec().unwrap(),
        agents[1].log_std_vec().unwrap(),
    ];
    let cfg = RolloutConfig {
        episodes: 4,
        max_steps: 12,
        dense_weight: 1.0,
        shaping: sp.settings.shapings(),
        sparse_scale: 0.1,
        seed: 5,
        starts: sp.settings.starts,
        ring_max: None,
        stochastic: [false, true],
        learn: [false, true],
        attack: Some(AttackConfig {
            eps: 1.5,
            steps: 3,
            ..AttackConfig::new(AttackKind::Fla)
        }),
        record_transitions: true,
        record_residuals: false,
        clean_games: 2,
        adv_probe: None,
    };
    let r = rollout::play(GameId::SumoAnts, &mut rt, [&ls[0], &ls[1]], &cfg).unwrap();
    let d = g.obs_dim(1);
    for (i, seg) in r.segments[1].iter().enumerate() {
        let truth: Vec<f32> = r
            .transitions
            .iter()
            .filter(|t| t.episode == i)
            .flat_map(|t| t.obs[1].clone())
            .collect();
        assert_eq!(seg.obs.len(), truth.len(), "episode {i}");
        let same_steps = seg
            .obs
            .chunks(d)
            .zip(truth.chunks(d))
            .filter(|(a, b)| a == b)
            .count();
        let steps = truth.len() / d;
        if i < 2 {
            assert_eq!(
                same_steps, steps,
                "clean episode {i} acted on the true view"
            );
        } else {
            assert_eq!(
                same_steps, 0,
                "attacked episode {i}: the attack moved every step"
            );
        }
    }
}

#[test]
fn the_clean_share_is_dmats_and_leaves_some_attacked_play() {
    let dir = std::path::Path::new("runs/x");
    let mut h = HardenSettings::new(HardenMethod::Dmat, dir, 1);
    h.dynamics = Some(dir.into());
    h.clean_episodes = 4;
    assert!(h.validate().is_ok());
    h.clean_episodes = h.episodes;
    let e = h.validate().unwrap_err().to_string();
    assert!(
        e.contains("--clean-episodes") && e.contains("leaves none under the attack"),
        "{e}"
    );
    let mut p = HardenSettings::new(HardenMethod::Sappo, dir, 1);
    p.clean_episodes = 2;
    let e = p.validate().unwrap_err().to_string();
    assert!(e.contains("the option is dmat's"), "{e}");
    // A state written before the option existed reads as none.
    let mut json = serde_json::to_value(HardenSettings::new(HardenMethod::Ppo, dir, 1)).unwrap();
    assert!(json.get("clean_episodes").is_none());
    json.as_object_mut().unwrap().remove("clean_episodes");
    let back: HardenSettings = serde_json::from_value(json).unwrap();
    assert_eq!(back.clean_episodes, 0);
}
