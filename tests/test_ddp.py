"""The iLQR solver: LQR on a linear system, limits, robustness, and the two
robots (cart-pole swing-up, a hopper plan with a flight phase).

Each compiled DDP is built once per module (compiled libraries are cached in
~/.cache/ciddp, or $CIDDP_CACHE_DIR, so later runs load them).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import re
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from ciddp.planner import boxqp, cost
from ciddp.planner.ddp import DDP, DDPSettings, StopReason
from ciddp.planner.model import Model, ModelSettings, RigidBodySystem
from ciddp.planner.robots import load
from samples import mjcf_numbers

HOPPER = load("hopper")
HP = mjcf_numbers(HOPPER)

# ------------------------------------------------------------------ a linear system
# Two masses, springs and dampers: M qdd + K q + C qd = B u. M is constant and
# the bias linear, so the semi-implicit step is linear and Fx, Fu are exact.
M_LIN = np.diag([1.0, 2.0])
K_LIN = np.array([[3.0, -1.0], [-1.0, 2.0]])
C_LIN = np.array([[0.2, 0.0], [0.0, 0.1]])
B_LIN = np.array([[1.0, 0.0], [0.5, 1.0]])
DT_LIN, N_LIN = 0.05, 20
P_LIN, R_LIN, PN_LIN = (1.0, 2.0, 0.1, 0.2), (0.1, 0.05), (10.0, 20.0, 1.0, 2.0)


def linear_model(name: str, u_limit: float) -> Model:
    q, qd = ca.SX.sym("q", 2), ca.SX.sym("qd", 2)
    system = RigidBodySystem(q, qd, ca.SX(ca.DM(M_LIN)), ca.mtimes(ca.DM(K_LIN), q) + ca.mtimes(ca.DM(C_LIN), qd),
                             B_LIN)
    return Model(name, system, ModelSettings(dt=DT_LIN), u_min=[-u_limit] * 2, u_max=[u_limit] * 2)


def linear_matrices():
    """(A, B) of the semi-implicit Euler step, by hand."""
    Minv = np.linalg.inv(M_LIN)
    I, dt = np.eye(2), DT_LIN
    A_qd = np.hstack([-dt * Minv @ K_LIN, I - dt * Minv @ C_LIN])   # qd' rows
    B_qd = dt * Minv @ B_LIN
    A = np.vstack([np.hstack([I, np.zeros((2, 2))]) + dt * A_qd, A_qd])
    B = np.vstack([dt * B_qd, B_qd])
    return A, B


def lqr(A, B, P, R, PN, x0, N):
    """Finite-horizon discrete LQR: gains K[k], optimal X, U and cost."""
    S = PN
    K = [None] * N
    for k in reversed(range(N)):
        K[k] = -np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
        S = P + A.T @ S @ A + A.T @ S @ B @ K[k]
    X, U = [x0], []
    for k in range(N):
        U.append(K[k] @ X[-1])
        X.append(A @ X[-1] + B @ U[-1])
    X, U = np.array(X), np.array(U)
    J = 0.5 * sum(x @ P @ x + u @ R @ u for x, u in zip(X[:-1], U)) + 0.5 * X[-1] @ PN @ X[-1]
    return np.array(K), X, U, J


LIN_WEIGHTS = cost.CostWeights(state=P_LIN, control=R_LIN, terminal=PN_LIN)


@pytest.fixture(scope="module")
def linear_unlimited():
    # reg_init = 0: no Levenberg-Marquardt term, so the step is exactly LQR's
    return DDP(linear_model("linear_free", 1e6), N_LIN, DDPSettings(reg_init=0.0), ranged_states=())


@pytest.fixture(scope="module")
def linear_limited():
    return DDP(linear_model("linear_box", 1.0), N_LIN, ranged_states=())


def test_model_step_is_the_linear_system(linear_unlimited):
    A, B = linear_matrices()
    rng = np.random.default_rng(0)
    model = linear_unlimited.model
    for _ in range(5):
        x, u = rng.normal(size=4), rng.normal(size=2)
        np.testing.assert_allclose(model.step(x, u), A @ x + B @ u, rtol=1e-13, atol=1e-14)
    Fx, Fu = model.linearize(rng.normal(size=(3, 4)), rng.normal(size=(2, 2)))
    np.testing.assert_allclose(Fx[1], A, atol=1e-14)
    np.testing.assert_allclose(Fu[1], B, atol=1e-14)


def test_one_iteration_is_lqr(linear_unlimited):
    A, B = linear_matrices()
    x0 = np.array([1.0, -0.5, 0.3, 0.8])
    K_ref, X_ref_opt, U_ref, J_ref = lqr(A, B, np.diag(P_LIN), np.diag(R_LIN), np.diag(PN_LIN), x0, N_LIN)
    ddp = linear_unlimited
    ddp.reset_regularization()  # reg_init = 0
    zero_ref = np.zeros((N_LIN + 1, 4))
    result = ddp.solve(x0, np.zeros((N_LIN, 2)), zero_ref, LIN_WEIGHTS, max_iter=1)
    assert result.iterations == 1 and result.alphas == [1.0]
    k_err = np.abs(result.K - K_ref).max() / np.abs(K_ref).max()
    u_err = np.abs(result.U - U_ref).max() / np.abs(U_ref).max()
    print(f"LQR: relative error K {k_err:.1e}, U {u_err:.1e}; cost {result.costs[0]:.6f} -> {result.cost:.9f} "
          f"(Riccati {J_ref:.9f})")
    assert k_err < 1e-9 and u_err < 1e-9
    np.testing.assert_allclose(result.X, X_ref_opt, rtol=0, atol=1e-10)
    assert result.cost == pytest.approx(J_ref, rel=1e-11)
    # for a linear-quadratic problem the quadratic model is exact
    assert result.expected[0] == pytest.approx(result.actual[0], rel=1e-9)

    # a second iteration finds (almost) nothing left to gain
    ddp.reset_regularization()
    again = ddp.solve(x0, result.U, zero_ref, LIN_WEIGHTS, max_iter=1)
    assert abs(again.costs[0] - result.cost) <= 1e-12 * result.cost
    assert again.costs[0] - again.cost <= 1e-10 * result.cost
    assert np.abs(ddp.d).max() < 1e-8 * np.abs(result.U).max()
    print(f"  second iteration: reduction {again.costs[0] - again.cost:.1e}, max |d| {np.abs(ddp.d).max():.1e}, "
          f"stop {again.stop_reason}")


def check_limited_result(result, model, tol=0.0):
    assert np.all(result.U >= model.u_min - tol) and np.all(result.U <= model.u_max + tol)
    assert np.all(np.diff(result.costs) <= 0), result.costs
    assert len(result.expected) == len(result.actual) == len(result.costs) - 1
    assert all(e > 0 for e in result.expected) and all(a > 0 for a in result.actual)
    for name in ("X", "U", "K"):
        assert np.isfinite(getattr(result, name)).all()


def box_qp_optimum(A, B, P, R, PN, x0, N, u_limit):
    """The exact optimum of the control-limited LQ problem (a convex QP in U),
    by accelerated projected gradient (FISTA) in numpy."""
    nx, nu = B.shape
    Sx = np.zeros(((N + 1) * nx, nx))
    Su = np.zeros(((N + 1) * nx, N * nu))
    Ak = np.eye(nx)
    for k in range(N + 1):
        Sx[k * nx:(k + 1) * nx] = Ak
        for j in range(k):
            Su[k * nx:(k + 1) * nx, j * nu:(j + 1) * nu] = np.linalg.matrix_power(A, k - 1 - j) @ B
        Ak = A @ Ak
    Q = np.kron(np.eye(N + 1), P)
    Q[-nx:, -nx:] = PN
    H = Su.T @ Q @ Su + np.kron(np.eye(N), R)
    g = Su.T @ Q @ Sx @ x0
    c = 0.5 * x0 @ Sx.T @ Q @ Sx @ x0
    step = 1 / np.linalg.eigvalsh(H).max()
    z = y = np.zeros(N * nu)
    t = 1.0
    for _ in range(20000):
        z_new = np.clip(y - step * (H @ y + g), -u_limit, u_limit)
        t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        y = z_new + (t - 1) / t_new * (z_new - z)
        z, t = z_new, t_new
    return z.reshape(N, nu), 0.5 * z @ H @ z + g @ z + c


def test_limits_linear(linear_limited):
    x0 = np.array([3.0, -2.0, 1.0, 2.0])
    ddp = linear_limited
    result = ddp.solve(x0, np.zeros((N_LIN, 2)), np.zeros((N_LIN + 1, 4)), LIN_WEIGHTS, max_iter=50)
    check_limited_result(result, ddp.model)
    saturated = np.isclose(np.abs(result.U), 1.0)
    A, B = linear_matrices()
    U_opt, J_opt = box_qp_optimum(A, B, np.diag(P_LIN), np.diag(R_LIN), np.diag(PN_LIN), x0, N_LIN, 1.0)
    accepted = sum(a > 0 for a in result.alphas)
    print(f"linear, |u| <= 1: {result.stop_reason} after {result.iterations} iterations ({accepted} steps "
          f"accepted), cost {result.costs[0]:.3f} -> {result.cost:.9f} (box-QP optimum {J_opt:.9f}), "
          f"{saturated.mean():.0%} of controls on a limit, max |U - U_opt| {np.abs(result.U - U_opt).max():.1e}")
    assert saturated.mean() > 0.2  # the limits matter
    # it finds the optimum of the (convex) control-limited problem ...
    assert result.cost == pytest.approx(J_opt, rel=1e-8)
    np.testing.assert_allclose(result.U, U_opt, atol=1e-6)
    # ... in a few steps, and says so: with d = 0 the predicted reduction is zero
    assert accepted <= 3
    assert result.stop_reason == StopReason.CONVERGED
    # the clamped rows of K are zero (a saturated control does not feed back)
    assert np.all(result.K[saturated] == 0)


# ------------------------------------------------------------------ robustness
def test_settings_break_their_rules_through_the_python_api_too():
    # as a scenario's [ddp] table would: one line naming the field (a typo would otherwise run single shooting)
    model = linear_model("linear_rules", 1.0)
    for changes, field in (({"shooting": "Multiple"}, "shooting"), ({"n_alphas": 0}, "n_alphas"),
                           ({"first_batch": 0}, "first_batch"), ({"min_alpha": 2.0}, "min_alpha")):
        with pytest.raises(ValueError, match=rf"^ddp\.{field}: "):
            DDP(model, N_LIN, DDPSettings(**changes), ranged_states=())


def test_nan_input_raises(linear_limited):
    ddp = linear_limited
    good = (np.zeros(4), np.zeros((N_LIN, 2)), np.zeros((N_LIN + 1, 4)))
    for which, name in enumerate(("x0", "U0", "X_ref")):
        args = [a.copy() for a in good]
        args[which].flat[0] = np.nan
        with pytest.raises(ValueError, match=f"^{name} is not finite$"):
            ddp.solve(*args, LIN_WEIGHTS)
    args = [a.copy() for a in good]
    args[1][3, 1] = np.inf
    with pytest.raises(ValueError, match="^U0 is not finite$"):
        ddp.solve(*args, LIN_WEIGHTS)
    with pytest.raises(ValueError, match="shapes: x0 \\(3,\\)"):
        ddp.solve(np.zeros(3), *good[1:], LIN_WEIGHTS)
    # Finite entries whose sum overflows are no error (only a NaN or an Inf is): the problem loads,
    # and its cost, which overflows too, is inf.
    args = [a.copy() for a in good]
    args[2][:2] = 1e308
    with np.errstate(over="ignore"):
        assert ddp.load(*args, LIN_WEIGHTS) == math.inf


def test_diverging_start_gives_a_finite_result(cartpole_ddp):
    ddp, weights, X_ref = cartpole_ddp
    N = ddp.N
    cases = {
        "overflowing state": np.array([0.0, 0.0, 1e200, 0.0]),
        "huge velocities": np.array([0.0, 0.0, 1e150, 1e150]),
        "spinning pole, 100 rad/s": np.array([0.0, 0.0, 0.0, 100.0]),     # a finite start: the solver runs
        "spinning pole, 3000 rad/s": np.array([0.0, 0.0, 0.0, 3000.0]),   # the rollout overflows to NaN
    }
    reasons = set()
    for name, x0 in cases.items():
        ddp.reset_regularization()
        result = ddp.solve(x0, np.full((N, 1), 1e6), X_ref, weights, max_iter=20)  # U0 is clipped
        for attr in ("X", "U", "K"):
            assert np.isfinite(getattr(result, attr)).all(), (name, attr)
        assert np.isfinite(result.cost) or result.stop_reason == StopReason.INITIAL_ROLLOUT_DIVERGED
        assert isinstance(result.stop_reason, StopReason)
        assert np.all(np.abs(result.U) <= ddp.model.u_max)
        print(f"{name}: {result.stop_reason} (ok={result.ok}) after {result.iterations} iterations, "
              f"cost {result.cost:.3g}")
        if result.stop_reason == StopReason.INITIAL_ROLLOUT_DIVERGED:
            assert not result.ok and np.all(result.X == x0) and np.all(result.K == 0)
        else:
            assert result.ok and result.iterations > 0 and result.cost <= result.costs[0]
        reasons.add(result.stop_reason)
    assert StopReason.INITIAL_ROLLOUT_DIVERGED in reasons and len(reasons) > 1
    # and the solver still works afterwards
    ddp.reset_regularization()
    good = ddp.solve(np.zeros(4), np.zeros((N, 1)), X_ref, weights, max_iter=5)
    assert good.ok and good.cost < good.costs[0]


def test_hopper_bad_state_gives_a_finite_result(hopper_ddp):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    ddp.set_relaxation(0.1, 0.01)
    deep = x0.copy()
    deep[1] -= 0.2                # foot 20 cm into the ground: a 40 m/s drift correction
    fast = x0.copy()
    fast[4:] = (50.0, -50.0, 100.0, -20.0)
    for name, x in (("deep penetration", deep), ("fast", fast)):
        ddp.reset_regularization()
        result = ddp.solve(x, U0, X_ref, weights, max_iter=10)
        assert isinstance(result.stop_reason, StopReason)
        assert np.isfinite(result.X).all() and np.isfinite(result.U).all() and np.isfinite(result.K).all()
        assert np.all(np.abs(result.U) <= HOPPER.u_max)
        print(f"hopper, {name}: {result.stop_reason} after {result.iterations} iterations")


# ------------------------------------------------------------------ cart-pole swing-up
CARTPOLE_DT, CARTPOLE_N = 0.01, 200  # 2 s horizon (compiles in ~4 s, once)
CARTPOLE_WEIGHTS = cost.CostWeights(state=(1.0, 1.0, 0.1, 0.1), control=(1e-2,),
                                    terminal=(100.0, 1e4, 300.0, 300.0))


@pytest.fixture(scope="module")
def cartpole_ddp():
    model = load("cartpole").model(ModelSettings(dt=CARTPOLE_DT, rho=0.0, rho_sep=0.0))
    ddp = DDP(model, CARTPOLE_N, ranged_states=())
    X_ref = np.tile([0.0, np.pi, 0.0, 0.0], (CARTPOLE_N + 1, 1))
    return ddp, CARTPOLE_WEIGHTS, X_ref


@pytest.fixture(scope="module")
def swing_up(cartpole_ddp):
    ddp, weights, X_ref = cartpole_ddp
    ddp.reset_regularization()
    return ddp.solve(np.zeros(4), np.zeros((CARTPOLE_N, 1)), X_ref, weights, max_iter=300)


def test_cartpole_swings_up(swing_up, cartpole_ddp):
    result = swing_up
    theta_end = result.X[-1, 1]
    print(f"cart-pole swing-up (dt {CARTPOLE_DT}, N {CARTPOLE_N}): {result.stop_reason} after "
          f"{result.iterations} iterations, final theta {theta_end:.4f} (|error| {abs(theta_end - np.pi):.4f} rad), "
          f"final x {result.X[-1, 0]:.3f}, cost {result.costs[0]:.1f} -> {result.cost:.2f}, "
          f"{np.mean(np.abs(result.U) >= 30 - 1e-9):.0%} of controls saturated, solve {result.solve_s * 1e3:.1f} ms")
    assert result.ok
    assert abs(theta_end - np.pi) < 0.05
    assert abs(result.X[-1, 3]) < 0.5  # arriving, not swinging through
    assert result.stop_reason in {"converged", "no_descent"}


def test_cartpole_limits_and_monotone_cost(swing_up, cartpole_ddp):
    ddp = cartpole_ddp[0]
    check_limited_result(swing_up, ddp.model)
    assert np.mean(np.abs(swing_up.U) >= 30 - 1e-9) > 0  # the limit is active somewhere
    # the rollout of the returned controls is the returned trajectory
    X, J = ddp.cost_of(np.zeros(4), swing_up.U, cartpole_ddp[2], cartpole_ddp[1])
    # Two compiled code paths (the batched line search, the plain rollout): the same
    # arithmetic up to the compiler's contraction of multiply-adds, over 200 steps.
    np.testing.assert_allclose(X, swing_up.X, rtol=0, atol=1e-9)
    assert J == pytest.approx(swing_up.cost, rel=1e-12)


# ------------------------------------------------------------------ hopper
HOPPER_N = 50
HOPPER_P = (10, 100, 5, 100, 1, 1, 0.1, 0.1)
# hop_in_place's compile-time settings (its later_batch): with its dt, horizon and ranged states these
# solvers run on the scenario's libraries, which the suite builds anyway (no build of their own).
HOPPER_SETTINGS = DDPSettings(later_batch=1)


@pytest.fixture(scope="module")
def hopper_ddp():
    model = HOPPER.model(ModelSettings(dt=0.005, rho=0.1, rho_sep=0.01))
    p = HP
    big = cost.NO_BOUND
    weights = cost.CostWeights(
        state=HOPPER_P, control=(1e-2, 1e-4), terminal=HOPPER_P,
        state_lower=(-big, -big, -p.theta_max, p.r_min, -big, -big, -big, -big),
        state_upper=(big, big, p.theta_max, p.r_max, big, big, big, big), range_weight=1000.0)
    ddp = DDP(model, HOPPER_N, HOPPER_SETTINGS, ranged_states=cost.bounded_states(weights, 8))
    assert ddp.ranged_states == (2, 3)
    x0 = np.array(HOPPER.standing)
    U0 = np.tile(model.nominal_control(), (HOPPER_N, 1))
    X_ref = np.tile([0.0, 0.6, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0], (HOPPER_N + 1, 1))
    return ddp, weights, x0, U0, X_ref


def longest_flight(X, clearance=0.01):
    """Longest run of consecutive states with the foot above `clearance` (steps)."""
    feet = HOPPER.points_along(np.asarray(X)[:, :4])["foot"][:, 1]
    best = run = 0
    for f in feet:
        run = run + 1 if f > clearance else 0
        best = max(best, run)
    return best, feet


def hopper_plan(hopper_ddp, rho, rho_sep):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    before = (ddp.model.rho, ddp.model.rho_sep)
    ddp.set_relaxation(rho, rho_sep)
    ddp.reset_regularization()
    result = ddp.solve(x0, U0, X_ref, weights, max_iter=100)
    ddp.set_relaxation(*before)
    return result


@pytest.fixture(scope="module")
def plans(hopper_ddp):
    return {"relaxed": hopper_plan(hopper_ddp, 0.1, 0.01), "exact": hopper_plan(hopper_ddp, 0.0, 0.0)}


def describe(name, result):
    steps, feet = longest_flight(result.X)
    print(f"hopper, {name} gradient: {result.stop_reason} after {result.iterations} iterations, cost "
          f"{result.costs[0]:.2f} -> {result.cost:.2f}, longest flight {steps} steps ({steps * 5} ms) with the "
          f"foot above 1 cm, max foot height {feet.max() * 100:.1f} cm, max base height {result.X[:, 1].max():.3f} m")
    return steps, feet


def test_hopper_plan_with_relaxed_gradient_has_a_flight(plans, hopper_ddp):
    ddp = hopper_ddp[0]
    result = plans["relaxed"]
    steps, feet = describe("relaxed (rho 0.1, rho_sep 0.01)", result)
    assert result.ok
    assert steps >= 8                      # at least 40 ms with the foot above 1 cm
    assert feet.min() >= -1e-3             # the plan never goes into the ground
    check_limited_result(result, ddp.model)
    assert result.cost < 0.8 * result.costs[0]


def test_hopper_plan_with_exact_gradient(plans, hopper_ddp):
    """Recorded behaviour of rho = rho_sep = 0 from standing (the foot in
    contact, so even the exact gradient sees the leg push the base up): it
    also plans a flight, a shorter one, and ends at a higher cost than the
    relaxed gradient's plan."""
    ddp = hopper_ddp[0]
    exact, relaxed = plans["exact"], plans["relaxed"]
    steps, feet = describe("exact (rho = rho_sep = 0)", exact)
    relaxed_steps, _ = longest_flight(relaxed.X)
    assert exact.ok
    check_limited_result(exact, ddp.model)
    assert steps >= 8
    assert steps < relaxed_steps
    assert exact.cost > relaxed.cost
    assert feet.min() >= -1e-3


