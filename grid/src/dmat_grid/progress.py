"""The terminal view of a running grid: a bar of stages done, with the
running, failed and blocked counts and the time left, and a line per
event above it."""

from __future__ import annotations

import sys

from tqdm import tqdm


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    def __init__(self, quiet: bool = False):
        self.quiet = quiet
        self.bar: tqdm | None = None

    def start(self, total: int, skipped: int) -> None:
        if self.quiet:
            return
        # disable=None: no bar when stderr is not a terminal (a log file
        # gets the event lines only).
        self.bar = tqdm(total=total, initial=skipped, unit="stage", file=sys.stderr, dynamic_ncols=True,
                        disable=None, mininterval=1.0,
                        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} stages, {elapsed} {postfix}")
        if skipped:
            self.event(f"{skipped} stage(s) already done (stamps match), skipped")

    def event(self, text: str) -> None:
        if self.bar is not None and not self.bar.disable:
            self.bar.write(f"dmat-grid: {text}", file=sys.stderr)
        else:
            print(f"dmat-grid: {text}", file=sys.stderr)

    def update(self, done: int, running: list[str], failed: int, blocked: int, eta: float | None) -> None:
        if self.bar is None or self.bar.disable:
            return
        self.bar.n = done
        shown = ", ".join(running[:3]) + (f" +{len(running) - 3}" if len(running) > 3 else "")
        self.bar.set_postfix_str(
            f"running {len(running)} [{shown}] failed {failed} blocked {blocked} ETA {_clock(eta)}", refresh=False
        )
        self.bar.refresh()

    def finish(self) -> None:
        if self.bar is not None:
            self.bar.close()
