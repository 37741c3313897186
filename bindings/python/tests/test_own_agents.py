"""docs/your-own-agents.md as a user runs it: every sh and python block, in
order, as written, in a scratch folder holding the guide's files (the four
networks written by torch.onnx.export; the simulator is dmat.games' Sumo
Ants), with dmat-train on the PATH. Then what the guide's last
block measured is checked: the assembled bundle's detector flags the
held-out clean steps at its calibrated rate (within 0.5 points), and the
fla-perturbed steps about as often as the shipped bundle of the same agents
does in the same loop (both rates are printed)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import List, Tuple

from conftest import REPO

GUIDE = REPO / "docs" / "your-own-agents.md"
OWN = REPO / "tests" / "own_agents"
SHIPPED = REPO / "onnx" / "sumo-ants" / "ppo-s1"
PYTORCH_MARK = "# PyTorch: not run by this guide's test"


def blocks(text: str) -> List[Tuple[str, str]]:
    """The fenced blocks of a Markdown text: (language, code)."""
    out, lang, code = [], None, []
    for line in text.splitlines():
        if lang is None:
            m = re.match(r"^```(\w*)\s*$", line)
            if m:
                lang, code = m.group(1), []
        elif line.startswith("```"):
            out.append((lang, "\n".join(code) + "\n"))
            lang = None
        else:
            code.append(line)
    assert lang is None, "an unclosed code block"
    return out


def cargo(*args: str) -> None:
    subprocess.run(["cargo", *args], cwd=REPO, check=True)


def python_path() -> str:
    """The guide's Python packages: dmat (as the test session has it, with
    dmat.games, whose pettingzoo comes from the session's PYTHONPATH) and
    the onnxruntime wheel scripts/setup.sh installed (ORT_DYLIB_PATH is
    .../onnxruntime/capi/libonnxruntime.so.*)."""
    import dmat

    ort = Path(os.environ["ORT_DYLIB_PATH"]).resolve().parents[2]
    parts = [str(Path(dmat.__file__).resolve().parents[1]), str(ort)]
    return os.pathsep.join(parts + [os.environ.get("PYTHONPATH", "")])


def test_the_guide_runs_as_written_and_its_detector_holds(tmp_path):
    for var in ("ORT_DYLIB_PATH", "DMAT_LIBRARY", "DMAT_GAMES_LIBRARY"):
        assert os.environ.get(var), f"{var} is not set: run through scripts/test_bindings.sh"
    target = Path(os.environ["DMAT_LIBRARY"]).resolve().parent
    cargo("build", "--quiet", "-p", "dmat-trainer", "--bin", "dmat-train")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "dmat-train").symlink_to(target / "dmat-train")
    work = tmp_path / "work"
    work.mkdir()
    for f in OWN.glob("*.onnx"):
        shutil.copy(f, work / f.name)
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
               PYTHONPATH=python_path())

    # The networks are PyTorch's exports, not dmat's writer's.
    meta = subprocess.run(
        [sys.executable, "-c",
         "import onnxruntime as o, sys; print(*[o.InferenceSession(f).get_modelmeta()"
         ".producer_name for f in sys.argv[1:]])", *sorted(str(f) for f in work.glob("*.onnx"))],
        env=env, check=True, capture_output=True, text=True).stdout.split()
    assert meta == ["pytorch"] * 4, meta

    run = [b for b in blocks(GUIDE.read_text()) if b[0] in ("sh", "python")]
    skipped = [code for lang, code in run if code.startswith(PYTORCH_MARK)]
    assert len(skipped) == 1, "exactly one block (the export) needs PyTorch"
    outputs = []
    for k, (lang, code) in enumerate(run):
        if code.startswith(PYTORCH_MARK):
            continue
        script = work / f"block{k}.{'py' if lang == 'python' else 'sh'}"
        script.write_text(code)
        cmd = [sys.executable, str(script)] if lang == "python" else ["bash", "-euo", "pipefail",
                                                                       str(script)]
        start = time.monotonic()
        p = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=1500)
        assert p.returncode == 0, f"block {k} ({lang}) failed:\n{p.stdout}\n{p.stderr}"
        print(f"own-agents: block {k} ({lang}) ran in {time.monotonic() - start:.0f} s")
        outputs.append(p.stdout + p.stderr)
    said = outputs[-1]
    print(said)
    m = re.search(r"clean held-out steps: (\d+); flagged by the one-step check: ([\d.]+) % "
                  r"\(calibrated ([\d.]+) %\)", said)
    assert m, said
    steps, fpr, calibrated = int(m.group(1)), float(m.group(2)), float(m.group(3))
    assert steps > 3000, said
    assert abs(fpr - calibrated) <= 0.5, f"false-positive rate {fpr} %, calibrated {calibrated} %"
    m = re.search(r"fla-perturbed steps: (\d+); flagged by the one-step check: ([\d.]+) %; "
                  r"by either check: ([\d.]+) %", said)
    assert m, said
    tpr = float(m.group(3))
    m = re.search(r"check on 200 clean states: fla lowers the victim's objective by ([\d.]+)", said)
    assert m and float(m.group(1)) > 0.0, said

    # The shipped bundle of the same agents, in the guide's own attacked loop.
    last = [code for lang, code in run if lang == "python"][-1]
    attacked = last[last.index("# Ten episodes of your simulator"):last.index("# How exposed")]
    head = "import numpy as np\nimport onnxruntime as ort\nimport dmat\nfrom dmat import games\n"
    shipped = work / "shipped.py"
    shipped.write_text(head + f"rt = dmat.Runtime({str(SHIPPED)!r})\n" + attacked)
    p = subprocess.run([sys.executable, str(shipped)], cwd=work, env=env, capture_output=True,
                       text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    m = re.search(r"by either check: ([\d.]+) %", p.stdout)
    assert m, p.stdout
    tpr_shipped = float(m.group(1))
    print(f"own-agents: under fla the assembled bundle flags {tpr} % of the perturbed steps, "
          f"the shipped bundle {tpr_shipped} %")
    assert tpr >= tpr_shipped - 15.0, (tpr, tpr_shipped)
