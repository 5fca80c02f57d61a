"""The benchmarks: `ciddp bench` (the planner, the closed loop and the baselines, measured in one
run) and `ciddp sweep bench` (the sweep's throughput on the local pool).

The problems are scenario files (data), so the bench names no robot: the
planner figures are each bench scenario's start-up problem (from its initial
state, the robot's nominal control held, the reference at t = 0), keyed by
the scenario's robot; the closed loops are hop in place and the
quadruped's stand on the MuJoCo plant without a log (update times against
the MPC period, real-time factor); the baselines are in controller/baselines.py.
The sweep's throughput is its pool against one run alone (:func:`bench_throughput`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from ciddp.controller.mpc import Plan
from ciddp.controller.reference import Reference
from ciddp.controller.scenario import Scenario, load_scenario, read_files, scenario_to_dict
from ciddp.controller.trace import Trace
from ciddp.planner.bench import (Problem, machine, problem_entry, time_solves_from_states, time_startup,
                           time_variants_from_states)
from ciddp.planner.compiled import cpu_model
from ciddp.planner.ddp import DDP

BENCH_SCENARIOS = ("hop_in_place", "cartpole_swingup", "quadruped_stand", "hopper3d_in_place")
VARIANTS_SCENARIO = "hop_in_place"   # the line-search and box-QP variants are compared on this one
CLOSED_LOOP_SCENARIOS = ("hop_in_place", "quadruped_stand", "hopper3d_in_place")  # the first one's figures head the output


def startup_problem(name: str, **ddp_changes) -> Problem:
    """The start-up planning problem of a scenario (its model, horizon, cost and DDP settings): from its
    initial state, the robot's nominal control held, the reference at t = 0. What ``ciddp bench`` times."""
    scenario: Scenario = load_scenario(name)
    model, N = scenario.robot_spec.model(scenario.model), scenario.mpc.horizon  # as build() makes them
    X_ref = Reference(scenario.reference, model.nx, scenario.robot_spec.joint_names).horizon(0.0, N, model.dt, np.zeros((N + 1, model.nx)),
                                                            static=True)
    return Problem(model, N, scenario.cost, np.asarray(scenario.initial_state, float),
                   np.tile(model.nominal_control(), (N, 1)), X_ref,
                   dataclasses.replace(scenario.ddp, **ddp_changes))


def planner_figures(quick: bool) -> dict:
    repetitions = 50 if quick else 400
    out = {}
    for name in BENCH_SCENARIOS:
        p = startup_problem(name)
        entry = problem_entry(p, repetitions, compare_line_searches=(name == VARIANTS_SCENARIO))
        startup = time_startup(f"from ciddp.controller.bench import startup_problem; "
                               f"ddp = startup_problem({name!r}).solver()")
        out[p.model.name] = {"scenario": name, **entry, **startup}
        if name in CLOSED_LOOP_SCENARIOS:
            out[p.model.name]["in_mpc"] = in_mpc_figures(name, quick, compare_boxqp=(name == VARIANTS_SCENARIO))
    return out


def in_mpc_figures(name: str, quick: bool, compare_boxqp: bool = False) -> dict:
    """The solver's figures on the problems the MPC loop gives it: every update's problem
    (measured state, shifted warm start, reference, regularisation) recorded from a closed loop
    of the scenario on its plant, then each timed from its state (planner.bench.time_variants_from_states).

    compare_boxqp: also time, interleaved with it on the same states, the solver with its box
    QP solved by projected Newton where the default enumerates the active sets (key
    ``boxqp_variants``, with the enumeration's speed-ups)."""
    from ciddp.controller.experiment import build, run_experiment

    scenario = load_scenario(name, duration=0.5 if quick else 2.0)
    experiment = build(scenario)
    ddp = experiment.ddp
    states, load = [], ddp.load

    def recording_load(*problem):  # every solve starts with a load: keep the state it leaves
        cost = load(*problem)
        states.append(ddp.snapshot())
        return cost

    ddp.load = recording_load
    trace = run_experiment(scenario, experiment=experiment)
    del ddp.load  # the method again
    updates = states[2:]  # the first two: the start-up solves
    ddps = {"default": ddp}
    compare_boxqp = compare_boxqp and ddp.nu <= ddp.settings.boxqp_enumeration_max  # else the same solver
    if compare_boxqp:
        settings = dataclasses.replace(ddp.settings, boxqp_enumeration_max=0)
        ddps["projected_newton"] = DDP(ddp.model, ddp.N, settings, ranged_states=ddp.ranged_states)
    repetitions = 3 if quick else 5
    figures = time_variants_from_states(ddps, updates, repetitions)
    entry = {"duration_s": scenario.duration, **figures["default"],
             "update": update_figures(experiment, updates, repetitions, trace.solve_ms[1:])}
    if compare_boxqp:
        enumerated, projected = figures["default"], figures["projected_newton"]
        entry["boxqp_variants"] = {
            "projected_newton": {key: projected[key] for key in ("iteration_ms", "backward_ms")},
            "backward_speedup": projected["backward_ms"] / enumerated["backward_ms"],
            "iteration_speedup": projected["iteration_ms"]["median"] / enumerated["iteration_ms"]["median"]}
    return entry


