"""Planner benchmark: the timings of one solver on one problem, as plain dicts.

The problems come from the caller (``ciddp bench`` builds them from scenario
files: controller/bench.py). :func:`problem_entry` measures a problem's
``iteration_ms``, the three steps, ``solve_2iter_ms`` and
``line_search_variants``; the functions named below measure the rest:

- ``iteration_ms``: one ``DDP.iterate()`` (linearize + backward pass + line
  search + the Python around them) on a realistic trajectory (a few solver
  iterations from the problem's start); median and 95th percentile;
- ``linearize_ms``, ``backward_ms``, ``line_search_ms``: each step alone (medians);
- ``solve_2iter_ms``: an MPC-style ``solve(max_iter=2)`` from a warm start,
  including the initial rollout and the input checks (median);
- :func:`time_from_states`: the same figures from recorded solver states
  (``ciddp bench`` records those of a closed loop: ``in_mpc``), and
  :func:`time_variants_from_states` for several solvers on the same states;
- ``line_search_variants`` (when asked): the three figures above for the line
  search in one batch of ``n_alphas`` rollouts against alpha = 1 (or the
  two largest) first and the rest only if it fails, interleaved in one run;
  ``first_batch`` is the setting in use;
- :func:`time_startup`: building and compiling the DDP in a fresh process with
  an empty cache directory (``compile_s``), then a second fresh process with
  the filled cache (``cached_start_s``), both measured inside the process;
- :func:`machine`: CPU, cores, Python / CasADi / NumPy versions, the compiler.

:func:`ipopt_swingup` times DDP against IPOPT on one problem (a baseline of
``ciddp bench``). Every repetition restores the solver's state first
(``DDP.restore``), so all repetitions time the same computation.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ciddp.planner import compiled, cost
from ciddp.planner.cost import CostWeights
from ciddp.planner.ddp import DDP, DDPSettings, line_search_batches
from ciddp.planner.model import Model

LINE_SEARCH_VARIANTS = (None, 1, 2)  # first_batch values compared (None: n_alphas, one batch)


@dataclass(frozen=True)
class Problem:
    """One planning problem: a model, a horizon and the solver's inputs (time-major arrays)."""

    model: Model
    N: int
    weights: CostWeights
    x0: np.ndarray        # (nx,)
    U0: np.ndarray        # [N, nu]
    X_ref: np.ndarray     # [N+1, nx]
    settings: DDPSettings = DDPSettings()

    def solver(self, **changes) -> DDP:
        """A compiled (or cached) DDP for this problem; changes: DDPSettings fields."""
        settings = dataclasses.replace(self.settings, **changes)
        return DDP(self.model, self.N, settings, ranged_states=cost.bounded_states(self.weights, self.model.nx))

    def inputs(self) -> tuple:
        """(weights, x0, U0, X_ref): the order of _Timed's arguments, not of DDP.solve's."""
        return self.weights, self.x0, self.U0, self.X_ref


# ------------------------------------------------------------------ timing
def _ms(samples_ns) -> float:
    return statistics.median(samples_ns) / 1e6


def _p95_ms(samples_ns) -> float:
    return float(np.percentile(samples_ns, 95)) / 1e6


def _time_steps(ddp: DDP, state, samples: dict) -> None:
    """From the solver state, time linearize, backward_pass and line_search one by one (ns)."""
    clock = time.perf_counter_ns
    ddp.restore(state)
    t0 = clock()
    ddp.linearize()
    t1 = clock()
    ddp.backward_pass()
    t2 = clock()
    ddp.line_search()
    t3 = clock()
    for name, dt in (("linearize", t1 - t0), ("backward", t2 - t1), ("line_search", t3 - t2)):
        samples[name].append(dt)


def _time_iteration(ddp: DDP, state, samples: dict) -> None:
    """From the solver state, time one iterate() (ns) and keep its step size (None: no line search)."""
    clock = time.perf_counter_ns
    ddp.restore(state)
    t0 = clock()
    step = ddp.iterate()
    samples["iteration"].append(clock() - t0)
    samples["alpha"].append(step.alpha)


def _new_samples(*extra: str) -> dict:
    return {name: [] for name in ("iteration", "alpha", "linearize", "backward", "line_search", *extra)}


