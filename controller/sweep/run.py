"""A sweep from end to end (``ciddp sweep``): the file read, its runs resolved, the directory
made or resumed and held, the compiled planners warmed, the runs still to do handed to a backend
(serial, the pool, Ray) and each row appended as it finishes, a session in the record."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, TextIO

from ciddp.controller.signals import sigterm_as_interrupt
from ciddp.controller.sweep.errors import SweepError
from ciddp.controller.sweep.execute import Task, execute
from ciddp.controller.sweep.meta import check_writable, exclusive, prepare_directory, utc_now, write_meta
from ciddp.controller.sweep.plan import Plan, Run
from ciddp.controller.sweep.pool import pool_rows, serial_rows
from ciddp.controller.sweep.preflight import check_conditions, warm_compiled_cache
from ciddp.controller.sweep.progress import SweepProgress
from ciddp.controller.sweep.ray import check_ray_reachable, ray_rows, ray_source_checkout
from ciddp.controller.sweep.spec import Sweep, read_sweep
from ciddp.controller.sweep.table import TABLE_NAME, RunTable

HARD_LIMIT_GRACE_S = 30.0       # past its limit, a run that did not stop by itself is killed


@dataclass
class SweepResult:
    directory: Path
    total: int                # runs of the sweep
    ran: int                  # runs this call executed
    skipped: int              # runs already in the table (--resume)
    wall_s: float
    interrupted: bool = False


def pending_runs(runs: list[Run], done_rows: list[dict]) -> list[Run]:
    """The runs not yet in the table. Runs are matched by their scenario's hash; k rows with a
    hash stand for the first k runs with it."""
    have = Counter(row.get("scenario_hash") for row in done_rows)
    todo = []
    for run in runs:
        if have[run.hash] > 0:
            have[run.hash] -= 1
        else:
            todo.append(run)
    return todo


def check_recorded_scenarios(sweep: Sweep, runs: list[Run], recorded: list[tuple[int, dict]], table: Path) -> None:
    """Refuse to resume when a recorded run was made from another scenario than the sweep makes for it now
    (the base scenario, or a file it names, was edited since): the table would mix two studies."""
    planned = {run.index: run.hash for run in runs}
    for line, row in recorded:
        now = planned.get(row["run"])
        if now is not None and row["scenario_hash"] != now:
            raise SweepError(f"--resume {table.parent}: run {row['run']} ({table} line {line}) was made from "
                             f"scenario {row['scenario_hash']}, but {sweep.source} now makes {now}: its base "
                             f"scenario {sweep.scenario} (or a scenario it extends, its robot file or its MJCF) "
                             f"changed since, or --seeds gives other seeds; undo that, or run the sweep into a "
                             f"new --out")


def _remove_partial_logs(tasks: list[Task], stream, name: str) -> None:
    """A log of a run still to do is what an attempt cut short left (a killed sweep): the sweep's own,
    of a run with no row; removed so that the run can log again."""
    partial = [t.log_path for t in tasks if t.log_path is not None and os.path.isfile(t.log_path)]
    for path in partial:
        os.remove(path)
    if partial:
        print(f"{name}: removed {len(partial)} partial log(s) of runs cut short, which run again: "
              f"{', '.join(os.path.basename(p) for p in partial)}", file=stream)


def _rows(tasks: list[Task], workers: int, ray: str | None, plan: Plan, function, stream) -> tuple[Iterator, str]:
    """The rows of the tasks as they finish, from the backend asked for, and its name."""
    hard_limit = plan.sweep.time_limit_s + HARD_LIMIT_GRACE_S
    if ray is not None:
        return ray_rows(tasks, ray, workers, plan, [t.run for t in tasks], hard_limit, stream), f"ray {ray}"
    if workers == 1:
        return serial_rows(tasks, function), "serial"
    return pool_rows(tasks, workers, function, hard_limit), "pool"


def _record(rows: Iterator[dict], table: RunTable, session: dict, progress: SweepProgress) -> bool:
    """Append each row to the table as it comes; True if Ctrl-C (or SIGTERM) stopped it."""
    interrupted = False
    try:
        for row in rows:
            table.append(row)
            session["runs"] += 1
            progress.finished(row)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        with contextlib.suppress(Exception):
            rows.close()   # stops the workers
        progress.close()
    session["interrupted"] = interrupted
    return interrupted


def run_sweep(path: str, *, out: str | None = None, workers: int | None = None, ray: str | None = None,
              resume: bool = False, seeds: int | None = None, stream: TextIO = sys.stderr,
              function: Callable[[Task], dict] = execute) -> SweepResult:
    """`ciddp sweep`: every run of the sweep file not yet in DIR/runs.csv, appended as it finishes.

    workers: local processes (default: all cores; 1 runs in this process); ray: an address or
    LOCAL_RAY to run as Ray tasks instead."""
    began = time.perf_counter()
    if ray is not None:
        ray_source_checkout()
        check_ray_reachable(ray)
    sweep = read_sweep(path, seeds=seeds)
    plan = Plan(sweep)
    runs = plan.runs(stream)
    with contextlib.ExitStack() as held:  # the sweep directory's lock, from when it is known to the end
        if resume:
            directory, meta, todo = _resumed(sweep, out, runs, held, stream)
            if not todo:
                return SweepResult(directory, len(runs), 0, len(runs), time.perf_counter() - began)
        else:
            todo = runs
        if sweep.success:
            check_conditions(sweep, todo[0], stream)
        if not resume:
            directory, meta = prepare_directory(sweep, out, resume=False)
            held.enter_context(exclusive(directory))
        return _run_todo(sweep, plan, runs, todo, directory, meta, workers or available_cores(), ray, resume,
                         function, stream, began)


def _resumed(sweep: Sweep, out: str | None, runs: list[Run], held: contextlib.ExitStack,
             stream: TextIO) -> tuple[Path, dict, list[Run]]:
    """(directory, record, runs still to do) of a sweep to resume, its directory held; [] when all are in."""
    if out is None:
        raise SweepError("--resume needs --out DIR: the directory of the sweep to continue")
    directory, meta = prepare_directory(sweep, out, resume=True)
    held.enter_context(exclusive(directory))
    table = RunTable(directory / TABLE_NAME)
    recorded = table.numbered_rows()
    check_recorded_scenarios(sweep, runs, recorded, table.path)
    todo = pending_runs(runs, [row for _, row in recorded])
    if not todo:
        print(f"{sweep.name}: nothing to run: all {len(runs)} runs are in {table.path}", file=stream)
        return directory, meta, todo
    check_writable(directory, meta)
    if table.incomplete_line is not None:
        print(f"{sweep.name}: {table.path}: line {table.incomplete_line} is incomplete (the sweep was stopped "
              f"while writing it): replaced by its run's new row", file=stream)
    return directory, meta, todo


def _run_todo(sweep: Sweep, plan: Plan, runs: list[Run], todo: list[Run], directory: Path, meta: dict,
              workers: int, ray: str | None, resume: bool, function, stream: TextIO, began: float) -> SweepResult:
    """Run the runs still to do, appending their rows to the table and a session to the record."""
    warm = warm_compiled_cache(todo)
    print(f"{sweep.name}: {len(todo)} of {len(runs)} runs to do; {warm['libraries']} compiled planner(s) "
          f"ready ({warm['builds']} builds, {warm['seconds']:.1f} s); results in {directory / TABLE_NAME}",
          file=stream)
    logs = (directory / "logs").resolve()
    tasks = [Task(run, sweep.success, str(logs / f"run-{run.index:05d}.rrd") if sweep.keep_logs != "none" else None,
                  sweep.keep_logs, sweep.time_limit_s) for run in todo]
    if resume:
        _remove_partial_logs(tasks, stream, sweep.name)
    rows, backend = _rows(tasks, workers, ray, plan, function, stream)
    session = {"started": utc_now(), "backend": backend, "workers": workers, "runs": 0, "wall_s": None}
    meta["sessions"].append(session)
    progress = SweepProgress(sweep.name, len(runs), len(runs) - len(todo), stream)
    try:
        with sigterm_as_interrupt():
            interrupted = _record(rows, RunTable(directory / TABLE_NAME), session, progress)
    finally:
        session.update(wall_s=time.perf_counter() - began, finished=utc_now())
        write_meta(directory, meta)
    if interrupted:
        print(f"{sweep.name}: interrupted: {progress.done} of {len(runs)} runs in {directory / TABLE_NAME}; "
              f"continue with --resume --out {directory}", file=stream)
    return SweepResult(directory, len(runs), session["runs"], len(runs) - len(todo), session["wall_s"], interrupted)


def available_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1