def update_figures(experiment, updates: list, repetitions: int, loop_update_ms) -> dict:
    """Where an MPC update's time goes, from its recorded problems replayed back to back: the
    solve and its parts (planner.bench.time_solves_from_states), then the plan's policy terms
    (Plan's offset and slope), medians in ms. Beside them ``loop_update_ms``, the median of
    loop_update_ms[M] (the same updates as the closed loop that recorded them just before timed
    them), and its ratio to the replay: what replaying hides, the warm-start shift, the
    reference and the caches the plant steps in between evict."""
    ddp = experiment.ddp
    figures = time_solves_from_states(ddp, updates, experiment.mpc.settings.max_iter_per_update, repetitions)
    clock, plan_ns = time.perf_counter_ns, []
    for _ in range(repetitions):
        for state in updates:
            t0 = clock()
            Plan(0.0, state.X, state.U, ddp.K, ddp.impulses)
            plan_ns.append(clock() - t0)
    plan_ms = statistics.median(plan_ns) / 1e6
    loop_ms = float(statistics.median(loop_update_ms))
    return {**figures, "plan_ms": plan_ms, "loop_update_ms": loop_ms,
            "loop_over_replay": loop_ms / (figures["solve_ms"] + plan_ms)}


# The calls of the closed loop's body (controller.experiment.run_experiment) timed by
# plant_step_figures: (object, method, key), the object an attribute of the experiment.
LOOP_CALLS = (("plant", "state", "state"), ("mpc", "control", "policy"), ("plant", "step", "plant_step"),
              ("plant", "contact", "contact"), ("reference", "at", "reference"), ("mpc", "update", "update"))


def plant_step_figures(name: str, quick: bool) -> dict:
    """Where a closed loop's time between MPC updates goes: one more run of the scenario (no log),
    every call of the loop's body timed, in us per plant step (means, so that they add up: the
    first steps after an update run on cold caches): the plant's state and contact readings, the
    policy, the plant's step, the reference. ``rest_us``: the loop's wall time per plant step
    less the updates (the start-up solve included) and those: the loop itself, the trace's rows
    and the timers."""
    from ciddp.controller.experiment import build, run_experiment

    scenario = load_scenario(name, duration=1.0 if quick else 3.0)
    experiment = build(scenario)
    owners = {"plant": experiment.plant, "mpc": experiment.mpc, "reference": experiment.mpc.reference}
    samples = {key: [] for _, _, key in LOOP_CALLS}
    for owner, method, key in LOOP_CALLS:
        setattr(owners[owner], method, _timed(getattr(owners[owner], method), samples[key]))
    began = time.perf_counter_ns()
    trace = run_experiment(scenario, experiment=experiment)
    wall_ns = time.perf_counter_ns() - began
    steps = trace.n_plant
    per_step = {key: sum(v) / steps / 1e3 for key, v in samples.items() if key != "update"}
    between_updates_ns = wall_ns - sum(samples["update"]) - trace.solve_ms[0] * 1e6
    rest = between_updates_ns / steps / 1e3 - sum(per_step.values())
    return {f"{key}_us": value for key, value in per_step.items()} | {"rest_us": rest}


def _timed(method, samples: list):
    def call(*args):
        t0 = time.perf_counter_ns()
        result = method(*args)
        samples.append(time.perf_counter_ns() - t0)
        return result
    return call


