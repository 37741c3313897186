"""Stages as Ray tasks: each asks for the CPUs its spec declares, runs its
command on whichever node Ray gives it, and is retried by Ray when it
fails or its worker or node is lost (`max_retries`, exceptions included).
A retry starts the same command again, which resumes from the last
checkpoint the lost attempt left on storage."""

from __future__ import annotations

import logging
from pathlib import Path

import ray

from .spec import Stage
from .stage import run_stage


def _task(stage: Stage, key: str, uri: str, state: str) -> dict:
    return run_stage(stage, key, uri, state)


class RayCluster:
    """Submits stages to a Ray cluster (`auto`: the running one; `local`:
    one started in this process on this machine; else an address)."""

    def __init__(self, address: str, storage_uri: str, state: str):
        package = str(Path(__file__).resolve().parent)
        # The package travels with the job, so workers need no install of it.
        runtime_env = {"py_modules": [package]}
        if address == "local":
            ray.init(runtime_env=runtime_env, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        else:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False, logging_level=logging.WARNING)
        self.uri, self.state = storage_uri, state
        self.slots = float(ray.cluster_resources().get("CPU", 1.0))
        self._remote = ray.remote(_task)
        self.handles: set = set()

    def submit(self, stage: Stage, key: str, retries: int):
        ref = self._remote.options(
            num_cpus=stage.cpus, max_retries=retries, retry_exceptions=True, name=stage.name
        ).remote(stage, key, self.uri, self.state)
        self.handles.add(ref)
        return ref

    def wait(self, timeout: float):
        refs = list(self.handles)
        if not refs:
            return []
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout)
        out = []
        for r in ready:
            self.handles.discard(r)
            try:
                out.append((r, ray.get(r)))
            except ray.exceptions.RayTaskError as e:
                cause = e.cause if getattr(e, "cause", None) is not None else e
                out.append((r, cause))
            except ray.exceptions.RayError as e:  # a lost worker or node, retries spent
                out.append((r, e))
        return out

    def shutdown(self) -> None:
        ray.shutdown()
