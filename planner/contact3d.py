"""K 3-D point contacts on flat ground: the hard impulse and its relaxed gradient.

Everything here builds CasADi SX expressions (no MuJoCo). Impulses and
velocities are ordered per contact, normal then the two tangential
directions: ``(n_0, t1_0, t2_0, n_1, t1_1, t2_1, ...)``, 3K entries; for
flat ground n = +z, t1 = +x, t2 = +y. The contact velocity after the step is

    v' = A lam + b,   A = J M^-1 J^T (3K x 3K),
    b = J (qd + dt M^-1 (B u - c)) + [phi_i/dt, 0, 0]_i                  (drift compensation)

``lam`` is the impulse over one step (N s), ``mu`` (K) the friction
coefficients, as in the planar :mod:`ciddp.planner.contact`.

Friction cone: a 4-facet pyramid, the box ``|lam_d,i| <= mu_i lam_n,i`` for
each tangential direction d = t1, t2 (ODE's "friction pyramid"). Its
maximal-dissipation law separates per direction, so each tangential row is
the planar Coulomb law of :mod:`ciddp.planner.contact`: a contact is open
(``lam_i = 0``, ``v'_n,i >= 0``) or closed (``lam_n,i >= 0``, ``v'_n,i = 0``),
and a closed contact's direction d sticks (``v'_d = 0``, ``|lam_d| <= mu
lam_n``) or slips with sign s = +-1 (``lam_d = s mu lam_n``, ``s v'_d <=
0``: the sliding opposes the friction, which maximises the dissipation
``-lam_t . v'_t`` over the box). ``mu`` is the box's half-width; the
box of half-width mu/sqrt(2) (:func:`inscribed_mu`) lies inside the circular
cone of coefficient mu (a conservative plan); the box of half-width mu
circumscribes it. Against MuJoCo's elliptic cone (docs/design.md,
tests/test_contact3d.py) a slipping contact's friction direction errs by up
to 45 degrees (it slips along a box corner unless one direction sticks) and
its magnitude by a factor up to sqrt(2).

A contact's mode is ``modes[i]`` (OPEN or CLOSED) and ``signs[2i + d]`` in
{-1, 0, +1} (0: direction d sticks or the contact is open).

Hard impulse (used in every rollout), exact to the tolerances below:

- ``method="enumerate"`` (K <= :data:`MAX_ENUMERATED`, and the default
  there): the 10^K combinations (open, or closed with each direction stick
  | slip+ | slip-) in the planar priority order (fewest closed contacts, then
  fewest slipping directions, then contact 0's choice first); each
  combination's equalities are one small linear solve, accepted when every
  inequality and every complementary product holds to :data:`_FEASIBILITY_TOL`
  (relative to max|b| and max|b| / mean diag A). K = 1 is exact.
- ``method="interior"`` (any K, the default for K > MAX_ENUMERATED): a
  primal-dual interior-point method on the mixed LCP with a fixed number
  (:data:`INTERIOR_STEPS`) of Newton steps, then one *polish*: the modes
  read off the last iterate (closed if ``lam_n > v'_n``, direction d at its
  upper bound if ``mu lam_n - lam_d < sigma_d+`` ...), that combination's
  equalities solved exactly (one 3K x 3K solve) and its inequalities
  checked as in the enumeration. The polished impulse is returned when the
  check passes (complementarity exact to rounding); else the last iterate
  (flagged converged if it passes the mode-free check to the same tolerances:
  with a singular A the polish's solution of its mode may leave the cone).
  The mixed LCP, per contact, with slacks ``w_n = v'_n`` and
  ``g_d+- = mu lam_n -+ lam_d`` and friction multipliers ``sigma_d+-``:

      v'_n = w_n,   v'_d = sigma_d- - sigma_d+,   0 <= lam_n _|_ w_n >= 0,
      0 <= sigma_d+ _|_ g_d+ >= 0,   0 <= sigma_d- _|_ g_d- >= 0.

  Each Newton step targets ``lam_n w_n = sigma_d+- g_d+- = tau``,
  ``tau = CENTERING * (mean complementarity)``, eliminates w, g and sigma
  (a 3K x 3K solve of ``A + diag(...)``), and stays a fraction
  :data:`_TO_BOUNDARY` inside the positive orthant. The problem is scaled
  first (``b / max|b|``, ``A / mean diag A``) so that one schedule fits all.

The relaxed impulse (Kim et al.) replaces ``lam_n,i v'_n,i = 0`` by
``lam_n,i v'_n,i = rho`` (``rho_sep`` for an open contact) with the modes
frozen at the hard solution's: sticking directions keep ``v'_d = 0``,
slipping ones ``lam_d = s mu lam_n``, an open contact ``lam_t = 0``. The
gradient DDP uses is the implicit derivative of this frozen-mode system
``F(lam, A, b) = 0`` at its root ``lam_rho``:

    d lam/d xi = S dv'/d xi,   S = -(dF/dlam)^-1 diag(lam_n,i, stick_t1,i, stick_t2,i)

with ``dv'/d xi`` the derivative of ``v' = A lam + b`` at fixed lam =
lam_rho (the 3-D eq. (17): rows ``lam_n A_n + v'_n e_n`` (normal), ``A_d``
(stick), ``e_d - s mu e_n`` (slip), ``e_d`` (open)). As in the planar code
the direct terms of the step carry the hard impulse; only d lam/d xi is
relaxed. ``rho = rho_sep = 0`` gives the exact hard-contact gradient. The
root: the tangential equations are linear and eliminate lam_t; the K normal
equations ``lam_n,i (A~ lam_n + b~)_i = rho_i`` are solved from the frozen
modes' hard impulse by one sweep of per-contact closed-form roots (exact
for K = 1) and :data:`RELAXED_CENTERING_STEPS` interior-point centring
steps (K >= 2), exactly as :mod:`ciddp.planner.contact` does.

A singular A (a planar robot's zero t2 row, more contact rows than degrees
of freedom): a vanishing pivot of a mode's equalities is replaced by a tiny
one (:data:`_PIVOT_TOL`), so a zero row gives a zero impulse component and
an inconsistent mode an impulse that fails the checks; every result is
checked, so the pivots never decide. CasADi's if_else evaluates every
branch, so every branch is kept finite: pivots are floored, divisions are
by quantities kept positive.

Measured (tests/test_contact3d.py, docs/design.md): on random K = 4 states
the polish passes from Newton step 15 at the latest (median 6); on 0.15 %
of them the iteration jams (a complementary pair at zero on both sides)
and the returned impulse is the unpolished iterate, flagged by
:func:`hard_impulse_checked`. With friction, K >= 2 contacts can have
several solutions: the interior point returns one of them, not necessarily
the enumeration's (planar priority order) first.
"""