def run(quick: bool = False) -> dict:
    """The whole benchmark as one dict (``ciddp bench`` prints it as JSON)."""
    from ciddp.controller import baselines

    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())  # docs/speed.md dates its tables by it
    load_before = os.getloadavg()  # the machine may be shared: what else ran shows here
    result = planner_figures(quick)
    loops = {name: bench_closed_loop(quick=quick, scenario_name=name) | {"per_plant_step": plant_step_figures(name, quick)}
             for name in CLOSED_LOOP_SCENARIOS}
    closed_loop = loops[CLOSED_LOOP_SCENARIOS[0]]
    # The first closed loop's headline numbers at the top level, beside the planner's.
    result.update({key: closed_loop[key] for key in ("mpc_update_ms", "closed_loop_rtf")})
    result["closed_loops"] = loops
    result["baselines"] = baselines.run(quick=quick)
    result["machine"] = {**machine(), "started_utc": started,
                         "load_average_1min": {"start": load_before[0], "end": os.getloadavg()[0]}}
    result["quick"] = quick
    return result


# ----------------------------------------------------------------------------- the closed loop alone
def bench_closed_loop(quick: bool = False, scenario_name: str = "hop_in_place") -> dict:
    """A scenario closed loop on its plant, no logging: update times (against the MPC period) and
    the real-time factor, with the MuJoCo plant's step in C; and the same loop with the plant's
    Python step (the same numbers), the two alternating on fresh experiments.

    closed_loop_rtf, mpc_update_ms: medians over the C-step runs (the update times pooled);
    python_plant_step: the real-time factor with the Python step; c_plant_step_speedup: the
    median of each C-step run's real-time factor over the Python-step run just before it."""
    from ciddp.controller.experiment import build, run_experiment

    scenario = load_scenario(scenario_name, duration=1.0 if quick else 3.0)
    pairs = 1 if quick else 3

    def one_run(native: bool) -> tuple[float, Trace]:
        exp = build(scenario, native_plant=native)
        began = time.perf_counter()
        trace = run_experiment(scenario, experiment=exp)
        return scenario.duration / (time.perf_counter() - began), trace

    runs = {True: [], False: []}
    for _ in range(pairs):
        for native in (False, True):
            runs[native].append(one_run(native))
    c_rtf = [rtf for rtf, _ in runs[True]]
    python_rtf = [rtf for rtf, _ in runs[False]]
    updates = np.concatenate([trace.solve_ms[1:] for _, trace in runs[True]])  # [0]: the start-up solve
    trace = runs[True][0][1]
    return {
        "scenario": scenario.name,
        "plant": scenario.plant.kind,
        "duration_s": scenario.duration,
        "repetitions": pairs,
        "mpc_update_ms": {"median": float(np.median(updates)), "p95": float(np.percentile(updates, 95))},
        "mpc_period_ms": 1e3 / scenario.mpc.rate_hz,
        "startup_ms": float(trace.solve_ms[0]),
        "closed_loop_rtf": statistics.median(c_rtf),
        "failed_updates": int(trace.failed.sum()),
        "python_plant_step": {"closed_loop_rtf": statistics.median(python_rtf)},
        "c_plant_step_speedup": statistics.median(c / p for c, p in zip(c_rtf, python_rtf)),
    }


def bench_logging(quick: bool = False, repetitions: int | None = None) -> dict:
    """The cost of `ciddp run`'s logging: hop in place on the MuJoCo plant, in this process.

    rtf_logged: simulated / wall time of the whole `ciddp run` path around
    the loop: the progress printer (to a file: a plain line every 2 s) and
    the rerun log (start with its metadata and blueprint, the flushes, close,
    the summary, the footer); rtf_unlogged: the bare loop, no sinks. As in
    `ciddp run`, the logger is made before the experiment is built (which is
    timed in neither). The two alternate, each on a fresh experiment:
    rtf_logged and rtf_unlogged are medians over the repetitions, ratio the
    median of rtf_logged / rtf_unlogged over each logged run and the bare run
    before it, cpu_ratio the same in process CPU time (all threads).
    One logged run comes first and is not counted: the first log of a process
    imports what rerun needs (pyarrow may pull in pandas, when installed).
    """
    from ciddp.controller.experiment import build, run_experiment
    from ciddp.controller.log import RunLogger
    from ciddp.controller.progress import ProgressPrinter
    from ciddp.controller.summary import summarize

    scenario = load_scenario("hop_in_place", duration=1.0 if quick else 3.0)
    repetitions = repetitions or (3 if quick else 7)

    def one_run(directory: Path | None) -> tuple[float, float]:
        logger = RunLogger(directory / f"run-{time.perf_counter_ns()}.rrd", scenario=scenario_to_dict(scenario),
                           files=read_files(scenario)) if directory else None
        exp = build(scenario)
        if logger is None:
            wall, cpu = time.perf_counter(), time.process_time()
            run_experiment(scenario, experiment=exp)
            return scenario.duration / (time.perf_counter() - wall), scenario.duration / (time.process_time() - cpu)
        with open(os.devnull, "w") as progress_stream:
            wall, cpu = time.perf_counter(), time.process_time()
            trace = run_experiment(scenario, sinks=[ProgressPrinter(progress_stream), logger], experiment=exp)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            summary = summarize(trace, scenario)   # the same work with or without a log: not timed
            more_wall, more_cpu = time.perf_counter(), time.process_time()
            logger.write_summary(summary)
            logger.finish()
            wall += time.perf_counter() - more_wall
            cpu += time.process_time() - more_cpu
        return scenario.duration / wall, scenario.duration / cpu

    logged, unlogged = [], []
    with tempfile.TemporaryDirectory() as d:
        one_run(Path(d))
        for _ in range(repetitions):
            unlogged.append(one_run(None))
            logged.append(one_run(Path(d)))
    # Each logged run against the bare run just before it: neighbours in time see the same
    # load from the rest of a shared machine, so the median of these ratios is the steady figure.
    paired = [a[0] / b[0] for a, b in zip(logged, unlogged)]
    paired_cpu = [a[1] / b[1] for a, b in zip(logged, unlogged)]
    return {"scenario": scenario.name, "duration_s": scenario.duration, "repetitions": repetitions,
            "rtf_logged": statistics.median(wall for wall, _ in logged),
            "rtf_unlogged": statistics.median(wall for wall, _ in unlogged),
            "ratio": statistics.median(paired), "cpu_ratio": statistics.median(paired_cpu)}


