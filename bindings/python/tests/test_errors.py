"""Every refused input and every broken bundle is a clear exception, never a crash."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dmat

from conftest import REPO


def test_wrong_dtype(rt):
    with pytest.raises(ValueError, match="dtype complex128"):
        rt.act("victim", np.zeros(14, dtype=np.complex128))
    with pytest.raises(ValueError, match="dtype"):
        rt.act("victim", ["a"] * 14)
    with pytest.raises(ValueError, match="dtype object"):
        rt.act("victim", np.array([object()] * 14))
    with pytest.raises(ValueError):
        rt.act("victim", [[1.0, 2.0], [3.0]])  # ragged


@pytest.mark.parametrize("shape", [(13,), (2, 13), (0, 14), (2, 2, 14), ()])
def test_wrong_shape(rt, shape):
    with pytest.raises(ValueError, match=r"expected \(14,\) or \(N, 14\)|expected \(N, 14\)"):
        rt.act("victim", np.zeros(shape, dtype=np.float32))


def test_batches_that_disagree(rt):
    with pytest.raises(ValueError, match="obs_att is a batch of 2 but obs_vic is a batch of 3"):
        rt.perturb(np.zeros((2, 12)), np.zeros((3, 14)))
    with pytest.raises(ValueError, match="one sample"):
        rt.perturb(np.zeros(12), np.zeros((1, 14)))
    with pytest.raises(ValueError, match="prev.act_vic"):
        rt.check(np.zeros(12), np.zeros(14), (np.zeros(12), np.zeros(14), np.zeros(3), np.zeros(5)))
    with pytest.raises(ValueError, match="prev must be"):
        rt.check(np.zeros(12), np.zeros(14), (np.zeros(12),))


def test_non_contiguous(rt):
    x = np.zeros((14, 4), dtype=np.float32).T  # (4, 14), Fortran order
    with pytest.raises(ValueError, match="not C-contiguous"):
        rt.act("victim", x)
    with pytest.raises(ValueError, match="not C-contiguous"):
        rt.act("victim", np.zeros(28, dtype=np.float32)[::2])
    with pytest.raises(ValueError, match="obs_vic is not C-contiguous"):
        rt.perturb(np.zeros(12), np.zeros((14, 2), dtype=np.float32).T)
    np.testing.assert_array_equal(rt.act("victim", np.ascontiguousarray(x)), rt.act("victim", x.copy()))


def test_bad_settings(rt):
    oa, ov = np.zeros(12), np.zeros(14)
    for kwargs, match in [({"attack": "nope"}, "attack is 'nope'"), ({"start": "late"}, "start"),
                          ({"steps": -1}, "steps"), ({"steps": 1.5}, "steps"),
                          ({"seed": 2 ** 64}, "seed"), ({"eps": "big"}, "eps")]:
        with pytest.raises(ValueError, match=match):
            rt.perturb(oa, ov, **kwargs)
    with pytest.raises(ValueError, match="agent"):
        rt.act("referee", ov)
    with pytest.raises(ValueError, match="agent"):
        rt.act(7, ov)
    # Refused by the library: the message is dmat_last_error().
    with pytest.raises(dmat.InvalidArgumentError) as e:
        rt.perturb(oa, ov, eps=-1.0)
    assert e.value.status == 103 and e.value.status_name == "DMAT_STATUS_INVALID_ARGUMENT"
    assert e.value.message.startswith("dmat_perturb") and "eps" in e.value.message
    assert "DMAT_STATUS_INVALID_ARGUMENT" in str(e.value)
    with pytest.raises(dmat.InvalidArgumentError, match="previous step"):
        rt.check(np.zeros(12), ov, filter=True)
    with pytest.raises(dmat.InvalidArgumentError):
        rt.perturb(oa, ov, steps=10 ** 6)
    with pytest.raises(ValueError, match="intra_threads"):
        dmat.Runtime(rt.bundle_dir, intra_threads=0)
    # fla's reading: a name Python knows, and a horizon the reading has.
    with pytest.raises(ValueError, match="reading"):
        rt.perturb(oa, ov, reading="sideways")
    with pytest.raises(dmat.InvalidArgumentError, match="needs horizon >= 1"):
        rt.perturb(oa, ov, reading="consequence", horizon=0)
    with pytest.raises(dmat.InvalidArgumentError, match="needs horizon >= 1"):
        rt.check(oa, ov, fla=dmat.AttackOptions(reading=dmat.FlaReading.CONSEQUENCE, horizon=0))


def test_nan_and_inf(rt):
    x = np.zeros((2, 14), dtype=np.float32)
    x[1, 3] = np.nan
    with pytest.raises(dmat.NonFiniteError, match=r"obs\[17\] \(row 1, column 3\) is NaN"):
        rt.act("victim", x)
    with pytest.raises(ValueError):  # NonFiniteError is also a ValueError
        rt.value("victim", x)
    x[1, 3] = np.inf
    with pytest.raises(dmat.NonFiniteError, match="obs_vic"):
        rt.perturb(np.zeros((2, 12)), x)
    with pytest.raises(dmat.NonFiniteError, match="obs_att"):
        rt.check(np.full(12, -np.inf), np.zeros(14))


def test_closed_runtime(good, lib):
    r = dmat.Runtime(good)
    r.close()
    for call in (lambda: r.act("victim", np.zeros(14)), lambda: r.value("victim", np.zeros(14)),
                 lambda: r.perturb(np.zeros(12), np.zeros(14)),
                 lambda: r.check(np.zeros(12), np.zeros(14))):
        with pytest.raises(dmat.ClosedError, match="closed"):
            call()
    with pytest.raises(dmat.ClosedError):
        with r:
            pass
    assert r.info.obs_vic == 14  # sizes stay readable


def test_missing_bundle(bundles, lib):
    with pytest.raises(dmat.IoError, match="does_not_exist") as e:
        dmat.Runtime(bundles / "does_not_exist")
    assert isinstance(e.value, dmat.BundleError) and isinstance(e.value, dmat.Error)
    assert e.value.status_name == "DMAT_STATUS_IO"


@pytest.mark.parametrize("name, cls, needle", [
    ("sha_mismatch", dmat.ShaMismatchError, "sha256"),
    ("corrupt_onnx", dmat.OnnxError, "victim_policy"),
    ("unsupported_op", dmat.UnsupportedOpError, "Cos"),
])
def test_broken_bundles(bundles, lib, name, cls, needle):
    with pytest.raises(cls, match=needle) as e:
        dmat.Runtime(bundles / name)
    assert isinstance(e.value, dmat.BundleError)
    assert e.value.message.startswith("dmat_runtime_open")


def test_missing_network(bundles, lib):
    with dmat.Runtime(bundles / "no_rs_q") as r:
        assert not r.info.has_rs_q
        with pytest.raises(dmat.MissingNetworkError, match="rs_q"):
            r.perturb(np.zeros(12), np.zeros(14), attack="rs")
        assert r.perturb(np.zeros(12), np.zeros(14), attack="fla").shape == (14,)


def _python(code: str, **env) -> subprocess.CompletedProcess:
    e = dict(os.environ)
    e.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e,
                          cwd=str(REPO))


def _pythonpath() -> str:
    return str(Path(dmat.__file__).resolve().parents[1])


def test_bad_onnx_runtime_path_is_a_library_error(good):
    # A fresh process: ONNX Runtime loads once per process, first load wins.
    r = _python(
        "import dmat, sys\n"
        "try:\n"
        f"    dmat.Runtime({str(good)!r}, ort_library='/nonexistent/libonnxruntime.so')\n"
        "except dmat.LibraryError as e:\n"
        "    print('LibraryError', e); sys.exit(0)\n"
        "sys.exit(3)\n",
        PYTHONPATH=_pythonpath())
    assert r.returncode == 0, r.stdout + r.stderr
    assert "/nonexistent/libonnxruntime.so" in r.stdout


def test_library_discovery(lib):
    loaded = dmat.loaded_path()
    # DMAT_LIBRARY naming nothing is an error that says so.
    r = _python("import dmat\ntry:\n    dmat.load_library()\nexcept dmat.LibraryError as e:\n"
                "    print(e)\n", PYTHONPATH=_pythonpath(), DMAT_LIBRARY="/nonexistent/libdmat.so")
    assert "DMAT_LIBRARY" in r.stdout and "/nonexistent/libdmat.so" in r.stdout, r.stderr
    # An explicit path wins over the environment.
    r = _python(f"import dmat\nprint(dmat.load_library({loaded!r}) is not None, dmat.loaded_path())",
                PYTHONPATH=_pythonpath(), DMAT_LIBRARY="/nonexistent/libdmat.so")
    assert r.stdout.split() == ["True", loaded], r.stderr
    # Without either, the cargo output of the checkout (from the working directory).
    env = {k: v for k, v in os.environ.items() if k not in ("DMAT_LIBRARY", "CARGO_TARGET_DIR")}
    env["PYTHONPATH"] = _pythonpath()
    r = subprocess.run([sys.executable, "-c", "import dmat; dmat.load_library(); "
                        "print(dmat.loaded_path())"], capture_output=True, text=True, env=env,
                       cwd=str(REPO))
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()).parent.parent == (REPO / "target").resolve()
    # A second, different library in the same process is refused.
    with pytest.raises(dmat.LibraryError, match="already loaded"):
        dmat.load_library("/nonexistent/libdmat.so")