from __future__ import annotations

import itertools
import math

import casadi as ca

from ciddp.planner.contact import contact_count, friction_per_contact

OPEN, CLOSED = 0, 1
MAX_ENUMERATED = 2          # 10^K combinations: 100 for K = 2, 1000 for K = 3 is too large an expression
INTERIOR_STEPS = 25         # Newton steps: K = 4 polishes exactly after <= 20 (tests/test_contact3d.py)
# tau / mean complementarity of each Newton step. Mehrotra's predictor-corrector was tried
# (one more solve per step): no fewer steps or stalls on the random K = 4 states.
CENTERING = 0.1
# Scaled starting lam_n (units max|b| / mean diag A), at least START_STICK_FACTOR times the
# largest sticking impulse |A^-1 b|: on random K = 4 states a start of 1 stalls on 15 of 2000
# (the iterate jams with a pair at zero on both sides), this one on 9 of 6000.
START_IMPULSE = 10.0
START_STICK_FACTOR = 1.0
START_VELOCITY = 1.0        # scaled starting w_n and sigma (units max|b|)
RELAXED_CENTERING_STEPS = 8  # of the relaxed root for K >= 2 (as planner.contact.CENTERING_STEPS)

# Feasibility tolerance of a combination's inequalities, relative to max|b| (m/s);
# the impulse tolerance is that over mean(diag A). As planner.contact.
_FEASIBILITY_TOL = 1e-10
# A pivot of a mode's equalities below this times mean(diag A) is replaced by it (keeping
# every branch finite): a singular A (a planar robot's zero t2 row, redundant contacts) then
# gives a zero impulse component where b is consistent (the pivot's row is zero), and an
# impulse ~ 1/this, rejected by the checks, where it is not. The checks decide, not the pivot.
_PIVOT_TOL = 1e-13
# Floor of the scaled interior-point and relaxed systems' pivots: guards exact singularity only.
_PIVOT_FLOOR = 1e-30
# Scale floors (m/s and 1/kg) so that b = 0 or A = 0 divides by no zero: far below any robot's.
_SCALE_FLOOR = 1e-30
# Fraction of the way to the boundary an interior-point step may go: 1 % short keeps
# every iterate strictly positive (the divisions finite) and costs few extra steps.
_TO_BOUNDARY = 0.99
_RELAXED_TO_BOUNDARY = 0.9  # the relaxed root's centring steps: planner.contact's value
# The relaxed root is solved with rho_i >= this (N s m/s), so that rho = 0 needs no
# special case (an open contact's impulse is then ~1e-20 N s). As planner.contact.
_MIN_RELAXATION = 1e-20
_MIN_IMPULSE = 1e-12        # N s, the relaxed warm start's floor for a Painleve contact
# Under the relaxed root's square roots: keeps the derivative finite at beta = 0, rho = 0.
_SQRT_FLOOR = 1e-30
# Floor of a slip combination's reduced normal mass in the closed-form root (1/kg).
_MASS_FLOOR = 1e-12


