"""One run of a sweep, in whatever process runs it: its scenario under the sweep's time limit,
its log kept or removed, judged by the success conditions, and made into one table row (an
error row when it raises or runs out of time)."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ciddp.controller.conditions import Condition, judge
from ciddp.controller.plant import PlantDiverged
from ciddp.controller.signals import RunTimeLimit, time_limit
from ciddp.controller.sweep.errors import one_line
from ciddp.controller.sweep.plan import Run

# Columns measured on the wall clock (summary figures and the row's own): the same run never
# repeats them, so they are left out when runs are compared.
WALL_CLOCK_KEYS = ("real_time_factor", "solve_ms", "wall_s", "compile_s")


@dataclass(frozen=True)
class Task:
    """What a worker needs for one run."""

    run: Run
    conditions: tuple[Condition, ...]
    log_path: str | None              # absolute; None: no log
    keep_logs: str
    time_limit_s: float


def _compile_seconds(experiment) -> float:
    """Seconds this build spent compiling C (0 when the library came from the cache)."""
    return float(experiment.ddp.compile_info["seconds"])


def flatten_summary(summary: dict, prefix: str = "") -> dict:
    """The summary as flat columns. A table's keys join with '.', a list becomes its length
    (key.n), the min and max of each number field of its elements (flights.apex_m.min) and,
    so nothing is lost, its JSON (key.json)."""
    out: dict[str, Any] = {}
    for key, value in summary.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_summary(value, f"{name}."))
        elif isinstance(value, (list, tuple)):
            out[f"{name}.n"] = len(value)
            for field in sorted({k for v in value if isinstance(v, dict) for k in v}):
                numbers = [v.get(field) for v in value if isinstance(v, dict)]
                numbers = [x for x in numbers if isinstance(x, (int, float)) and not isinstance(x, bool)]
                if numbers:
                    out[f"{name}.{field}.min"], out[f"{name}.{field}.max"] = min(numbers), max(numbers)
            scalars = [v for v in value if isinstance(v, (int, float)) and not isinstance(v, bool)]
            if scalars and len(scalars) == len(value):
                out[f"{name}.min"], out[f"{name}.max"] = min(scalars), max(scalars)
            out[f"{name}.json"] = json.dumps(value)
        else:
            out[name] = value
    return out


def reproducible(row: dict) -> dict:
    """A row without its wall-clock columns and its log path: what the same run always repeats."""
    return {k: v for k, v in row.items()
            if k != "log" and not any(k == w or k.startswith(w + ".") for w in WALL_CLOCK_KEYS)}


def failure_row(task: Task, error: str, wall_s: float) -> dict:
    """The row of a run that produced no summary."""
    return {**task.run.columns(), "success": False, "failed": None, "margin": None, "conditions_failed": None,
            "error": error, "wall_s": wall_s, "compile_s": None, "log": _kept_log(task, False),
            "overrides": json.dumps(list(task.run.overrides))}


def _kept_log(task: Task, success: bool) -> str | None:
    if task.log_path is None or not os.path.exists(task.log_path):
        return None
    if task.keep_logs == "all" or (task.keep_logs == "failures" and not success):
        return task.log_path
    os.remove(task.log_path)
    return None


def execute(task: Task) -> dict:
    """Run one task and return its row. Never raises for the run's own failure (its error is in
    the row); a Ctrl-C of the sweep (in this process) raises KeyboardInterrupt."""
    from ciddp.controller.experiment import build, run_experiment
    from ciddp.controller.summary import summarize

    started = time.perf_counter()
    limit = None
    try:
        with time_limit(task.time_limit_s) as limit:
            experiment = build(task.run.scenario)
            compile_s = _compile_seconds(experiment)
            sinks = []
            if task.log_path:
                from ciddp.controller.log import RunLogger
                from ciddp.controller.scenario import read_files, scenario_to_dict
                Path(task.log_path).parent.mkdir(parents=True, exist_ok=True)
                scenario = task.run.scenario
                sinks.append(RunLogger(task.log_path, scenario=scenario_to_dict(scenario), files=read_files(scenario)))
            trace = run_experiment(task.run.scenario, sinks=sinks, experiment=experiment)
            if trace.interrupted:   # Ctrl-C reached the run: the sweep stops, the run is not a result
                raise KeyboardInterrupt
            if trace.diverged:      # a run whose plant diverged is an error row, as it always was
                raise PlantDiverged(trace.diverged)
            summary = summarize(trace, task.run.scenario)
            for logger in sinks:
                logger.write_summary(summary)
                logger.finish()  # the file complete now: a worker runs many runs in one process
            verdict = judge(task.conditions, summary)
    except Exception as e:
        # Past the limit whatever was raised (the alarm can land in an import, which then fails
        # with an ImportError of its own): a time-out.
        text = limit.message if limit is not None and limit.fired else error_text(e)
        return failure_row(task, text, time.perf_counter() - started)
    row = {**task.run.columns(), **verdict, "error": None, "wall_s": time.perf_counter() - started,
           "compile_s": compile_s, "log": _kept_log(task, verdict["success"]),
           "overrides": json.dumps(list(task.run.overrides))}
    row.update({k: v for k, v in flatten_summary(summary).items() if k not in row})
    return row


def error_text(e: BaseException) -> str:
    if isinstance(e, RunTimeLimit):
        return str(e)
    return f"{type(e).__name__}: {one_line(e)}"