def test_after_set_relaxation_the_solver_and_its_model_linearize_as_a_model_built_with_it(hopper_ddp, plans):
    """rho has one owner, the model's settings: set_relaxation changes the solver's gradient and
    ddp.model.linearize alike, to what a model built with the new rho gives (to round-off)."""
    ddp, weights, x0, _, X_ref = hopper_ddp
    U = plans["relaxed"].U
    built = ddp.model
    try:
        ddp.set_relaxation(0.3, 0.05)
        assert (ddp.model.rho, ddp.model.rho_sep) == (0.3, 0.05) and list(ddp.rho) == [0.3, 0.05]
        assert ddp.model.step_function is built.step_function  # the same functions, nothing rebuilt
        solver = _solver_jacobians(ddp, x0, U, X_ref, weights)
        X = ddp.X.copy()  # the rollout the solver linearised along
        other = HOPPER.model(ModelSettings(dt=0.005, rho=0.3, rho_sep=0.05))
        Fx_new, Fu_new = other.linearize(X, U)
        Fx_old, _ = built.linearize(X, U)
        assert np.abs(Fx_new - Fx_old).max() > 1e-3  # the relaxation matters along this plan
        for Fx, Fu in (ddp.model.linearize(X, U), solver):
            np.testing.assert_allclose(Fx, Fx_new, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(Fu, Fu_new, rtol=1e-12, atol=1e-12)
        # a fresh solver starts from the model the solver was built with
        assert ddp.fresh().model.rho == built.rho
        with pytest.raises(ValueError, match=r"model\.rho: must be >= 0, got -1"):  # ModelSettings' rule
            ddp.set_relaxation(-1.0, 0.0)
        assert ddp.model.rho == 0.3
    finally:
        ddp.set_relaxation(built.rho, built.rho_sep)


def _solver_jacobians(ddp, x0, U, X_ref, weights):
    """(Fx, Fu) of the solver's own linearize along the rollout of U: E + T Gx, T Gu."""
    ddp.load(x0, U, X_ref, weights)
    ddp.linearize()
    E, T = ddp.model.integrator_structure()
    return E + T @ ddp.Gx, T @ ddp.Gu


def test_fresh_takes_other_run_time_settings_and_refuses_compile_time_ones(hopper_ddp):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    model_settings = dataclasses.replace(ddp.model.settings, rho=0.0, rho_sep=0.0)
    settings = dataclasses.replace(ddp.settings, max_iter=7, armijo_gamma=0.1, min_alpha=0.01)
    fresh = ddp.fresh(model_settings, settings)
    assert fresh.model.settings == model_settings and fresh.settings == settings
    assert fresh.compile_info["reused"]
    new = DDP(ddp.model.with_settings(rho=0.0, rho_sep=0.0), ddp.N, settings, ranged_states=ddp.ranged_states)
    a, b = fresh.solve(x0, U0, X_ref, weights, max_iter=10), new.solve(x0, U0, X_ref, weights, max_iter=10)
    assert a.costs == b.costs and a.alphas == b.alphas
    np.testing.assert_array_equal(a.U, b.U)
    with pytest.raises(ValueError, match="other compiled code"):
        ddp.fresh(dataclasses.replace(ddp.model.settings, dt=0.01))
    with pytest.raises(ValueError, match="other compiled code"):
        ddp.fresh(None, dataclasses.replace(ddp.settings, boxqp_iterations=4))


def test_the_horizon_rule_is_mpc_horizons():
    from ciddp.controller.mpc import MPCSettings
    from ciddp.planner.ddp import HORIZON_RULE
    from ciddp.planner.settings import rule_of

    horizon = next(f for f in dataclasses.fields(MPCSettings) if f.name == "horizon")
    assert rule_of(horizon) == HORIZON_RULE
    model = HOPPER.model()
    for N in (0, 1001):
        with pytest.raises(ValueError, match=rf"horizon: must be {re.escape(HORIZON_RULE)}, got {N}"):
            DDP(model, N)


def test_set_relaxation_changes_the_gradient_not_the_dynamics(hopper_ddp, plans):
    """rho is a runtime input: the same controls roll out to the same states and cost."""
    ddp, weights, x0, _, X_ref = hopper_ddp
    U = plans["relaxed"].U
    X1, J1 = ddp.cost_of(x0, U, X_ref, weights)
    ddp.set_relaxation(0.0, 0.0)
    X2, J2 = ddp.cost_of(x0, U, X_ref, weights)
    ddp.set_relaxation(0.1, 0.01)
    np.testing.assert_array_equal(X1, X2)
    assert J1 == J2 == pytest.approx(plans["relaxed"].cost, rel=1e-12)


# ------------------------------------------------------------------ the backward step, literally
def reference_backward_step(model, Vx_next, Vxx_next, Gx, Gu, lx, lu, lxx, luu, u, mu, value_gradient):
    """Kim et al.'s eqs. (20)-(24), Fx and Fu formed explicitly, with (23)
    corrected (Q_ux = l_ux + Fu^T V_xx' Fx; l_ux = 0 for this cost), Tassa's
    regularisation V_xx' + mu I, the box QP solved exactly by enumeration.
    Returns (Vx, Vxx, K, d, dV1, dV2, clamped)."""
    E, T = model.integrator_structure()
    Fx, Fu = E + T @ Gx, T @ Gu
    Qx = lx + Fx.T @ Vx_next                                   # (20)
    Qu = lu + Fu.T @ Vx_next                                   # (21)
    Qxx = np.diag(lxx) + Fx.T @ Vxx_next @ Fx                  # (22)
    Qux = Fu.T @ Vxx_next @ Fx                                 # (23), corrected
    Quu = np.diag(luu) + Fu.T @ Vxx_next @ Fu                  # (24)
    V_reg = Vxx_next + mu * np.eye(model.nx)
    Quu_reg, Qux_reg = np.diag(luu) + Fu.T @ V_reg @ Fu, Fu.T @ V_reg @ Fx
    lo, hi = model.u_min - u, model.u_max - u
    d = boxqp.solve_by_enumeration(Quu_reg, Qu, lo, hi)
    grad = Qu + Quu_reg @ d
    clamped = ((d <= lo + 1e-9) & (grad > 0)) | ((d >= hi - 1e-9) & (grad < 0))
    free = ~clamped
    K = np.zeros((model.nu, model.nx))
    K[free] = -np.linalg.solve(Quu_reg[np.ix_(free, free)], Qux_reg[free])
    Vx = Qx + K.T @ Qu
    if value_gradient == "model":
        Vx = Vx + K.T @ Quu @ d + Qux.T @ d
    Vxx = Qxx + K.T @ Quu @ K + K.T @ Qux + Qux.T @ K
    return Vx, Vxx, K, d, d @ Qu, 0.5 * d @ Quu @ d, clamped


def random_step_inputs(rng, model):
    nx, nq, nu = model.nx, model.nq, model.nu
    A = rng.normal(size=(nx, nx))
    inputs = {
        "Vx_next": rng.normal(size=nx) * 10, "Vxx_next": A @ A.T + 0.1 * np.eye(nx),
        "Gx": rng.normal(size=(nq, nx)), "Gu": rng.normal(size=(nq, nu)) * 0.1,
        "lx": rng.normal(size=nx), "lu": rng.normal(size=nu) * 10,
        "lxx": rng.uniform(0, 10, nx), "luu": rng.uniform(1e-3, 1e-1, nu),
        # controls inside the limits, a third of them on a limit
        "u": np.where(rng.uniform(size=nu) < 1 / 3, np.where(rng.uniform(size=nu) < 0.5, model.u_min, model.u_max),
                      rng.uniform(model.u_min, model.u_max)),
    }
    return inputs


@pytest.mark.parametrize("boxqp", ["enumerated", "projected"])
@pytest.mark.parametrize("value_gradient", ["model", "first_order"])
@pytest.mark.parametrize("integrator", ["semi_implicit", "explicit"])
def test_the_compiled_backward_step_is_the_papers_equations(integrator, value_gradient, boxqp, tmp_path_factory):
    from ciddp.planner.compiled import compile_functions
    from ciddp.planner.ddp import backward_step

    model = HOPPER.model(ModelSettings(integrator=integrator))
    settings = DDPSettings(value_gradient=value_gradient, boxqp_enumeration_max=2 if boxqp == "enumerated" else 0)
    step_function = backward_step(model, settings)
    # projected Newton starts from the warm start; the enumeration needs none
    warm_start_used = step_function.jac_sparsity(step_function.index_out("d"), step_function.index_in("d_warm")).nnz()
    assert (warm_start_used > 0) == (boxqp == "projected")
    built, info = compile_functions([step_function], f"test_back_step_{integrator}_{boxqp}")
    step = built["back_step"]
    assert info["compiled"]
    rng = np.random.default_rng(11)
    clamped_rows = free_rows = regularised = 0
    for case in range(60):
        x = random_step_inputs(rng, model)
        mu = 0.0 if case % 3 == 0 else 10.0 ** rng.uniform(-2, 1)
        # the hot path's memory layout: Gx, Gu enter (and K leaves) transposed
        out = step(**{**x, "Gx": x["Gx"].T, "Gu": x["Gu"].T}, d_warm=np.zeros(model.nu), mu=mu)
        Vx, Vxx, K, d, dV1, dV2, clamped = reference_backward_step(model, **x, mu=mu,
                                                                   value_gradient=value_gradient)
        scale = max(1.0, np.abs(Vxx).max())
        np.testing.assert_allclose(np.asarray(out["d"]).ravel(), d, rtol=1e-8, atol=1e-9 * max(1, np.abs(d).max()))
        np.testing.assert_allclose(np.asarray(out["K"]).T, K, rtol=1e-7, atol=1e-9 * max(1, np.abs(K).max()))
        np.testing.assert_allclose(np.asarray(out["Vx"]).ravel(), Vx, rtol=1e-7, atol=1e-8 * scale)
        np.testing.assert_allclose(np.asarray(out["Vxx"]), Vxx, rtol=1e-7, atol=1e-8 * scale)
        np.testing.assert_allclose([float(out["dV1"]), float(out["dV2"])], [dV1, dV2], rtol=1e-7,
                                   atol=1e-9 * max(1, abs(dV1)))
        assert float(out["pd"]) == 1.0
        clamped_rows += clamped.sum()
        free_rows += (~clamped).sum()
        regularised += mu > 0
    # the cases cover clamped and free controls, with and without regularisation
    assert clamped_rows >= 10 and free_rows >= 10 and regularised >= 30


@pytest.fixture(scope="module")
def regularised_hopper(hopper_ddp):
    """The hopper problem on a DDP whose regularisation starts at mu = 0.3 (the same compiled code)."""
    ddp, weights, x0, U0, X_ref = hopper_ddp
    return (DDP(ddp.model, HOPPER_N, dataclasses.replace(ddp.settings, reg_init=0.3), ranged_states=ddp.ranged_states),
            weights, x0, U0, X_ref)


def test_the_backward_pass_is_the_reference_recursion_along_a_plan(regularised_hopper, plans):
    """Through the public steps: linearize's arrays are the model's and the
    cost's derivatives, and the backward pass on them is the reference
    recursion (so every array is wired to the argument of its name)."""
    ddp, weights, x0, U0, X_ref = regularised_hopper
    model, N, nq = ddp.model, ddp.N, ddp.model.nq
    U = plans["relaxed"].U
    ddp.reset_regularization()
    ddp.load(x0, U, X_ref, weights)
    ddp.linearize()
    X = ddp.X.copy()
    Fx, Fu = model.linearize(X, U)
    np.testing.assert_allclose(ddp.Gx, Fx[:, nq:], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ddp.Gu, Fu[:, nq:], rtol=1e-10, atol=1e-10)
    w = weights.vector(model.nx, model.nu)
    x, u, xr = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("xr", model.nx)
    stage = ca.Function("stage", [x, u, xr], list(cost.stage(x, u, xr, w, model.nx, model.nu))[1:])
    terminal = ca.Function("terminal", [x, xr], list(cost.terminal(x, xr, w, model.nx, model.nu))[1:])
    for k in range(N):
        lx, lu, lxx, luu = (np.asarray(v).ravel() for v in stage(X[k], U[k], X_ref[k]))
        for name, value in (("lx", lx), ("lu", lu), ("lxx", lxx), ("luu", luu)):
            np.testing.assert_allclose(getattr(ddp, name)[k], value, rtol=1e-12, atol=1e-12, err_msg=name)
    lNx, lNxx = (np.asarray(v).ravel() for v in terminal(X[N], X_ref[N]))
    np.testing.assert_allclose(ddp.lx[N], lNx, rtol=1e-12)
    np.testing.assert_allclose(ddp.lxx[N], lNxx, rtol=1e-12)

    assert ddp.backward_pass()
    mu = ddp.mu
    assert mu == 0.3
    Vx, Vxx = ddp.lx[N], np.diag(ddp.lxx[N])
    dV = np.zeros(2)
    for k in reversed(range(N)):
        Vx, Vxx, K, d, dV1, dV2, _ = reference_backward_step(
            model, Vx, Vxx, ddp.Gx[k], ddp.Gu[k], ddp.lx[k], ddp.lu[k], ddp.lxx[k], ddp.luu[k], U[k], mu,
            ddp.settings.value_gradient)
        np.testing.assert_allclose(ddp.K[k], K, rtol=1e-6, atol=1e-8 * max(1, np.abs(K).max()), err_msg=f"K {k}")
        np.testing.assert_allclose(ddp.d[k], d, rtol=1e-6, atol=1e-8 * max(1, np.abs(d).max()), err_msg=f"d {k}")
        dV += (dV1, dV2)
    np.testing.assert_allclose(ddp.dV, dV, rtol=1e-6)


# ------------------------------------------------------------------ Armijo's test
@pytest.fixture(scope="module")
def line_search_8():
    """The line search over all 8 step sizes in one call, as a CasADi function (arguments by name)."""
    from ciddp.planner.ddp import build_functions

    model = linear_model("linear_box", 1.0)
    functions = {f.name(): f for f in build_functions(model, N_LIN, DDPSettings(first_batch=8), ranged=())}
    return model, functions


def test_armijo_rejects_a_step_that_gains_less_than_predicted(line_search_8):
    model, f = line_search_8
    w = LIN_WEIGHTS.vector(4, 2)
    x0, U, X_ref = np.array([1.0, -0.5, 0.3, 0.8]), np.zeros((N_LIN, 2)), np.zeros((N_LIN + 1, 4))
    out = f["rollout"](x0=x0, U0=U.T, X_ref=X_ref.T, w=w)
    X, J = np.asarray(out["X"]), float(out["J"])
    alphas = np.geomspace(1, 1e-3, 8)
    gamma = 0.01

    def search(d, dV1, dV2):
        res = f["line_search_8"](x0=x0, X=X, U=U.T, K=np.zeros((4, 2 * N_LIN)), d=d.T, X_ref=X_ref.T,
                                 alphas=alphas, w=w, armijo=[J, dV1, dV2, gamma])
        return np.asarray(res["step"]).ravel(), np.asarray(res["J_alphas"]).ravel(), np.asarray(res["X_new"])

    # towards the clipped LQR controls, a feasible point of lower cost of this
    # convex problem: the cost falls at every step size in (0, 1]
    A, B = linear_matrices()
    U_target = np.clip(lqr(A, B, np.diag(P_LIN), np.diag(R_LIN), np.diag(PN_LIN), x0, N_LIN)[2], -1, 1)
    d = U_target - U
    _, J_alphas, _ = search(d, -1.0, 0.0)
    reduction = J - J_alphas
    assert np.all(reduction > 0)

    # 1. predicted twice what gamma allows at every step size: no step is accepted
    dV1 = -2 * np.max(reduction / alphas) / gamma
    step, _, X_new = search(d, dV1, 0.0)
    assert step[1] == 0.0 and step[0] == J and np.array_equal(X_new, X)

    # 2. a step that raises the cost at every step size, predicted to lower it: rejected
    _, J_up, _ = search(-d, -1.0, 0.0)
    assert np.all(J_up > J)
    step, _, _ = search(-d, -1.0, 0.0)
    assert step[1] == 0.0

    # 3. predicted too much at alpha = 1 only: the largest step size that passes is chosen
    dV2 = -2 * reduction[0] / gamma  # gamma * expected(alpha) = 2 alpha^2 reduction(1)
    passes = reduction > gamma * (-(alphas ** 2) * dV2)
    assert not passes[0] and passes.any()
    step, _, _ = search(d, 0.0, dV2)
    best = alphas[np.argmax(passes)]
    assert step[1] == best and step[0] == J_alphas[np.argmax(passes)]
    assert step[2] == pytest.approx(-(best ** 2) * dV2)


# ------------------------------------------------------------------ the regularisation after a give-up
def test_a_give_up_resets_the_regularisation_for_the_next_solve():
    """Only alpha = 1 and a low reg_max: the swing-up's first full steps all
    fail, so the solve gives up; the next one starts at reg_init again."""
    from ciddp.controller.baselines import swingup_problem

    problem = swingup_problem()
    model, (weights, x0, U0, X_ref) = problem.model, problem.inputs()
    settings = DDPSettings(n_alphas=1, reg_max=1e-5)
    ddp = DDP(model, 100, settings, ranged_states=())
    linearized = []
    real_linearize = ddp.linearize
    ddp.linearize = lambda: (linearized.append(1), real_linearize())
    gave_up = ddp.solve(x0, U0, X_ref, weights)
    assert gave_up.stop_reason == StopReason.NO_DESCENT and gave_up.ok
    assert gave_up.iterations >= 2 and gave_up.alphas == [0.0] * gave_up.iterations
    assert gave_up.regularization[-1] > gave_up.regularization[0] == settings.reg_init
    assert len(linearized) == 1, "a rejected step leaves X, U as they were: no new linearisation"
    assert ddp.mu == settings.reg_init
    again = ddp.solve(x0, U0, X_ref, weights, max_iter=1)
    assert again.regularization == [settings.reg_init]


# ------------------------------------------------------------------ the public steps
def test_snapshot_and_restore_repeat_an_iteration_exactly(regularised_hopper):
    ddp, weights, x0, U0, X_ref = regularised_hopper
    ddp.reset_regularization()
    ddp.load(x0, U0, X_ref, weights)
    state = ddp.snapshot()
    assert state.mu == 0.3
    first = ddp.iterate()
    after = ddp.X.copy(), ddp.U.copy(), ddp.K.copy(), ddp.mu
    ddp.iterate()  # move on, then go back
    assert ddp.mu != state.mu
    ddp.restore(state)
    assert ddp.mu == state.mu and ddp.cost == state.cost
    assert ddp.iterate() == first and first.regularization == 0.3
    np.testing.assert_array_equal(ddp.X, after[0])
    np.testing.assert_array_equal(ddp.U, after[1])
    np.testing.assert_array_equal(ddp.K, after[2])
    assert ddp.mu == after[3]


def test_solve_is_load_then_iterate_until_a_stop(hopper_ddp):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    ddp.reset_regularization()
    result = ddp.solve(x0, U0, X_ref, weights, max_iter=30)
    ddp.reset_regularization()
    costs = [ddp.load(x0, U0, X_ref, weights)]
    steps = []
    for _ in range(30):
        steps.append(ddp.iterate())
        if steps[-1].alpha:
            costs.append(steps[-1].cost)
        if steps[-1].stop is not None:
            break
    assert result.iterations == len(steps) and result.costs == costs
    assert result.stop_reason == (steps[-1].stop or StopReason.MAX_ITER)
    assert result.alphas == [s.alpha for s in steps if s.alpha is not None]
    assert result.regularization == [s.regularization for s in steps]
    np.testing.assert_array_equal(result.U, ddp.U)


def test_stop_reasons_are_strings():
    assert StopReason.CONVERGED == "converged" and "no_descent" in set(StopReason)
    assert json.dumps({"stop": StopReason.MAX_ITER}) == '{"stop": "max_iter"}'


def test_the_impulses_belong_to_the_returned_plan(hopper_ddp, plans):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    result = plans["relaxed"]
    expected = np.array([ddp.model.impulse(result.X[k], result.U[k])[0] for k in range(ddp.N)])
    assert result.impulses.shape == (ddp.N, 1, 2) and expected[:, 0, 0].max() > 0.1  # in contact somewhere
    np.testing.assert_allclose(result.impulses, expected, rtol=1e-12, atol=1e-12)
    kept = result.impulses.copy()
    ddp.solve(x0, U0, X_ref, weights, max_iter=1)  # another solve does not change them
    np.testing.assert_array_equal(result.impulses, kept)


def impulses_along(ddp):
    """The model's hard impulses along the solver's current (X, U), [N, K, 2]."""
    return np.array([ddp.model.impulse(ddp.X[k], ddp.U[k])[0] for k in range(ddp.N)]).reshape(ddp.impulses.shape)


def test_the_impulses_follow_every_change_of_the_trajectory(hopper_ddp):
    """The solver's impulses come with the trajectory that produced them: the load's rollout (of U0
    clipped to the limits), an accepted short step, a rejected one, a restored snapshot."""
    ddp, weights, x0, U0, X_ref = hopper_ddp
    ddp.reset_regularization()
    U_wide = U0.copy()
    U_wide[-1], U_wide[-2] = ddp.model.u_max + 100.0, ddp.model.u_min - 100.0  # beyond both limits
    ddp.load(x0, U_wide, X_ref, weights)
    np.testing.assert_array_equal(ddp.U, np.clip(U_wide, ddp.model.u_min, ddp.model.u_max))
    assert (ddp.U == ddp.model.u_max).any() and (ddp.U == ddp.model.u_min).any()
    np.testing.assert_allclose(ddp.impulses, impulses_along(ddp), rtol=1e-12, atol=1e-12)
    assert ddp.impulses[:, 0, 0].max() > 0.1
    loaded = ddp.snapshot()
    ddp.linearize()
    assert ddp.backward_pass()
    # A step 50 times too long: alpha = 1 fails Armijo's test and a shorter one passes.
    ddp.d *= 50.0
    ddp.dV *= (50.0, 2500.0)
    J, alpha, _ = ddp.line_search()
    assert 0.0 < alpha < 1.0 and J < loaded.cost
    assert np.abs(ddp.impulses - loaded.impulses).max() > 1e-3
    np.testing.assert_allclose(ddp.impulses, impulses_along(ddp), rtol=1e-12, atol=1e-12)
    moved = ddp.impulses.copy()
    ddp.dV[:] = (-1e12, 0.0)  # a predicted reduction no step size gets: every one rejected, nothing changes
    assert ddp.line_search() is None
    np.testing.assert_array_equal(ddp.impulses, moved)
    ddp.restore(loaded)
    np.testing.assert_array_equal(ddp.impulses, loaded.impulses)


def test_a_fresh_solver_is_a_new_one_on_the_same_compiled_code(hopper_ddp):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    ddp.solve(x0, U0, X_ref, weights, max_iter=3)  # a used solver: its arrays and mu have moved
    fresh = ddp.fresh()
    new = DDP(ddp.model, ddp.N, ddp.settings, ranged_states=ddp.ranged_states)
    assert fresh.mu == new.mu == ddp.settings.reg_init and math.isnan(fresh.cost)
    assert fresh.compile_info["reused"] and fresh.compile_info["seconds"] == 0.0
    assert fresh.compile_info["path"] == ddp.compile_info["path"]
    a, b = fresh.solve(x0, U0, X_ref, weights, max_iter=30), new.solve(x0, U0, X_ref, weights, max_iter=30)
    assert a.costs == b.costs and a.alphas == b.alphas
    for name in ("X", "U", "K", "impulses"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # its arrays are its own: a solve with the fresh one leaves the other's where they were
    before = ddp.snapshot()
    fresh.solve(x0 + 0.01, U0, X_ref, weights, max_iter=2)
    for name in ("X", "U", "x0"):
        np.testing.assert_array_equal(getattr(ddp.snapshot(), name), getattr(before, name))


def test_a_planner_of_the_same_inputs_loads_its_library_without_building_a_graph(tmp_path, monkeypatch):
    """planner.compiled's index by inputs: a second DDP of an equal model, horizon and compile-time
    settings builds no CasADi graph (nor its model's) and solves as the first did; run-time
    settings share the entry; each compile-time input changed is a miss."""
    import ciddp.planner.ddp as ddp_module

    monkeypatch.setenv("CIDDP_CACHE_DIR", str(tmp_path))
    first = DDP(linear_model("linear_indexed", 2.0), N_LIN, ranged_states=())

    def no_graph(*args, **kwargs):
        raise AssertionError("built a graph")

    monkeypatch.setattr(ddp_module, "build_functions", no_graph)
    model = linear_model("linear_indexed", 2.0)
    second = DDP(model, N_LIN, ranged_states=())
    assert second.compile_info["by_inputs"] and not first.compile_info["by_inputs"]
    assert second.compile_info["path"] == first.compile_info["path"] and not model._symbolic
    x0, U0, X_ref = np.array([1.0, -0.5, 0.0, 0.2]), np.zeros((N_LIN, 2)), np.zeros((N_LIN + 1, 4))
    a = first.solve(x0, U0, X_ref, LIN_WEIGHTS, max_iter=5)
    b = second.solve(x0, U0, X_ref, LIN_WEIGHTS, max_iter=5)
    assert a.costs == b.costs
    np.testing.assert_array_equal(a.X, b.X)
    DDP(model.with_settings(rho=0.5), N_LIN, DDPSettings(max_iter=7, reg_init=1e-3), ranged_states=())
    changed = {"a control limit": lambda: DDP(linear_model("linear_indexed", 3.0), N_LIN, ranged_states=()),
               "dt": lambda: DDP(model.with_settings(dt=0.04), N_LIN, ranged_states=()),
               "the horizon": lambda: DDP(model, N_LIN + 1, ranged_states=()),
               "the ranged states": lambda: DDP(model, N_LIN, ranged_states=(0,)),
               "a compile-time DDP setting": lambda: DDP(model, N_LIN, DDPSettings(n_alphas=4), ranged_states=())}
    for what, build in changed.items():
        with pytest.raises(AssertionError, match="built a graph"):
            build()
            pytest.fail(f"{what} changed, and no graph was built")


def test_the_index_by_inputs_holds_across_processes(tmp_path):
    """The inputs' key is the same in a new interpreter (no hash randomisation in it): the second
    process loads the first one's library without building a graph."""
    code = ("import ciddp.controller; from ciddp.planner.robots import load; from ciddp.planner.ddp import DDP; "
            "print(DDP(load('cartpole').model(), 10).compile_info['by_inputs'])")
    env = {**os.environ, "CIDDP_CACHE_DIR": str(tmp_path)}
    env.pop("CIDDP_INTERPRETED", None)
    said = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            .stdout.split()[-1] for _ in range(2)]
    assert said == ["False", "True"]


def test_line_search_batches_cover_the_step_sizes_once_in_order():
    from ciddp.planner.ddp import line_search_batches

    assert line_search_batches(DDPSettings()) == [1, 7]
    assert line_search_batches(DDPSettings(later_batch=1)) == [1] * 8
    assert line_search_batches(DDPSettings(first_batch=2, later_batch=4)) == [2, 4, 2]
    assert line_search_batches(DDPSettings(first_batch=8, later_batch=3)) == [8]
    assert line_search_batches(DDPSettings(n_alphas=3, later_batch=5)) == [1, 2]


def test_the_impulses_are_per_contact():
    from ciddp.planner.ddp import impulse_shape

    assert impulse_shape(HOPPER.model(), 7) == (7, 1, 2)
    assert impulse_shape(load("cartpole").model(), 7) == (7, 0, 2)


def test_the_line_search_batches_give_the_same_solve():
    """alpha = 1 first, the two largest first, all eight in one call, or one or three at a time after
    alpha = 1: the same step sizes win."""
    model = load("cartpole").model(ModelSettings(dt=0.02, rho=0.0, rho_sep=0.0))
    weights = cost.CostWeights(state=(1.0, 10.0, 0.1, 0.1), control=(1e-2,), terminal=(10.0, 100.0, 1.0, 1.0))
    N = 40
    X_ref = np.tile([0.0, np.pi, 0.0, 0.0], (N + 1, 1))
    results = {}
    for first_batch, later_batch in ((1, 0), (2, 0), (8, 0), (1, 1), (1, 3)):
        ddp = DDP(model, N, DDPSettings(first_batch=first_batch, later_batch=later_batch,
                                        value_gradient="first_order"), ranged_states=())
        results[first_batch, later_batch] = ddp.solve(np.zeros(4), np.zeros((N, 1)), X_ref, weights)
    one = results[1, 0]
    assert sorted(set(one.alphas)) != [1.0] and len(set(one.alphas) - {0.0, 1.0}) >= 2, \
        "the test needs steps of several sizes shorter than 1"
    for key, other in results.items():  # other C, the same arithmetic up to the compiler's contractions
        assert other.alphas == one.alphas
        np.testing.assert_allclose(other.costs, one.costs, rtol=1e-12)
        np.testing.assert_allclose(other.U, one.U, rtol=0, atol=1e-10)


# ------------------------------------------------------------------ multiple shooting (docs/design.md, (M1)-(M6))
@pytest.fixture(scope="module")
def linear_multiple():
    return DDP(linear_model("linear_free", 1e6), N_LIN, DDPSettings(reg_init=0.0, shooting="multiple"),
               ranged_states=())


def linear_defects(x0, X, U):
    """(M1) by hand for the linear system: fbar_0 = x0 - X_0, fbar_k+1 = A X_k + B U_k - X_k+1."""
    A, B = linear_matrices()
    return np.vstack([x0 - X[0], X[:-1] @ A.T + U @ B.T - X[1:]])


def gapped_guess(seed=0):
    rng = np.random.default_rng(seed)
    return np.array([1.0, -0.5, 0.3, 0.8]), rng.normal(size=(N_LIN + 1, 4)), rng.normal(size=(N_LIN, 2))


def test_a_gapped_guess_closes_in_one_full_step_to_lqr(linear_multiple):
    A, B = linear_matrices()
    x0, X0, U0 = gapped_guess()
    K_ref, X_opt, U_opt, J_opt = lqr(A, B, np.diag(P_LIN), np.diag(R_LIN), np.diag(PN_LIN), x0, N_LIN)
    ddp = linear_multiple
    ddp.reset_regularization()
    zero_ref = np.zeros((N_LIN + 1, 4))
    J0 = ddp.load(x0, U0, zero_ref, LIN_WEIGHTS, X0)
    # the cost of the guess as it is (no rollout), and its defects
    assert J0 == pytest.approx(0.5 * sum(x @ np.diag(P_LIN) @ x + u @ np.diag(R_LIN) @ u for x, u in zip(X0, U0))
                               + 0.5 * X0[-1] @ np.diag(PN_LIN) @ X0[-1], rel=1e-12)
    np.testing.assert_allclose(ddp.gaps, linear_defects(x0, X0, U0), rtol=0, atol=1e-14)
    step = ddp.iterate()
    print(f"gapped LQR guess: cost {J0:.4f} -> {step.cost:.9f} (Riccati {J_opt:.9f}), alpha {step.alpha}, "
          f"expected {step.expected:.9f}, actual {step.actual:.9f}")
    assert step.alpha == 1.0 and ddp.gap == 0.0
    np.testing.assert_allclose(ddp.X, X_opt, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ddp.U, U_opt, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ddp.K, K_ref, rtol=0, atol=1e-9)
    assert step.cost == pytest.approx(J_opt, rel=1e-11)
    assert np.abs(linear_defects(x0, ddp.X, ddp.U)).max() < 1e-13   # feasible: a rollout
    assert step.expected == pytest.approx(step.actual, rel=1e-9)    # (M6) is exact here


@pytest.mark.parametrize("alpha", [0.5, 0.125])
def test_a_partial_step_shrinks_every_gap_by_one_minus_alpha(linear_multiple, alpha):
    x0, X0, U0 = gapped_guess(1)
    ddp = linear_multiple
    ddp.reset_regularization()
    saved = ddp.alphas.copy()
    try:
        ddp.alphas[:] = alpha  # bound to the compiled line search: every trial is this step size
        ddp.load(x0, U0, np.zeros((N_LIN + 1, 4)), LIN_WEIGHTS, X0)
        before = ddp.gaps.copy()
        step = ddp.iterate()
    finally:
        ddp.alphas[:] = saved
    assert step.alpha == alpha
    # the true defects of the new (X, U), by hand, and the ones the solver keeps
    after = linear_defects(x0, ddp.X, ddp.U)
    np.testing.assert_allclose(after, (1 - alpha) * before, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ddp.gaps, after, rtol=0, atol=1e-12)
    # linear dynamics, quadratic cost: the model (M6) is the cost change at any step size,
    # its trial term c(alpha) included (without it the two differ by several percent here)
    print(f"alpha {alpha}: expected {step.expected:.9f}, actual {step.actual:.9f}, "
          f"max gap {np.abs(before).max():.3f} -> {ddp.gap:.3f}")
    assert step.expected == pytest.approx(step.actual, rel=1e-9)


def test_the_setting_needs_multiple_shooting_for_a_state_guess(linear_unlimited):
    x0, X0, U0 = gapped_guess()
    with pytest.raises(ValueError, match='shooting = "multiple"'):
        linear_unlimited.load(x0, U0, np.zeros((N_LIN + 1, 4)), LIN_WEIGHTS, X0)


def test_bad_shooting_values_give_one_line():
    from ciddp.controller.scenario import ScenarioError, load_scenario

    for bad, says in (('"both"', "'single', 'multiple'"), ('"Single"', "'single', 'multiple'"),
                      ("1", "expected a string")):
        with pytest.raises(ScenarioError) as info:
            load_scenario("hop_in_place", overrides=[f"ddp.shooting={bad}"])
        message = str(info.value)
        print(message)
        assert "\n" not in message and "ddp.shooting" in message and says in message


@pytest.fixture(scope="module")
def hopper_multiple(hopper_ddp):
    _, weights, x0, U0, X_ref = hopper_ddp
    model = hopper_ddp[0].model
    ddp = DDP(model, HOPPER_N, dataclasses.replace(HOPPER_SETTINGS, shooting="multiple"),
              ranged_states=cost.bounded_states(weights, 8))
    return ddp, weights, x0, U0, X_ref


def test_without_gaps_the_gapped_functions_are_single_shooting(hopper_ddp, hopper_multiple):
    """Forced onto the gapped backward pass and line search with every defect zero,
    an iteration is the single-shooting one (the hopper, contact and limits included)."""
    single, weights, x0, U0, X_ref = hopper_ddp
    multi = hopper_multiple[0]
    for ddp in (single, multi):
        ddp.reset_regularization()
        ddp.load(x0, U0, X_ref, weights)
    for _ in range(3):
        multi.gaps[:] = 0.0
        multi._gapped = True   # what a load with a zero-defect X0 would do
        a, b = single.iterate(), multi.iterate()
        assert b.alpha == a.alpha and a.alpha > 0
        assert b.expected == pytest.approx(a.expected, rel=1e-9)
        assert b.cost == pytest.approx(a.cost, rel=1e-12)
        np.testing.assert_allclose(multi.X, single.X, rtol=0, atol=1e-10)
        np.testing.assert_allclose(multi.U, single.U, rtol=0, atol=1e-9 * np.abs(single.U).max())
        np.testing.assert_allclose(multi.K, single.K, rtol=1e-8, atol=1e-8 * np.abs(single.K).max())


def test_the_impulses_of_a_gapped_guess_and_its_steps(hopper_multiple):
    """Multiple shooting: the impulses along a state guess that breaks the dynamics (the defects
    function's), then along each accepted gapped step (the gapped line search's)."""
    ddp, weights, x0, U0, X_ref = hopper_multiple
    ddp.reset_regularization()
    X_guess = np.tile(x0, (ddp.N + 1, 1))
    X_guess[:, 1] -= np.linspace(0.0, 0.01, ddp.N + 1)  # pressed into the ground: in contact, with defects
    ddp.load(x0, U0, X_ref, weights, X0=X_guess)
    assert ddp.gap > 1e-4
    np.testing.assert_allclose(ddp.impulses, impulses_along(ddp), rtol=1e-12, atol=1e-12)
    assert ddp.impulses[:, 0, 0].max() > 0.1
    for _ in range(2):
        gapped = ddp.gap > 0
        step = ddp.iterate()
        assert step.alpha and gapped
        np.testing.assert_allclose(ddp.impulses, impulses_along(ddp), rtol=1e-12, atol=1e-12)


def test_multiple_shooting_from_a_rollout_is_single_shooting(hopper_ddp, hopper_multiple):
    """No state guess: the iterates are rollouts and the solver takes the very same compiled path."""
    single, weights, x0, U0, X_ref = hopper_ddp
    multi = hopper_multiple[0]
    results = []
    for ddp in (single, multi):
        ddp.reset_regularization()
        results.append(ddp.solve(x0, U0, X_ref, weights, max_iter=20))
    a, b = results
    assert b.costs == a.costs and b.alphas == a.alphas and b.gap == 0.0
    np.testing.assert_array_equal(b.U, a.U)


def test_the_expected_change_is_the_cost_change_to_second_order():
    """A smooth nonlinear problem (the cart-pole, no contact): a plan's states
    displaced by eps (defects O(eps)), one step of size 1/2. The model (M6)
    misses only second-order terms: the error falls 100-fold per 10-fold eps."""
    N = 40
    model = load("cartpole").model(ModelSettings(dt=CARTPOLE_DT, rho=0.0, rho_sep=0.0))
    ddp = DDP(model, N, DDPSettings(reg_init=0.0, shooting="multiple"), ranged_states=())
    X_ref = np.tile([0.0, np.pi, 0.0, 0.0], (N + 1, 1))
    x0 = np.array([0.0, np.pi - 0.2, 0.0, 0.0])  # balancing near upright: the controls stay inside the limits
    plan = ddp.solve(x0, np.zeros((N, 1)), X_ref, CARTPOLE_WEIGHTS, max_iter=50)
    assert plan.ok and plan.gap == 0.0 and np.abs(plan.U).max() < 29  # smooth: no control at its limit
    direction = np.random.default_rng(0).normal(size=(N + 1, 4))
    ddp.alphas[:] = 0.5
    errors = []
    for eps in (1e-2, 1e-3, 1e-4):
        ddp.reset_regularization()
        ddp.load(x0, plan.U, X_ref, CARTPOLE_WEIGHTS, plan.X + eps * direction)
        step = ddp.iterate()
        assert step.alpha == 0.5
        errors.append(abs(step.expected - step.actual))
        print(f"eps {eps:.0e}: expected {step.expected:.6e}, actual {step.actual:.6e}, error {errors[-1]:.2e}")
    assert errors[1] < 0.03 * errors[0] and errors[2] < 0.03 * errors[1]


# ------------------------------------------------------------------ convergence only at the schedule's floor
@pytest.mark.parametrize("reg_init", [1e6, 1e8])
def test_a_solve_from_a_large_regularisation_converges_only_once_mu_is_back_at_its_floor(reg_init):
    """At a large mu the predicted reduction is small because mu is: that is no convergence (docs/design.md,
    "Stop when ..."). A stop test that let it be (mu > reg_max for mu > reg_min) stopped the swing-up's
    start-up problem after 1 iteration at reg_init = 1e8, cost 5428 instead of 2121."""
    import dataclasses

    from ciddp.controller.bench import startup_problem
    p = startup_problem("cartpole_swingup")
    reference = DDP(p.model, p.N, p.settings, ranged_states=()).solve(p.x0, p.U0, p.X_ref, p.weights)
    settings = dataclasses.replace(p.settings, reg_init=reg_init)
    result = DDP(p.model, p.N, settings, ranged_states=()).solve(p.x0, p.U0, p.X_ref, p.weights)
    assert reference.stop_reason == result.stop_reason == StopReason.CONVERGED
    assert result.regularization[0] == reg_init and result.regularization[-1] <= settings.reg_min
    assert result.iterations > 10
    assert result.cost == pytest.approx(reference.cost, rel=1e-6)


# ----------------------------------------------------------------------------- the pitch-rate term
@functools.lru_cache(maxsize=None)  # the tests below ask for some sources more than once
def _hot_path_source(scenario_name: str, *overrides: str, N: int = 3) -> str:
    """The generated C of the planner controller.experiment builds for a scenario (horizon N)."""
    from ciddp.controller.experiment import height_shaping, pitch_rate_state
    from ciddp.controller.scenario import load_scenario
    from ciddp.planner import compiled
    from ciddp.planner.ddp import build_functions

    s = load_scenario(scenario_name, overrides=list(overrides))
    model = s.robot_spec.model(s.model)
    functions = build_functions(model, N, s.ddp, cost.bounded_states(s.cost, model.nx), pitch_rate_state(s),
                                height_shaping(s))
    return compiled.generate_source(functions, "probe")


def test_without_the_pitch_rate_term_the_generated_code_is_the_plain_cost():
    """A weight of 0 (the default) builds exactly the code of a cost without the term (planner.cost):
    the same C, byte for byte, as the build call without the rocking argument; with a weight the
    term is in it and the parameter vector has its two entries more."""
    from ciddp.controller.experiment import pitch_rate_state
    from ciddp.controller.scenario import load_scenario
    from ciddp.planner import compiled
    from ciddp.planner.ddp import build_functions

    s = load_scenario("quadruped_stand")
    assert not s.cost.rocking and pitch_rate_state(s) is None
    model = s.robot_spec.model(s.model)
    plain = compiled.generate_source(build_functions(model, 3, s.ddp, cost.bounded_states(s.cost, model.nx)),
                                     "probe")
    assert _hot_path_source("quadruped_stand") == plain
    assert _hot_path_source("quadruped_stand", "cost.pitch_rate_weight=0.0", "cost.pitch_rate_target=9.0") == plain
    rocking = _hot_path_source("quadruped_stand", "cost.pitch_rate_weight=8.0")
    assert rocking != plain
    on = load_scenario("quadruped_stand", overrides=["cost.pitch_rate_weight=8.0"])
    assert pitch_rate_state(on) == on.robot_spec.nq + on.robot_spec.joint_index("pitch")
    n = cost.parameter_count(model.nx, model.nu)
    assert len(on.cost.vector(model.nx, model.nu, rocking=True)) == n + 2


def test_the_pitch_rate_term_needs_a_pitch_joint_and_a_planner_built_for_it():
    from ciddp.controller.scenario import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match="pitch_rate_weight.*pitch joint"):
        load_scenario("hop_in_place", overrides=["cost.pitch_rate_weight=1.0"])
    robot = load("quadruped")
    model = robot.model(ModelSettings(dt=0.01))
    with pytest.raises(ValueError, match="pitch_rate_state"):
        DDP(model, 3, pitch_rate_state=0)  # a position index, not a velocity


