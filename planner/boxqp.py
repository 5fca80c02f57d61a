"""Projected-Newton box QP (Tassa, Mansard, Todorov, ICRA 2014).

    minimise 1/2 x^T H x + g^T x   subject to   lo <= x <= hi

Each iteration: the clamped set is the bound-active coordinates whose gradient
pushes outwards; a Newton step on the free coordinates (Cholesky of H_ff);
a projected line search with Armijo's test. The symbolic version
unrolls a fixed number of iterations (a converged iterate stays put) so the
whole QP becomes straight-line C in the compiled backward pass. Unrolled,
the line search must be short, so it tries three candidates (see
projected_newton_sx):
a Newton step that holds on their bound the coordinates Newton's direction
would leave, and two safeguards (the step to the first bound along the
Newton ray, the exact projected steepest-descent step) that make every
iteration descend. With them 3 iterations solve 3000 random 2-D problems
(condition numbers up to 1e8) exactly, and 92 % of 1000 such 4-D ones (99 %
with 6 iterations; the rest feasible and no worse than the warm start):
tests/test_boxqp.py holds these against solve_by_enumeration. No worse
than the warm start is not no worse than 0: of such random 4-D problems
whose box holds 0 (as DDP's do) about 4 % end above 0, where DDP would read
a predicted increase as convergence. None did in 480 of the quadruped's own
problems; starting from the better of the warm start and 0 would rule it
out (it changes the quadruped's generated C, so every quadruped figure). Boxes of
one or two controls never reach this solver by default (below).

Boxes of at most ENUMERATION_MAX coordinates (one or two controls) are
solved exactly instead, by enumerating every active set: straight-line code
about a third as long as the unrolled iterations (see enumerated_sx).

solve_sx returns (x, free, pd, L): the solution, the free mask of the final
iterate (1 = free, 0 = clamped), whether H restricted to the free set is
positive definite (if not, DDP must raise its regularisation) and the
Cholesky factor of the masked Hessian.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

ARMIJO = 0.1            # sufficient-decrease fraction of the QP line search
# A Cholesky pivot below this is "not positive definite" (and is floored to it before its square
# root). Q~_uu's entries are O(1e-3 .. 1e3) in the scenarios' units, so a pivot of 1e-12 is
# numerically singular, beyond which the step would be meaningless.
PD_FLOOR = 1e-12
# A control within this of a bound counts as on it (N m or N): projected Newton's steps land
# on a bound only to round-off, and a variable a rounding error inside its bound must be
# clamped, or the iteration stalls there. Far below any control resolution (1e-10 N m).
BOUND_TOLERANCE = 1e-10
# solve_by_enumeration (the numpy reference): a KKT point outside its bounds by at most this
# is feasible (round-off of the free block's solve; clipped to the bounds afterwards).
REFERENCE_FEASIBILITY = 1e-12
# Up to this size the QP is solved by enumerating its 3^n active sets: for
# n = 2 (9 sets) about a third of the instructions of three unrolled
# iterations; at n = 4 the 81 sets cost twice as many as the iterations.
ENUMERATION_MAX = 2


def _free_mask(x, grad, lo, hi):
    # A step to a bound can stop a rounding error short of it: within
    # BOUND_TOLERANCE counts as on the bound, or the iteration stalls there.
    at_lo = ca.logic_and(x <= lo + BOUND_TOLERANCE, grad > 0)
    at_hi = ca.logic_and(x >= hi - BOUND_TOLERANCE, grad < 0)
    return 1 - ca.logic_or(at_lo, at_hi)


def masked_hessian(H, free):
    """H on the free coordinates, identity on the clamped ones (so it stays invertible)."""
    n = H.shape[0]
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(n):
            out[i, j] = free[i] * free[j] * H[i, j] + (1 - free[i]) * (i == j)
    return out


def cholesky(H):
    """Symbolic Cholesky H = L L^T of a small matrix; returns (L, positive definite flag)."""
    n = H.shape[0]
    L = ca.SX.zeros(n, n)
    pd = 1
    for j in range(n):
        pivot = H[j, j] - sum(L[j, k] ** 2 for k in range(j))
        pd = pd * (pivot > PD_FLOOR)
        L[j, j] = ca.sqrt(ca.fmax(pivot, PD_FLOOR))
        for i in range(j + 1, n):
            L[i, j] = (H[i, j] - sum(L[i, k] * L[j, k] for k in range(j))) / L[j, j]
    return L, pd


def cholesky_solve(L, B):
    """Solve L L^T X = B by forward and back substitution (B: n x m)."""
    n, m = B.shape
    Y = ca.SX.zeros(n, m)
    for i in range(n):
        Y[i, :] = (B[i, :] - sum(L[i, k] * Y[k, :] for k in range(i))) / L[i, i]
    X = ca.SX.zeros(n, m)
    for i in reversed(range(n)):
        X[i, :] = (Y[i, :] - sum(L[k, i] * X[k, :] for k in range(i + 1, n))) / L[i, i]
    return X


def _step_to_first_bound(x, step, lo, hi):
    """Largest a in [0, 1] keeping x + a step inside [lo, hi] (the ratio test)."""
    a = 1
    for i in range(x.numel()):
        room = ca.if_else(step[i] > 0, hi[i] - x[i], lo[i] - x[i])
        safe_step = ca.if_else(step[i] == 0, 1, step[i])
        a = ca.if_else(step[i] == 0, a, ca.fmin(a, ca.fmax(room / safe_step, 0)))
    return a


def _cauchy_step(H, grad, x, free, lo, hi):
    direction = -free * grad
    curvature = ca.dot(direction, ca.mtimes(H, direction))
    exact = ca.if_else(curvature > PD_FLOOR, ca.dot(direction, direction) / ca.fmax(curvature, PD_FLOOR), 0)
    return x + ca.fmin(exact, _step_to_first_bound(x, direction, lo, hi)) * direction


def _solution_outputs(H, g, lo, hi, x):
    """(x, free, pd, L) at the solution x: the free mask, and the masked Hessian's Cholesky factor."""
    free = _free_mask(x, g + ca.mtimes(H, x), lo, hi)
    L, pd = cholesky(masked_hessian(H, free))
    return x, free, pd, L


