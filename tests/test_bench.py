"""The planner benchmark's pieces: what they compute, not how fast (timings are the bench's job)."""

import numpy as np
import pytest

from ciddp.controller import baselines
from ciddp.controller.bench import BENCH_SCENARIOS
from ciddp.controller.bench import startup_problem
from ciddp.planner import bench
from ciddp.planner.ddp import DDPSettings, StopReason


@pytest.fixture(scope="module")
def swingup():
    return bench.ipopt_swingup(baselines.swingup_problem(), repetitions=1)


def test_the_swingup_baseline_is_the_issues_problem(swingup):
    p = baselines.swingup_problem()
    model, (weights, x0, U0, X_ref) = p.model, p.inputs()
    assert (swingup["N"], swingup["dt"], p.N) == (100, 0.02, 100) and model.dt == 0.02
    assert weights.state == (1, 10, 0.1, 0.1) and weights.control == (1e-3,)
    assert weights.terminal == (100, 1000, 10, 10)
    assert np.all(x0 == 0) and np.all(U0 == 0.1) and np.allclose(X_ref, [0, np.pi, 0, 0])


def test_the_swingup_baseline_reports_consistent_ratios(swingup):
    s = swingup
    assert s["speedup"] == pytest.approx(s["ipopt_ms"] / s["ddp_ms"])
    assert s["cost_ratio"] == pytest.approx(s["ddp_cost"] / s["ipopt_cost"])
    assert s["ddp_stop_reason"] == StopReason.CONVERGED and s["ipopt_status"] == "Solve_Succeeded"
    # DDP stops at an optimum of the NLP: IPOPT started there stays there
    assert s["ipopt_at_ddp_cost"] == pytest.approx(s["ddp_cost"], rel=1e-7)
    assert s["cost_ratio"] <= 1.001
    assert s["ddp_iterations"] < 100 < s["ddp_model_gradient"]["ddp_iterations"]


def test_the_variant_names_say_what_runs():
    assert bench._variant_name(DDPSettings(first_batch=8)) == "one_batch_of_8"
    assert bench._variant_name(DDPSettings(first_batch=1)) == "first_1_then_7"
    assert bench._variant_name(DDPSettings(first_batch=1, later_batch=1)) == "first_1_then_1_at_a_time"
    assert bench._variant_name(DDPSettings(first_batch=2, later_batch=3)) == "first_2_then_3_at_a_time"
    assert DDPSettings().first_batch in bench.LINE_SEARCH_VARIANTS


def test_timing_leaves_the_solver_where_it_was():
    p = startup_problem("hop_in_place")
    timed = bench._Timed(p.solver(), *p.inputs())
    [summary] = bench.time_iterations([timed], 3)
    after = timed.ddp.snapshot()
    for name in ("X", "U", "d_warm", "x0", "X_ref", "weights"):
        np.testing.assert_array_equal(getattr(after, name), getattr(timed.state, name))
    assert (after.cost, after.mu, after.dmu) == (timed.state.cost, timed.state.mu, timed.state.dmu)
    assert summary["step_accepted_fraction"] == 1.0 and summary["iteration_ms"]["median"] > 0


def test_machine_names_the_cpu_and_the_compiler():
    m = bench.machine()
    assert m["cpu"] and m["cores"] >= 1 and (m["compiler"] is None or m["compiler"] != "unknown")


def test_the_bench_problems_are_scenarios_start_up_problems():
    assert "hop_in_place" in BENCH_SCENARIOS
    p = startup_problem("hop_in_place")
    assert (p.N, p.model.dt, p.model.name) == (50, 0.005, "hopper")
    assert p.X_ref[0, 1] == 0.6 and np.allclose(p.U0, p.model.nominal_control())


def test_the_closed_loop_figures_name_the_mpc_period_they_must_beat():
    from ciddp.controller.bench import bench_closed_loop

    loop = bench_closed_loop(quick=True, scenario_name="quadruped_stand")
    assert loop["scenario"] == "quadruped_stand" and loop["mpc_period_ms"] == 10.0 and loop["duration_s"] == 1.0
    assert 0 < loop["mpc_update_ms"]["median"] <= loop["mpc_update_ms"]["p95"] and loop["closed_loop_rtf"] > 0
    # one pair (quick): the C step's run against the Python step's, and their ratio
    python_rtf = loop["python_plant_step"]["closed_loop_rtf"]
    assert loop["repetitions"] == 1 and python_rtf > 0
    assert loop["c_plant_step_speedup"] == loop["closed_loop_rtf"] / python_rtf


