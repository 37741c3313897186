"""The Runtime on the small synthetic bundle: sizes, shapes, conversions,
what perturb may change, check, lifetime, and threads."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

import dmat


def obs(rt: dmat.Runtime, n: int, seed: int):
    g = np.random.default_rng(seed)
    i = rt.info
    return (g.uniform(-1, 1, (n, i.obs_att)).astype(np.float32),
            g.uniform(-1, 1, (n, i.obs_vic)).astype(np.float32))


def test_info_and_opponent_block(rt):
    assert rt.info == dmat.Info(obs_att=12, obs_vic=14, act_att=3, act_vic=4,
                                opponent_block_len=6, has_rs_q=True, horizon=1)
    assert rt.opponent_block.tolist() == [2, 3, 4, 9, 10, 11]
    with pytest.raises(ValueError):
        rt.opponent_block[0] = 5  # read-only


def test_act_value_shapes(rt):
    oa, ov = obs(rt, 5, 1)
    assert rt.act("attacker", oa).shape == (5, 3)
    a = rt.act(dmat.Agent.VICTIM, ov)
    assert a.shape == (5, 4) and a.dtype == np.float32
    assert np.all(np.abs(a) <= 1.0)
    assert rt.act("victim", ov[2]).shape == (4,)
    np.testing.assert_allclose(rt.act(1, ov[2]), a[2], atol=1e-6)
    v = rt.value("victim", ov)
    assert v.shape == (5,) and v.dtype == np.float32
    v2 = rt.value("VICTIM", ov[2])
    assert np.ndim(v2) == 0 and abs(float(v2) - float(v[2])) <= 1e-6


def test_lists_and_other_dtypes_are_converted(rt):
    _, ov = obs(rt, 2, 2)
    want = rt.act("victim", ov)
    np.testing.assert_array_equal(rt.act("victim", ov.tolist()), want)
    np.testing.assert_array_equal(rt.act("victim", ov.astype(np.float64)), want)
    np.testing.assert_array_equal(rt.act("victim", ov.astype(">f4")), want)
    ints = np.zeros((2, 14), dtype=np.int32)
    np.testing.assert_array_equal(rt.act("victim", ints), rt.act("victim", ints.astype(np.float32)))


def test_perturb_changes_only_the_block_inside_the_ball(rt, good: Path):
    scale = np.array(json.loads((good / "bundle.json").read_text())["agents"]["victim"]["obs_scale"],
                     dtype=np.float32)
    oa, ov = obs(rt, 4, 3)
    block = rt.opponent_block
    outside = np.setdiff1d(np.arange(rt.info.obs_vic), block)
    for attack in ("random", "vdiff", "mad", "rs", "rs+mad", "fla", dmat.Attack.FLA):
        p = rt.perturb(oa, ov, attack=attack, eps=0.5, steps=3, seed=4)
        assert p.shape == ov.shape and p.dtype == np.float32
        np.testing.assert_array_equal(p[:, outside], ov[:, outside])
        d = p[:, block] - ov[:, block]
        assert np.all(np.abs(d) <= 0.5 * scale[block] * (1 + 1e-5)), attack
        assert np.any(d != 0), attack
        np.testing.assert_array_equal(rt.perturb(oa, ov, attack=attack, eps=0.5, steps=3, seed=4), p)
    np.testing.assert_array_equal(rt.perturb(oa, ov, eps=0.0), ov)
    assert rt.perturb(oa[0], ov[0], horizon=2, start="zero").shape == (14,)
    # fla read for its consequences: inside the ball too, and another δ.
    lit = rt.perturb(oa, ov, eps=0.5, steps=3, horizon=2)
    for reading in ("consequence", dmat.FlaReading.CONSEQUENCE, 1):
        p = rt.perturb(oa, ov, eps=0.5, steps=3, horizon=2, reading=reading)
        np.testing.assert_array_equal(p[:, outside], ov[:, outside])
        assert np.all(np.abs(p[:, block] - ov[:, block]) <= 0.5 * scale[block] * (1 + 1e-5))
        assert not np.array_equal(p, lit), reading
    np.testing.assert_array_equal(rt.perturb(oa, ov, eps=0.5, steps=3, horizon=2, reading="literal"),
                                  lit)


def test_check_without_and_with_prev(rt):
    oa, ov = obs(rt, 3, 5)
    r = rt.check(oa, ov)
    assert r.fla_drop.shape == (3,) and np.all(r.fla_drop >= 0)
    assert np.all(r.mad_deviation >= 0)
    assert r.residual is None and r.flagged is None and r.filtered_obs_vic is None
    poa, pov = obs(rt, 3, 6)
    prev = (poa, pov, rt.act("attacker", poa), rt.act("victim", pov))
    moved = ov.copy()
    moved[1, rt.opponent_block] += 100.0
    r = rt.check(oa, moved, prev, filter=True, fla=dmat.AttackOptions(steps=2),
                 mad=dmat.AttackOptions("mad", steps=2))
    assert r.flagged.tolist()[1] is True and r.residual[1] > 0
    assert r.filtered_obs_vic.shape == (3, 14)
    assert np.all(np.abs(r.filtered_obs_vic[1, rt.opponent_block] - moved[1, rt.opponent_block]) > 1)
    single = rt.check(oa[1], moved[1], tuple(a[1] for a in prev))
    assert isinstance(single.flagged, bool) and single.flagged
    assert isinstance(single.fla_drop, float)


def test_close_twice_context_manager_and_del(good, lib):
    r = dmat.Runtime(good)
    assert not r.closed and "open" in repr(r)
    r.close()
    r.close()
    assert r.closed and "closed" in repr(r)
    with dmat.Runtime(good) as r2:
        assert r2.info.obs_vic == 14
    assert r2.closed
    r3 = dmat.Runtime(good, intra_threads=2)
    del r3  # __del__ frees it


def test_runtime_options(good):
    import os
    with dmat.Runtime(str(good), ort_library=os.environ.get("ORT_DYLIB_PATH"), intra_threads=2) as r:
        assert r.act("victim", np.zeros(14)).shape == (4,)


def _perturb_all(rt, inputs):
    return [rt.perturb(oa, ov, attack=a, steps=3, seed=s)
            for (oa, ov), (a, s) in zip(inputs, [("fla", 1), ("mad", 2), ("rs+mad", 3)] * 3)]


def test_threads_each_with_its_own_runtime_match_single_thread(good, lib):
    with dmat.Runtime(good) as r0:
        inputs = [obs(r0, 8, 100 + k) for k in range(9)]
        want = _perturb_all(r0, inputs)
    results, errors = {}, []

    def work(t):
        try:
            with dmat.Runtime(good) as r:
                results[t] = [_perturb_all(r, inputs) for _ in range(2)]
        except BaseException as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(t,)) for t in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(results) == 4
    for t, rounds in results.items():
        for got in rounds:
            for g, w in zip(got, want):
                np.testing.assert_array_equal(g, w)


def test_threads_sharing_one_runtime(rt):
    inputs = [obs(rt, 4, 200 + k) for k in range(3)]
    want = _perturb_all(rt, inputs)
    got, errors = [], []

    def work():
        try:
            got.append(_perturb_all(rt, inputs))
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(got) == 3
    for g in got:
        for a, b in zip(g, want):
            np.testing.assert_array_equal(a, b)
