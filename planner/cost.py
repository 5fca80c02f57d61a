"""Quadratic tracking cost with soft state ranges.

Stage cost  l(x, u) = 1/2 (x - x_ref)^T P (x - x_ref) + 1/2 u^T R u + pen(x)
terminal    l_N(x)  = 1/2 (x - x_ref)^T P_N (x - x_ref) + pen(x)
with diagonal P, R, P_N and the soft range penalty
pen(x) = w/2 * sum_i (max(0, x_i - hi_i)^2 + max(0, lo_i - x_i)^2),
which keeps states (a joint angle, a leg length) inside a range
without a hard constraint. The weights are runtime inputs of the compiled
functions: changing them never recompiles.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ciddp.planner.settings import check as check_settings
from ciddp.planner.settings import length_of, run_time

# Bounds beyond this are "no bound"; kept finite so 0 * bound is never NaN.
NO_BOUND = 1e9


def _ranged(weights: "CostWeights") -> tuple[int, ...]:
    """The compiled part of the soft bounds: the states that have one (bounded_states)."""
    return bounded_states(weights, len(weights.state))


@dataclass(frozen=True)
class CostWeights:
    """Diagonal weights and soft state ranges. Scenario table: [cost].

    Every value is run-time (the "w" argument of the compiled functions); which states have a
    soft bound is compiled (the penalty's code covers those states only)."""

    # run-time: diag(P)
    state: tuple[float, ...] = run_time(rule=">= 0", length="nx")
    # run-time: diag(R): positive definite
    control: tuple[float, ...] = run_time(rule="> 0", length="nu")
    # run-time: diag(P_N); None: as state
    terminal: tuple[float, ...] | None = run_time(None, ">= 0", length="nx")
    # run-time values, soft bounds (None: none); compiled part: which states are bounded
    state_lower: tuple[float, ...] | None = run_time(None, finite=False, length="nx", compiled=_ranged)
    # run-time values; compiled part: which states are bounded
    state_upper: tuple[float, ...] | None = run_time(None, finite=False, length="nx", compiled=_ranged)
    # run-time: w of the soft range penalty
    range_weight: float = run_time(1000.0, ">= 0")

    def check(self, nx: int, nu: int) -> None:
        """Raise ValueError naming the field when a length or a rule is broken."""
        lengths = {"nx": nx, "nu": nu}
        for f in dataclasses.fields(self):
            value, n = getattr(self, f.name), lengths.get(length_of(f))
            if value is not None and n is not None and len(value) != n:
                raise ValueError(f"cost.{f.name}: must have {n} entries, got {len(value)}")
        check_settings(self, "cost")

    def vector(self, nx: int, nu: int) -> np.ndarray:
        """The flat parameter vector the compiled functions take: [P, R, P_N, lo, hi, w]."""
        self.check(nx, nu)
        lo = np.full(nx, -NO_BOUND) if self.state_lower is None else np.clip(self.state_lower, -NO_BOUND, NO_BOUND)
        hi = np.full(nx, NO_BOUND) if self.state_upper is None else np.clip(self.state_upper, -NO_BOUND, NO_BOUND)
        terminal = self.state if self.terminal is None else self.terminal
        return np.concatenate([self.state, self.control, terminal, lo, hi, [self.range_weight]]).astype(float)


def parameter_count(nx: int, nu: int) -> int:
    return 4 * nx + nu + 1


def split(w, nx: int, nu: int):
    """Symbolic (P, R, P_N, lo, hi, weight) from the flat parameter vector."""
    P, R = w[0:nx], w[nx:nx + nu]
    PN = w[nx + nu:2 * nx + nu]
    lo, hi = w[2 * nx + nu:3 * nx + nu], w[3 * nx + nu:4 * nx + nu]
    return P, R, PN, lo, hi, w[4 * nx + nu]


def bounded_states(weights: CostWeights, nx: int) -> tuple[int, ...]:
    """Indices of the states that have a finite soft bound in these weights."""
    lo = weights.state_lower or (-np.inf,) * nx
    hi = weights.state_upper or (np.inf,) * nx
    return tuple(i for i in range(nx) if -NO_BOUND < lo[i] or hi[i] < NO_BOUND)


def _range_penalty(x, lo, hi, weight, ranged):
    """Value, gradient and (diagonal) Hessian of the soft range penalty.

    Only the states in `ranged` are penalised: fixing that set when the
    functions are built keeps unbounded states out of the generated code.
    """
    nx = x.numel()
    grad, hess = ca.SX.zeros(nx), ca.SX.zeros(nx)
    value = 0
    for i in ranged:
        over, under = ca.fmax(x[i] - hi[i], 0), ca.fmax(lo[i] - x[i], 0)
        value += 0.5 * weight * (over * over + under * under)
        grad[i] = weight * (over - under)
        hess[i] = weight * ((x[i] > hi[i]) + (x[i] < lo[i]))
    return value, grad, hess


def stage(x, u, x_ref, w, nx: int, nu: int, ranged=None):
    """(l, l_x, l_u, diag l_xx, diag l_uu) of the stage cost, as SX.

    ranged: the state indices the soft range penalty may act on (None: all).
    """
    P, R, _, lo, hi, weight = split(w, nx, nu)
    e = x - x_ref
    pen, pen_x, pen_xx = _range_penalty(x, lo, hi, weight, range(nx) if ranged is None else ranged)
    value = 0.5 * ca.dot(P * e, e) + 0.5 * ca.dot(R * u, u) + pen
    return value, P * e + pen_x, R * u, P + pen_xx, R


def terminal(x, x_ref, w, nx: int, nu: int, ranged=None):
    """(l_N, l_N x, diag l_N xx) of the terminal cost, as SX."""
    _, _, PN, lo, hi, weight = split(w, nx, nu)
    e = x - x_ref
    pen, pen_x, pen_xx = _range_penalty(x, lo, hi, weight, range(nx) if ranged is None else ranged)
    return 0.5 * ca.dot(PN * e, e) + pen, PN * e + pen_x, PN + pen_xx
