"""bindings/python/examples/train_victim.py, run as a user runs it: PPO in
numpy on dmat.games' parallel_env, the export to ONNX, the own-agents
commands into a bundle, dmat-run on the game. Its parts are checked
against independent oracles: the hand-written PPO gradients against
central finite differences of the same losses; the exported ONNX (run by
onnxruntime) and the bundle's victim (run by dmat) against the numpy
networks the training left; and dmat-run's table against the bundle."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dmat

from conftest import REPO

EXAMPLE = REPO / "bindings" / "python" / "examples" / "train_victim.py"


def ort_site() -> str:
    """The onnxruntime wheel scripts/setup.sh installed (ORT_DYLIB_PATH is
    .../onnxruntime/capi/libonnxruntime.so.*), which the example imports."""
    return str(Path(os.environ["ORT_DYLIB_PATH"]).resolve().parents[2])


def example():
    if ort_site() not in sys.path:
        sys.path.append(ort_site())
    spec = importlib.util.spec_from_file_location("train_victim", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_ppo_gradients_are_the_losses_derivatives():
    ex = example()
    v = ex.Victim(obs_dim=7, act_dim=3, seed=1)
    rng = np.random.default_rng(2)
    v.log_std = rng.normal(-0.5, 0.2, 3)
    xn = rng.normal(size=(40, 7))
    mu, _ = v.pi.forward(xn)
    act = mu + rng.normal(scale=0.6, size=mu.shape)
    logp_old = ex.log_prob(act, mu, v.log_std) + rng.normal(scale=0.3, size=40)  # some ratios clip
    adv = rng.normal(size=40)
    ret = rng.normal(size=40)
    _, g = v.ppo_grads(xn, act, logp_old, adv)
    _, gv = v.value_grads(xn, ret)

    def fd(loss, arr, idx, h=1e-6):
        old = arr[idx]
        arr[idx] = old + h
        up = loss()
        arr[idx] = old - h
        down = loss()
        arr[idx] = old
        return (up - down) / (2 * h)

    checked = 0
    for params, grads, loss in (
            (v.pi.p, g, lambda: v.ppo_grads(xn, act, logp_old, adv)[0]),
            (v.vf.p, gv, lambda: v.value_grads(xn, ret)[0])):
        for name, arr in params.items():
            for idx in list(np.ndindex(arr.shape))[:: max(1, arr.size // 12)]:
                want = fd(loss, arr, idx)
                assert abs(grads[name][idx] - want) <= 1e-6 * max(1.0, abs(want)), (name, idx)
                checked += 1
    for k in range(3):
        want = fd(lambda: v.ppo_grads(xn, act, logp_old, adv)[0], v.log_std, k)
        assert abs(g["log_std"][k] - want) <= 1e-6 * max(1.0, abs(want))
    assert checked > 50 and np.abs(g["W1"]).max() > 0 and np.abs(gv["W1"]).max() > 0


def test_the_example_trains_exports_bundles_and_evaluates(tmp_path, games_lib):
    target = Path(os.environ["DMAT_LIBRARY"]).resolve().parent
    for binary in ("dmat-train", "dmat-run"):
        if not (target / binary).is_file():
            pytest.fail(f"{target / binary} is missing: cargo build -p dmat-trainer -p dmat-eval")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for binary in ("dmat-train", "dmat-run"):
        (bin_dir / binary).symlink_to(target / binary)
    out = tmp_path / "out"
    import dmat as package

    pythonpath = os.pathsep.join([str(Path(package.__file__).resolve().parents[1]), ort_site(),
                                  os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}", PYTHONPATH=pythonpath)
    p = subprocess.run([sys.executable, str(EXAMPLE), "--out", str(out), "--iterations", "3",
                        "--eval-episodes", "32"], env=env, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    curve = json.loads((out / "curve.json").read_text())
    assert [c["iteration"] for c in curve] == [1, 2, 3] and all(c["steps"] > 0 for c in curve)

    # The numpy networks the training left, evaluated by hand ...
    w = np.load(out / "victim_numpy.npz")
    rng = np.random.default_rng(0)
    obs = (w["mean"] + rng.normal(size=(16, w["mean"].size)) * np.sqrt(w["var"])).astype(np.float32)
    xn = np.clip((obs - w["mean"]) / np.sqrt(w["var"] + 1e-8), -5, 5)
    mean = np.tanh(xn @ w["pi_W1"] + w["pi_b1"]) @ w["pi_W2"] + w["pi_b2"]
    value = np.tanh(xn @ w["vf_W1"] + w["vf_b1"]) @ w["vf_W2"] + w["vf_b2"]
    # ... are what onnxruntime computes from the exported files ...
    sys.path.append(ort_site())
    import onnxruntime as ort

    pol = ort.InferenceSession(str(out / "victim_policy.onnx"))
    got_mean, got_log_std = pol.run(None, {"obs": obs})
    np.testing.assert_allclose(got_mean, mean, rtol=0, atol=2e-5)
    np.testing.assert_allclose(got_log_std, w["log_std"], rtol=0, atol=1e-6)
    val = ort.InferenceSession(str(out / "victim_value.onnx")).run(None, {"obs": obs})[0]
    np.testing.assert_allclose(val, value, rtol=0, atol=2e-4)
    # ... and what the bundle's victim does in dmat.
    with dmat.Runtime(out / "bundle") as rt:
        np.testing.assert_allclose(rt.act("victim", obs), np.clip(mean, -1, 1), rtol=0, atol=2e-5)

    table = json.loads((out / "table" / "table.json").read_text())
    rows = {r["attack"]: r for r in table["rows"]}
    assert set(rows) == {"clean", "blind", "random", "mad", "fla"}
    for r in rows.values():
        assert r["episodes"] == 32 and r["starts"] == "original"
        assert r["wins"] + r["ties"] + r["losses"] == 32
    assert rows["blind"]["blind_mean"] == "bundle.json obs_mean"
