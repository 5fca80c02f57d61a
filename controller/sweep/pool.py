"""The local pool: rows of tasks from worker processes (spawned), in the order they finish; a
worker that dies or overruns the hard limit is replaced and its run is an error row. Also the
serial backend (every task in this process)."""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import signal
import time
from typing import Callable, Iterator

from ciddp.controller.sweep.execute import Task, execute, failure_row


class _Worker:
    """One worker process of the local pool, with the task it is running."""

    def __init__(self, context, function):
        self.connection, child = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(child, function), daemon=True)
        self.process.start()
        child.close()
        self.task: Task | None = None
        self.since: float | None = None   # when the worker began the task (its start-up not counted)

    def give(self, task: Task) -> None:
        self.task, self.since = task, None
        self.connection.send(task)

    def running_for(self) -> float:
        return 0.0 if self.since is None else time.monotonic() - self.since

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.process.kill()
        else:
            with contextlib.suppress(OSError):
                self.connection.send(None)
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.connection.close()


_STARTED = "started"


def _worker_main(connection, function) -> None:
    # Ctrl-C belongs to the parent, which stops the sweep; a worker must not turn it into an
    # "interrupted" run and report it as a result.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            task = connection.recv()
        except EOFError:
            return
        if task is None:
            return
        connection.send(_STARTED)
        connection.send(function(task))


def pool_rows(tasks: list[Task], workers: int, function: Callable[[Task], dict] = execute,
              hard_limit_s: float | None = None) -> Iterator[dict]:
    """Rows in the order runs finish, from `workers` processes (spawned: no state is inherited).

    A worker that dies (a crash in C) or runs a task past `hard_limit_s` (the run's own limit did
    not fire) is replaced; its run becomes an error row."""
    context = multiprocessing.get_context("spawn")
    queue = list(reversed(tasks))
    pool = [_Worker(context, function) for _ in range(min(workers, len(tasks)))]

    def next_task(worker: _Worker) -> None:
        if queue:
            worker.give(queue.pop())

    try:
        for worker in pool:
            next_task(worker)
        while any(w.task is not None for w in pool):
            busy = {w.connection: w for w in pool if w.task is not None}
            for connection in multiprocessing.connection.wait(list(busy), timeout=1.0):
                worker = busy[connection]
                try:
                    message = connection.recv()
                except (EOFError, OSError):
                    worker.process.join(timeout=5)
                    row = failure_row(worker.task, f"worker process died (exit code {worker.process.exitcode})",
                                      worker.running_for())
                    worker = _replace(pool, worker, context, function)
                else:
                    if message == _STARTED:
                        worker.since = time.monotonic()
                        continue
                    row, worker.task = message, None
                yield row
                next_task(worker)
            for worker in list(pool):
                if worker.task is not None and hard_limit_s is not None and worker.running_for() > hard_limit_s:
                    task = worker.task
                    worker = _replace(pool, worker, context, function, kill=True)
                    yield failure_row(task, f"time limit: killed after {hard_limit_s:g} s", hard_limit_s)
                    next_task(worker)
    finally:
        for worker in pool:
            worker.stop(kill=worker.task is not None)


def _replace(pool: list[_Worker], worker: _Worker, context, function, kill: bool = False) -> _Worker:
    worker.stop(kill=kill)
    fresh = _Worker(context, function)
    pool[pool.index(worker)] = fresh
    return fresh


def serial_rows(tasks: list[Task], function: Callable[[Task], dict] = execute) -> Iterator[dict]:
    for task in tasks:
        yield function(task)
