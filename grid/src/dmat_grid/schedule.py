"""Running a grid: every stage whose stamp is not current, each as soon as
the stages it needs are done, on one machine in order or as Ray tasks.

A stage that keeps failing stops the stages that need it and nothing else;
the run ends when nothing more can start, and says what failed, where its
log is and the command that reproduces it.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

from .spec import Spec, Stage
from .stage import StageFailed, paths, run_stage
from .storage import Storage


@dataclass
class StageState:
    """What storage says of a stage."""

    name: str
    state: str  # done | stale | running | failed | pending
    detail: str = ""
    seconds: float | None = None


def states(
    spec: Spec, storage: Storage, stages: list[Stage] | None = None, keys: dict[str, str] | None = None
) -> list[StageState]:
    """Each stage's state from its records: `done` when its stamp's key is
    the stage's key and its outputs exist, `stale` when a stamp of another
    key is there, `running` while an attempt records itself, `failed` after
    the last attempt failed, else `pending`. `keys`: the spec's, when the
    caller has them already (they hash the declared inputs' contents)."""
    keys = keys or spec.keys()
    out = []
    for s in stages or spec.stages:
        p = paths(spec.state, s.name)
        stamp = storage.read_json(p["stamp"])
        outputs = all(storage.exists(o) for o in s.outputs)
        running = storage.read_json(p["running"])
        if running and not storage.is_locked(p["lock"]):
            # Its attempt is gone (killed with its driver or node): not running.
            running = None
        failed = storage.read_json(p["failed"])
        if stamp and stamp.get("key") == keys[s.name] and outputs:
            out.append(StageState(s.name, "done", f"on {stamp.get('host')} at {stamp.get('finished')}", stamp.get("seconds")))
        elif running:
            out.append(StageState(s.name, "running", f"since {running.get('started')} on {running.get('host')} (pid {running.get('pid')})"))
        elif failed:
            out.append(StageState(s.name, "failed", f"{failed.get('why')}; log {failed.get('log')}"))
        elif stamp:
            out.append(StageState(s.name, "stale", "its command or an input changed since it ran", stamp.get("seconds")))
        else:
            out.append(StageState(s.name, "pending"))
    return out


def adopt(spec: Spec, storage: Storage, stages: list[Stage] | None = None) -> list[str]:
    """Stamps as done, without running it, every stage that is not done and
    whose outputs all exist (made before the grid, by hand or by a script
    running the same commands). Its stamp says it was adopted."""
    keys = spec.keys()
    out = []
    for st in states(spec, storage, stages, keys):
        s = spec.stage(st.name)
        if st.state == "done" or not all(storage.exists(o) for o in s.outputs):
            continue
        storage.write_json(
            paths(spec.state, s.name)["stamp"],
            {"key": keys[s.name], "command": s.command_line(), "adopted": True, "seconds": None,
             "host": "adopted", "node": "adopted", "finished": None},
        )
        out.append(s.name)
    return out


@dataclass
class Summary:
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, StageFailed | BaseException] = field(default_factory=dict)
    blocked: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed and not self.blocked


class Sequential:
    """One stage at a time on this machine, in the spec's order: the
    reference a cluster's results are compared with."""

    def __init__(self, storage: Storage, state: str):
        self.storage, self.state = storage, state
        self._queue: list[tuple[Stage, str, int, object]] = []
        self.slots = 1.0

    def active(self) -> list[str]:
        """The stage being run now (the others are only queued)."""
        return [self._queue[0][0].name] if self._queue else []

    def submit(self, stage: Stage, key: str, retries: int) -> object:
        handle = object()
        self._queue.append((stage, key, retries, handle))
        return handle

    def wait(self, timeout: float) -> list[tuple[object, dict | BaseException]]:
        if not self._queue:
            return []
        stage, key, retries, handle = self._queue.pop(0)
        for attempt in range(retries + 1):
            try:
                return [(handle, run_stage(stage, key, self.storage.uri, self.state))]
            except StageFailed as e:
                err = e
                if attempt < retries:
                    print(f"dmat-grid: {stage.name} failed ({e.why}), retry {attempt + 1} of {retries}", file=sys.stderr)
        return [(handle, err)]


def _eta(remaining: list[Stage], durations: dict[str, float], seen: list[float], slots: float) -> float | None:
    """Seconds left: each remaining stage as long as its last recorded run,
    or the mean of this run's stages, spread over the CPUs there are."""
    if not remaining:
        return 0.0
    mean = sum(seen) / len(seen) if seen else None
    total = 0.0
    for s in remaining:
        d = durations.get(s.name, mean)
        if d is None:
            return None
        total += d * s.cpus
    return total / max(slots, 1.0)


def run(spec: Spec, storage: Storage, executor, stages: list[Stage] | None = None, show=None) -> Summary:
    """Runs every stage of `stages` (default: all) that is not done."""
    start = time.monotonic()
    keys = spec.keys()
    todo = stages or spec.stages
    summary = Summary()
    current = {st.name: st for st in states(spec, storage, todo, keys)}
    durations = {n: st.seconds for n, st in current.items() if st.seconds is not None}
    waiting: list[Stage] = []
    finished: set[str] = set()
    for s in todo:
        if current[s.name].state == "done":
            summary.skipped.append(s.name)
            finished.add(s.name)
        else:
            waiting.append(s)
    in_spec = {s.name for s in todo}
    # A stage outside the chosen ones is taken as it is on storage.
    for s in spec.stages:
        if s.name not in in_spec:
            finished.add(s.name)
    running: dict[object, Stage] = {}
    seen: list[float] = []
    dead: set[str] = set()
    if show:
        show.start(len(todo), len(summary.skipped))
    while waiting or running:
        for s in list(waiting):
            if set(s.after) & dead:
                waiting.remove(s)
                dead.add(s.name)
                summary.blocked.append(s.name)
                if show:
                    show.event(f"blocked {s.name} (needs a failed stage)")
            elif set(s.after) <= finished:
                waiting.remove(s)
                retries = spec.retries if s.retries is None else s.retries
                running[executor.submit(s, keys[s.name], retries)] = s
                storage.remove(paths(spec.state, s.name)["failed"])
        if not running:
            break
        for handle, result in executor.wait(0.5):
            s = running.pop(handle)
            if isinstance(result, BaseException):
                dead.add(s.name)
                summary.failed[s.name] = result
                p = paths(spec.state, s.name)
                storage.remove(p["running"])
                why = getattr(result, "why", None) or f"{type(result).__name__}: {result}"
                storage.write_json(p["failed"], {"why": why, "log": p["log"], "command": s.command_line()})
                if show:
                    show.event(f"FAILED {s.name}: {why}\n  log: {storage.workdir() / p['log']}\n  reproduce: {s.command_line()}")
            else:
                finished.add(s.name)
                summary.done.append(s.name)
                seen.append(result["seconds"])
                durations[s.name] = result["seconds"]
                if show:
                    show.event(f"done {s.name} in {result['seconds']:.1f} s on {result['host']} (node {str(result['node'])[:8]})")
        if show:
            show.update(
                done=len(summary.done) + len(summary.skipped),
                running=executor.active() if hasattr(executor, "active") else [s.name for s in running.values()],
                failed=len(summary.failed),
                blocked=len(summary.blocked),
                eta=_eta(waiting + list(running.values()), durations, seen, executor.slots),
            )
    summary.seconds = time.monotonic() - start
    if show:
        show.finish()
    return summary
