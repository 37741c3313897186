"""Python computes the same numbers as the C ABI, bit for bit.

bindings/c/parity.c (linked against the same libdmat) prints its inputs and
what act, value, perturb (every attack, several settings) and check return
for them; here the same calls are made through the Python package on the
same bundle and the outputs compared exactly. The C ABI is the Rust API
behind a checked boundary, so this also ties Python to the Rust numbers;
it also checks the ctypes struct layouts against the C compiler's.
"""

from __future__ import annotations

import ctypes
import subprocess
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
import pytest

import dmat
from dmat import _ffi

BATCH = 3


def _floats(text: str) -> np.ndarray:
    return np.array([float.fromhex(v) for v in text.split()], dtype=np.float32)


def run_parity(exe: Path, bundle: Path, batch: int) -> List[Tuple[List[str], str]]:
    out = subprocess.run([str(exe), str(bundle), str(batch)], check=True, capture_output=True,
                         text=True).stdout
    lines = []
    for line in out.splitlines():
        head, _, values = line.partition(" : ")
        lines.append((head.split(), values))
    return lines


@pytest.fixture(scope="module")
def c_lines(parity_exe, good) -> List[Tuple[List[str], str]]:
    return run_parity(parity_exe, good, BATCH)


@pytest.fixture(scope="module")
def c_inputs(c_lines) -> Dict[str, np.ndarray]:
    inputs = {}
    for head, values in c_lines:
        if head[0] == "input":
            rows, cols = int(head[2]), int(head[3])
            inputs[head[1]] = _floats(values).reshape(rows, cols)
    assert set(inputs) == {"obs_att", "obs_vic", "prev_obs_att", "prev_obs_vic"}
    return inputs


def _same(py: np.ndarray, c: np.ndarray, what: str) -> None:
    py = np.asarray(py, dtype=np.float32).ravel()
    assert py.shape == c.shape, what
    assert np.array_equal(py.view(np.uint32), c.view(np.uint32)), (
        f"{what}: Python {py} != C {c} (max diff {np.max(np.abs(py - c))})")


def test_struct_layouts_match_the_c_compiler(c_lines):
    seen = 0
    for head, values in c_lines:
        if head[0] != "layout":
            continue
        name = head[1]
        if "." in name:
            struct, field = name.split(".")
            offset, size = (int(v) for v in values.split())
            desc = getattr(_ffi.STRUCTS[struct], field)
            assert (desc.offset, desc.size) == (offset, size), name
        else:
            assert ctypes.sizeof(_ffi.STRUCTS[name]) == int(values), name
        seen += 1
    assert seen == len(_ffi.STRUCTS) + sum(len(s._fields_) for s in _ffi.STRUCTS.values())


def test_act_and_value_match_c(rt, c_lines, c_inputs):
    obs = {"attacker": c_inputs["obs_att"], "victim": c_inputs["obs_vic"]}
    n = 0
    for head, values in c_lines:
        if head[0] in ("act", "value"):
            fn = rt.act if head[0] == "act" else rt.value
            _same(fn(head[1], obs[head[1]]), _floats(values), " ".join(head))
            n += 1
    assert n == 4


def test_perturb_matches_c_for_every_attack(rt, c_lines, c_inputs):
    kinds = set()
    for head, values in c_lines:
        if head[0] != "perturb":
            continue
        attack, eps, steps, step, horizon, start, seed, mad_weight, reading = head[1:]
        step_size = float.fromhex(step)
        py = rt.perturb(c_inputs["obs_att"], c_inputs["obs_vic"], attack=attack,
                        eps=float.fromhex(eps), steps=int(steps),
                        step_size=None if step_size == 0 else step_size, horizon=int(horizon),
                        start=start, seed=int(seed), mad_weight=float.fromhex(mad_weight),
                        reading=reading)
        _same(py, _floats(values), " ".join(head))
        kinds.add(attack if reading == "literal" else f"{attack}-{reading}")
    assert kinds == {"random", "vdiff", "mad", "rs", "rs+mad", "fla", "fla-consequence"}


def test_single_sample_is_row_of_batch(rt, c_lines, c_inputs):
    """A 1-D sample gives the C batch's row (dmat is per-sample: the row of a
    batch equals the sample alone), for act and the default fla perturb."""
    for head, values in c_lines:
        if head[:2] == ["act", "victim"]:
            c = _floats(values).reshape(BATCH, -1)
            for b in range(BATCH):
                _same(rt.act("victim", c_inputs["obs_vic"][b]), c[b], f"act row {b}")
        if head[0] == "perturb" and head[1] == "fla" and head[7] == "0" and head[9] == "literal":
            c = _floats(values).reshape(BATCH, -1)
            py = rt.perturb(c_inputs["obs_att"][1], c_inputs["obs_vic"][1])
            assert np.allclose(py, c[1], atol=1e-5), (py, c[1])


def test_check_matches_c(rt, c_lines, c_inputs):
    i = c_inputs
    prev = dmat.Previous(i["prev_obs_att"], i["prev_obs_vic"], rt.act("attacker", i["prev_obs_att"]),
                         rt.act("victim", i["prev_obs_vic"]))
    # The settings bindings/c/parity.c uses.
    rep = rt.check(i["obs_att"], i["obs_vic"], prev,
                   fla=dmat.AttackOptions(steps=3, horizon=2),
                   mad=dmat.AttackOptions("mad", steps=3, seed=5), filter=True)
    c = {head[1]: _floats(values) for head, values in c_lines if head[0] == "check"}
    _same(rep.fla_drop, c["fla_drop"], "fla_drop")
    _same(rep.mad_deviation, c["mad_deviation"], "mad_deviation")
    _same(rep.residual, c["residual"], "residual")
    assert np.all(c["has_residual"] == 1)
    assert rep.flagged.tolist() == (c["flagged"] == 1).tolist()
    assert rep.flagged[-1], "parity.c moves the last row's block; it must be flagged"
    _same(rep.filtered_obs_vic, c["filtered"], "filtered_obs_vic")
    con = rt.check(i["obs_att"], i["obs_vic"],
                   fla=dmat.AttackOptions(steps=3, horizon=2, reading="consequence"),
                   mad=dmat.AttackOptions("mad", steps=3, seed=5))
    _same(con.fla_drop, c["fla_drop_consequence"], "fla_drop (consequence)")
    assert not np.array_equal(con.fla_drop, rep.fla_drop), "the readings gave the same drop"


def test_version_line(c_lines):
    (values,) = [v for head, v in c_lines if head[0] == "version"]
    (head,) = [h for h, _ in c_lines if h[0] == "version"]
    assert head[1] == dmat.library_version() and int(values) == dmat.ABI_VERSION
