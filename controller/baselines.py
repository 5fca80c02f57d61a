"""The baselines of ``ciddp bench``: other ways of doing what the planner does, timed in the same run.

- ``fd_linearize``: MJPC-style finite-difference linearisation
  (``mujoco.mjd_transitionFD``, forward differences, eps = 1e-6) of the
  robot's MJCF at the planner's step, at the states and controls of a
  planner horizon (hop in place: the hopper, 5 ms, N = 50; ``fd_linearize_3d``: the 3-D hopper;
  ``fd_linearize_go2``: go2's stand, 20 ms, N = 25), against the hot path's ``DDP.linearize()`` of the same
  horizon (and the public, interpreted ``Model.linearize`` for reference).
  Each gives what its planner needs: MuJoCo all of A, B; the hot path the
  velocity rows of Fx, Fu (the rest follows from the integrator) and the
  cost's derivatives. ``ratio`` = fd_ms / hot_ms.
- ``ipopt_swingup``: planner.bench.ipopt_swingup (DDP and IPOPT on the same
  cart-pole swing-up: runs/cartpole_swingup_ocp.toml, from hanging, U0 = 0.1 N).

- ``logging``: {rtf_logged, rtf_unlogged, ratio}: the closed loop hop in
  place through the whole ``ciddp run`` path (progress, log, flushes) against
  the bare loop (controller.bench.bench_logging).

Medians of ``repetitions`` timings; this module imports MuJoCo, the planner never does.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

FD_SCENARIO = "hop_in_place"
FD_SCENARIO_3D = "hopper3d_in_place"  # the same baseline on the 3-D hopper (nq 9)
FD_SCENARIO_GO2 = "go2_stand"         # and on the Go2-class quadruped (nq 18, nu 12, four feet)
SWINGUP_SCENARIO, SWINGUP_U0 = "cartpole_swingup_ocp", 0.1

FD_EPS = 1e-6
FD_CENTERED = False   # forward differences: 2 nv + nu + 1 steps per point (centred: about twice as many)


def _ms(function) -> float:
    t0 = time.perf_counter_ns()
    function()
    return (time.perf_counter_ns() - t0) / 1e6


def mjcf_at_planner_step(path: Path, dt: float):
    """(MjModel, MjData) of an MJCF with the planner's time step dt (s)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(path))
    m.opt.timestep = dt
    return m, mujoco.MjData(m)


def transition_fd(m, d, x, u, A, B) -> None:
    """MuJoCo's finite-difference A[2nv, 2nv], B[2nv, nu] at the planner's x (q, qd) and u.

    qpos, qvel are the planner's q, qd and ctrl its u (the bench's MJCF has no offsets or sign flips).
    """
    import mujoco

    nq = len(x) // 2
    d.qpos[:] = x[:nq]
    d.qvel[:] = x[nq:]
    d.ctrl[:] = u
    mujoco.mjd_transitionFD(m, d, FD_EPS, FD_CENTERED, A, B, None, None)


def fd_linearize(repetitions: int = 50, scenario: str | None = None) -> dict:
    """Finite differences on the MJCF against the compiled linearisation, one planner horizon of
    `scenario` (default FD_SCENARIO; its planner coordinates must be MuJoCo's qpos, as they are
    for the shipped robots)."""
    from ciddp.controller.bench import startup_problem
    from ciddp.controller.scenario import load_scenario

    scenario = scenario or FD_SCENARIO
    p = startup_problem(scenario)
    ddp = p.solver()
    weights, x0, U0, X_ref = p.inputs()
    plan = ddp.solve(x0, U0, X_ref, weights, max_iter=3)  # a realistic horizon: a few iterations in
    ddp.load(x0, plan.U, X_ref, weights)
    X, U, N = ddp.X.copy(), ddp.U.copy(), ddp.N

    m, d = mjcf_at_planner_step(load_scenario(scenario).robot_spec.mjcf_path, ddp.model.dt)
    n = 2 * m.nv + m.na
    A, B = np.zeros((n, n)), np.zeros((n, m.nu))

    def finite_differences():
        for k in range(N):
            transition_fd(m, d, X[k], U[k], A, B)

    timings = {"hot": [], "fd": [], "model": []}
    for _ in range(repetitions):  # interleaved: a change in the machine's load hits both alike
        timings["hot"].append(_ms(ddp.linearize))
        timings["fd"].append(_ms(finite_differences))
    for _ in range(max(repetitions // 5, 3)):
        timings["model"].append(_ms(lambda: ddp.model.linearize(X, U)))
    hot_ms, fd_ms, model_ms = (statistics.median(timings[k]) for k in ("hot", "fd", "model"))
    return {"scenario": scenario, "fd_ms": fd_ms, "hot_ms": hot_ms, "ratio": fd_ms / hot_ms,
            "model_linearize_ms": model_ms,
            "N": N, "dt": ddp.model.dt, "eps": FD_EPS, "centered": FD_CENTERED, "repetitions": repetitions}


def run(quick: bool = False) -> dict:
    """Every baseline, as one dict."""
    from ciddp.planner.bench import ipopt_swingup

    return {
        "fd_linearize": fd_linearize(repetitions=20 if quick else 100),
        "fd_linearize_3d": fd_linearize(repetitions=10 if quick else 50, scenario=FD_SCENARIO_3D),
        "fd_linearize_go2": fd_linearize(repetitions=10 if quick else 50, scenario=FD_SCENARIO_GO2),
        "ipopt_swingup": {"scenario": SWINGUP_SCENARIO, "U0": SWINGUP_U0,
                          **ipopt_swingup(swingup_problem(), repetitions=3 if quick else 9)},
        "logging": logging_baseline(quick),
    }


def swingup_problem():
    """The swing-up OCP of the IPOPT baseline: the scenario's start-up problem with U0 = 0.1 N."""
    import dataclasses

    from ciddp.controller.bench import startup_problem
    p = startup_problem(SWINGUP_SCENARIO)
    return dataclasses.replace(p, U0=np.full_like(p.U0, SWINGUP_U0))


def logging_baseline(quick: bool) -> dict:
    """The closed loop through the whole `ciddp run` path (progress, log) against the bare loop."""
    from ciddp.controller.bench import bench_logging
    return bench_logging(quick=quick)