def mode_names(modes, signs):
    """Per contact "open", "stick" (both directions) or "slip" (either): a K tuple of str.

    modes (K) and signs (2K) are numbers, as :func:`hard_impulse` returns them evaluated:
    the planar module's names (planner.contact.MODE_NAMES), for logs and summaries.
    """
    return tuple("open" if modes[i] == OPEN else "slip" if (signs[2 * i] or signs[2 * i + 1]) else "stick"
                 for i in range(len(modes)))


def inscribed_mu(mu):
    """The box half-width whose pyramid lies inside the circular cone of coefficient mu."""
    return mu / math.sqrt(2)


def _scales(A, b, K):
    """(velocity scale max|b| m/s, mass scale mean diag A 1/kg), both floored."""
    v_scale = ca.fmax(ca.mmax(ca.fabs(b)), _SCALE_FLOOR)
    a_scale = ca.fmax(sum(A[j, j] for j in range(3 * K)) / (3 * K), _SCALE_FLOOR)
    return v_scale, a_scale


# ----------------------------------------------------------------- public API
def hard_impulse(A, b, mu, method=None):
    """Exact impulse of K contacts: (lam SX (3K,), modes SX (K,), signs SX (2K,)).

    A: SX (3K, 3K), b: SX (3K,), mu: K box half-widths (a float for K = 1).
    method: "enumerate" (K <= MAX_ENUMERATED, the default there) or
    "interior" (any K, the default above). See the module docstring.
    """
    lam, modes, signs, _ = hard_impulse_checked(A, b, mu, method)
    return lam, modes, signs


def hard_impulse_checked(A, b, mu, method=None):
    """As :func:`hard_impulse`, plus an SX flag (scalar): 1 when lam passed the check.

    Enumeration: some combination passed (else lam = 0, all open). Interior
    point: the polish passed, or the last iterate (then returned) passed the
    mode-free check; 0 when the iteration jammed (lam is then the last
    iterate, feasible only to about its complementarity gap).
    """
    K = contact_count(A, b, rows=3)
    mu = friction_per_contact(mu, K)
    method = method or ("enumerate" if K <= MAX_ENUMERATED else "interior")
    if method == "enumerate":
        return _hard_impulse_enumerated(A, b, mu)
    if method == "interior":
        return _hard_impulse_interior(A, b, mu, INTERIOR_STEPS)
    raise ValueError(f"method {method!r}: 'enumerate' or 'interior'")


def relaxed_impulse(A, b, mu, modes, signs, rho, rho_sep):
    """The relaxed root lam_rho SX (3K,) with the modes (K,) and slip signs (2K,) frozen.

    rho, rho_sep: scalars (N s m/s), for the closed and the open contacts.
    """
    K = contact_count(A, b, rows=3)
    return _relaxed_root(A, b, friction_per_contact(mu, K), modes, signs, rho, rho_sep)[0]


def relaxed_sensitivity(A, b, mu, modes, signs, rho, rho_sep):
    """(lam_rho SX (3K,), S SX (3K, 3K)) with d lam_rho / d xi = S dv'/dxi.

    ``dv'/dxi`` is the derivative of ``v' = A lam + b`` at fixed lam = lam_rho
    (the caller forms it however is cheapest, as the model does for the planar code).
    """
    K = contact_count(A, b, rows=3)
    mu = friction_per_contact(mu, K)
    lam_rho, v = _relaxed_root(A, b, mu, modes, signs, rho, rho_sep)
    return lam_rho, _implicit_sensitivity(A, lam_rho, v, mu, modes, signs)


def relaxed_jacobian(A, b, mu, modes, signs, rho, rho_sep, wrt):
    """d lam_rho / d wrt SX (3K, n) through A(wrt) and b(wrt); wrt one SX vector (n,) or a list."""
    many = isinstance(wrt, (list, tuple))
    wrts = list(wrt) if many else [wrt]
    lam_rho, S = relaxed_sensitivity(A, b, mu, modes, signs, rho, rho_sep)
    lam_fixed = ca.SX.sym("lam_fixed", b.numel())
    velocity = ca.mtimes(A, lam_fixed) + b
    jacobians = [ca.mtimes(S, ca.substitute(ca.jacobian(velocity, w), lam_fixed, lam_rho)) for w in wrts]
    return jacobians if many else jacobians[0]


# ----------------------------------------------------------------- small dense solves
def _lu(M, floor):
    """LU of M (n x n list of SX rows) without row exchanges: (L, U, inverse pivots, regular flag).

    A pivot of magnitude <= ``floor`` is replaced by ``floor`` (every branch stays finite).
    """
    n = len(M)
    U = [list(row) for row in M]
    L = [[0] * n for _ in range(n)]
    regular = ca.SX(1)
    inverse = []
    for k in range(n):
        ok = ca.fabs(U[k][k]) > floor
        regular = ca.logic_and(regular, ok)
        inverse.append(1 / ca.if_else(ok, U[k][k], floor))
        for i in range(k + 1, n):
            L[i][k] = U[i][k] * inverse[k]
            for j in range(k + 1, n):
                U[i][j] = U[i][j] - L[i][k] * U[k][j]
    return L, U, inverse, regular


