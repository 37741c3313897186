"""The grid on a real two-node Ray cluster against the same grid run one
stage at a time: the same bytes, after a worker is killed in the middle of
a stage too, and a resumed grid runs nothing that is done."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest
from conftest import TINY, bin_dir, grid, grid_env, results


def _sequential(storage: Path, *extra: str) -> float:
    t0 = time.monotonic()
    grid("run", str(TINY), "--storage", str(storage), "--set", f"bin={bin_dir()}", "--sequential", "--quiet", *extra)
    return time.monotonic() - t0


def _on_cluster(cluster, storage: Path, *extra: str, wait: bool = True):
    args = ["run", str(TINY), "--storage", str(storage), "--set", f"bin={bin_dir()}",
            "--address", cluster.address, "--quiet", *extra]
    if not wait:
        import subprocess
        import sys

        return subprocess.Popen([sys.executable, "-m", "dmat_grid", *args], env=grid_env(cluster.env),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    p = grid(*args, env=cluster.env)
    return time.monotonic() - t0, p


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The grid run one stage at a time: the bytes every cluster run must give."""
    d = tmp_path_factory.mktemp("sequential")
    secs = _sequential(d)
    return d, secs


def _nodes_used(storage: Path) -> set[str]:
    return {json.loads(p.read_text())["node"] for p in (storage / ".grid" / "stamps").glob("*.json")}


def test_two_nodes_give_the_bytes_of_one_stage_at_a_time(cluster, reference, tmp_path):
    assert cluster.nodes() == 2
    seq, t_seq = reference
    par = tmp_path / "cluster"
    par.mkdir()
    t_par, p = _on_cluster(cluster, par)
    assert "17 ran, 0 skipped" in p.stderr, p.stderr
    # Work went to both nodes.
    assert len(_nodes_used(par)) == 2, _nodes_used(par)
    a, b = results(seq), results(par)
    assert sorted(a) == sorted(b)
    assert len(a) > 20
    for name in a:
        assert a[name] == b[name], f"{name} differs between the sequential run and the cluster"
    # The split cells were merged into whole cell files.
    assert (par / "table" / "cells" / "ppo-s1" / "fla.json").is_file()
    print(f"\ntiny grid (17 stages): sequential {t_seq:.1f} s, two-node cluster {t_par:.1f} s "
          f"(cluster start {cluster.start_seconds:.1f} s, not counted)")

    # Resumed: everything is done, nothing runs.
    _, again = _on_cluster(cluster, par)
    assert "0 ran, 17 skipped" in again.stderr, again.stderr
    # One stage's stamp gone: that stage alone runs (its command resumes
    # from its checkpoint as done), nothing after it.
    (par / ".grid" / "stamps" / "rs-ppo-s2.json").unlink()
    _, one = _on_cluster(cluster, par)
    assert "1 ran, 16 skipped" in one.stderr, one.stderr
    assert results(par) == a
    st = grid("status", str(TINY), "--storage", str(par), "--set", f"bin={bin_dir()}").stdout
    assert "17 done" in st, st


def test_a_worker_killed_mid_stage_is_retried_and_gives_the_same_bytes(cluster, reference, tmp_path):
    seq, _ = reference
    par = tmp_path / "killed"
    par.mkdir()
    run = _on_cluster(cluster, par, wait=False)
    running = par / ".grid" / "running" / "selfplay.json"
    log = par / "runs" / "selfplay" / "log.csv"
    deadline = time.monotonic() + 120
    # Killed once self-play has checkpointed a few iterations.
    while time.monotonic() < deadline:
        if running.is_file() and log.is_file() and len(log.read_text().splitlines()) > 4:
            break
        time.sleep(0.1)
    else:
        run.kill()
        raise AssertionError("self-play never got going on the cluster")
    record = json.loads(running.read_text())
    done_before = len(log.read_text().splitlines()) - 1
    os.kill(record["pid"], signal.SIGKILL)
    out, _ = run.communicate(timeout=300)
    assert run.returncode == 0, out
    assert "17 ran" in out, out
    attempts = [line for line in (par / ".grid" / "logs" / "selfplay.log").read_text().splitlines() if line.startswith("== 20")]
    assert len(attempts) == 2, attempts
    assert 0 < done_before < 30
    assert results(seq) == results(par)
