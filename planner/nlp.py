"""DDP's optimal control problem as a general NLP, solved by IPOPT (casadi.nlpsol).

Multiple shooting: the decision variables are X[N+1, nx] and U[N, nu], the
constraints x_0 = x0 and x_{k+1} = step(x_k, u_k) with the Model's own step
function, the bounds u_min <= u <= u_max; the objective is the cost module's
stage and terminal terms. So IPOPT and DDP solve exactly the same problem:
an independent check of DDP's optimum and a baseline for its speed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ciddp.planner import cost
from ciddp.planner.model import Model

# IPOPT's own default ``tol`` (its scaled NLP error): the baseline runs IPOPT as shipped.
IPOPT_TOLERANCE = 1e-8


@dataclass(frozen=True)
class NLPResult:
    """IPOPT's answer: X[N+1, nx], U[N, nu], the cost, and how it went."""

    X: np.ndarray
    U: np.ndarray
    cost: float
    success: bool
    status: str          # IPOPT's return status
    iterations: int
    solve_s: float       # wall time of the nlpsol call


class MultipleShooting:
    """The NLP for one model, horizon N and set of soft-ranged states, built once.

    x0, X_ref and the weights are parameters of the NLP, so ``solve`` can be
    called again without rebuilding it (as DDP's are runtime inputs).
    """

    def __init__(self, model: Model, N: int, ranged=None, tolerance: float = IPOPT_TOLERANCE):
        """tolerance: IPOPT's ``tol`` (default IPOPT_TOLERANCE, its own); ranged as for DDP (None: all states)."""
        self.model, self.N = model, N
        nx, nu = model.nx, model.nu
        n_w = cost.parameter_count(nx, nu)
        xs, us, xr, ws = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("x_ref", nx), ca.SX.sym("w", n_w)
        stage = ca.Function("stage", [xs, us, xr, ws], [cost.stage(xs, us, xr, ws, nx, nu, ranged)[0]])
        terminal = ca.Function("terminal", [xs, xr, ws], [cost.terminal(xs, xr, ws, nx, nu, ranged)[0]])

        X, U = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N)
        x0, X_ref, w = ca.MX.sym("x0", nx), ca.MX.sym("X_ref", nx, N + 1), ca.MX.sym("w", n_w)
        J = sum(stage(X[:, k], U[:, k], X_ref[:, k], w) for k in range(N)) + terminal(X[:, N], X_ref[:, N], w)
        g = [X[:, 0] - x0] + [X[:, k + 1] - model.step_function(X[:, k], U[:, k]) for k in range(N)]
        options = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": tolerance}
        self._solver = ca.nlpsol("ipopt", "ipopt", {"x": ca.veccat(X, U), "f": J, "g": ca.vertcat(*g),
                                                    "p": ca.veccat(x0, X_ref, w)}, options)
        self._lbz = np.concatenate([np.full(nx * (N + 1), -np.inf), np.tile(model.u_min, N)])
        self._ubz = np.concatenate([np.full(nx * (N + 1), np.inf), np.tile(model.u_max, N)])

    def solve(self, x0, X_ref, weights, U_guess) -> NLPResult:
        """From the rollout of U_guess[N, nu] (X_ref[N+1, nx], weights: CostWeights or vector)."""
        nx, nu, N = self.model.nx, self.model.nu, self.N
        w = weights if isinstance(weights, np.ndarray) else weights.vector(nx, nu)
        U_guess = np.clip(U_guess, self.model.u_min, self.model.u_max)
        guess = np.concatenate([self.model.rollout(x0, U_guess).ravel(), U_guess.ravel()])
        p = np.concatenate([np.asarray(x0, float), np.asarray(X_ref, float).ravel(), w])
        start = time.perf_counter()
        sol = self._solver(x0=guess, p=p, lbx=self._lbz, ubx=self._ubz, lbg=0, ubg=0)
        seconds = time.perf_counter() - start
        stats = self._solver.stats()
        z = np.asarray(sol["x"]).ravel()
        return NLPResult(z[:nx * (N + 1)].reshape(N + 1, nx), z[nx * (N + 1):].reshape(N, nu), float(sol["f"]),
                         bool(stats["success"]), str(stats["return_status"]), int(stats["iter_count"]), seconds)
