"""dmat.TransitionLog: rows are checked as they are added, episodes as the
log saves, and what it saves is the documented format (read back here with
NumPy alone; the trainer's reader is tested against the same files from
Rust)."""

from __future__ import annotations

import numpy as np
import pytest

import dmat


def play(log: dmat.TransitionLog, episode: int, steps: int, done: bool, start: float = 0.0) -> None:
    """Logs `steps` steps of a toy two-agent walk: observations 3 and 2,
    actions 2 and 1; each step's next observation is the next step's."""
    o = [np.array([start + t, 1.0, -t]) for t in range(steps + 1)]
    v = [np.array([0.5 * t, 2.0]) for t in range(steps + 1)]
    for t in range(steps):
        log.step(episode, o[t], v[t], [0.1, -0.1], [float(t)], o[t + 1], v[t + 1],
                 reward_vic=float(t == steps - 1), done=done and t == steps - 1)


def test_a_log_saves_in_the_documented_format(tmp_path):
    log = dmat.TransitionLog()
    play(log, 7, 4, True)
    play(log, 2, 3, False, start=10.0)
    assert len(log) == 7
    log.save(tmp_path / "play.npz")
    with np.load(tmp_path / "play.npz") as z:
        assert sorted(z.files) == sorted(dmat.transitions.ARRAYS)
        assert z["obs_att"].shape == (7, 3) and z["obs_att"].dtype == np.float32
        assert z["act_vic"].shape == (7, 1)
        assert z["done"].dtype == np.bool_
        assert z["episode"].dtype == np.int64
        assert list(z["episode"]) == [7, 7, 7, 7, 2, 2, 2]
        assert list(z["done"]) == [False, False, False, True, False, False, False]
        np.testing.assert_array_equal(z["next_obs_att"][:3], z["obs_att"][1:4])
        assert list(z["reward_vic"]) == [0, 0, 0, 1, 0, 0, 1]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"obs_att": [1.0, np.nan, 0.0]}, r"obs_att: row 3, column 1: nan is not a finite float32"),
        ({"act_att": [0.0]}, r"act_att: row 3: 1 values, expected 2"),
        ({"next_obs_att": [0.0, 0.0]}, r"next_obs_att: row 3: 2 values, expected 3"),
        ({"reward_vic": np.inf}, r"reward_vic: row 3: inf is not a finite float32"),
        ({"reward_vic": 1e39}, r"reward_vic: row 3: 1e\+39 is not a finite float32"),
        ({"episode": -1}, r"episode: row 3: -1, expected an id >= 0"),
        ({"episode": 1.5}, r"episode: row 3: 1.5, expected an id >= 0"),
        ({"obs_vic": []}, r"obs_vic: row 3: 0 values, expected 2"),
    ],
)
def test_a_bad_row_is_refused_by_name_and_not_added(change, message):
    log = dmat.TransitionLog()
    play(log, 0, 3, True)
    row = dict(episode=1, obs_att=[0.0] * 3, obs_vic=[0.0] * 2, act_att=[0.0] * 2,
               act_vic=[0.0], next_obs_att=[0.0] * 3, next_obs_vic=[0.0] * 2,
               reward_vic=0.0, done=False)
    row.update(change)
    with pytest.raises(ValueError, match=message):
        log.step(**row)
    assert len(log) == 3


def test_save_refuses_episodes_out_of_order_and_writes_nothing(tmp_path):
    out = tmp_path / "bad.npz"
    split = dmat.TransitionLog()
    play(split, 0, 2, False)
    play(split, 1, 2, False)
    play(split, 0, 2, False)
    with pytest.raises(ValueError, match="episode: row 4: episode 0 starts again"):
        split.save(out)
    early = dmat.TransitionLog()
    early.step(0, [0, 0, 0], [0, 0], [0, 0], [0], [1, 0, 0], [0, 0], 0.0, True)
    early.step(0, [1, 0, 0], [0, 0], [0, 0], [0], [2, 0, 0], [0, 0], 0.0, False)
    with pytest.raises(ValueError, match="done: row 0: done, but episode 0 goes on at row 1"):
        early.save(out)
    with pytest.raises(ValueError, match="obs_att: no rows"):
        dmat.TransitionLog().save(out)
    assert not out.exists()