def enumerated_sx(H, g, lo, hi):
    """The global minimiser over the box, for small n: the best of the 3^n active sets.

    Each set holds some coordinates on a bound and solves for the others
    (H_ff x_f = -g_f - H_fc x_c by Cholesky); it is a candidate when H_ff is
    positive definite and x_f lies inside the box. The global minimum of a
    quadratic over a box is a candidate (it minimises over its face, where H
    must then be positive semidefinite: the definite case is the generic
    one), so the best candidate is exact, for an indefinite H too. The
    vertices (nothing free) are always candidates.
    """
    n = g.numel()
    best_x, best_value, found = ca.SX.zeros(n), ca.SX.inf(), ca.SX(0)
    for sides in itertools.product((0, -1, 1), repeat=n):  # free, on lo, on hi
        free = [i for i in range(n) if sides[i] == 0]
        x = [lo[i] if sides[i] < 0 else hi[i] if sides[i] > 0 else None for i in range(n)]
        candidate = ca.SX(1)
        if free:
            fixed = [i for i in range(n) if sides[i] != 0]
            H_ff = H[free, free]
            rhs = -g[free] - (ca.mtimes(H[free, fixed], ca.vertcat(*[x[i] for i in fixed])) if fixed else 0)
            L, candidate = cholesky(H_ff)
            x_f = cholesky_solve(L, rhs)
            for k, i in enumerate(free):
                x[i] = x_f[k]
                candidate = ca.logic_and(candidate, ca.logic_and(x_f[k] >= lo[i], x_f[k] <= hi[i]))
        x = ca.vertcat(*x)
        value = 0.5 * ca.dot(x, ca.mtimes(H, x)) + ca.dot(g, x)
        better = ca.logic_and(candidate, ca.logic_or(1 - found, value < best_value))
        best_x = ca.if_else(better, x, best_x)
        best_value = ca.if_else(better, value, best_value)
        found = ca.logic_or(found, candidate)
    return best_x


