"""A sweep's progress on stderr: runs done of total, failures so far and an ETA."""

from __future__ import annotations

import math
import sys
import time
from typing import TextIO


def _duration(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s" if m else f"{s}s"


class SweepProgress:
    """Runs done of total, failures so far and an ETA, on stderr: one line rewritten on a
    terminal, a plain line every `file_interval_s` otherwise."""

    def __init__(self, name: str, total: int, done: int, stream: TextIO = sys.stderr, *,
                 file_interval_s: float = 10.0, clock=time.monotonic):
        self.name, self.total, self.done = name, total, done
        self.stream, self.clock = stream, clock
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.interval_s = 0.25 if self.tty else file_interval_s
        self.started = clock()
        self.finished_here = self.failed = self.errors = 0
        self.last_print = -math.inf

    def line(self) -> str:
        elapsed = self.clock() - self.started
        remaining = self.total - self.done
        eta = _duration(elapsed / self.finished_here * remaining) if self.finished_here else "-"
        return (f"{self.name}: {self.done}/{self.total} runs, {self.failed} failed "
                f"({self.errors} errors), {_duration(elapsed)} elapsed, ETA {eta}")

    def finished(self, row: dict) -> None:
        self.done += 1
        self.finished_here += 1
        self.failed += not row.get("success")
        self.errors += bool(row.get("error"))
        now = self.clock()
        if now - self.last_print >= self.interval_s:
            self.last_print = now
            self._show()

    def close(self) -> None:
        self._show()
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def _show(self) -> None:
        text = self.line()
        self.stream.write(f"\r{text}\x1b[K" if self.tty else f"{text}\n")
        self.stream.flush()
