"""The progress line of a run: simulated time and real-time factor, a few times a second."""

from __future__ import annotations

import math
import sys
import time
from typing import TextIO


class ProgressPrinter:
    """A sink printing simulated time and real-time factor to a stream, a few times a second.

    On a terminal it rewrites one line (carriage return); otherwise (a file, a
    pipe, CI) it prints a plain line every `file_interval_s` so logs stay short.

    Between two lines it costs one float comparison per MPC update: it looks at
    the clock again only once the simulated time has advanced by what half an
    interval of wall time covered at the rate measured so far.
    """

    def __init__(self, stream: TextIO = sys.stderr, *, tty_interval_s: float = 0.25,
                 file_interval_s: float = 2.0, clock=time.monotonic):
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.interval_s = tty_interval_s if self.tty else file_interval_s
        self.clock = clock
        self.duration = math.nan
        self.started = self.last_print = 0.0
        self._next_look_t = -math.inf    # simulated s: the clock is not read before this

    def start(self, trace, scenario) -> None:
        self.duration = scenario.duration
        self.started = self.clock()
        self.last_print = -math.inf
        self._next_look_t = -math.inf

    def update(self, trace, t: float) -> None:
        if t < self._next_look_t:
            return
        now = self.clock()
        if now - self.last_print >= self.interval_s:
            self.last_print = now
            self._show(t, now)
        wall = now - self.started
        rate = t / wall if wall > 0 and t > 0 else 0.0   # simulated s per wall s so far
        self._next_look_t = t + 0.5 * self.interval_s * rate

    def close(self, trace) -> None:
        self._show(trace.n_plant * trace.plant_dt, self.clock())
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def line(self, t: float, now: float) -> str:
        wall = now - self.started
        # At t = 0 (the start-up solve just done) there is no rate yet, only a wait.
        rtf = f"{t / wall:.1f}x" if wall > 0 and t > 0 else "-"
        return f"t = {t:.2f} / {self.duration:.2f} s   real-time factor {rtf}"

    def _show(self, t: float, now: float) -> None:
        text = self.line(t, now)
        # \r and "erase to end of line": one line that updates in place.
        self.stream.write(f"\r{text}\x1b[K" if self.tty else f"{text}\n")
        self.stream.flush()
