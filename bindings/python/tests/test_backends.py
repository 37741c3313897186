"""The backend option: each executor opens and says so, backend_for()
resolves batch sizes, native and ONNX Runtime give the same numbers (within
1e-5 relative, as tests/backends.rs on the Rust side), and a bad backend is
refused by Python and by the library."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest

import dmat
from dmat import _ffi

BIG = 1 << 30  # far above any batch auto gives the native executor

ATTACKS = ["random", "vdiff", "mad", "rs", "rs+mad", "fla"]


def obs(n: int, seed: int):
    g = np.random.default_rng(seed)
    return (g.uniform(-1.5, 1.5, (n, 12)).astype(np.float32),
            g.uniform(-1.5, 1.5, (n, 14)).astype(np.float32))


def close(what: str, a, b) -> None:
    """|a - b| <= 1e-5 * max(|a|, |b|, 1), entry by entry."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, f"{what}: shapes {a.shape} {b.shape}"
    tol = 1e-5 * np.maximum(np.maximum(np.abs(a), np.abs(b)), 1.0)
    bad = np.argwhere(np.abs(a - b) > tol)
    assert bad.size == 0, (
        f"{what}: {len(bad)} entries differ, first at {tuple(bad[0])}: "
        f"native {a[tuple(bad[0])]}, ort {b[tuple(bad[0])]}")


@pytest.fixture(scope="module")
def pair(good: Path, lib):
    with dmat.Runtime(good, backend="native") as nat, dmat.Runtime(good, backend="ort") as ort:
        yield nat, ort


@pytest.mark.parametrize("backend", ["auto", "native", "ort", "NATIVE", dmat.Backend.ORT, 1])
def test_open_with_each_backend(good: Path, lib, backend):
    with dmat.Runtime(good, backend=backend) as rt:
        name = dmat.Backend(backend).name.lower() if not isinstance(backend, str) \
            else backend.lower()
        assert rt.backend == name
        small, big = rt.backend_for(1), rt.backend_for(BIG)
        if name == "auto":
            assert (small, big) == ("native", "ort")
        else:
            assert small == big == name
        for n in (1, 2, 16, 17, 64, BIG):
            assert rt.backend_for(n) in ("native", "ort")
        assert rt.act("victim", np.zeros(14)).shape == (4,)


def test_default_is_auto(rt):
    assert rt.backend == "auto"
    assert rt.backend_for(1) == "native" and rt.backend_for(BIG) == "ort"
    # auto never goes back to native once a batch is large enough for ONNX Runtime.
    seen = [rt.backend_for(n) for n in range(1, 200)]
    assert seen == sorted(seen, key=["native", "ort"].index)


def test_backend_for_refusals(rt, good: Path, lib):
    with pytest.raises(dmat.InvalidArgumentError, match="batch is 0") as e:
        rt.backend_for(0)
    assert e.value.status_name == "DMAT_STATUS_INVALID_ARGUMENT"
    assert e.value.message.startswith("dmat_runtime_backend_for")
    for bad in (-1, 1.5, "3", True, None):
        with pytest.raises(ValueError, match="batch"):
            rt.backend_for(bad)
    closed = dmat.Runtime(good, backend="ort")
    closed.close()
    with pytest.raises(dmat.ClosedError):
        closed.backend_for(1)
    with pytest.raises(dmat.ClosedError):
        _ = closed.backend


@pytest.mark.parametrize("backend", ["gpu", "", "native ", "onnx", 3, 7, -1, True, 1.0, None])
def test_bad_backend_is_refused(good: Path, lib, backend):
    with pytest.raises(dmat.InvalidArgumentError, match="backend is") as e:
        dmat.Runtime(good, backend=backend)
    assert isinstance(e.value, ValueError) and isinstance(e.value, dmat.Error)
    assert "auto" in str(e.value) and "native" in str(e.value) and "ort" in str(e.value)