# ----------------------------------------------------------------------------- the height terms
def test_without_the_height_terms_the_generated_code_is_the_plain_cost():
    """No contacts named (the default): exactly the plain cost's C; each term's contacts named put
    it in the code, and its weights do not change the code (planner.cost (H1), (H4), (H6), (H7), (H9))."""
    plain = _hot_path_source("quadruped_stand")
    pairs = ('cost.height_pairs=[["front", "hind"]]', "cost.height_pair_weights=[0.0]")
    assert _hot_path_source("quadruped_stand", *pairs) != plain
    assert _hot_path_source("quadruped_stand", *pairs) == _hot_path_source("quadruped_stand", pairs[0],
                                                                          "cost.height_pair_weights=[5.0]")
    assert _hot_path_source("quadruped_stand", 'cost.clearance_contacts=["front"]') != plain
    assert _hot_path_source("quadruped_stand", 'cost.support_groups=[["front"], ["hind"]]') != plain
    placed = _hot_path_source("quadruped_stand", 'cost.placement_contacts=["front", "hind"]')
    assert placed != plain and placed == _hot_path_source("quadruped_stand", 'cost.placement_contacts=["front", "hind"]',
                                                          "cost.placement_weight=7.0")
    assert _hot_path_source("quadruped_stand", 'cost.slip_contacts=["front"]') != plain


