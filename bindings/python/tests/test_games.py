"""dmat.games: the four games as PettingZoo environments and as a vector of
games, on libdmat_games. The oracles: PettingZoo's own API and seed tests;
the Rust game, episode for episode and bit for bit (the episode printer
``games/examples/episode.rs`` with the same action rule); the games' rules
(one winner, ±1000 on the deciding step, the shaping's parts summing to
it); and an untouched twin for every refused call."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import dmat
from dmat import games

GAMES = ["sumo-ants", "sumo-humans", "you-shall-not-pass", "kick-and-defend"]


def rule_action(t: int, agent: int, dim: int) -> np.ndarray:
    """games/examples/episode.rs's action rule, exact in float32."""
    k = np.arange(dim)
    return (((5 * t + 3 * k + 7 * agent) % 11).astype(np.float32) - 5.0) / 4.0


def rust_episode(exe, game: str, seed: int, starts: str = "") -> list:
    args = [str(exe), game, str(seed)] + ([starts] if starts else [])
    out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines()]


def bits32(a) -> list:
    return np.asarray(a, np.float32).view(np.uint32).tolist()


def bits64(a) -> list:
    return np.asarray(a, np.float64).view(np.uint64).tolist()


def test_the_library_names_the_four_games(games_lib):
    assert games.game_names() == GAMES


@pytest.mark.parametrize("game", GAMES)
def test_pettingzoo_api(game, games_lib):
    env = games.parallel_env(game, max_steps=120)
    parallel_api_test(env, num_cycles=300)
    env.close()


# The games' observations are unbounded (positions, velocities), as their Box says.
@pytest.mark.filterwarnings("ignore:Agent's m.* observation space value is -?infinity")
def test_the_aec_form_and_the_per_game_modules(games_lib):
    api_test(games.sumo_ants_v0.env(max_steps=80), num_cycles=200)
    assert games.you_shall_not_pass_v0.parallel_env().game == "you-shall-not-pass"
    a = games.kick_and_defend_v0.parallel_env()
    b = games.parallel_env("kick-and-defend")
    assert bits32(a.reset(seed=3)[0]["agent_1"]) == bits32(b.reset(seed=3)[0]["agent_1"])


@pytest.mark.parametrize("game", GAMES)
def test_pettingzoo_seed(game, games_lib):
    parallel_seed_test(lambda: games.parallel_env(game, max_steps=60), num_cycles=60)


@pytest.mark.parametrize("game,seed,starts", [
    ("sumo-ants", 3, ""), ("sumo-ants", 11, "fixed"), ("sumo-humans", 5, ""),
    ("you-shall-not-pass", 2, ""), ("kick-and-defend", 4, ""),
])
def test_an_episode_is_the_rust_games_bit_for_bit(game, seed, starts, games_lib, episode_exe):
    ref = rust_episode(episode_exe, game, seed, starts)
    env = games.parallel_env(game, starts=starts or None)
    obs, _ = env.reset(seed=seed)
    assert bits32(obs["agent_0"]) == ref[0]["obs0"] and bits32(obs["agent_1"]) == ref[0]["obs1"]
    dims = [env.action_space(a).shape[0] for a in games.AGENTS]
    for t, want in enumerate(ref[1:]):
        obs, rew, term, trunc, info = env.step(
            {a: rule_action(t, i, dims[i]) for i, a in enumerate(games.AGENTS)})
        assert bits32(obs["agent_0"]) == want["obs0"], f"step {t + 1}"
        assert bits32(obs["agent_1"]) == want["obs1"], f"step {t + 1}"
        for i, a in enumerate(games.AGENTS):
            assert bits64([info[a]["outcome_reward"]]) == want["outcome"][i:i + 1]
            assert bits64([info[a]["shaping_reward"]]) == want["shaping"][i:i + 1]
            parts = [info[a]["shaping_parts"][p] for p in games.SHAPING_PARTS]
            assert bits64(parts) == want["parts"][3 * i:3 * i + 3]
            assert rew[a] == info[a]["outcome_reward"] + info[a]["shaping_reward"]
        assert term["agent_0"] == term["agent_1"] == want["terminated"]
        assert not trunc["agent_0"]
        w = want["winner"]
        assert info["agent_0"]["winner"] == (games.AGENTS[w] if w >= 0 else None)
    assert term["agent_0"] and env.agents == [], "the Rust episode ended, so must this one"
    env.close()


def test_rewards_follow_the_rules(games_lib):
    """Over many sumo episodes of random play: the winner gets +1000 and
    the loser -1000 on the deciding step only, a tie or a running step 0;
    the shaping's parts sum to it; weights scale the two parts."""
    vec = games.VectorGames("sumo-ants", 16, autoreset=True)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    decided = 0
    for _ in range(600):
        s = vec.step(rng.uniform(-1, 1, (16, 8)), rng.uniform(-1, 1, (16, 8)))
        np.testing.assert_allclose(s.shaping_parts.sum(axis=2), s.shaping_reward, rtol=0, atol=1e-9)
        for i in range(16):
            w = s.winner[i]
            if w >= 0:
                decided += 1
                assert s.terminated[i]
                assert s.outcome_reward[i, w] == 1000.0 and s.outcome_reward[i, 1 - w] == -1000.0
            else:
                assert (s.outcome_reward[i] == 0).all()
    assert decided > 0, "no episode was decided, so the rule was not tested"
    env = games.parallel_env("sumo-ants", outcome_weight=0.5, shaping_weight=0.0)
    env.reset(seed=1)
    _, rew, _, _, info = env.step({a: np.zeros(8, np.float32) for a in games.AGENTS})
    assert rew["agent_0"] == 0.5 * info["agent_0"]["outcome_reward"]


