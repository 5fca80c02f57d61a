"""The signal handlers the closed loop and the sweep install, side by side: each is a context
manager that installs its handler for the block and restores the one before. Only the main
thread can take signals; elsewhere each is a block that does nothing.

- :func:`time_limit`: SIGALRM raises :class:`RunTimeLimit` in a sweep's run past its wall-clock limit;
- :func:`sigterm_as_interrupt`: SIGTERM (``kill PID``) stops a sweep as Ctrl-C does;
- :func:`ctrl_c_deferred`: a first Ctrl-C while a run's outputs close is held back.
"""

from __future__ import annotations

import contextlib
import random
import signal
import threading


class RunTimeLimit(Exception):
    """Raised inside a run that is past its wall-clock limit."""


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def _handling(signum: int, handler):
    """`handler` for `signum` inside the block, the previous handler again after it."""
    previous = signal.signal(signum, handler)
    try:
        yield
    finally:
        signal.signal(signum, previous)


class _Limit:
    """What a time_limit block knows: whether its alarm fired."""

    def __init__(self, seconds: float):
        self.message = f"time limit: still running after {seconds:g} s"
        self.fired = False
        self.leaving = False   # the block is ending: an alarm now only records


TIME_LIMIT_RETRY_S = 0.1  # the alarm again about this soon after firing, should something swallow it
# Each repeat 0.5-1.5 times that, at random: a fixed interval can keep landing in the same part of
# code that loops at a period dividing it (a 10 ms loop swallowing half of each turn, every time).
_retry_jitter = random.Random()


@contextlib.contextmanager
def time_limit(seconds: float):
    """Raise RunTimeLimit in this thread after `seconds` of wall time (at the next Python bytecode:
    every MPC update returns to Python), yielding a _Limit. Only the main thread can take signals;
    elsewhere the caller's hard limit is the only one.

    Code that catches every exception can swallow the RunTimeLimit (rerun turns an error inside
    its calls into a warning): the alarm then fires again, and a block that still ends normally
    after it fired raises RunTimeLimit on leaving, so a run past its limit is never a result."""
    limit = _Limit(seconds)
    if not _in_main_thread() or not hasattr(signal, "setitimer"):
        yield limit
        return

    def expired(signum, frame):
        limit.fired = True
        if limit.leaving:
            return
        signal.setitimer(signal.ITIMER_REAL, TIME_LIMIT_RETRY_S * _retry_jitter.uniform(0.5, 1.5))
        raise RunTimeLimit(limit.message)

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield limit
    finally:
        try:
            limit.leaving = True   # first: a repeat of the alarm must not skip the restoring below
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
    if limit.fired:
        raise RunTimeLimit(limit.message)


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM (`kill PID`) stops the sweep as Ctrl-C does: its finished rows and its session kept."""
    if not _in_main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    with _handling(signal.SIGTERM, interrupt):
        yield


@contextlib.contextmanager
def ctrl_c_deferred():
    """A first Ctrl-C inside the block is held back (the run's work is done; its outputs close in a
    moment, bounded by the log's flush timeout); a second one interrupts at once."""
    if not _in_main_thread() or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield   # e.g. a sweep's worker: Ctrl-C is its parent's
        return
    pressed = []

    def hold_back(signum, frame):
        if pressed:
            raise KeyboardInterrupt
        pressed.append(signum)

    with _handling(signal.SIGINT, hold_back):
        yield
