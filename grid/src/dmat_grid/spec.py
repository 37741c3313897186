"""A grid spec: every stage of a game's results, with its command, the
stages it needs and the paths it writes, read from one TOML file.

A spec is data, not a script, so the same file drives a sequential run on
one machine and a Ray cluster, and every stage has a key (the hash of its
command and of its inputs) that says whether what is on storage is still
its output.
"""

from __future__ import annotations

import fnmatch
import hashlib
import itertools
import json
import os
import re
import shlex
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

_FIELD = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")
_STAGE_KEYS = {
    "name",
    "command",
    "after",
    "outputs",
    "inputs",
    "cpus",
    "matrix",
    "zip",
    "env",
    "retries",
}


class SpecError(ValueError):
    """A spec that cannot be run: the message names the file and the place."""


@dataclass(frozen=True)
class Stage:
    """One command of the grid, with everything its key is made of."""

    name: str
    argv: tuple[str, ...]
    after: tuple[str, ...]
    outputs: tuple[str, ...]
    inputs: tuple[str, ...] = ()
    cpus: float = 1.0
    env: tuple[tuple[str, str], ...] = ()
    retries: int | None = None

    def command_line(self) -> str:
        """The command as a shell would be given it (to reproduce a stage by hand)."""
        env = " ".join(f"{k}={shlex.quote(v)}" for k, v in self.env)
        cmd = shlex.join(self.argv)
        return f"{env} {cmd}" if env else cmd


