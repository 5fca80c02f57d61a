"""Before any worker starts: the compiled planners the runs need built once here (no compile
storm: the workers load them from the disk cache), and the success conditions checked on a few
ms of a run (a condition naming a key the summary lacks is a SweepError, not a sweep of failures)."""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import TextIO


from ciddp.controller.conditions import ConditionError
from ciddp.controller.sweep.errors import SweepError
from ciddp.controller.sweep.execute import error_text
from ciddp.controller.sweep.plan import Run
from ciddp.controller.scenario import distinct_builds
from ciddp.controller.sweep.spec import Sweep

PROBE_DURATION_S = 0.05         # the short run whose summary checks the success conditions


def _library(experiment) -> str | None:
    """The compiled planner's library, None when the planner runs interpreted."""
    info = experiment.ddp.compile_info
    return info["path"] if info["compiled"] else None


def warm_compiled_cache(runs: list[Run]) -> dict:
    """Build here, once each, the compiled planners the runs need, so that workers starting
    together load them from the disk cache instead of all compiling the same C.

    Which runs share a build is read from the settings' compile-time marks
    (controller.scenario.distinct_builds), not found out by building. A build that fails is
    skipped: its run will fail in a worker and be recorded."""
    from ciddp.controller.experiment import build

    began = time.perf_counter()
    scenarios = distinct_builds([run.scenario for run in runs])
    libraries = set()
    for scenario in scenarios:
        try:
            libraries.add(_library(build(scenario)))
        except Exception:
            continue
    libraries.discard(None)
    return {"libraries": len(libraries), "builds": len(scenarios), "seconds": time.perf_counter() - began}


def probe_summary(run: Run) -> dict:
    """The summary of a few ms of the run: its keys are what success conditions can name."""
    from ciddp.controller.experiment import build, run_experiment
    from ciddp.controller.summary import summarize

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
