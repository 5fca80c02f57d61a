"""`ciddp bench`: the planner, the closed loop and the baselines, measured in one run.

The problems are scenario files (data), so the bench names no robot: the
planner figures are each bench scenario's start-up problem (from its initial
state, the robot's nominal control held, the reference at t = 0), keyed by
the scenario's robot; the closed loops are hop in place and the
quadruped's stand on the MuJoCo plant without a log (update times against
the MPC period, real-time factor); the baselines are in controller/baselines.py.
"""

from __future__ import annotations

import os

from controller.experiment import startup_problem
from controller.scenario import load_scenario
from planner.bench import machine, problem_entry, time_from_states, time_startup

BENCH_SCENARIOS = ("hop_in_place", "cartpole_swingup", "quadruped_stand")
LINE_SEARCH_SCENARIO = "hop_in_place"   # the line-search variants are compared on this one
CLOSED_LOOP_SCENARIOS = ("hop_in_place", "quadruped_stand")  # the first one's figures head the output


def planner_figures(quick: bool) -> dict:
    repetitions = 50 if quick else 400
    out = {}
    for name in BENCH_SCENARIOS:
        p = startup_problem(name)
        entry = problem_entry(p, repetitions, compare_line_searches=(name == LINE_SEARCH_SCENARIO))
        startup = time_startup(f"from controller.experiment import startup_problem; "
                               f"ddp = startup_problem({name!r}).solver()")
        out[p.model.name] = {"scenario": name, **entry, **startup}
        if name in CLOSED_LOOP_SCENARIOS:
            out[p.model.name]["in_mpc"] = in_mpc_figures(name, quick)
    return out


def in_mpc_figures(name: str, quick: bool) -> dict:
    """The solver's figures on the problems the MPC loop gives it: every update's problem
    (measured state, shifted warm start, reference, regularisation) recorded from a closed loop
    of the scenario on its plant, then each timed from its state (planner.bench.time_from_states)."""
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
    run_experiment(scenario, experiment=experiment)
    updates = states[2:]  # the first two: the start-up solves
    return {"duration_s": scenario.duration, **time_from_states(ddp, updates, 3 if quick else 5)}


def run(quick: bool = False) -> dict:
    """The whole benchmark as one dict (``ciddp bench`` prints it as JSON)."""
    from controller import baselines
    from controller.experiment import bench_closed_loop

    load_before = os.getloadavg()  # the machine may be shared: what else ran shows here
    result = planner_figures(quick)
    loops = {name: bench_closed_loop(quick=quick, scenario_name=name) for name in CLOSED_LOOP_SCENARIOS}
    closed_loop = loops[CLOSED_LOOP_SCENARIOS[0]]
    # The first closed loop's headline numbers at the top level, beside the planner's.
    result.update({key: closed_loop[key] for key in ("mpc_update_ms", "closed_loop_rtf")})
    result["closed_loops"] = loops
    result["baselines"] = baselines.run(quick=quick)
    result["machine"] = {**machine(), "load_average_1min": {"start": load_before[0], "end": os.getloadavg()[0]}}
    result["quick"] = quick
    return result
