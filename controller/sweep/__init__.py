"""Studies of many runs: ``ciddp sweep SWEEP.toml`` on local cores or a Ray cluster.

This package's face: the names other modules and the tests use, re-exported from
the modules that do each job (spec: the sweep file; plan: its runs; execute: one run;
pool, ray: many runs; preflight: before them; table: runs.csv; meta: sweep.json and
the lock; progress; run: the whole sweep; report and cli: ``ciddp sweep report``
and the command line).

A sweep file (``runs/sweeps/*.toml``) names a base scenario, the axes to vary,
the seeds and what counts as success::

    description = "what the study asks"
    scenario = "hop_in_place"     # a name in runs/, or a path relative to the sweep file
    seeds = 20                    # a count (seeds 0 .. 19) or a list [0, 4, 7]
    success = ["count(flights.start_s > 1.0) >= 3", "abs(x_drift_m) < 0.05"]
    keep_logs = "failures"        # .rrd logs kept in DIR/logs: none | failures | all
    time_limit_s = 300            # wall-clock limit of one run
    samples = 500                 # points of the random design (needed by random axes)
    sample_seed = 0               # seeds the random design, not the runs

    [set]                         # fixed changes to the base, written as in a scenario file
    duration = 3.0

    [[axis]]                      # a grid axis: every value; keys varied together
    keys = ["model.rho", "model.rho_sep"]
    values = [[0.0, 0.0], [0.1, 0.01]]

    [[axis]]                      # a random axis: one draw per sample
    key = "plant.mass_scale"      # any scenario key; plant.pushes[0].time reaches into lists
    log_uniform = [0.5, 2.0]      # or uniform = [lo, hi], integers = [lo, hi], choice = [...]

The runs are every combination of the grid axes' values, times every sample of
the random axes (each sample draws every random axis once), times every seed.
Random draws are rounded to 4 significant digits, so the rerun command of a
run is short and exact.

Success conditions are small expressions over the run's summary
(``ciddp run --json`` shows its keys), all of which must hold; their syntax is
in :mod:`ciddp.controller.conditions`.

Execution: the compiled planners are built once here before any worker starts
(the workers load them from the disk cache); then a pool of worker processes
(or Ray tasks) runs one run each at a time. A run that raises, or that exceeds
its time limit, becomes a row with its error; the sweep goes on. Each finished
run is appended at once to DIR/runs.csv, so a killed sweep loses only the runs
in flight and ``--resume`` finishes it (a row cut short by the kill is left
out, and its run done again).
"""

from ciddp.controller.signals import RunTimeLimit
from ciddp.controller.sweep.errors import SweepError
from ciddp.controller.sweep.execute import WALL_CLOCK_KEYS, Task, execute, failure_row, flatten_summary, reproducible
from ciddp.controller.sweep.meta import DEFAULT_OUT_DIR, META_NAME, prepare_directory, read_meta, scenario_for_here
from ciddp.controller.sweep.plan import Plan, Run, rerun_command, scenario_hash, toml_value
from ciddp.controller.sweep.pool import pool_rows
from ciddp.controller.sweep.preflight import check_conditions, warm_compiled_cache
from ciddp.controller.sweep.progress import SweepProgress
from ciddp.controller.sweep.ray import LOCAL_RAY, ray_rows, ray_source_checkout
from ciddp.controller.sweep.run import SweepResult, available_cores, pending_runs, run_sweep
from ciddp.controller.sweep.spec import DEFAULT_TIME_LIMIT_S, Axis, Sweep, read_sweep
from ciddp.controller.sweep.table import TABLE_NAME, RunTable, format_cell, parse_cell

__all__ = ["DEFAULT_OUT_DIR", "DEFAULT_TIME_LIMIT_S", "LOCAL_RAY", "META_NAME", "TABLE_NAME", "WALL_CLOCK_KEYS",
           "Axis", "Plan", "Run", "RunTable", "RunTimeLimit", "Sweep", "SweepError", "SweepProgress", "SweepResult",
           "Task", "available_cores", "check_conditions", "execute", "failure_row", "flatten_summary", "format_cell",
           "parse_cell", "pending_runs", "pool_rows", "prepare_directory", "ray_rows",
           "ray_source_checkout", "read_meta", "read_sweep", "reproducible", "rerun_command", "run_sweep",
           "scenario_for_here", "scenario_hash", "toml_value", "warm_compiled_cache"]
