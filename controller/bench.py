"""`ciddp bench`: the planner, the closed loop and the baselines, measured in one run.

The problems are scenario files (data), so the bench names no robot: the
planner figures are each bench scenario's start-up problem (from its initial
state, the robot's nominal control held, the reference at t = 0), keyed by
the scenario's robot; the closed loops are hop in place and the
quadruped's stand on the MuJoCo plant without a log (update times against
the MPC period, real-time factor); the baselines are in controller/baselines.py.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time

from controller.experiment import startup_problem
from controller.mpc import Plan
from controller.scenario import load_scenario
from planner.bench import machine, problem_entry, time_solves_from_states, time_startup, time_variants_from_states
from planner.ddp import DDP

BENCH_SCENARIOS = ("hop_in_place", "cartpole_swingup", "quadruped_stand")
VARIANTS_SCENARIO = "hop_in_place"   # the line-search and box-QP variants are compared on this one
CLOSED_LOOP_SCENARIOS = ("hop_in_place", "quadruped_stand")  # the first one's figures head the output


def planner_figures(quick: bool) -> dict:
    repetitions = 50 if quick else 400
    out = {}
    for name in BENCH_SCENARIOS:
        p = startup_problem(name)
        entry = problem_entry(p, repetitions, compare_line_searches=(name == VARIANTS_SCENARIO))
        startup = time_startup(f"from controller.experiment import startup_problem; "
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
    from controller.experiment import build, run_experiment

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
    from controller.experiment import build, run_experiment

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
    from controller import baselines
    from controller.experiment import bench_closed_loop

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
