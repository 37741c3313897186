"""`pip install ./bindings/python` works: into a fresh --target folder, whose
copy then imports and opens a bundle. The build backend is fetched by pip
(build isolation), or taken from $DMAT_PIP_BUILD_PATH when set."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import dmat

from conftest import REPO


def test_pip_install_into_a_target_folder(tmp_path, good, lib):
    # Install from a copy, so the build leaves nothing in the checkout.
    src = tmp_path / "src"
    shutil.copytree(REPO / "bindings" / "python", src,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", "tests"))
    target = tmp_path / "site"
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
           "--disable-pip-version-check", "--target", str(target), str(src)]
    env = dict(os.environ)
    build_path = os.environ.get("DMAT_PIP_BUILD_PATH")
    if build_path:
        # setuptools and wheel from this folder (scripts/test_bindings.sh caches
        # them), instead of an isolated build that fetches them from PyPI.
        cmd.append("--no-build-isolation")
        env["PYTHONPATH"] = build_path
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (target / "dmat" / "__init__.py").is_file() and (target / "dmat" / "py.typed").is_file()
    env = dict(os.environ, PYTHONPATH=str(target), DMAT_LIBRARY=dmat.loaded_path())
    r = subprocess.run([sys.executable, "-c",
                        "import dmat, numpy as np\n"
                        "print(dmat.__file__)\n"
                        f"with dmat.Runtime({str(good)!r}) as rt:\n"
                        "    print(rt.act('victim', np.zeros(14)).shape)\n"],
                       capture_output=True, text=True, env=env, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\n")
    assert lines[0].startswith(str(target)) and lines[1] == "(4,)"