def _step_figures(samples: dict) -> dict:
    """Medians (ms) of the iteration and its steps, and the share of line searches taking alpha = 1."""
    searched = [a for a in samples["alpha"] if a is not None]
    return {"iteration_ms": {"median": _ms(samples["iteration"]), "p95": _p95_ms(samples["iteration"])},
            "linearize_ms": _ms(samples["linearize"]), "backward_ms": _ms(samples["backward"]),
            "line_search_ms": _ms(samples["line_search"]),
            "alpha_one_fraction": sum(a == 1.0 for a in searched) / max(len(searched), 1)}


class _Timed:
    """A DDP at a fixed realistic state, and the timings of its steps from that state."""

    def __init__(self, ddp, weights, x0, U0, X_ref):
        self.ddp, self.weights, self.x0, self.X_ref = ddp, weights, x0, X_ref
        warm = ddp.solve(x0, U0, X_ref, weights, max_iter=3)  # a trajectory a few iterations in
        self.U_warm = warm.U.copy()
        ddp.load(x0, self.U_warm, X_ref, weights)
        self.state = ddp.snapshot()
        self.samples = _new_samples("solve_2iter")

    def iteration(self):
        _time_iteration(self.ddp, self.state, self.samples)

    def pieces(self):
        _time_steps(self.ddp, self.state, self.samples)

    def solve_2iter(self):
        ddp, clock = self.ddp, time.perf_counter_ns
        ddp.restore(self.state)  # the regularisation the solve starts from
        t0 = clock()
        ddp.solve(self.x0, self.U_warm, self.X_ref, self.weights, max_iter=2)
        self.samples["solve_2iter"].append(clock() - t0)

    def summary(self) -> dict:
        s = self.samples
        return {**_step_figures(s), "solve_2iter_ms": _ms(s["solve_2iter"]),
                "step_accepted_fraction": sum(bool(a) for a in s["alpha"]) / max(len(s["alpha"]), 1)}