def _lu_solve(factors, r):
    """x (n list of SX) with M x = r from :func:`_lu`'s factors."""
    L, U, inverse, _ = factors
    n = len(r)
    y = list(r)
    for i in range(n):
        y[i] = y[i] - sum(L[i][k] * y[k] for k in range(i))
    x = [None] * n
    for k in reversed(range(n)):
        x[k] = (y[k] - sum(U[k][j] * x[j] for j in range(k + 1, n))) * inverse[k]
    return x


def _solve(M, R, floor):
    """(X, regular): M X = R for the columns of R (n x m lists)."""
    factors = _lu(M, floor)
    columns = [_lu_solve(factors, [row[j] for row in R]) for j in range(len(R[0]))]
    return [[columns[j][i] for j in range(len(columns))] for i in range(len(M))], factors[3]


def _velocity(A, b, lam):
    """v' = A lam + b as a 3K list, lam a 3K list."""
    n = len(lam)
    return [sum(A[r, j] * lam[j] for j in range(n)) + b[r] for r in range(n)]


# ----------------------------------------------------------------- mode conditions
def _mode_feasible(A, b, mu, lam, closed, signs, v_tol, lam_tol):
    """SX flag: every contact's inequalities for its mode hold at lam (3K list).

    ``closed`` (K) and ``signs`` (2K) may be numbers or SX. Open: v'_n >= 0;
    closed: lam_n >= 0; stick: |lam_d| <= mu lam_n; slip s: s v'_d <= 0.
    """
    v = _velocity(A, b, lam)
    ok = _complementary(mu, lam, v, v_tol * lam_tol / _FEASIBILITY_TOL)
    for i in range(len(mu)):
        n = 3 * i
        ok = ca.logic_and(ok, ca.if_else(closed[i], lam[n] >= -lam_tol, v[n] >= -v_tol))
        for d in (1, 2):
            s = signs[2 * i + d - 1]
            inside = ca.fabs(lam[n + d]) <= mu[i] * lam[n] + lam_tol
            opposes = s * v[n + d] <= v_tol
            ok = ca.logic_and(ok, ca.logic_or(ca.logic_not(closed[i]), ca.if_else(s == 0, inside, opposes)))
    return ok


def _complementary(mu, lam, v, product_tol):
    """SX flag: every complementary product is at most product_tol (N s m/s) at lam, v (3K lists).

    ``lam_n v'_n``, and per direction ``max(-v'_d, 0) (mu lam_n - lam_d)``,
    ``max(v'_d, 0) (mu lam_n + lam_d)`` (sliding needs the friction at the
    opposite bound). Products, not only signs: a singular mode's solve may
    leave large impulses with small velocities.
    """
    ok = ca.SX(1)
    for i in range(len(mu)):
        n = 3 * i
        ok = ca.logic_and(ok, ca.fabs(lam[n] * v[n]) <= product_tol)
        for d in (1, 2):
            upper, lower = mu[i] * lam[n] - lam[n + d], mu[i] * lam[n] + lam[n + d]
            ok = ca.logic_and(ok, ca.fabs(ca.fmax(-v[n + d], 0) * upper) <= product_tol)
            ok = ca.logic_and(ok, ca.fabs(ca.fmax(v[n + d], 0) * lower) <= product_tol)
    return ok


def _solution(mu, lam, v, v_tol, lam_tol):
    """SX flag: lam (3K list) solves the contact problem to the tolerances, whatever its modes.

    lam_n >= 0, v'_n >= 0, |lam_d| <= mu lam_n, and the products of :func:`_complementary`.
    """
    ok = _complementary(mu, lam, v, v_tol * lam_tol / _FEASIBILITY_TOL)
    for i in range(len(mu)):
        n = 3 * i
        ok = ca.logic_and(ok, ca.logic_and(lam[n] >= -lam_tol, v[n] >= -v_tol))
        for d in (1, 2):
            ok = ca.logic_and(ok, ca.fabs(lam[n + d]) <= mu[i] * lam[n] + lam_tol)
    return ok


def _tolerances(A, b, K):
    v_scale, a_scale = _scales(A, b, K)
    v_tol = _FEASIBILITY_TOL * ca.mmax(ca.fabs(b))
    return v_tol, v_tol / a_scale, a_scale


