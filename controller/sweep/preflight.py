"""Before any worker starts: the compiled planners the runs need built once here (no compile
storm: the workers load them from the disk cache), and the success conditions checked on a few
ms of a run (a condition naming a key the summary lacks is a SweepError, not a sweep of failures)."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import TextIO

import numpy as np

from controller.conditions import ConditionError
from controller.sweep.errors import SweepError
from controller.sweep.execute import error_text
from controller.sweep.plan import Plan, Run
from controller.sweep.spec import Axis, Sweep

PROBE_DURATION_S = 0.05         # the short run whose summary checks the success conditions
MAX_PROBES_PER_AXIS = 8


def _library(experiment) -> str | None:
    """The compiled planner's library, None when the planner runs interpreted."""
    info = experiment.ddp.compile_info
    return info["path"] if info["compiled"] else None


def warm_compiled_cache(plan: Plan, runs: list[Run]) -> dict:
    """Build here, once each, the compiled planners the runs need, so that workers starting
    together load them from the disk cache instead of all compiling the same C.

    Which axes change the compiled code is found by building the first run with one axis
    changed at a time (its extreme values, or up to 8 of its grid values); every combination
    of the axes that do is then built once. A build that fails is skipped: its run will fail
    in a worker and be recorded."""
    from controller.experiment import build

    began = time.perf_counter()
    builds = 0

    def library(scenario) -> str | None:
        nonlocal builds
        builds += 1
        try:
            return _library(build(scenario))
        except Exception:
            return None

    first = runs[0]
    base_library = library(first.scenario)
    libraries = {base_library}
    relevant = []
    for axis in plan.sweep.axes if base_library is not None else ():
        changed = False
        for value in _probe_values(axis, runs):
            varied = {**first.varied, **dict(zip(axis.keys, value))}
            try:
                scenario = plan.resolve(-1, first.seed, varied).scenario
            except SweepError:      # not a run of the sweep, and not a valid scenario
                continue
            found = library(scenario)
            libraries.add(found)
            changed |= found is not None and found != base_library
        if changed:
            relevant.append(axis)
    seen = set()
    for run in runs if relevant else ():
        key = json.dumps([run.varied[k] for a in relevant for k in a.keys])
        if key not in seen:
            seen.add(key)
            libraries.add(library(run.scenario))
    libraries.discard(None)
    return {"libraries": len(libraries), "builds": builds, "seconds": time.perf_counter() - began}


def _probe_values(axis: Axis, runs: list[Run]) -> list[tuple]:
    seen = list(dict.fromkeys(json.dumps([r.varied[k] for k in axis.keys]) for r in runs))
    values = [tuple(json.loads(s)) for s in seen]
    if axis.kind in ("uniform", "log_uniform", "integers"):
        return [min(values), max(values)]
    if len(values) > MAX_PROBES_PER_AXIS:
        picks = np.linspace(0, len(values) - 1, MAX_PROBES_PER_AXIS).round().astype(int)
        values = [values[i] for i in dict.fromkeys(picks)]
    return values


def probe_summary(run: Run) -> dict:
    """The summary of a few ms of the run: its keys are what success conditions can name."""
    from controller.experiment import build, run_experiment
    from controller.summary import summarize

    short = dataclasses.replace(run.scenario, duration=min(run.scenario.duration, PROBE_DURATION_S))
    return summarize(run_experiment(short, experiment=build(short)), short)


def check_conditions(sweep: Sweep, run: Run, stream: TextIO = sys.stderr) -> None:
    """SweepError naming the condition if it names a key the summary lacks or cannot be computed,
    found on a few ms of the run."""
    try:
        summary = probe_summary(run)
    except Exception as e:  # the run itself fails: it will be recorded as an error, like any other
        print(f"{sweep.name}: warning: the success conditions are not checked before the sweep: "
              f"run {run.index} fails: {error_text(e)}", file=stream)
        return
    for i, condition in enumerate(sweep.success):
        try:
            condition.evaluate(summary)
        except ConditionError as e:
            raise SweepError(f"{sweep.source}: success[{i}]: {condition.text!r}: {e}") from None