def test_the_height_terms_at_zero_weight_plan_as_the_plain_cost_and_at_a_weight_do_their_job():
    """Built with both terms, weights 0: the plain planner's plan. With the pair weight, the two
    feet's heights closer over the plan; with the clearance weight, the feet higher."""
    from ciddp.controller.experiment import height_shaping
    from ciddp.controller.scenario import load_scenario

    on = ['cost.height_pairs=[["front", "hind"]]', "cost.height_pair_weights=[0.0]",
          'cost.clearance_contacts=["front", "hind"]']
    s = load_scenario("quadruped_stand")
    shaped = load_scenario("quadruped_stand", overrides=on)
    shaping = height_shaping(shaped)
    assert shaping == cost.HeightShaping(pairs=((0, 1),), clearance=(0, 1))
    model = s.robot_spec.model(s.model)
    N = 12
    plain_ddp = DDP(model, N, s.ddp, cost.bounded_states(s.cost, model.nx))
    shaped_ddp = DDP(model, N, s.ddp, cost.bounded_states(s.cost, model.nx), height_shaping=shaping)
    x0 = np.array(s.initial_state, float)
    x0[model.nq + 2] = 2.0   # pitching: the plan must act, and the feet move
    X_ref = np.tile(np.array(s.reference.target, float), (N + 1, 1))
    U0 = np.tile(model.nominal_control(), (N, 1))
    zero = shaped.cost
    a = plain_ddp.solve(x0, U0, X_ref, s.cost, max_iter=15)
    b = shaped_ddp.solve(x0, U0, X_ref, zero, max_iter=15)
    np.testing.assert_allclose(b.X, a.X, rtol=0, atol=1e-12)

    heights = ca.Function("phi", [model.system.q], [model.system.contact.phi])

    def foot_heights(X):
        return np.array([np.asarray(heights(x[:model.nq])).ravel() for x in X])

    paired = shaped_ddp.solve(x0, U0, X_ref, dataclasses.replace(zero, height_pair_weights=(1e5,)), max_iter=15)
    lifted = shaped_ddp.solve(x0, U0, X_ref, dataclasses.replace(zero, clearance_weight=1e4,
                                                                   clearance_target=0.05), max_iter=15)
    gap = lambda X: np.abs(np.diff(foot_heights(X), axis=1)).sum()  # noqa: E731
    assert gap(paired.X) < 0.5 * gap(a.X)
    assert foot_heights(lifted.X).sum() > foot_heights(a.X).sum() + 0.01


