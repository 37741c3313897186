"""Finding and loading one of dmat's C libraries once per process (libdmat
for :mod:`dmat`, libdmat_games for :mod:`dmat.games`): where to look, the
declarations to apply, and the ABI version to insist on."""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from pathlib import Path
from typing import Callable, Dict, List, Optional, Union

PathLike = Union[str, "os.PathLike[str]"]


class Loader:
    """One library: ``names`` its file name per platform, ``env`` the
    variable that names its path, ``declare`` what sets the ctypes
    declarations on the loaded library, ``abi`` the function returning its
    ABI version and ``version`` the one this package mirrors, ``build`` the
    command that builds it (for the error that says it is missing)."""

    def __init__(self, names: Dict[str, str], env: str, declare: Callable[[ctypes.CDLL], None],
                 abi: str, version: int, build: str) -> None:
        self.file = names.get(sys.platform, names["linux"])
        self.what = self.file.rsplit(".", 1)[0]
        self.env, self.declare, self.abi, self.version, self.build = env, declare, abi, version, build
        self._lock = threading.Lock()
        self._lib: Optional[ctypes.CDLL] = None
        self._path: Optional[str] = None

    def _cargo(self, start: Path) -> List[Path]:
        """The library in target/{release,debug} of the first folder above `start` holding one."""
        for folder in [start, *start.parents]:
            found = [folder / "target" / p / self.file for p in ("release", "debug")]
            found = [p for p in found if p.is_file()]
            if found:
                return found
        return []

    def candidate_paths(self) -> List[Path]:
        """Where :meth:`load` looks when given no path, in order: the
        environment variable; ``$CARGO_TARGET_DIR/{release,debug}``; then the
        cargo build output (``target/release`` or ``target/debug``, the newer
        file first) of the checkout this package sits in, then of the current
        directory or a folder above it."""
        out: List[Path] = []
        env = os.environ.get(self.env)
        if env:
            out.append(Path(env))
        target = os.environ.get("CARGO_TARGET_DIR")
        if target:
            out.extend(Path(target) / p / self.file for p in ("release", "debug"))
        for start in (Path(__file__).resolve().parent, Path.cwd().resolve()):
            cands = self._cargo(start)
            cands.sort(key=lambda p: p.stat().st_mtime, reverse=True)
            out.extend(cands)
        return out

    def load(self, path: Optional[PathLike] = None) -> ctypes.CDLL:
        """Loads the library once and returns it: ``path`` (the file itself)
        wins, else the first existing file of :meth:`candidate_paths` (the
        environment variable, when set, must name one). A later call naming
        another file raises :class:`dmat.LibraryError`."""
        from .errors import LibraryError

        with self._lock:
            if path is not None:
                wanted = str(Path(os.fspath(path)).resolve())
                if self._lib is not None and wanted != self._path:
                    raise LibraryError(
                        f"{self.what} is already loaded from {self._path}; cannot load {wanted} too")
            if self._lib is not None:
                return self._lib
            if path is not None:
                chosen = Path(os.fspath(path))
                if not chosen.is_file():
                    raise LibraryError(f"{self.what} not found at {chosen} (the path given)")
            else:
                env = os.environ.get(self.env)
                if env and not Path(env).is_file():
                    raise LibraryError(f"{self.env} is {env!r}, which is not a file")
                existing = [p for p in self.candidate_paths() if p.is_file()]
                if not existing:
                    raise LibraryError(
                        f"{self.file} not found: pass its path to load_library(), set {self.env}, "
                        f"or build it with `{self.build}` in the dmat checkout (looked in: "
                        + ", ".join(str(p) for p in self.candidate_paths()) + ")")
                chosen = existing[0]
            try:
                lib = ctypes.CDLL(str(chosen))
            except OSError as e:
                raise LibraryError(f"cannot load {chosen}: {e}") from e
            try:
                self.declare(lib)
            except AttributeError as e:
                raise LibraryError(f"{chosen} is not {self.what} or too old: {e}") from e
            version = getattr(lib, self.abi)()
            if version != self.version:
                raise LibraryError(
                    f"{chosen} implements C ABI version {version}, this package needs {self.version}")
            self._lib, self._path = lib, str(chosen.resolve())
            return lib

    def loaded_path(self) -> Optional[str]:
        """The file the library was loaded from, or None before it is loaded."""
        return self._path
