"""Where a grid's inputs, outputs and records live: storage every node sees.

Stages run dmat's command-line tools, which read and write folders, so a
stage needs its inputs as local paths and leaves its outputs as local
paths. `Storage` is that contract: `workdir()` is the folder a stage's
command runs in, `fetch()` makes a stage's inputs present there before it
runs and `publish()` makes its outputs visible to every node after. On a
shared filesystem (the one backend here: a path, or `file://` URI, mounted
at the same place on every node) both are nothing, because the workdir *is*
the shared folder. An object store would fetch into a node-local scratch
folder and publish back; it is added by registering a class for its URI
scheme in `SCHEMES`.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator
from urllib.parse import urlparse


class StorageError(RuntimeError):
    """Storage that cannot be used, with the URI and why."""


class Storage:
    """The operations a grid needs of its storage (paths are relative to its root)."""

    uri: str

    def workdir(self) -> Path:
        raise NotImplementedError

    def fetch(self, paths: list[str]) -> None:
        raise NotImplementedError

    def publish(self, paths: list[str]) -> None:
        raise NotImplementedError

    def exists(self, rel: str) -> bool:
        raise NotImplementedError

    def read_json(self, rel: str) -> dict | None:
        raise NotImplementedError

    def write_json(self, rel: str, value: dict) -> None:
        raise NotImplementedError

    def remove(self, rel: str) -> None:
        raise NotImplementedError

    def lock(self, rel: str):  # pragma: no cover - interface
        raise NotImplementedError

    def is_locked(self, rel: str) -> bool:
        raise NotImplementedError


class LocalStorage(Storage):
    """A folder on a filesystem every node mounts at the same path."""

    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root).resolve()
        self.uri = f"file://{self.root}"
        if not self.root.is_dir():
            raise StorageError(f"{self.uri}: not a folder")

    def workdir(self) -> Path:
        return self.root

    def fetch(self, paths: list[str]) -> None:
        """Nothing to copy: the inputs are already where the command reads them."""

    def publish(self, paths: list[str]) -> None:
        """Nothing to copy; the outputs' data is flushed so other nodes see it whole."""
        os.sync()

    def exists(self, rel: str) -> bool:
        return (self.root / rel).exists()

    def read_json(self, rel: str) -> dict | None:
        try:
            return json.loads((self.root / rel).read_text())
        except (OSError, ValueError):
            return None

    def write_json(self, rel: str, value: dict) -> None:
        """Whole or not at all: a reader never sees half a record."""
        p = self.root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=p.name, suffix=".part")
        with os.fdopen(fd, "w") as f:
            json.dump(value, f, indent=2, sort_keys=True)
            f.write("\n")
        os.replace(tmp, p)

    def remove(self, rel: str) -> None:
        try:
            (self.root / rel).unlink()
        except FileNotFoundError:
            pass

    @contextmanager
    def lock(self, rel: str) -> Iterator[int]:
        """An exclusive lock on `rel`, held by the returned descriptor.

        A stage's command inherits the descriptor, so the lock lasts as long
        as any process of the attempt: a retry on another node waits until
        the attempt it replaces is gone, and never writes beside it."""
        p = self.root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(p, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield fd
        finally:
            os.close(fd)


    def is_locked(self, rel: str) -> bool:
        """Whether some attempt holds the lock now (a record of a running
        attempt whose lock is free was left by one that was killed)."""
        p = self.root / rel
        if not p.exists():
            return False
        fd = os.open(p, os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)
        return False


SCHEMES: dict[str, type[Storage]] = {"file": LocalStorage}


def open_storage(uri: str | os.PathLike[str]) -> Storage:
    """The storage a URI names: a path or `file://` URI (another scheme is
    refused, naming the ones there are)."""
    text = os.fspath(uri)
    parsed = urlparse(text)
    scheme = parsed.scheme if len(parsed.scheme) > 1 else "file"
    cls = SCHEMES.get(scheme)
    if cls is None:
        raise StorageError(
            f"{text}: storage scheme `{scheme}` is not supported (supported: "
            f"{', '.join(sorted(SCHEMES))}; a shared folder is a path or file:// URI)"
        )
    return cls(parsed.path if parsed.scheme == "file" else text)