# ------------------------------------------------------------------ the open questions' options (docs/studies.md)
def test_rho_schedule_divides_rho_after_each_accepted_step_down_to_its_floor(hopper_ddp):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    scheduled = ddp.fresh(None, dataclasses.replace(ddp.settings, rho_schedule_factor=4.0, rho_schedule_floor=1e-3))
    seen = []
    linearize = scheduled._linearize
    scheduled._linearize = lambda: (seen.append(tuple(scheduled.rho)), linearize())
    result = scheduled.solve(x0, U0, X_ref, weights, max_iter=8)
    accepted = sum(1 for a in result.alphas if a > 0)
    assert accepted >= 3 and len(seen) >= 3
    # The j-th linearize after j accepted steps sees (0.1, 0.01) / 4^j, each floored at 1e-3.
    # (A rejected step does not linearize again: X, U did not move.)
    expected = [(max(0.1 / 4 ** j, 1e-3), max(0.01 / 4 ** j, 1e-3)) for j in range(len(seen))]
    np.testing.assert_allclose(seen, expected, rtol=1e-12)
    assert tuple(scheduled.rho) == (0.1, 0.01) and scheduled.model.rho == 0.1  # restored for the next solve
    # Off (factor 1): rho stays where it is, and the schedule changed the iterates.
    fixed = ddp.fresh().solve(x0, U0, X_ref, weights, max_iter=8)
    assert fixed.costs[:2] == result.costs[:2] and fixed.costs[2:] != result.costs[2:]