def solve_sx(H, g, lo, hi, x0, iterations: int, *, enumeration_max: int = ENUMERATION_MAX):
    """Symbolic box QP: (x, free, pd, L) as SX.

    H (n x n, symmetric), g, lo, hi, x0 (n): x0 is the warm start of
    `iterations` unrolled projected-Newton steps; for n <= enumeration_max
    the exact enumeration is used instead (x0 and iterations then do not
    matter). L is the Cholesky factor of the masked free Hessian at the
    solution, which the backward pass reuses for the feedback gains.
    """
    if g.numel() <= enumeration_max:
        x = enumerated_sx(H, g, lo, hi)
    else:
        x = projected_newton_sx(H, g, lo, hi, x0, iterations)
    return _solution_outputs(H, g, lo, hi, x)


def projected_newton_sx(H, g, lo, hi, x0, iterations: int):
    """The solution x (n,) after `iterations` unrolled projected-Newton steps from x0."""
    def value(z):
        return 0.5 * ca.dot(z, ca.mtimes(H, z)) + ca.dot(g, z)

    def project(z):
        return ca.fmin(ca.fmax(z, lo), hi)

    x = project(x0)
    if x.numel() == 1:
        # In 1-D the projected Newton step lands on the solution clip(-g/h) and
        # passes Armijo's test from anywhere: later iterations would stay put.
        iterations = min(iterations, 1)
    for _ in range(iterations):
        grad = g + ca.mtimes(H, x)
        free = _free_mask(x, grad, lo, hi)
        L, _ = cholesky(masked_hessian(H, free))
        step = -cholesky_solve(L, free * grad)
        # A free coordinate on a bound whose Newton step leaves the box (the
        # gradient points inwards but the coupling in H pushes outwards): hold
        # it on the bound and take Newton's step on the others. Without this
        # an ill-conditioned H zig-zags between the face and the interior.
        # (In 1-D a free coordinate's Newton step always points inwards.)
        if x.numel() > 1:
            leaving = ca.logic_or(ca.logic_and(x <= lo + BOUND_TOLERANCE, step < 0),
                                  ca.logic_and(x >= hi - BOUND_TOLERANCE, step > 0))
            staying = free * (1 - leaving)
            L_staying, _ = cholesky(masked_hessian(H, staying))
            step_staying = -cholesky_solve(L_staying, staying * grad)
        else:
            step_staying = step
        f0 = value(x)
        # The first candidate passing Armijo's test is taken: (1) Newton's step
        # on the staying coordinates, projected (with nothing leaving, the
        # projected Newton step of Tassa's search); (2) the step to the first
        # bound along the Newton ray: on a convex quadratic it always passes
        # unless a leaving coordinate makes it zero, and it follows a narrow
        # valley where a projected step falls out of it; (3) the projected
        # steepest-descent step exactly minimised along its ray up to the
        # first bound, which descends when (1) and (2) cannot. Each is
        # projected (the ray steps only against rounding), so every iterate
        # is feasible exactly.
        candidates = [project(x + step_staying),
                      project(x + _step_to_first_bound(x, step, lo, hi) * step),
                      project(_cauchy_step(H, grad, x, free, lo, hi))]
        chosen, found = x, 0
        for trial in candidates:
            # strict: a step the projection cancelled (trial == x) must not "pass"
            ok = ca.logic_and(1 - found, value(trial) - f0 < ARMIJO * ca.dot(grad, trial - x))
            chosen = ca.if_else(ok, trial, chosen)
            found = ca.logic_or(found, ok)
        x = chosen
    return x


def solve_by_enumeration(H, g, lo, hi):
    """Exact reference: the best KKT point over all 3^n active sets (small n only)."""
    H, g, lo, hi = (np.asarray(a, float) for a in (H, g, lo, hi))
    n, best = len(g), None
    for sides in itertools.product((0, -1, 1), repeat=n):  # free, at lo, at hi
        x = np.where(np.array(sides) < 0, lo, hi).astype(float)
        free = [i for i in range(n) if sides[i] == 0]
        fixed = [i for i in range(n) if sides[i] != 0]
        if free:
            rhs = -g[free] - H[np.ix_(free, fixed)] @ x[fixed]
            x[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        if np.all(x >= lo - REFERENCE_FEASIBILITY) and np.all(x <= hi + REFERENCE_FEASIBILITY):
            value = 0.5 * x @ H @ x + g @ x
            if best is None or value < best[0]:
                best = (value, np.clip(x, lo, hi))
    return best[1]