# ----------------------------------------------------------------------------- the sweep's throughput
def _cpu_seconds() -> float:
    """CPU time of this process and of its finished, waited-for children (the pool's workers)."""
    import resource
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def bench_throughput(runs: int = 100, workers: int = 2, single: int = 5, scenario: str = "hop_in_place",
                     stream: TextIO = sys.stderr) -> dict:
    """The sweep's overhead: `runs` runs of `scenario` on `workers` processes against
    runs x (one run's wall time, alone in this process) / workers. The target: ratio <= 1.3.

    The same in CPU time (the sweep's: this process and its workers; one run's alone) is
    reported beside it: on a machine shared with other work, the wall-clock ratio also measures
    how many cores the others took (the load averages say how busy it was)."""
    from ciddp.controller.sweep.execute import Task, execute
    from ciddp.controller.sweep.plan import Plan as SweepPlan
    from ciddp.controller.sweep.run import run_sweep
    from ciddp.controller.sweep.spec import DEFAULT_TIME_LIMIT_S, read_sweep
    from ciddp.controller.sweep.table import TABLE_NAME, RunTable

    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="ciddp-sweep-bench-") as tmp:
        sweep_file = Path(tmp) / "throughput.toml"
        sweep_file.write_text(f'scenario = {json.dumps(scenario)}\nseeds = {runs}\n')
        plan = SweepPlan(read_sweep(sweep_file))
        alone_wall, alone_cpu = [], []
        # The same runs the sweep makes, one at a time in this process; the first (untimed) one
        # fills the compiled-code cache.
        for run in plan.runs()[:single + 1]:
            task = Task(run, (), None, "none", DEFAULT_TIME_LIMIT_S)
            wall, cpu = time.perf_counter(), time.process_time()
            execute(task)
            alone_wall.append(time.perf_counter() - wall)
            alone_cpu.append(time.process_time() - cpu)
        alone_wall, alone_cpu = alone_wall[1:], alone_cpu[1:]
        cpu_before = _cpu_seconds()
        result = run_sweep(str(sweep_file), out=str(Path(tmp) / "out"), workers=workers, stream=stream)
        sweep_cpu = _cpu_seconds() - cpu_before
        rows = RunTable(result.directory / TABLE_NAME).rows()
    one, one_cpu = statistics.median(alone_wall), statistics.median(alone_cpu)
    ideal = runs * one / workers
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "scenario": scenario, "runs": runs,
            "workers": workers,
            "one_run_alone_s": {"median": one, "min": min(alone_wall), "max": max(alone_wall), "n": single},
            "sweep_wall_s": result.wall_s, "ideal_s": ideal, "ratio": result.wall_s / ideal, "bar": 1.3,
            "one_run_alone_cpu_s": one_cpu, "sweep_cpu_s": sweep_cpu, "cpu_ratio": sweep_cpu / (runs * one_cpu),
            "run_wall_s_in_sweep_median": statistics.median(r["wall_s"] for r in rows),
            "errors": sum(bool(r.get("error")) for r in rows),
            "load_average_1min": {"before": load_before[0], "after": os.getloadavg()[0]}}
