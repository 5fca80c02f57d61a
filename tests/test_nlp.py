"""Another solver on exactly the same model: IPOPT (casadi.nlpsol) against DDP.

The Model's CasADi step function and the cost's symbolic stage terms define a
multiple-shooting NLP; its optimum must be the optimum DDP converges to. This
checks the DDP (backward pass, box QP, line search) end to end against an
independent, general-purpose solver.
"""

import casadi as ca
import numpy as np
import pytest

from planner import cartpole, cost
from planner.ddp import DDP, DDPSettings

N = 40
WEIGHTS = cost.CostWeights(state=(1.0, 10.0, 0.1, 0.1), control=(1e-2,), terminal=(10.0, 100.0, 1.0, 1.0))


def ipopt_solution(model, x0, X_ref, weights, U_guess):
    nx, nu = model.nx, model.nu
    w = weights.vector(nx, nu)
    xs, us, xr = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("xr", nx)
    stage = ca.Function("stage", [xs, us, xr], [cost.stage(xs, us, xr, w, nx, nu)[0]])
    terminal = ca.Function("terminal", [xs, xr], [cost.terminal(xs, xr, w, nx, nu)[0]])

    X, U = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N)
    J = sum(stage(X[:, k], U[:, k], X_ref[k]) for k in range(N)) + terminal(X[:, N], X_ref[N])
    g = [X[:, 0] - x0] + [X[:, k + 1] - model.step_function(X[:, k], U[:, k]) for k in range(N)]
    z = ca.veccat(X, U)
    solver = ca.nlpsol("ipopt", "ipopt", {"x": z, "f": J, "g": ca.vertcat(*g)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12})
    lbz = np.concatenate([np.full(nx * (N + 1), -np.inf), np.tile(model.u_min, N)])
    ubz = np.concatenate([np.full(nx * (N + 1), np.inf), np.tile(model.u_max, N)])
    guess = np.concatenate([model.rollout(x0, U_guess).ravel(), U_guess.ravel()])
    sol = solver(x0=guess, lbx=lbz, ubx=ubz, lbg=0, ubg=0)
    assert solver.stats()["success"], solver.stats()["return_status"]
    U_opt = np.asarray(sol["x"][nx * (N + 1):]).reshape(N, nu)
    return float(sol["f"]), U_opt


@pytest.mark.parametrize("limit", [30.0, 2.0])  # 2 N: the box constraints are active
def test_ddp_reaches_the_ipopt_optimum_on_the_same_model(limit):
    params = cartpole.CartPoleParams(force_max=limit)
    model = cartpole.make_model(params, dt=0.02)
    ddp = DDP(model, N, DDPSettings(max_iter=500, tolerance=1e-12))
    x0 = np.array([0.0, 0.6, 0.0, 0.0])
    X_ref = np.zeros((N + 1, 4))
    U0 = np.zeros((N, 1))
    result = ddp.solve(x0, U0, X_ref, WEIGHTS)
    J_ipopt, U_ipopt = ipopt_solution(model, x0, X_ref, WEIGHTS, U0)
    assert result.cost == pytest.approx(J_ipopt, rel=1e-7)
    assert np.allclose(result.U, U_ipopt, atol=1e-4)
    if limit == 2.0:
        assert np.isclose(np.abs(result.U).max(), 2.0), "the limit must be active for this case to test it"
