"""Planner benchmark: one JSON object on stdout.

``python -m planner.bench [--quick]`` (or ``ciddp bench``) measures, for the
hopper (N = 50, dt = 5 ms) and the cart-pole (N = 100, dt = 10 ms):

- ``iteration_ms``: one iLQR iteration = linearize + backward pass + the
  batched line search over ``n_alphas`` step sizes including the Python
  selection logic, on a realistic trajectory (after a few solver iterations
  from standing / from hanging); median and 95th percentile;
- ``linearize_ms``, ``backward_ms``, ``line_search_ms``: each piece alone
  (medians);
- ``solve_2iter_ms``: an MPC-style ``solve(max_iter=2)`` from a warm start,
  including the initial rollout and the input checks (median);
- ``compile_s``: building and compiling the DDP in a fresh process with an
  empty cache directory; ``cached_start_s``: a second fresh process building
  the same DDP with the now filled cache (both measured inside the process,
  from before the model is built to a ready solver);
- ``machine``: CPU, cores, Python / CasADi / NumPy versions.

Every repetition restores the solver's state (X, U, d_warm, mu) first, so all
repetitions time the same computation. ``quick`` uses fewer repetitions.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROBOTS = ("hopper", "cartpole")


# ------------------------------------------------------------------ problems
def problem(robot: str):
    """(model, N, weights, x0, U0, X_ref) of the benchmark problem for a robot."""
    from planner import cartpole, cost, hopper

    if robot == "hopper":
        model = hopper.make_model(dt=0.005, rho=0.1, rho_sep=0.01)
        p, N = model.params, 50
        big = cost.NO_BOUND
        weights = cost.CostWeights(
            state=(10, 100, 5, 100, 1, 1, 0.1, 0.1), control=(1e-2, 1e-4),
            state_lower=(-big, -big, -p.theta_max, p.r_min, -big, -big, -big, -big),
            state_upper=(big, big, p.theta_max, p.r_max, big, big, big, big), range_weight=1000.0)
        x0 = p.standing_state()
        U0 = np.tile(model.nominal_control(), (N, 1))
        x_ref = np.array([0, 0.6, 0, 0.3, 0, 0, 0, 0], dtype=float)
    elif robot == "cartpole":
        model = cartpole.make_model(dt=0.01)
        N = 100
        weights = cost.CostWeights(state=(1, 1, 0.1, 0.1), control=(1e-2,), terminal=(100, 1e4, 300, 300))
        x0 = np.zeros(4)
        U0 = np.zeros((N, 1))
        x_ref = np.array([0, np.pi, 0, 0], dtype=float)
    else:
        raise ValueError(f"unknown robot {robot!r}; choose from {ROBOTS}")
    return model, N, weights, x0, U0, np.tile(x_ref, (N + 1, 1))


def build_solver(robot: str):
    """(ddp, weights, x0, U0, X_ref) with a compiled (or cached) DDP."""
    from planner import cost
    from planner.ddp import DDP

    model, N, weights, x0, U0, X_ref = problem(robot)
    ddp = DDP(model, N, ranged_states=cost.bounded_states(weights, model.nx))
    return ddp, weights, x0, U0, X_ref


# ------------------------------------------------------------------ timing
def _ms(samples_ns) -> float:
    return statistics.median(samples_ns) / 1e6


def _p95_ms(samples_ns) -> float:
    return float(np.percentile(samples_ns, 95)) / 1e6


def time_iterations(ddp, weights, x0, U0, X_ref, repetitions: int) -> dict:
    """Median timings of one iteration and its pieces on a realistic trajectory."""
    from planner.ddp import DDPResult

    warm = ddp.solve(x0, U0, X_ref, weights, max_iter=3)  # a trajectory a few iterations in
    U_warm = warm.U.copy()
    ddp.solve(x0, U_warm, X_ref, weights, max_iter=0)     # load it: X, U, J of U_warm
    J = float(ddp.J[0])
    saved = {name: getattr(ddp, name).copy() for name in ("X", "U", "d_warm")}
    mu, dmu = ddp.mu, ddp._dmu

    def restore():
        for name, value in saved.items():
            getattr(ddp, name)[:] = value
        ddp.mu, ddp._dmu = mu, dmu

    def fresh_result():
        return DDPResult(ddp.X, ddp.U, ddp.K, J, True, "max_iter", 0, costs=[J])

    clock = time.perf_counter_ns
    samples = {"iteration": [], "linearize": [], "backward": [], "line_search": []}
    accepted = 0
    for _ in range(repetitions):
        restore()
        result = fresh_result()
        t0 = clock()
        ddp._linearize()
        ddp._backward_pass()
        accepted += ddp._line_search_step(J, result) is not None
        samples["iteration"].append(clock() - t0)
    for _ in range(repetitions):
        restore()
        t0 = clock()
        ddp._linearize()
        t1 = clock()
        ddp._backward_pass()
        t2 = clock()
        result = fresh_result()
        t3 = clock()
        ddp._line_search_step(J, result)
        t4 = clock()
        samples["linearize"].append(t1 - t0)
        samples["backward"].append(t2 - t1)
        samples["line_search"].append(t4 - t3)
    solves = []
    for _ in range(max(repetitions // 4, 10)):
        restore()
        t0 = clock()
        ddp.solve(x0, U_warm, X_ref, weights, max_iter=2)
        solves.append(clock() - t0)
    restore()
    return {
        "iteration_ms": {"median": _ms(samples["iteration"]), "p95": _p95_ms(samples["iteration"])},
        "linearize_ms": _ms(samples["linearize"]),
        "backward_ms": _ms(samples["backward"]),
        "line_search_ms": _ms(samples["line_search"]),
        "solve_2iter_ms": _ms(solves),
        "step_accepted_fraction": accepted / repetitions,
        "repetitions": repetitions,
        "N": ddp.N,
        "dt": ddp.model.dt,
        "boxqp_iterations": ddp.settings.boxqp_iterations,
        "n_alphas": ddp.settings.n_alphas,
    }


def _start_in_subprocess(robot: str, cache: str) -> dict:
    """Build the robot's DDP in a fresh interpreter with CIDDP_CACHE_DIR = cache."""
    code = ("import json, time; t0 = time.perf_counter(); "
            "from planner.bench import build_solver; "
            f"ddp = build_solver({robot!r})[0]; "
            "print(json.dumps({'seconds': time.perf_counter() - t0, 'info': ddp.compile_info}))")
    env = {**os.environ, "CIDDP_CACHE_DIR": cache}
    env.pop("CIDDP_INTERPRETED", None)
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def time_startup(robot: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="ciddp-bench-") as cache:
        first = _start_in_subprocess(robot, cache)
        second = _start_in_subprocess(robot, cache)
    return {"compile_s": first["seconds"], "gcc_s": first["info"]["seconds"],
            "compiled": bool(first["info"]["compiled"]),
            "cached_start_s": second["seconds"], "cache_hit": bool(second["info"]["cached"])}


def machine() -> dict:
    import casadi

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "casadi": casadi.__version__, "numpy": np.__version__, "platform": platform.platform()}


def run(quick: bool = False) -> dict:
    """The benchmark as a dict: {"hopper": {...}, "cartpole": {...}, "machine": {...}}."""
    repetitions = 50 if quick else 400
    out = {}
    for robot in ROBOTS:
        entry = time_startup(robot)
        ddp, weights, x0, U0, X_ref = build_solver(robot)
        entry = {**time_iterations(ddp, weights, x0, U0, X_ref, repetitions), **entry}
        out[robot] = entry
    out["machine"] = machine()
    out["quick"] = quick
    return out


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m planner.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args(argv)
    print(json.dumps(run(quick=args.quick), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