def test_the_per_plant_step_figures_time_each_call_of_the_loop_and_leave_the_run_unchanged(monkeypatch):
    from ciddp.controller import bench as controller_bench
    from ciddp.controller import experiment
    from ciddp.controller.scenario import load_scenario

    traces = []
    run = experiment.run_experiment
    monkeypatch.setattr(experiment, "run_experiment", lambda *a, **k: traces.append(run(*a, **k)) or traces[-1])
    figures = controller_bench.plant_step_figures("hop_in_place", quick=True)
    assert set(figures) == {"state_us", "policy_us", "plant_step_us", "contact_us", "reference_us", "rest_us"}
    assert all(v > 0 for v in figures.values())
    # the timers only time: the same run as without them, row for row
    untimed = run(load_scenario("hop_in_place", duration=1.0))
    assert np.array_equal(traces[0].x, untimed.x) and np.array_equal(traces[0].u, untimed.u)


def test_the_in_mpc_figures_time_every_update_problem_of_a_closed_loop():
    from ciddp.controller.bench import in_mpc_figures
    from ciddp.planner.bench import time_from_states

    figures = in_mpc_figures("hop_in_place", quick=True, compare_boxqp=True)
    # 0.5 s at 200 Hz: 100 updates, the first of them the start-up (two solves, not counted)
    assert figures["states"] == 99 and figures["repetitions"] == 3
    assert 0.5 < figures["alpha_one_fraction"] <= 1.0   # warm starts: the full step mostly passes
    assert 0 < figures["linearize_ms"] and 0 < figures["backward_ms"] and 0 < figures["iteration_ms"]["median"]
    # the update replayed: hop in place's two iterations per update, the solve and its parts
    update = figures["update"]
    assert update["max_iter"] == 2
    assert all(update[key] > 0 for key in ("solve_ms", "load_ms", "iterations_ms", "plan_ms"))
    assert update["rest_ms"] == update["solve_ms"] - update["load_ms"] - update["iterations_ms"]
    assert update["loop_over_replay"] == update["loop_update_ms"] / (update["solve_ms"] + update["plan_ms"])
    # the projected-Newton variant, timed on the same states, and the ratios of the two
    variant = figures["boxqp_variants"]
    projected = variant["projected_newton"]
    assert variant["backward_speedup"] == projected["backward_ms"] / figures["backward_ms"]
    assert variant["iteration_speedup"] == projected["iteration_ms"]["median"] / figures["iteration_ms"]["median"]
    # the quadruped's four controls: projected Newton in both, so no variant to compare
    assert "boxqp_variants" not in in_mpc_figures("quadruped_stand", quick=True, compare_boxqp=True)

    # The fraction's count: a rejected line search (alpha 0.0) is a search, an iteration without one
    # (None: converged, or the backward pass gave up) is not.
    from ciddp.planner.bench import _step_figures
    samples = {"iteration": [1, 1, 1, 1], "linearize": [1], "backward": [1], "line_search": [1],
               "alpha": [1.0, 0.0, None, 0.25]}
    assert _step_figures(samples)["alpha_one_fraction"] == 1 / 3

    # The fraction counts what the iterations did, on two states of the start-up problem.
    p = startup_problem("hop_in_place")
    ddp = p.solver()
    ddp.load(p.x0, p.U0, p.X_ref, p.weights)
    first = ddp.snapshot()
    alpha = ddp.iterate().alpha
    ddp.load(p.x0, ddp.U.copy(), p.X_ref, p.weights)
    states = [first, ddp.snapshot()]
    alphas = []
    for state in states:
        ddp.restore(state)
        alphas.append(ddp.iterate().alpha)
    expected = sum(a == 1.0 for a in alphas if a is not None) / sum(a is not None for a in alphas)
    assert alphas[0] == alpha
    assert time_from_states(ddp, states, 2)["alpha_one_fraction"] == expected

    # The replay's split at the compiled calls: both parts timed, the timers gone afterwards.
    from ciddp.planner.bench import time_solves_from_states

    evaluations = [call._evaluate for call in ddp.compiled_calls()]
    assert len(evaluations) >= 4  # rollout, linearize, backward, the line search's batches
    split = time_solves_from_states(ddp, states, 2, 3)
    assert split["compiled_ms"] > split["around_compiled_ms"] > 0  # the hot path is the compiled C
    assert [call._evaluate for call in ddp.compiled_calls()] == evaluations