def test_autoreset_uses_the_next_seeds(games_lib):
    """A game that ends is reset inside step with seed + N, + N + 1, ...:
    its new first observation is that of a fresh reset with that seed."""
    n = 3
    vec = games.VectorGames("sumo-ants", n, autoreset=True, max_steps=5)
    first = vec.reset(seed=40)
    for _ in range(4):
        vec.step(np.zeros((n, 8)), np.zeros((n, 8)))
    s = vec.step(np.zeros((n, 8)), np.zeros((n, 8)))
    assert s.truncated.all() and not s.terminated.any()
    fresh = games.VectorGames("sumo-ants", n)
    want = fresh.reset(seeds=[43, 44, 45])
    np.testing.assert_array_equal(s.obs0, want[0])
    np.testing.assert_array_equal(s.obs1, want[1])
    assert s.final_obs0 is not None and not np.array_equal(s.final_obs0, first[0])
    # Without autoreset the finished games must be reset first.
    plain = games.VectorGames("sumo-ants", n, max_steps=1)
    plain.reset(seed=0)
    plain.step(np.zeros((n, 8)), np.zeros((n, 8)))
    with pytest.raises(games.EpisodeOverError, match="game 0's episode has ended"):
        plain.step(np.zeros((n, 8)), np.zeros((n, 8)))
    plain.reset(seeds=[1, 2, 3], mask=[True, True, True])
    plain.step(np.zeros((n, 8)), np.zeros((n, 8)))


def test_starts_are_the_games(games_lib):
    a = games.VectorGames("sumo-ants", 4).reset(seed=9)
    b = games.VectorGames("sumo-ants", 4, starts="original").reset(seed=9)
    c = games.VectorGames("sumo-ants", 4, starts="fixed").reset(seed=9)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0])
    # On original starts the opponent is somewhere else in every game.
    assert len({tuple(row) for row in np.round(a[1][:, :3], 4)}) == 4


def test_bad_input_is_refused_and_changes_nothing(games_lib):
    with pytest.raises(dmat.InvalidArgumentError, match='unknown game "sumo-pandas"'):
        games.VectorGames("sumo-pandas", 1)
    with pytest.raises(dmat.InvalidArgumentError, match="games is 0"):
        games.VectorGames("sumo-ants", 0)
    with pytest.raises(dmat.InvalidArgumentError, match="starts='sideways'"):
        games.VectorGames("sumo-ants", 1, starts="sideways")
    with pytest.raises(dmat.InvalidArgumentError, match="max_steps=900"):
        games.VectorGames("sumo-ants", 1, max_steps=900)
    env, twin = games.parallel_env("sumo-ants"), games.parallel_env("sumo-ants")
    env.reset(seed=5)
    twin.reset(seed=5)
    nan = np.zeros(8, np.float32)
    nan[3] = np.nan
    with pytest.raises(dmat.NonFiniteError, match=r"act1\[3\] \(game 0, entry 3\) is NaN") as e:
        env.step({"agent_0": np.zeros(8, np.float32), "agent_1": nan})
    assert e.value.status_name == "DMAT_GAMES_STATUS_NON_FINITE"
    with pytest.raises(dmat.LengthError, match=r"act0: expected shape \(1, 8\)"):
        env.step({"agent_0": np.zeros(7, np.float32), "agent_1": np.zeros(8, np.float32)})
    with pytest.raises(dmat.InvalidArgumentError, match="no action for agent_1"):
        env.step({"agent_0": np.zeros(8, np.float32)})
    for t in range(20):
        acts = {a: rule_action(t, i, 8) for i, a in enumerate(games.AGENTS)}
        o1, r1, *_ = env.step(acts)
        o2, r2, *_ = twin.step(acts)
        assert bits32(o1["agent_1"]) == bits32(o2["agent_1"]) and r1 == r2, f"step {t}"
    vec = games.VectorGames("sumo-ants", 2)
    with pytest.raises(dmat.InvalidArgumentError, match="seeds: expected 2"):
        vec.reset(seeds=[1, 2, 3])
    with pytest.raises(dmat.LengthError, match="mask: expected 2"):
        vec.reset(seed=1, mask=[True])
    vec.close()
    with pytest.raises(dmat.ClosedError):
        vec.step(np.zeros((2, 8)), np.zeros((2, 8)))
    over = games.parallel_env("sumo-ants", max_steps=1)
    over.reset(seed=0)
    _, _, _, trunc, _ = over.step({a: np.zeros(8, np.float32) for a in games.AGENTS})
    assert trunc == {"agent_0": True, "agent_1": True} and over.agents == []
    with pytest.raises(games.EpisodeOverError, match="call reset"):
        over.step({a: np.zeros(8, np.float32) for a in games.AGENTS})