@dataclass
class Spec:
    """A parsed spec: stages in an order where every stage follows what it needs."""

    path: Path
    name: str
    root: Path
    state: str
    stages: list[Stage]
    retries: int = 2
    env: dict[str, str] = field(default_factory=dict)

    def stage(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(name)

    def dependants(self, name: str) -> set[str]:
        """Every stage that needs `name`, directly or not."""
        out: set[str] = set()
        frontier = {name}
        while frontier:
            nxt = {s.name for s in self.stages if frontier & set(s.after)} - out
            out |= nxt
            frontier = nxt
        return out

    def needed(self, patterns: list[str]) -> list[Stage]:
        """The stages matching any of `patterns` (globs) and all they need, in order."""
        chosen = {s.name for s in self.stages if any(fnmatch.fnmatchcase(s.name, p) for p in patterns)}
        if not chosen:
            raise SpecError(f"{self.path}: no stage matches {', '.join(patterns)}")
        todo = list(chosen)
        while todo:
            for dep in self.stage(todo.pop()).after:
                if dep not in chosen:
                    chosen.add(dep)
                    todo.append(dep)
        return [s for s in self.stages if s.name in chosen]

    def keys(self) -> dict[str, str]:
        """Each stage's key: the sha256 of its command, environment, declared
        input files' contents and the keys of the stages it needs. Paths are
        as the spec writes them (relative to the root), so a grid moved to
        other storage keeps its keys."""
        keys: dict[str, str] = {}
        for s in self.stages:
            body = {
                "argv": list(s.argv),
                "env": [list(e) for e in s.env],
                "after": {d: keys[d] for d in s.after},
                "inputs": {p: content_sha256(self.root / p) for p in s.inputs},
            }
            text = json.dumps(body, sort_keys=True, separators=(",", ":"))
            keys[s.name] = hashlib.sha256(text.encode()).hexdigest()
        return keys


def content_sha256(path: Path) -> str:
    """The sha256 of a file, or of a folder's files (names and contents, in
    name order); a missing path hashes as missing, so it changes the key
    once it appears."""
    h = hashlib.sha256()
    if path.is_file():
        h.update(path.read_bytes())
    elif path.is_dir():
        for p in sorted(q for q in path.rglob("*") if q.is_file()):
            h.update(str(p.relative_to(path)).encode() + b"\0")
            h.update(hashlib.sha256(p.read_bytes()).digest())
    else:
        h.update(b"missing")
    return h.hexdigest()


def _fill(text: str, values: dict[str, str], where: str) -> str:
    """`text` with every `{name}` replaced, refusing a name nobody defined."""

    def one(m: re.Match[str]) -> str:
        k = m.group(1)
        if k not in values:
            raise SpecError(f"{where}: `{{{k}}}` is not a variable of [vars] or of the stage's matrix")
        return values[k]

    # Variables may use variables: fill until nothing changes (bounded).
    for _ in range(8):
        new = _FIELD.sub(one, text)
        if new == text:
            return new
        text = new
    raise SpecError(f"{where}: variables refer to each other without end")


def _as_list(v: object, where: str) -> list[str]:
    if isinstance(v, str):
        return [v]
    if isinstance(v, list) and all(isinstance(x, (str, int, float)) for x in v):
        return [str(x) for x in v]
    raise SpecError(f"{where}: must be a string or a list of strings")


def _axes(stage: dict, kind: str, lists: dict, where: str) -> list[tuple[str, list[str]]]:
    """A stage's `matrix` or `zip` axes: each a list, or the name of one in [lists]."""
    axes = []
    for k, v in stage.get(kind, {}).items():
        if isinstance(v, str):
            if v not in lists:
                raise SpecError(f"{where}: {kind} {k} names `{v}`, which is not in [lists]")
            v = lists[v]
        axes.append((k, _as_list(v, f"{where}: {kind} {k}")))
    return axes


def load(
    path: str | os.PathLike[str],
    root: str | os.PathLike[str] | None = None,
    overrides: dict[str, str] | None = None,
) -> Spec:
    """Reads and checks a spec. `root` (default: the spec's `[grid] root`,
    relative to the spec file) is the folder commands run in and paths are
    relative to; `overrides` replace values of `[vars]` (a variable the spec
    does not have is refused)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise SpecError(f"{path}: cannot read the spec: {e}") from e
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not TOML: {e}") from e
    grid = data.get("grid", {})
    if not isinstance(grid, dict) or not isinstance(grid.get("name"), str):
        raise SpecError(f"{path}: [grid] must name the grid (name = \"...\")")
    unknown = set(data) - {"grid", "vars", "lists", "env", "stage"}
    if unknown:
        raise SpecError(f"{path}: unknown table(s) {', '.join(sorted(unknown))}")
    base = Path(root) if root is not None else (path.parent / grid.get("root", ".")).resolve()
    variables = {k: str(v) for k, v in data.get("vars", {}).items()}
    for k, v in (overrides or {}).items():
        if k not in variables:
            raise SpecError(f"{path}: --set {k}: the spec has no such variable in [vars]")
        variables[k] = v
    for k, v in variables.items():
        variables[k] = _fill(v, variables, f"{path}: [vars] {k}")
    lists = data.get("lists", {})
    env = {k: _fill(str(v), variables, f"{path}: [env] {k}") for k, v in data.get("env", {}).items()}
    retries = grid.get("retries", 2)
    if not isinstance(retries, int) or retries < 0:
        raise SpecError(f"{path}: [grid] retries must be an integer >= 0")
    state = _fill(str(grid.get("state", ".grid")), variables, f"{path}: [grid] state")

    raw = data.get("stage", [])
    if not isinstance(raw, list) or not raw:
        raise SpecError(f"{path}: no [[stage]]")
    stages: list[Stage] = []
    after_patterns: list[list[str]] = []
    for i, st in enumerate(raw):
        where = f"{path}: stage {i + 1} ({st.get('name', '?')})"
        extra = set(st) - _STAGE_KEYS
        if extra:
            raise SpecError(f"{where}: unknown key(s) {', '.join(sorted(extra))}")
        for k in ("name", "command"):
            if not isinstance(st.get(k), str):
                raise SpecError(f"{where}: `{k}` must be a string")
        axes = _axes(st, "matrix", lists, where)
        # `zip` axes go in step with each other (one stage per position),
        # the matrix's in every combination.
        zaxes = _axes(st, "zip", lists, where)
        if len({len(v) for _, v in zaxes}) > 1:
            raise SpecError(f"{where}: the zip lists must have one length ({', '.join(f'{k} {len(v)}' for k, v in zaxes)})")
        rows = [dict(zip([k for k, _ in zaxes], r)) for r in zip(*[v for _, v in zaxes])] if zaxes else [{}]
        overlap = {k for k, _ in axes} & {k for k, _ in zaxes}
        if overlap:
            raise SpecError(f"{where}: {', '.join(sorted(overlap))} is both a matrix and a zip axis")
        combos = [(c, r) for c in itertools.product(*[vals for _, vals in axes]) for r in rows]
        for combo, row in combos:
            values = dict(variables)
            values.update({k: c for (k, _), c in zip(axes, combo)})
            values.update(row)
            name = _fill(st["name"], values, f"{where}: name")
            here = f"{path}: stage {name}"
            values["name"] = name
            command = _fill(st["command"], values, f"{here}: command")
            try:
                argv = tuple(shlex.split(command))
            except ValueError as e:
                raise SpecError(f"{here}: command: {e}") from e
            if not argv:
                raise SpecError(f"{here}: empty command")
            cpus = st.get("cpus", 1)
            if not isinstance(cpus, (int, float)) or cpus <= 0:
                raise SpecError(f"{here}: cpus must be a number > 0")
            st_env = {k: _fill(str(v), values, f"{here}: env {k}") for k, v in st.get("env", {}).items()}
            r = st.get("retries")
            if r is not None and (not isinstance(r, int) or r < 0):
                raise SpecError(f"{here}: retries must be an integer >= 0")
            outputs = tuple(_fill(p, values, f"{here}: outputs") for p in _as_list(st.get("outputs", []), f"{here}: outputs"))
            if not outputs:
                raise SpecError(f"{here}: outputs must name what the stage writes (its skip check)")
            stages.append(
                Stage(
                    name=name,
                    argv=argv,
                    after=(),
                    outputs=outputs,
                    inputs=tuple(_fill(p, values, f"{here}: inputs") for p in _as_list(st.get("inputs", []), f"{here}: inputs")),
                    cpus=float(cpus),
                    env=tuple(sorted({**env, **st_env}.items())),
                    retries=r,
                )
            )
            after_patterns.append(
                [_fill(p, values, f"{here}: after") for p in _as_list(st.get("after", []), f"{here}: after")]
            )

    names = [s.name for s in stages]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SpecError(f"{path}: stage names used twice: {', '.join(dup)}")
    owner: dict[str, str] = {}
    for s in stages:
        for o in s.outputs:
            if o in owner:
                raise SpecError(f"{path}: {o} is an output of both {owner[o]} and {s.name}")
            owner[o] = s.name
    resolved: list[Stage] = []
    for s, pats in zip(stages, after_patterns):
        deps: list[str] = []
        for p in pats:
            hit = [n for n in names if fnmatch.fnmatchcase(n, p) and n != s.name]
            if not hit:
                raise SpecError(f"{path}: stage {s.name}: after `{p}` matches no stage")
            deps.extend(h for h in hit if h not in deps)
        resolved.append(Stage(**{**s.__dict__, "after": tuple(deps)}))
    return Spec(
        path=path,
        name=grid["name"],
        root=base,
        state=state,
        stages=_order(resolved, path),
        retries=retries,
        env=env,
    )


def _order(stages: list[Stage], path: Path) -> list[Stage]:
    """Stages so that each follows all it needs (spec order kept where free);
    a cycle is refused with the stages on it."""
    by = {s.name: s for s in stages}
    done: set[str] = set()
    out: list[Stage] = []
    left = list(stages)
    while left:
        ready = [s for s in left if set(s.after) <= done]
        if not ready:
            raise SpecError(f"{path}: the stages {', '.join(s.name for s in left)} need each other (a cycle)")
        for s in ready:
            out.append(by[s.name])
            done.add(s.name)
        left = [s for s in left if s.name not in done]
    return out