def time_iterations(timed: list[_Timed], repetitions: int) -> list[dict]:
    """Time each DDP's steps, the DDPs interleaved (so a change in the machine's load hits all alike)."""
    for measure, count in (("iteration", repetitions), ("pieces", repetitions),
                           ("solve_2iter", max(repetitions // 4, 10))):
        for _ in range(count):
            for t in timed:
                getattr(t, measure)()
    for t in timed:
        t.ddp.restore(t.state)
    return [t.summary() for t in timed]


def time_from_states(ddp: DDP, states: list, repetitions: int) -> dict:
    """One iteration and its steps timed from each of the solver states (DDP.snapshot() just after
    a load, e.g. the problems a receding-horizon loop gave it), every state `repetitions` times.

    Medians over all samples; ``alpha_one_fraction``: of the iterations that searched, those
    accepting the full step (one rollout when first_batch = 1)."""
    return time_variants_from_states({"ddp": ddp}, states, repetitions)["ddp"]


def time_variants_from_states(ddps: dict[str, DDP], states: list, repetitions: int) -> dict[str, dict]:
    """time_from_states for several solvers of the same problem size, interleaved state by state
    (so a change in the machine's speed hits them alike); keyed as ``ddps``."""
    samples = {name: _new_samples() for name in ddps}
    for _ in range(repetitions):
        for state in states:
            for name, ddp in ddps.items():
                _time_iteration(ddp, state, samples[name])
                _time_steps(ddp, state, samples[name])
    return {name: {**_step_figures(samples[name]), "states": len(states), "repetitions": repetitions}
            for name in ddps}


def time_solves_from_states(ddp: DDP, states: list, max_iter: int, repetitions: int) -> dict:
    """An MPC update's solve replayed from each solver state (DDP.snapshot() just after a load):
    ``solve(max_iter)`` whole, and apart, its load (the rollout and the input checks) and its
    iterations; ``rest_ms``, the difference of the medians, is the result's assembly (the
    checks and the copies). Then once more with every compiled call timed: ``compiled_ms``,
    the compiled calls of one solve summed, and ``around_compiled_ms``, the rest of the same
    solve (the Python, with the timers' own cost). Medians in ms, every state `repetitions`
    times."""
    clock, samples = time.perf_counter_ns, {"solve": [], "load": [], "iterations": []}
    for _ in range(repetitions):
        for state in states:
            t0 = clock()
            _solve_from(ddp, state, max_iter)
            samples["solve"].append(clock() - t0)
            ddp.restore(state)
            t0 = clock()
            ddp.load(*_problem_of(ddp, state))
            t1 = clock()
            for _ in range(max_iter):
                if ddp.iterate().stop is not None:
                    break
            samples["iterations"].append(clock() - t1)
            samples["load"].append(t1 - t0)
    samples.update(_split_at_compiled_calls(ddp, states, max_iter, repetitions))
    medians = {f"{name}_ms": _ms(v) for name, v in samples.items()}
    rest = medians["solve_ms"] - medians["load_ms"] - medians["iterations_ms"]
    return {"max_iter": max_iter, **medians, "rest_ms": rest}


def _problem_of(ddp: DDP, state) -> tuple:
    """load()'s arguments for a recorded state: (x0, U0, X_ref, weights, X0), X0 only with multiple shooting."""
    X0 = state.X if ddp.settings.shooting == "multiple" else None
    return state.x0, state.U, state.X_ref, state.weights, X0


def _solve_from(ddp: DDP, state, max_iter: int) -> None:
    """The update's solve again: restored to the state (the regularisation it started from), then solved."""
    ddp.restore(state)
    x0, U0, X_ref, weights, X0 = _problem_of(ddp, state)
    ddp.solve(x0, U0, X_ref, weights, max_iter=max_iter, X0=X0)


def _split_at_compiled_calls(ddp: DDP, states: list, max_iter: int, repetitions: int) -> dict:
    """{"compiled": [ns], "around_compiled": [ns]}: per replayed solve, the time inside its compiled
    calls (every FastCall of the solver timed) and the rest. The timers are removed afterwards."""
    clock, inside = time.perf_counter_ns, [0]

    def timed(evaluate):
        def call():
            t0 = clock()
            evaluate()
            inside[0] += clock() - t0
        return call

    calls = ddp.compiled_calls()
    plain = [c._evaluate for c in calls]
    samples = {"compiled": [], "around_compiled": []}
    try:
        for c in calls:
            c._evaluate = timed(c._evaluate)
        for _ in range(repetitions):
            for state in states:
                inside[0] = 0
                t0 = clock()
                _solve_from(ddp, state, max_iter)
                total = clock() - t0
                samples["compiled"].append(inside[0])
                samples["around_compiled"].append(total - inside[0])
    finally:
        for c, evaluate in zip(calls, plain):
            c._evaluate = evaluate
    return samples


def problem_entry(problem: Problem, repetitions: int, compare_line_searches: bool = False) -> dict:
    """The figures of one problem; with the line-search variants beside them when asked."""
    default = problem.settings
    variants = (tuple(v or default.n_alphas for v in LINE_SEARCH_VARIANTS) if compare_line_searches
                else (default.first_batch,))
    if default.first_batch not in variants:
        variants = (default.first_batch, *variants)
    timed = {fb: _Timed(problem.solver(first_batch=fb), *problem.inputs()) for fb in variants}
    summaries = dict(zip(timed, time_iterations(list(timed.values()), repetitions)))
    ddp = timed[default.first_batch].ddp
    entry = {**summaries[default.first_batch], "repetitions": repetitions, "N": ddp.N, "dt": ddp.model.dt,
             "nx": ddp.nx, "nu": ddp.nu, "contacts": ddp.model.n_contacts,
             "boxqp_iterations": ddp.settings.boxqp_iterations, "n_alphas": ddp.settings.n_alphas,
             "first_batch": ddp.settings.first_batch}
    if len(variants) > 1:
        entry["line_search_variants"] = {
            _variant_name(timed[fb].ddp.settings): {key: summaries[fb][key] for key in
                                                    ("iteration_ms", "line_search_ms", "solve_2iter_ms")}
            for fb in variants}
    return entry


def _variant_name(settings: DDPSettings) -> str:
    """The line search's batches in words: one_batch_of_8, first_1_then_7, first_1_then_1_at_a_time."""
    first, *later = line_search_batches(settings)
    if not later:
        return f"one_batch_of_{first}"
    if len(later) == 1:
        return f"first_{first}_then_{later[0]}"
    return f"first_{first}_then_{settings.later_batch}_at_a_time"


def _start_in_subprocess(build_code: str, cache: str) -> dict:
    """Run `build_code` (which leaves a DDP in `ddp`) in a fresh interpreter with CIDDP_CACHE_DIR = cache."""
    code = ("import json, time; t0 = time.perf_counter(); "
            f"{build_code}; "
            "print(json.dumps({'seconds': time.perf_counter() - t0, 'info': ddp.compile_info}))")
    env = {**os.environ, "CIDDP_CACHE_DIR": cache}
    env.pop("CIDDP_INTERPRETED", None)
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def time_startup(build_code: str) -> dict:
    """Compile time with an empty cache and start time with the filled one, each in a fresh process."""
    with tempfile.TemporaryDirectory(prefix="ciddp-bench-") as cache:
        first = _start_in_subprocess(build_code, cache)
        second = _start_in_subprocess(build_code, cache)
    return {"compile_s": first["seconds"], "gcc_s": first["info"]["seconds"],
            "compiled": bool(first["info"]["compiled"]),
            "cached_start_s": second["seconds"], "cache_hit": bool(second["info"]["cached"])}


def machine() -> dict:
    cc = compiled.find_compiler()
    return {"cpu": compiled.cpu_model(), "cores": os.cpu_count(),
            "python": platform.python_version(), "casadi": ca.__version__, "numpy": np.__version__,
            "compiler": compiled.compiler_version(cc) if cc else None, "platform": platform.platform()}


# ------------------------------------------------------------------ baseline: IPOPT on a swing-up
# DDP's relative stopping tolerance on the swing-up baseline: tight, so that DDP's cost is a
# converged optimum's, comparable with IPOPT's converged one (the default 1e-6 stops earlier).
SWINGUP_TOLERANCE = 1e-10
SWINGUP_VALUE_GRADIENT = "first_order"


def ipopt_swingup(problem: Problem, repetitions: int = 5) -> dict:
    """DDP against IPOPT (multiple shooting on the same Model step and cost) on the swing-up.

    DDP runs to a relative tolerance of 1e-10 with value_gradient
    "first_order" (see DDPSettings; ``ddp_model_gradient`` has the same
    figures for the default "model"), each solve from the same start and
    regularisation; IPOPT with its default tolerance (1e-8). Medians.
    ``speedup`` = ipopt_ms / ddp_ms; ``cost_ratio`` = ddp_cost / ipopt_cost.
    The problem has several local optima: ``ipopt_at_ddp_cost`` is IPOPT
    started at DDP's solution, which stays there when DDP's point is a local
    optimum of the NLP too.
    """
    from ciddp.planner.nlp import MultipleShooting

    model, N = problem.model, problem.N
    weights, x0, U0, X_ref = problem.inputs()

    def ddp_figures(value_gradient: str):
        ddp = problem.solver(max_iter=1000, tolerance=SWINGUP_TOLERANCE, value_gradient=value_gradient)
        times = []
        for _ in range(repetitions):
            ddp.reset_regularization()
            result = ddp.solve(x0, U0, X_ref, weights)
            times.append(result.solve_s)
        return result, 1e3 * statistics.median(times)

    ddp_result, ddp_ms = ddp_figures(SWINGUP_VALUE_GRADIENT)
    model_result, model_ms = ddp_figures("model")
    nlp = MultipleShooting(model, N, ranged=cost.bounded_states(weights, model.nx))
    runs = [nlp.solve(x0, X_ref, weights, U0) for _ in range(max(repetitions // 2, 3))]
    ipopt = runs[-1]
    ipopt_ms = 1e3 * statistics.median(r.solve_s for r in runs)
    polished = nlp.solve(x0, X_ref, weights, ddp_result.U)
    return {
        "N": N, "dt": model.dt, "ddp_tolerance": SWINGUP_TOLERANCE,
        "ddp_value_gradient": SWINGUP_VALUE_GRADIENT,
        "ddp_ms": ddp_ms, "ddp_iterations": ddp_result.iterations, "ddp_cost": ddp_result.cost,
        "ddp_stop_reason": str(ddp_result.stop_reason),
        "ipopt_ms": ipopt_ms, "ipopt_cost": ipopt.cost, "ipopt_iterations": ipopt.iterations,
        "ipopt_status": ipopt.status,
        "speedup": ipopt_ms / ddp_ms, "cost_ratio": ddp_result.cost / ipopt.cost,
        "ipopt_at_ddp_cost": polished.cost, "ipopt_at_ddp_iterations": polished.iterations,
        "ddp_model_gradient": {"ddp_ms": model_ms, "ddp_iterations": model_result.iterations,
                               "ddp_cost": model_result.cost, "speedup": ipopt_ms / model_ms,
                               "cost_ratio": model_result.cost / ipopt.cost},
        "repetitions": repetitions,
    }
