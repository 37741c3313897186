"""`dmat-grid`: run a game's grid spec, on this machine or a Ray cluster,
and read where it stands.

    dmat-grid run SPEC [--address auto|local|HOST:PORT | --sequential] [--only GLOB ...]
    dmat-grid status SPEC [--only GLOB ...]
    dmat-grid commands SPEC [--only GLOB ...]
    dmat-grid adopt SPEC [--only GLOB ...]

Exit status: 0 when every chosen stage is done, 1 when a stage failed (its
dependants are blocked; the rest ran), 2 for a spec or storage that cannot
be used.
"""

from __future__ import annotations

import argparse
import sys

from .progress import Progress
from .schedule import Sequential, adopt, run, states
from .spec import SpecError, load
from .storage import StorageError, open_storage


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dmat-grid", description="Run a dmat grid spec on one machine or a Ray cluster.")
    sub = p.add_subparsers(dest="command", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("spec", help="the grid spec (TOML), e.g. onnx/sumo-ants/grid.toml")
        q.add_argument("--storage", help="the storage root every node sees (a path or file:// URI); "
                       "default: the spec's [grid] root")
        q.add_argument("--only", nargs="+", metavar="GLOB", help="these stages (globs of names) and what they need")
        q.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="replace a variable of the spec's [vars] (repeatable)")

    r = sub.add_parser("run", help="run every stage that is not done")
    common(r)
    where = r.add_mutually_exclusive_group()
    where.add_argument("--address", default=None,
                       help="Ray: `auto` (the running cluster, as `ray start` made it), `local` (a Ray "
                            "instance started here for this run) or HOST:PORT (default: auto)")
    where.add_argument("--sequential", action="store_true",
                       help="no Ray: one stage at a time on this machine, in order")
    r.add_argument("--retries", type=int, help="attempts after the first for every stage (default: the spec's)")
    r.add_argument("--quiet", action="store_true", help="no progress bar (events are still printed)")

    s = sub.add_parser("status", help="each stage's state: done, stale, running, failed or pending")
    common(s)
    c = sub.add_parser("commands", help="the stages' commands, in an order that runs them")
    common(c)
    a = sub.add_parser("adopt", help="stamp as done the stages whose outputs exist, without running them "
                                     "(runs made before the grid)")
    common(a)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        overrides = {}
        for item in args.set:
            name, eq, value = item.partition("=")
            if not eq or not name:
                raise SpecError(f"--set {item}: expected NAME=VALUE")
            overrides[name] = value
        spec = load(args.spec, root=args.storage, overrides=overrides)
        storage = open_storage(args.storage or spec.root)
        chosen = spec.needed(args.only) if args.only else spec.stages
    except (SpecError, StorageError) as e:
        print(f"dmat-grid: {e}", file=sys.stderr)
        return 2

    if args.command == "commands":
        for s in chosen:
            print(f"# {s.name}" + (f" (after {', '.join(s.after)})" if s.after else ""))
            print(s.command_line())
        return 0

    if args.command == "adopt":
        adopted = adopt(spec, storage, chosen)
        for name in adopted:
            print(f"adopted {name}")
        print(f"{spec.name}: {len(adopted)} of {len(chosen)} stages adopted (the others lack outputs or are done)")
        return 0

    if args.command == "status":
        rows = states(spec, storage, chosen)
        width = max(len(r.name) for r in rows)
        for r in rows:
            secs = f"{r.seconds:9.1f} s" if r.seconds is not None else " " * 11
            print(f"{r.name:<{width}}  {r.state:<8} {secs}  {r.detail}")
        counts: dict[str, int] = {}
        for r in rows:
            counts[r.state] = counts.get(r.state, 0) + 1
        print(f"{spec.name}: {len(rows)} stages: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
        return 0

    if args.retries is not None:
        if args.retries < 0:
            print("dmat-grid: --retries must be >= 0", file=sys.stderr)
            return 2
        spec.retries = args.retries
    if args.sequential:
        executor = Sequential(storage, spec.state)
        cluster = None
    else:
        address = args.address or "auto"
        try:
            from .ray_exec import RayCluster
        except ImportError as e:
            print(f"dmat-grid: Ray is not installed ({e}): `pip install ./grid[ray]`, or run with --sequential",
                  file=sys.stderr)
            return 2
        try:
            executor = cluster = RayCluster(address, storage.uri, spec.state)
        except Exception as e:  # noqa: BLE001 - Ray raises several kinds; each is said as it is
            print(f"dmat-grid: cannot use the Ray cluster at `{address}`: {type(e).__name__}: {e}\n"
                  "  (start one with `ray start --head`, or pass --address local or --sequential)", file=sys.stderr)
            return 2
    try:
        summary = run(spec, storage, executor, chosen, show=Progress(quiet=args.quiet))
    except KeyboardInterrupt:
        print("\ndmat-grid: interrupted; the stages that were running stop with this run "
              "(their checkpoints stay): run the same command again to resume", file=sys.stderr)
        return 130
    finally:
        if cluster is not None:
            cluster.shutdown()
    print(
        f"dmat-grid: {spec.name}: {len(summary.done)} ran, {len(summary.skipped)} skipped (done before), "
        f"{len(summary.failed)} failed, {len(summary.blocked)} blocked, in {summary.seconds:.1f} s",
        file=sys.stderr,
    )
    for name, err in summary.failed.items():
        print(f"dmat-grid: failed: {err}", file=sys.stderr)
    return 0 if summary.ok else 1


if __name__ == "__main__":
    sys.exit(main())