# ----------------------------------------------------------------- hard: enumeration
# A contact's choice: None (open) or the signs (t1, t2), 0 = stick.
_CHOICES = (None, (0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _priority_order(K):
    """All 10^K choice tuples, the preferred first: fewest closed, fewest slipping, then lexicographic."""
    def key(c):
        closed = sum(i != 0 for i in c)
        slipping = sum(s != 0 for i in c if i for s in _CHOICES[i])
        return closed, slipping, c
    ordered = sorted(itertools.product(range(len(_CHOICES)), repeat=K), key=key)
    return [tuple(_CHOICES[i] for i in c) for c in ordered]


def _combination_impulse(A, b, mu, combination, pivot_tol):
    """lam (3K list) satisfying one combination's equalities, and whether its solve was regular.

    Unknowns: each sticking direction's lam_d, then each closed contact's lam_n
    along (1, s_t1 mu, s_t2 mu): the leading block is a principal submatrix of A.
    """
    columns, rows = [], []
    for i, choice in enumerate(combination):
        for d in (1, 2):
            if choice is not None and choice[d - 1] == 0:
                columns.append({3 * i + d: 1.0})
                rows.append(3 * i + d)
    for i, choice in enumerate(combination):
        if choice is not None:
            column = {3 * i: 1.0}
            for d in (1, 2):
                if choice[d - 1]:
                    column[3 * i + d] = choice[d - 1] * mu[i]
            columns.append(column)
            rows.append(3 * i)
    lam = [ca.SX(0)] * (3 * len(combination))
    if not columns:
        return lam, ca.SX(1)
    M = [[sum(c * A[r, j] for j, c in column.items()) for column in columns] for r in rows]
    z, regular = _solve(M, [[-b[r]] for r in rows], pivot_tol)
    for k, column in enumerate(columns):
        for j, c in column.items():
            lam[j] = lam[j] + c * z[k][0]
    return lam, regular


def _hard_impulse_enumerated(A, b, mu):
    K = len(mu)
    if K > MAX_ENUMERATED:
        raise ValueError(f"enumeration of 10^K mode combinations: at most {MAX_ENUMERATED} contacts, "
                         f"got {K}; use method='interior'")
    v_tol, lam_tol, a_scale = _tolerances(A, b, K)
    lam = ca.SX.zeros(3 * K)
    modes, signs = ca.SX.zeros(K), ca.SX.zeros(2 * K)
    found = ca.SX(0)
    # Built from the least preferred up, so the outermost if_else is the most preferred.
    for combination in reversed(_priority_order(K)):
        lam_c, _ = _combination_impulse(A, b, mu, combination, _PIVOT_TOL * a_scale)
        closed = [c is not None for c in combination]
        s = [x for c in combination for x in (c if c is not None else (0, 0))]
        feasible = _mode_feasible(A, b, mu, lam_c, closed, s, v_tol, lam_tol)
        lam = ca.if_else(feasible, ca.vertcat(*lam_c), lam)
        modes = ca.if_else(feasible, ca.DM([CLOSED if c else OPEN for c in closed]), modes)
        signs = ca.if_else(feasible, ca.DM(s), signs)
        found = ca.logic_or(found, feasible)
    return lam, modes, signs, found


# ----------------------------------------------------------------- hard: interior point
def _interior_start(A, b, mu):
    """The scaled starting point: lam_n = s, lam_t = 0, g = mu s, w_n = sigma = START_VELOCITY.

    s = max(START_IMPULSE, START_STICK_FACTOR * max|lam_stick|), lam_stick = -A^-1 b (every
    contact sticking): a start of the solution's size.
    """
    K = len(mu)
    s = ca.SX(START_IMPULSE)
    if START_STICK_FACTOR:
        factors = _lu([[A[r, c] for c in range(3 * K)] for r in range(3 * K)], _PIVOT_TOL)
        stick = _lu_solve(factors, [-b[r] for r in range(3 * K)])
        s = ca.fmax(s, START_STICK_FACTOR * ca.mmax(ca.fabs(ca.vertcat(*stick))))
    lam = [s if r % 3 == 0 else ca.SX(0) for r in range(3 * K)]
    w = [ca.SX(START_VELOCITY)] * K
    g = [mu[r // 4] * s for r in range(4 * K)]  # index 4i + 2(d-1) + k, k = 0 (+), 1 (-)
    sigma = [ca.SX(START_VELOCITY)] * (4 * K)
    return lam, w, g, sigma


def _newton_matrix(A, b, mu, lam, w, g, sigma):
    """(LU of the reduced Newton matrix H (3K x 3K), v' (3K), r_g (4K)) at an iterate (scaled problem).

    H = A + diag(w_n / lam_n, D_d+ + D_d-) - mu (D_d+ - D_d-) in (d, n), D = sigma / g:
    the Newton system with w, g and sigma eliminated.
    """
    K = len(mu)
    v = _velocity(A, b, lam)
    H = [[A[r, c] for c in range(3 * K)] for r in range(3 * K)]
    r_g = [None] * (4 * K)
    for i in range(K):
        n = 3 * i
        H[n][n] = H[n][n] + w[i] / lam[n]
        for d in (1, 2):
            plus, minus = 4 * i + 2 * (d - 1), 4 * i + 2 * (d - 1) + 1
            r_g[plus] = mu[i] * lam[n] - lam[n + d] - g[plus]
            r_g[minus] = mu[i] * lam[n] + lam[n + d] - g[minus]
            D_plus, D_minus = sigma[plus] / g[plus], sigma[minus] / g[minus]
            H[n + d][n + d] = H[n + d][n + d] + D_plus + D_minus
            H[n + d][n] = H[n + d][n] - mu[i] * (D_plus - D_minus)
    return _lu(H, _PIVOT_FLOOR), v, r_g


def _newton_direction(A, mu, iterate, system, targets):
    """(d lam, d w, d g, d sigma): the Newton step whose complementary products aim at ``targets``.

    targets (5K, ordered as :func:`_pairs`): each pair (x, s) is linearised as
    ``x ds + s dx = target - x s`` (target tau: a centring step).
    """
    lam, w, g, sigma = iterate
    factors, v, r_g = system
    K = len(mu)
    t_n, t_f = targets[:K], targets[K:]
    rhs = [None] * (3 * K)
    for i in range(K):
        n = 3 * i
        rhs[n] = t_n[i] / lam[n] - w[i] - (v[n] - w[i])
        for d in (1, 2):
            plus, minus = 4 * i + 2 * (d - 1), 4 * i + 2 * (d - 1) + 1
            D_plus, D_minus = sigma[plus] / g[plus], sigma[minus] / g[minus]
            r_d = v[n + d] + sigma[plus] - sigma[minus]
            rhs[n + d] = (-r_d - (t_f[plus] / g[plus] - sigma[plus] - D_plus * r_g[plus])
                          + (t_f[minus] / g[minus] - sigma[minus] - D_minus * r_g[minus]))
    d_lam = _lu_solve(factors, rhs)
    d_v = [sum(A[r, j] * d_lam[j] for j in range(3 * K)) for r in range(3 * K)]
    d_w = [d_v[3 * i] + v[3 * i] - w[i] for i in range(K)]
    d_g, d_sigma = [None] * (4 * K), [None] * (4 * K)
    for i in range(K):
        for d in (1, 2):
            for k, e in ((0, 1), (1, -1)):
                j = 4 * i + 2 * (d - 1) + k
                d_g[j] = mu[i] * d_lam[3 * i] - e * d_lam[3 * i + d] + r_g[j]
                d_sigma[j] = t_f[j] / g[j] - sigma[j] - sigma[j] / g[j] * d_g[j]
    return d_lam, d_w, d_g, d_sigma


def _positive_parts(K, iterate, step):
    """The positive variables of an iterate and their changes in a step, as two lists (5K + 5K)."""
    lam, w, g, sigma = iterate
    d_lam, d_w, d_g, d_sigma = step
    return ([lam[3 * i] for i in range(K)] + w + g + sigma,
            [d_lam[3 * i] for i in range(K)] + d_w + d_g + d_sigma)


def _step_length(values, changes, fraction=_TO_BOUNDARY):
    """The largest step <= 1 that keeps every value at least (1 - fraction) of itself."""
    step = ca.SX(1)
    for value, change in zip(values, changes):
        inside = fraction * value
        step = ca.fmin(step, inside / ca.fmax(-change, inside))
    return step


def interior_point_iterates(A, b, mu, steps):
    """The scaled interior-point iterates: list of (lam, w, g, sigma) (3K, K, 4K, 4K lists), steps + 1 long.

    A and b are the scaled problem (:func:`_scaled`). Exposed for the tests'
    measurement of the steps needed.
    """
    K = len(mu)
    iterate = _interior_start(A, b, mu)
    iterates = [iterate]
    for _ in range(steps):
        gap = sum(_pairs(*iterate)) / (5 * K)
        system = _newton_matrix(A, b, mu, *iterate)
        targets = [CENTERING * gap] * (5 * K)
        step = _newton_direction(A, mu, iterate, system, targets)
        t = _step_length(*_positive_parts(K, iterate, step))
        iterate = tuple([x + t * dx for x, dx in zip(xs, dxs)] for xs, dxs in zip(iterate, step))
        iterates.append(iterate)
    return iterates


def _pairs(lam, w, g, sigma):
    """The complementary products (5K list): lam_n w_n, then sigma g."""
    K = len(w)
    return [lam[3 * i] * w[i] for i in range(K)] + [s * x for s, x in zip(sigma, g)]


def _scaled(A, b, K):
    """(A / a_scale, b / v_scale, v_scale / a_scale): lam = lam_scaled * (v_scale / a_scale)."""
    v_scale, a_scale = _scales(A, b, K)
    return A / a_scale, b / v_scale, v_scale / a_scale


def identify_modes(iterate, K):
    """(closed K list of SX 0/1, signs 2K list of SX -1/0/1) read off a scaled iterate."""
    lam, w, g, sigma = iterate
    closed = [lam[3 * i] > w[i] for i in range(K)]
    signs = []
    for i in range(K):
        for d in (1, 2):
            plus, minus = 4 * i + 2 * (d - 1), 4 * i + 2 * (d - 1) + 1
            s = (g[plus] < sigma[plus]) - (g[minus] < sigma[minus])
            signs.append(closed[i] * s)
    return closed, signs


def _frozen_rows(A, mu, closed, signs):
    """The frozen mode's equality rows as (matrix 3K x 3K list, selector 3K list of v'-rows).

    Row of contact i: normal ``v'_n = 0`` (closed) or ``lam_n = 0`` (open);
    direction d ``v'_d = 0`` (stick, closed) or ``lam_d - s mu lam_n = 0``.
    The right-hand side is ``-selector * b``.
    """
    K = len(mu)
    M, select = [], []
    for r in range(3 * K):
        i, d = divmod(r, 3)
        if d == 0:
            on = closed[i]
        else:
            on = closed[i] * (signs[2 * i + d - 1] == 0)
        row = [on * A[r, c] + (1 - on) * (1 if c == r else 0) for c in range(3 * K)]
        if d:
            row[3 * i] = row[3 * i] - (1 - on) * signs[2 * i + d - 1] * mu[i]
        M.append(row)
        select.append(on)
    return M, select


def _elimination_order(K):
    """Tangential rows first (their pivots: A's sticking block, or 1), then the normal rows."""
    return [3 * i + d for i in range(K) for d in (1, 2)] + [3 * i for i in range(K)]


def _solve_frozen(A, b, mu, closed, signs, pivot_floor):
    """(lam 3K list, regular flag): the frozen mode's equalities solved."""
    K = len(mu)
    M, select = _frozen_rows(A, mu, closed, signs)
    order = _elimination_order(K)
    Mo = [[M[r][c] for c in order] for r in order]
    z, regular = _solve(Mo, [[-select[r] * b[r]] for r in order], pivot_floor)
    lam = [None] * (3 * K)
    for k, c in enumerate(order):
        lam[c] = z[k][0]
    return lam, regular


def _hard_impulse_interior(A, b, mu, steps):
    K = len(mu)
    if min(mu) <= 0:
        raise ValueError("the interior-point method needs mu > 0 (the box has no interior at mu = 0)")
    A_s, b_s, lam_scale = _scaled(A, b, K)
    last = interior_point_iterates(A_s, b_s, mu, steps)[-1]
    closed, signs = identify_modes(last, K)
    v_tol, lam_tol, a_scale = _tolerances(A, b, K)
    lam_p, _ = _solve_frozen(A, b, mu, closed, signs, _PIVOT_TOL * a_scale)
    polished = _mode_feasible(A, b, mu, lam_p, closed, signs, v_tol, lam_tol)
    # Where the polish fails (a singular A whose mode's equalities have many solutions, the
    # one found outside the cone), the last iterate may itself be a solution.
    lam_ip = [x * lam_scale for x in last[0]]
    converged = _solution(mu, lam_ip, _velocity(A, b, lam_ip), v_tol, lam_tol)
    lam = ca.if_else(polished, ca.vertcat(*lam_p), ca.vertcat(*lam_ip))
    return lam, ca.vertcat(*closed), ca.vertcat(*signs), ca.logic_or(polished, converged)


# ----------------------------------------------------------------- relaxed
def relaxed_root_1d(a, beta, rho):
    """Positive root of a lam^2 + beta lam - rho = 0, in the cancellation-free form (as planner.contact)."""
    beta_pos, beta_neg = ca.fmax(beta, 0), ca.fmin(beta, 0)
    root_sep = 2 * rho / (beta_pos + ca.sqrt(beta_pos * beta_pos + 4 * a * rho + _SQRT_FLOOR))
    root_cont = (-beta_neg + ca.sqrt(beta_neg * beta_neg + 4 * a * rho + _SQRT_FLOOR)) / (2 * a)
    return ca.if_else(beta > 0, root_sep, root_cont)


def _frozen(modes, signs, mu, rho, rho_sep):
    """Per contact: closed (K list), signs (2K list), relaxation (K list, floored)."""
    K = len(mu)
    closed = [modes[i] == CLOSED for i in range(K)]
    s = [signs[j] for j in range(2 * K)]
    relaxation = [ca.fmax(ca.if_else(closed[i], rho, rho_sep), _MIN_RELAXATION) for i in range(K)]
    return closed, s, relaxation


def _relaxed_root(A, b, mu, modes, signs, rho, rho_sep):
    """(lam_rho SX (3K,), v' at lam_rho SX (3K,)), the modes frozen."""
    K = len(mu)
    closed, s, relaxation = _frozen(modes, signs, mu, rho, rho_sep)
    M, select = _frozen_rows(A, mu, closed, s)
    pivot_floor = _PIVOT_TOL * _scales(A, b, K)[1]
    tangential = [3 * i + d for i in range(K) for d in (1, 2)]
    normal = [3 * i for i in range(K)]
    # Tangential rows: T lam_t + C lam_n + select b_t = 0, so lam_t = P lam_n + p.
    T = [[M[r][c] for c in tangential] for r in tangential]
    R = [[-M[r][c] for c in normal] + [-select[r] * b[r]] for r in tangential]
    X, _ = _solve(T, R, pivot_floor)
    P, p = [row[:K] for row in X], [row[K] for row in X]
    # v'_n = At lam_n + bt.
    At = [[A[n, normal[j]] + sum(A[n, t] * P[k][j] for k, t in enumerate(tangential)) for j in range(K)]
          for n in normal]
    bt = [b[n] + sum(A[n, t] * p[k] for k, t in enumerate(tangential)) for n in normal]
    lam_n = _relaxed_normal_impulse(At, bt, closed, relaxation)
    lam = [None] * (3 * K)
    for i in range(K):
        lam[3 * i] = lam_n[i]
    for k, t in enumerate(tangential):
        lam[t] = sum(P[k][j] * lam_n[j] for j in range(K)) + p[k]
    lam = ca.vertcat(*lam)
    return lam, ca.mtimes(A, lam) + b


def _relaxed_normal_impulse(At, bt, closed, relaxation):
    """lam_n > 0 (K list) with lam_n,i (At lam_n + bt)_i = relaxation_i (planner.contact's method).

    Warm start at the frozen modes' hard normal impulse, one sweep of
    per-contact closed-form roots (exact for K = 1), then for K >= 2
    RELAXED_CENTERING_STEPS Newton steps on lam_n v_n = rho, v_n = At lam_n + bt.
    """
    K = len(closed)
    H = [[closed[i] * At[i][j] + (1 - closed[i] if i == j else 0) for j in range(K)] for i in range(K)]
    lam_n = [row[0] for row in _solve(H, [[-closed[i] * bt[i]] for i in range(K)], _PIVOT_FLOOR)[0]]
    for i in range(K):
        beta = bt[i] + sum(At[i][j] * lam_n[j] for j in range(K) if j != i)
        own_root = relaxed_root_1d(ca.fmax(At[i][i], _MASS_FLOOR), beta, relaxation[i])
        painleve = ca.logic_and(closed[i], At[i][i] <= 0)
        lam_n[i] = ca.if_else(painleve, ca.fmax(lam_n[i], _MIN_IMPULSE), own_root)
    if K == 1:
        return lam_n
    v_n = [relaxation[i] / lam_n[i] for i in range(K)]
    for _ in range(RELAXED_CENTERING_STEPS):
        gap = [bt[i] + sum(At[i][j] * lam_n[j] for j in range(K)) - v_n[i] for i in range(K)]
        newton = [[lam_n[i] * At[i][j] + (v_n[i] if i == j else 0) for j in range(K)] for i in range(K)]
        rhs = [[relaxation[i] - lam_n[i] * (v_n[i] + gap[i])] for i in range(K)]
        d_lam = [row[0] for row in _solve(newton, rhs, _PIVOT_FLOOR)[0]]
        d_v = [sum(At[i][j] * d_lam[j] for j in range(K)) + gap[i] for i in range(K)]
        t = _step_length(lam_n + v_n, d_lam + d_v, _RELAXED_TO_BOUNDARY)
        lam_n = [lam_n[i] + t * d_lam[i] for i in range(K)]
        v_n = [v_n[i] + t * d_v[i] for i in range(K)]
    return lam_n


def _implicit_sensitivity(A, lam, v, mu, modes, signs):
    """S = -(dF/dlam)^-1 diag(w), SX (3K, 3K), at (lam, v = A lam + b).

    F rows: normal ``lam_n v'_n - rho``; tangential ``v'_d`` (stick, closed)
    or ``lam_d - s mu lam_n``; dF/dxi = diag(w) dv'/dxi, w = (lam_n, stick_t1, stick_t2).
    """
    K = len(mu)
    closed = [modes[i] == CLOSED for i in range(K)]
    s = [signs[j] for j in range(2 * K)]
    a_scale = ca.fmax(sum(A[j, j] for j in range(3 * K)) / (3 * K), _SCALE_FLOOR)
    M, select = _frozen_rows(A, mu, closed, s)
    weights = list(select)
    for i in range(K):
        n = 3 * i
        M[n] = [lam[n] * A[n, c] + (v[n] if c == n else 0) for c in range(3 * K)]
        weights[n] = lam[n]
    order = _elimination_order(K)
    Mo = [[M[r][c] for c in order] for r in order]
    R = [[-weights[r] if c == r else 0 for c in order] for r in order]
    X, _ = _solve(Mo, R, _PIVOT_TOL * a_scale)
    S = ca.SX(3 * K, 3 * K)
    for a, r in enumerate(order):
        for c_index, c in enumerate(order):
            S[r, c] = X[a][c_index]
    return S