def test_library_refuses_an_unknown_backend_and_zeroed_options_mean_auto(good: Path, lib):
    """The C side, through the raw declarations: an unknown value is
    INVALID_ARGUMENT naming the field and leaves *out alone; a zeroed
    DmatOpenOptions (what ctypes makes) is auto."""
    opts = _ffi.DmatOpenOptions()
    opts.backend = 7
    ptr = ctypes.POINTER(_ffi.DmatRuntime)()
    status = lib.dmat_runtime_open(str(good).encode(), ctypes.byref(opts), ctypes.byref(ptr))
    assert status == _ffi.CONSTANTS["DMAT_STATUS_INVALID_ARGUMENT"]
    msg = lib.dmat_last_error().decode()
    assert msg.startswith("dmat_runtime_open: options->backend is 7, not a DmatBackend"), msg
    assert not ptr, "out is untouched on failure"

    zeroed = _ffi.DmatOpenOptions()
    assert zeroed.backend == _ffi.CONSTANTS["DMAT_BACKEND_AUTO"] == 0
    assert lib.dmat_runtime_open(str(good).encode(), ctypes.byref(zeroed), ctypes.byref(ptr)) == 0
    try:
        out = _ffi.DmatBackend(99)
        assert lib.dmat_runtime_backend(ptr, ctypes.byref(out)) == 0
        assert out.value == _ffi.CONSTANTS["DMAT_BACKEND_AUTO"]
        assert lib.dmat_runtime_backend_for(ptr, 1, ctypes.byref(out)) == 0
        assert out.value == _ffi.CONSTANTS["DMAT_BACKEND_NATIVE"]
    finally:
        lib.dmat_runtime_free(ptr)


@pytest.mark.parametrize("n", [1, 5, 40])
def test_native_and_ort_agree_on_act_and_value(pair, n):
    nat, ort = pair
    assert nat.backend_for(n) == "native" and ort.backend_for(n) == "ort"
    oa, ov = obs(n, 10 + n)
    for agent, x in (("attacker", oa), ("victim", ov)):
        close(f"act {agent} n{n}", nat.act(agent, x), ort.act(agent, x))
        close(f"value {agent} n{n}", nat.value(agent, x), ort.value(agent, x))


@pytest.mark.parametrize("attack", ATTACKS)
@pytest.mark.parametrize("n", [1, 5])
def test_native_and_ort_agree_on_perturbations(pair, attack, n):
    nat, ort = pair
    oa, ov = obs(n, 20 + n)
    kw = dict(attack=attack, eps=0.5, steps=4, seed=3)
    a, b = nat.perturb(oa, ov, **kw), ort.perturb(oa, ov, **kw)
    close(f"perturb {attack} n{n}", a, b)
    outside = np.setdiff1d(np.arange(14), nat.opponent_block)
    np.testing.assert_array_equal(a[:, outside], ov[:, outside])
    np.testing.assert_array_equal(b[:, outside], ov[:, outside])
    if attack != "random":
        assert not np.array_equal(a, ov), f"{attack} changed nothing"


def test_native_and_ort_agree_on_check(pair):
    nat, ort = pair
    n = 4
    oa, ov = obs(n, 31)
    poa, pov = obs(n, 32)
    prev = (poa, pov, nat.act("attacker", poa), nat.act("victim", pov))
    fla = dmat.AttackOptions("fla", steps=3)
    mad = dmat.AttackOptions("mad", steps=3, seed=2)
    r1 = nat.check(oa, ov, prev, fla=fla, mad=mad, filter=True)
    r2 = ort.check(oa, ov, prev, fla=fla, mad=mad, filter=True)
    close("check fla_drop", r1.fla_drop, r2.fla_drop)
    close("check mad_deviation", r1.mad_deviation, r2.mad_deviation)
    close("check residual", r1.residual, r2.residual)
    np.testing.assert_array_equal(r1.flagged, r2.flagged)
    close("check filtered_obs_vic", r1.filtered_obs_vic, r2.filtered_obs_vic)


def test_auto_runs_what_backend_for_says(good: Path, lib, pair):
    """auto gives native's numbers, bit for bit, where backend_for says
    native, and ONNX Runtime's where it says ort."""
    nat, ort = pair
    with dmat.Runtime(good) as auto:
        for n in (1, 64):
            oa, ov = obs(n, 40 + n)
            same = {"native": nat, "ort": ort}[auto.backend_for(n)]
            np.testing.assert_array_equal(auto.act("victim", ov), same.act("victim", ov))
            np.testing.assert_array_equal(auto.perturb(oa, ov, attack="fla", seed=1),
                                          same.perturb(oa, ov, attack="fla", seed=1))
