"""Shared fixtures: the repository, the test bundles, libdmat, the C parity program.

Run from the repository root after ``eval "$(bash scripts/setup.sh)"``,
``cargo build --lib`` and ``cargo run --example make_test_bundles --
target/test_bundles`` (``bash scripts/test_bindings.sh`` does all of it):

    DMAT_LIBRARY=target/debug/libdmat.so python3 -m pytest bindings/python/tests

Environment: ``DMAT_LIBRARY`` (libdmat; default: the cargo build output),
``DMAT_TEST_BUNDLES`` (default ``target/test_bundles``), ``DMAT_PARITY_EXE``
(bindings/c/parity built against the same libdmat; default: compiled here
with ``cc``). A missing prerequisite fails the tests, it never skips them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
HEADER = REPO / "include" / "dmat.h"

try:
    import dmat  # noqa: F401  (the installed package, when there is one)
except ImportError:
    sys.path.insert(0, str(REPO / "bindings" / "python" / "src"))
    import dmat  # noqa: F401


def pytest_collection_finish(session: pytest.Session) -> None:
    # pytest exits 5 when it collects nothing, which a script could mistake
    # for "fine"; here an empty run is an error.
    if not session.items:
        raise pytest.UsageError("no dmat tests were collected (wrong path or -k?)")


def pytest_report_header(config: pytest.Config) -> str:
    return f"dmat package: {dmat.__file__}"


@pytest.fixture(scope="session")
def bundles() -> Path:
    root = Path(os.environ.get("DMAT_TEST_BUNDLES", REPO / "target" / "test_bundles"))
    for name in ("good", "no_rs_q", "chained", "latched", "corrupt_onnx", "sha_mismatch",
                 "unsupported_op"):
        if not (root / name / "bundle.json").is_file():
            pytest.fail(
                f"test bundle {root / name} is missing: run `cargo run --example "
                f"make_test_bundles -- {root}` (or set DMAT_TEST_BUNDLES)"
            )
    return root


@pytest.fixture(scope="session")
def good(bundles: Path) -> Path:
    return bundles / "good"


@pytest.fixture(scope="session")
def lib():
    """libdmat, loaded (fails the test with the reason if it cannot be)."""
    try:
        return dmat.load_library()
    except dmat.LibraryError as e:
        pytest.fail(str(e))


@pytest.fixture()
def rt(good: Path, lib):
    with dmat.Runtime(good) as r:
        yield r


@pytest.fixture(scope="session")
def parity_exe(lib, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """bindings/c/parity, linked against the libdmat Python loaded."""
    given = os.environ.get("DMAT_PARITY_EXE")
    if given:
        return Path(given)
    cc = shutil.which(os.environ.get("CC", "cc"))
    if cc is None:
        pytest.fail("no C compiler (cc) to build bindings/c/parity.c; set DMAT_PARITY_EXE")
    libdir = Path(dmat.loaded_path()).parent
    exe = tmp_path_factory.mktemp("parity") / "parity"
    subprocess.run(
        [cc, "-std=c11", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{REPO / 'include'}",
         str(REPO / "bindings" / "c" / "parity.c"), f"-L{libdir}", "-ldmat",
         f"-Wl,-rpath,{libdir}", "-o", str(exe)],
        check=True,
    )
    return exe


@pytest.fixture(scope="session")
def games_lib():
    """libdmat_games, loaded (``$DMAT_GAMES_LIBRARY``, else the cargo build output)."""
    from dmat import games

    try:
        return games.load_library()
    except dmat.LibraryError as e:
        pytest.fail(str(e))


@pytest.fixture(scope="session")
def episode_exe() -> Path:
    """The Rust games' reference episode printer (``cargo build -p dmat-games
    --example episode``): ``$DMAT_GAMES_EPISODE_EXE``, else the build output."""
    given = os.environ.get("DMAT_GAMES_EPISODE_EXE")
    cands = [Path(given)] if given else [
        REPO / "target" / p / "examples" / "episode" for p in ("release", "debug")]
    for c in cands:
        if c.is_file():
            return c
    pytest.fail(f"the Rust episode printer is missing ({', '.join(map(str, cands))}): run "
                "`cargo build -p dmat-games --example episode` or set DMAT_GAMES_EPISODE_EXE")
