"""Fixtures of the grid tests: dmat's built command-line tools, a copy of
the tiny spec's storage per run, and a real two-node Ray cluster on this
machine (a head and a second worker node, started and stopped here)."""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TINY = Path(__file__).resolve().parent / "grids" / "tiny.toml"


def bin_dir() -> Path:
    """dmat-train and dmat-run as the test command built them (DMAT_BIN overrides)."""
    d = Path(os.environ.get("DMAT_BIN", REPO / "target" / "debug"))
    for exe in ("dmat-train", "dmat-run"):
        if not (d / exe).is_file():
            pytest.fail(f"{d / exe} is not built: run `cargo build -p dmat-trainer -p dmat-eval` (or set DMAT_BIN)")
    return d


def grid_env(env: dict | None = None) -> dict:
    """`env` (default this process's) with this checkout's dmat_grid first on the path."""
    e = dict(os.environ if env is None else env)
    e["PYTHONPATH"] = os.pathsep.join([str(REPO / "grid" / "src"), e.get("PYTHONPATH", "")])
    return e


def grid(*args: str, env: dict | None = None, check: bool = True) -> subprocess.CompletedProcess:
    """Runs `dmat-grid ARGS` as a user would (a new process)."""
    p = subprocess.run([sys.executable, "-m", "dmat_grid", *args], capture_output=True, text=True, env=grid_env(env))
    if check and p.returncode != 0:
        raise AssertionError(f"dmat-grid {' '.join(args)} exited {p.returncode}:\n{p.stdout}\n{p.stderr}")
    return p


def results(storage: Path) -> dict[str, bytes]:
    """What a grid's results are, file by file: every bundle's files (its
    networks and bundle.json) but provenance.json, which records wall
    times, and the table. Training logs, checkpoints' libtorch archives and
    stamps record times too and are not results."""
    out = {}
    for p in sorted((storage / "bundles").rglob("*")):
        if p.is_file() and p.name != "provenance.json":
            out[str(p.relative_to(storage))] = p.read_bytes()
    for name in ("table.csv", "table.json", "table.md"):
        out[f"table/{name}"] = (storage / "table" / name).read_bytes()
    return out


@pytest.fixture
def storage(tmp_path: Path) -> Path:
    d = tmp_path / "storage"
    d.mkdir()
    return d


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """`ray start --head` and a second `ray start --address` node on this
    machine, one CPU each, with their own temp folder and token."""

    def __init__(self) -> None:
        import ray  # noqa: F401 - the test needs Ray installed

        self.dir = Path(tempfile.mkdtemp(prefix="dmat-ray-", dir="/tmp"))
        token = self.dir / "token"
        token.write_text(secrets.token_hex(32))
        self.env = dict(os.environ)
        self.env["RAY_AUTH_TOKEN_PATH"] = str(token)
        self.env["RAY_USAGE_STATS_ENABLED"] = "0"
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        # Ray's own command line, from the Ray this Python imports.
        self.ray = [sys.executable, "-m", "ray.scripts.scripts"]
        common = ["--num-cpus", "1", "--object-store-memory", str(200 * 1024 * 1024), "--disable-usage-stats"]
        t0 = time.monotonic()
        self._ray("start", "--head", "--port", str(self.port), "--include-dashboard", "false",
                  "--temp-dir", str(self.dir / "ray"), *common)
        self._ray("start", "--address", self.address, *common)
        self.start_seconds = time.monotonic() - t0

    def _ray(self, *args: str) -> None:
        p = subprocess.run([*self.ray, *args], capture_output=True, text=True, env=self.env)
        if p.returncode != 0:
            raise RuntimeError(f"ray {' '.join(args)} failed:\n{p.stdout}\n{p.stderr}")

    def nodes(self) -> int:
        code = ("import ray, logging; ray.init(address=%r, logging_level=logging.WARNING); "
                "print(sum(n['Alive'] for n in ray.nodes()))" % self.address)
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=self.env, check=True)
        return int(p.stdout.strip().splitlines()[-1])

    def stop(self) -> None:
        subprocess.run([*self.ray, "stop", "--force"], capture_output=True, env=self.env)
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster():
    c = Cluster()
    try:
        yield c
    finally:
        c.stop()