def test_explicit_knots_take_the_hard_gradient_there_and_the_relaxed_beyond(hopper_ddp, plans):
    ddp, weights, x0, _, X_ref = hopper_ddp
    U = plans["relaxed"].U
    solver = ddp.fresh()
    hard = _solver_jacobians(solver.fresh(dataclasses.replace(ddp.model.settings, rho=0.0, rho_sep=0.0)),
                             x0, U, X_ref, weights)
    relaxed = _solver_jacobians(solver, x0, U, X_ref, weights)
    differs = [k for k in range(ddp.N) if not np.allclose(hard[0][k], relaxed[0][k])]
    assert len(differs) >= 5 and min(differs) < 10, "the plan has knots in contact, where rho matters"
    solver.set_explicit_knots(10)
    mixed = _solver_jacobians(solver, x0, U, X_ref, weights)
    for i in range(2):
        np.testing.assert_array_equal(mixed[i][:10], hard[i][:10])
        np.testing.assert_array_equal(mixed[i][10:], relaxed[i][10:])
    assert tuple(solver.rho) == (0.1, 0.01)
    with pytest.raises(ValueError, match="explicit_knots"):
        solver.set_explicit_knots(ddp.N + 1)


@pytest.mark.parametrize("on", ["accepted", "iteration", "rejected"])
def test_rho_schedule_on_every_iteration_tightens_after_a_rejected_step_too(hopper_ddp, on):
    ddp, weights, x0, U0, X_ref = hopper_ddp
    settings = dataclasses.replace(ddp.settings, rho_schedule_factor=2.0, rho_schedule_floor=1e-4, rho_schedule_on=on)
    scheduled = ddp.fresh(None, settings)
    seen, searches = [], []
    linearize, line_search = scheduled._linearize, scheduled.line_search
    scheduled._linearize = lambda: (seen.append(tuple(scheduled.rho)), linearize())
    # The second line search is rejected (as when alpha -> 0 stalls): X, U do not move.
    scheduled.line_search = lambda: (searches.append(1), None if len(searches) == 2 else line_search())[1]
    result = scheduled.solve(x0, U0, X_ref, weights, max_iter=4)
    assert result.alphas[1] == 0.0 and result.alphas[0] > 0 and result.alphas[2] > 0
    if on == "iteration":   # every line search, the rejected one too, halves rho; each is linearized anew
        assert len(seen) == 4
        np.testing.assert_allclose(seen, [(0.1 / 2 ** j, 0.01 / 2 ** j) for j in range(4)])
    elif on == "accepted":  # the rejected iteration neither halves rho nor linearizes again
        assert len(seen) == 3
        np.testing.assert_allclose(seen, [(0.1 / 2 ** j, 0.01 / 2 ** j) for j in (0, 1, 2)])
    else:                   # only the rejection halves rho (and linearizes anew, at the same X, U)
        assert len(seen) == 4
        np.testing.assert_allclose(seen, [(0.1, 0.01), (0.1, 0.01), (0.05, 0.005), (0.05, 0.005)])
