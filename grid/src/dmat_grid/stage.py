"""Running one stage: its command as a subprocess, on whatever node got it.

The same function runs a stage in a sequential grid and inside a Ray task,
so the two differ only in where it runs. Everything a stage leaves behind
is on the grid's storage, under the grid's state folder:

- `stamps/<stage>.json`: written last, after the command succeeded and its
  outputs exist; its `key` is what a later run compares to skip the stage.
- `logs/<stage>.log`: every attempt's output, each after a header line
  with the time, the node and the command.
- `running/<stage>.json`: while an attempt runs (node, pid, start).
- `locks/<stage>.lock`: held by the attempt and its command, so a retry
  waits for the attempt it replaces to be gone before it starts.
"""

from __future__ import annotations

import ctypes
import datetime as _dt
import math
import os
import re
import signal
import socket
import subprocess
import time
from dataclasses import asdict

from .spec import Stage
from .storage import open_storage

_ENV_REF = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")


class StageFailed(RuntimeError):
    """A stage's command failed: its exit status, log and the command that reproduces it."""

    def __init__(self, name: str, why: str, log: str, command: str):
        super().__init__(f"stage {name}: {why}; log: {log}; reproduce with: {command}")
        self.name, self.why, self.log, self.command = name, why, log, command

    def __reduce__(self):
        return (StageFailed, (self.name, self.why, self.log, self.command))


def paths(state: str, name: str) -> dict[str, str]:
    """Where a stage's records are, relative to the storage root."""
    return {
        "stamp": f"{state}/stamps/{name}.json",
        "log": f"{state}/logs/{name}.log",
        "running": f"{state}/running/{name}.json",
        "lock": f"{state}/locks/{name}.lock",
        "failed": f"{state}/failed/{name}.json",
    }


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    """The command dies when the process that started it dies (a killed
    Ray worker, a lost node's processes), instead of writing on beside the
    retry. Linux's PR_SET_PDEATHSIG; elsewhere nothing."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    os.setsid()


def _node() -> str:
    try:
        import ray

        if ray.is_initialized():
            return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside Ray there is no node id
        pass
    return "local"


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _environment(stage: Stage) -> dict[str, str]:
    """The node's environment, the stage's own (`${VAR}` read from the
    node's), and thread counts held to the CPUs the stage declared."""
    env = dict(os.environ)
    threads = str(max(1, math.ceil(stage.cpus)))
    env.update({"OMP_NUM_THREADS": threads, "RAYON_NUM_THREADS": threads, "DMAT_GRID_STAGE": stage.name})
    for k, v in stage.env:
        env[k] = _ENV_REF.sub(lambda m: os.environ.get(m.group(1), ""), v)
    return env


def run_stage(stage: Stage, key: str, storage_uri: str, state: str) -> dict:
    """Runs `stage` to completion on this node and stamps it with `key`;
    raises StageFailed when the command fails or leaves an output out."""
    storage = open_storage(storage_uri)
    p = paths(state, stage.name)
    log_path = storage.workdir() / p["log"]
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with storage.lock(p["lock"]) as lock_fd:
        node, host = _node(), socket.gethostname()
        start = time.monotonic()
        storage.write_json(p["running"], {"node": node, "host": host, "pid": os.getpid(), "started": _now()})
        storage.fetch(list(stage.inputs))
        with open(log_path, "a") as log:
            log.write(f"== {_now()} on {host} (node {node}), {stage.cpus:g} CPUs: {stage.command_line()}\n")
            log.flush()
            try:
                proc = subprocess.Popen(
                    list(stage.argv),
                    cwd=storage.workdir(),
                    env=_environment(stage),
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    pass_fds=(lock_fd,),
                    preexec_fn=_die_with_parent,
                )
            except OSError as e:
                storage.remove(p["running"])
                raise StageFailed(stage.name, f"cannot start {stage.argv[0]}: {e}", str(log_path), stage.command_line()) from e
            try:
                rc = proc.wait()
            except BaseException:
                proc.kill()
                proc.wait()
                raise
            seconds = time.monotonic() - start
            log.write(f"== exit {rc} after {seconds:.1f} s\n")
        storage.remove(p["running"])
        if rc != 0:
            why = f"exit status {rc}" if rc > 0 else f"killed by signal {-rc}"
            raise StageFailed(stage.name, why, str(log_path), stage.command_line())
        missing = [o for o in stage.outputs if not storage.exists(o)]
        if missing:
            raise StageFailed(
                stage.name, f"exited 0 but wrote no {', '.join(missing)}", str(log_path), stage.command_line()
            )
        storage.publish(list(stage.outputs))
        stamp = {
            "key": key,
            "stage": asdict(stage),
            "command": stage.command_line(),
            "seconds": round(seconds, 3),
            "node": node,
            "host": host,
            "finished": _now(),
        }
        storage.write_json(p["stamp"], stamp)
        storage.remove(p["failed"])
        return stamp
