"""K point contacts on flat ground: the hard impulse and its relaxed gradient.

Everything here builds CasADi SX expressions. Impulses and velocities are
ordered per contact, normal then tangential: ``(n_0, t_0, n_1, t_1, ...)``.
The contact velocity after the step is ``v' = A lam + b`` with
``A = J M^-1 J^T`` (2K x 2K) and
``b = J (qd + dt M^-1 (B u - c)) + (phi_0/dt, 0, phi_1/dt, 0, ...)`` (drift
compensation: ``v'_n >= 0`` is ``J qd' >= -phi/dt``, which keeps a contact
point out of the ground after the step).
``lam`` is the impulse over one step, in N s.

The hard impulse (used in every rollout) solves, for every contact i,
``0 <= lam_n,i _|_ v'_n,i >= 0`` and Coulomb friction with maximal
dissipation, ``|lam_t,i| <= mu_i lam_n,i``, with either ``v'_t,i = 0``
(stick) or ``lam_t,i = -mu_i lam_n,i sign(v'_t,i)`` (slip). Each contact is
open (``lam_i = 0``), sticking or slipping.

- One contact (K = 1): closed form. open if ``b_n >= 0``; else stick,
  ``lam = -A^-1 b``, if that lies in the friction cone; else slip with
  ``s = sign(stick lam_t)``, ``lam_t = s mu lam_n``,
  ``lam_n = -b_n / (A_nn + s mu A_nt)``.
- K = 2 or 3: enumeration of the 4^K combinations (open | stick | slip+ |
  slip-) per contact. Each combination's equalities (open: ``lam_i = 0``;
  stick: ``v'_i = 0``; slip s: ``v'_n,i = 0``, ``lam_t,i = s mu_i lam_n,i``)
  are one small linear solve; the combination is accepted when every
  contact's inequalities hold (open: ``v'_n >= 0``; stick:
  ``|lam_t| <= mu lam_n``; slip: ``lam_n >= 0`` and ``s v'_t <= 0``, the
  sliding opposing the friction), to a tolerance of 1e-11 max|b| in
  velocity and that over mean(diag A) in impulse. This contact problem (an
  LCP) has a solution whenever M is positive definite, A singular or not
  (Anitescu and Potra 1997), and the enumeration returns one exactly. With friction, K >= 2
  contacts can have more than one solution: the first feasible combination
  is taken, in the fixed order fewest closed (non-open) contacts, then fewest
  slipping, then contact 0's choice first (open, stick, slip+, slip-), then
  contact 1's... A singular A (more contact rows than degrees of freedom,
  e.g. a rigid bar on both ends) is fine: its singular combinations are
  skipped. If no combination passes, the impulse is zero and every contact
  is reported open. K > 3 is refused (the expression grows as 4^K).

CasADi's if_else evaluates every branch, so every branch is kept finite
(a NaN in an unused branch still poisons derivatives): pivots of the small
linear solves are floored, and an infeasible combination's solve is
flagged and never chosen.

The relaxed impulse (Kim et al.) replaces ``lam_n,i v'_n,i = 0`` by
``lam_n,i v'_n,i = rho`` for every contact, its mode frozen at the hard
solution's: stick keeps ``v'_t,i = 0``, slip keeps ``lam_t,i = s_i mu_i
lam_n,i``, and an open contact uses ``rho_sep`` for its normal impulse and
keeps ``lam_t,i = 0``. Its root ``lam_rho`` exists even when separating, and
implicit differentiation of the frozen-mode system ``F(lam, A, b) = 0``
gives the gradient DDP uses, ``dlam/dxi = -(dF/dlam)^-1 dF/dxi`` at
``lam_rho``; for sticking contacts this is Kim's eq. (17),
``-(A + rho D)^-1 (dA/dxi lam + db/dxi)``, ``D = diag(1/lam_n,i^2, 0, ...)``.
``rho = rho_sep = 0`` gives the exact hard-contact gradient.

- K = 1: ``v'_n`` is affine in ``lam_n`` in every mode, so the root is a
  quadratic's, in closed form. Its algorithmic derivative equals the
  implicit formula (tests/test_contact.py), which is the shorter expression:
  the gradient uses the implicit formula for every K.
- K >= 2: the tangential equations are linear and eliminate ``lam_t``; the K
  normal equations ``lam_n,i (A~ lam_n + b~)_i = rho_i`` are solved from the
  frozen modes' hard impulse, by one sweep of per-contact closed-form roots
  and then :data:`CENTERING_STEPS` interior-point centring (Newton) steps.
  The gradient is the implicit formula built at that root
  (:func:`relaxed_jacobian`, or :func:`relaxed_sensitivity` for a caller
  that forms dv'/dxi itself): nothing is differentiated through the
  iterations. The derivative of :func:`relaxed_impulse` itself converges to
  the same gradient but is a much larger expression: do not use it for K >= 2.

Limits: a slipping contact whose reduced normal mass ``A_nn + s mu A_nt``
(after the contacts eliminated before it) is not positive (Painleve's
paradox) can make A~ lose the P-matrix property: the relaxed root may then
not exist or not be found (the steps stay finite) and its gradient is
meaningless. The small linear solves do not exchange rows: in the
enumeration a vanishing pivot flags the combination, which is skipped even
if a row exchange would have solved it.
"""

from __future__ import annotations

import itertools

import casadi as ca

OPEN, STICK, SLIP = 0, 1, 2
MODE_NAMES = {OPEN: "open", STICK: "stick", SLIP: "slip"}

MAX_CONTACTS = 3
CENTERING_STEPS = 8  # of the relaxed root for K >= 2; tests/test_contact_multi.py checks its residual

# Added under square roots so that the derivative stays finite at b = 0 when
# rho = 0 (CasADi's if_else evaluates every branch, and a NaN in an unused
# branch still poisons derivatives). sqrt(1e-30) = 1e-15 N s: far below any
# impulse the robots produce.
_SQRT_FLOOR = 1e-30
# Feasibility tolerance of the enumeration, relative to max|b| (m/s).
_FEASIBILITY_TOL = 1e-11
# A pivot below this times mean(diag A) makes a hard combination irregular.
_PIVOT_TOL = 1e-12
# Floor of the relaxed system's pivots (SI units): guards exact singularity only.
_RELAXED_PIVOT_FLOOR = 1e-30
# The relaxed root for K >= 2 is solved with rho_i >= this (N s m/s), so that
# rho = 0 (the exact gradient) needs no special case: an open contact's
# impulse is then ~1e-20 N s, and the gradient exact to that order.
_MIN_RELAXATION = 1e-20
_MIN_IMPULSE = 1e-12  # N s, the warm start's floor
# Floor of a reduced system's diagonal (A_nn + s mu A_nt for a slip, A_ii of the coupled
# system; 1/kg) before it divides: a non-positive one (slip near Painleve's paradox) would
# divide by zero or flip the impulse's sign. The robots' are 1/mass-like, 1e-1 .. 1e2 1/kg, so
# 1e-12 only guards the degenerate case and never moves a regular impulse.
_CURVATURE_FLOOR = 1e-12
_TO_BOUNDARY = 0.9    # interior-point steps stop 10 % short of lam_n = 0 or v_n = 0


def friction_per_contact(mu, K: int) -> tuple[float, ...]:
    """mu (one number, or one per contact) as K floats; ValueError on a count that is not K."""
    mu = (float(mu),) if isinstance(mu, (int, float)) else tuple(float(m) for m in mu)
    if len(mu) != K:
        raise ValueError(f"{len(mu)} friction coefficients for {K} contacts")
    return mu


def contact_count(A, b, rows: int = 2) -> int:
    """K of an (A, b) with `rows` rows per contact (2 planar, 3 in 3-D); ValueError otherwise."""
    n = b.numel()
    if n % rows or A.shape != (n, n) or n == 0:
        raise ValueError(f"A must be {rows}K x {rows}K and b {rows}K, got {A.shape} and {b.shape}")
    return n // rows


# ----------------------------------------------------------------- one contact
def _stick_reduction(A, b):
    """Normal velocity as an affine function of lam_n when v'_t = 0 is enforced."""
    a = A[0, 0] - A[0, 1] * A[1, 0] / A[1, 1]
    beta = b[0] - A[0, 1] * b[1] / A[1, 1]
    return a, beta


def _slip_reduction(A, b, s, mu):
    """Normal velocity as an affine function of lam_n when lam_t = s mu lam_n."""
    a = A[0, 0] + s * mu * A[0, 1]
    return a, b[0]


def _hard_impulse_single(A, b, mu):
    a_st, beta_st = _stick_reduction(A, b)
    lam_n_stick = -beta_st / a_st
    lam_t_stick = -(A[1, 0] * lam_n_stick + b[1]) / A[1, 1]
    in_cone = ca.fabs(lam_t_stick) <= mu * lam_n_stick

    s = ca.sign(lam_t_stick)
    a_sl, beta_sl = _slip_reduction(A, b, s, mu)
    lam_n_slip = -beta_sl / ca.fmax(a_sl, _CURVATURE_FLOOR)
    lam_t_slip = s * mu * lam_n_slip

    is_open = b[0] >= 0
    lam_n = ca.if_else(is_open, 0, ca.if_else(in_cone, lam_n_stick, lam_n_slip))
    lam_t = ca.if_else(is_open, 0, ca.if_else(in_cone, lam_t_stick, lam_t_slip))
    mode = ca.if_else(is_open, OPEN, ca.if_else(in_cone, STICK, SLIP))
    return ca.vertcat(lam_n, lam_t), mode, s


def relaxed_root(a, beta, rho):
    """Positive root of a lam^2 + beta lam - rho = 0, in the cancellation-free form."""
    beta_pos = ca.fmax(beta, 0)
    beta_neg = ca.fmin(beta, 0)
    # beta > 0 (separating): 2 rho / (beta + disc); beta <= 0: (-beta + disc) / (2 a).
    # Each branch is fed an argument for which it is finite, whichever is taken.
    root_sep = 2 * rho / (beta_pos + ca.sqrt(beta_pos * beta_pos + 4 * a * rho + _SQRT_FLOOR))
    root_cont = (-beta_neg + ca.sqrt(beta_neg * beta_neg + 4 * a * rho + _SQRT_FLOOR)) / (2 * a)
    return ca.if_else(beta > 0, root_sep, root_cont)


def _relaxed_impulse_single(A, b, mu, mode, s, rho, rho_sep):
    a_st, beta_st = _stick_reduction(A, b)
    ln_stick = relaxed_root(a_st, beta_st, rho)
    lt_stick = -(A[1, 0] * ln_stick + b[1]) / A[1, 1]

    a_sl, beta_sl = _slip_reduction(A, b, s, mu)
    ln_slip = relaxed_root(ca.fmax(a_sl, _CURVATURE_FLOOR), beta_sl, rho)
    lt_slip = s * mu * ln_slip

    ln_open = relaxed_root(A[0, 0], b[0], rho_sep)

    lam_n = ca.if_else(mode == OPEN, ln_open, ca.if_else(mode == STICK, ln_stick, ln_slip))
    lam_t = ca.if_else(mode == OPEN, 0, ca.if_else(mode == STICK, lt_stick, lt_slip))
    return ca.vertcat(lam_n, lam_t)


# ----------------------------------------------------------------- public API
def hard_impulse(A, b, mu):
    """Exact impulse of K contacts: (lam SX (2K,), modes SX (K,), signs SX (K,)).

    A: SX (2K, 2K), b: SX (2K,), mu: K friction coefficients (a float for K = 1).
    modes: OPEN, STICK or SLIP per contact; signs: the slip direction
    (lam_t = s mu lam_n) of a slipping contact, finite elsewhere.
    """
    K = contact_count(A, b)
    mu = friction_per_contact(mu, K)
    if K == 1:
        return _hard_impulse_single(A, b, mu[0])
    lam, modes, signs, _ = _hard_impulse_enumerated(A, b, mu)
    return lam, modes, signs


def relaxed_impulse(A, b, mu, modes, signs, rho, rho_sep):
    """The relaxed root lam_rho SX (2K,) with the modes (and slip signs) frozen.

    ``modes`` and ``signs`` come from :func:`hard_impulse` at the same point.
    Take its gradient from :func:`relaxed_jacobian` (for K = 1 the algorithmic
    derivative of this expression is the same, a longer expression; for K >= 2
    it differentiates through the centring steps).
    """
    K = contact_count(A, b)
    mu = friction_per_contact(mu, K)
    if K == 1:
        return _relaxed_impulse_single(A, b, mu[0], modes, signs, rho, rho_sep)
    return _relaxed_coupled(A, b, mu, modes, signs, rho, rho_sep)[0]


def relaxed_jacobian(A, b, mu, modes, signs, rho, rho_sep, wrt):
    """d lam_rho / d wrt, SX (2K, n): the gradient DDP uses, through A(wrt) and b(wrt).

    ``wrt`` is one SX symbol vector (n,) or a list of them (then a list of
    Jacobians). The modes and signs are constants (frozen). The implicit
    formula ``-(dF/dlam)^-1 dF/dwrt`` at the relaxed root, for every K.
    """
    many = isinstance(wrt, (list, tuple))
    wrts = list(wrt) if many else [wrt]
    K = contact_count(A, b)
    mu = friction_per_contact(mu, K)
    jacobians = _implicit_jacobians(A, b, mu, modes, signs, rho, rho_sep, wrts)
    return jacobians if many else jacobians[0]


def relaxed_sensitivity(A, b, mu, modes, signs, rho, rho_sep):
    """(lam_rho SX (2K,), S SX (2K, 2K)) with d lam_rho / d xi = S dv'/dxi.

    ``dv'/dxi`` is the derivative of the contact velocity ``v' = A lam + b``
    at fixed lam, evaluated at lam = lam_rho: the caller may form it however
    is cheapest (a model has v' = J qd' + phi/dt, so dv'/dxi = J dqd'/dxi
    + [d(J w)/dxi at w = qd'] + d(phi/dt)/dxi, sharing the work of its own
    d qd'/dxi).
    The same gradient as :func:`relaxed_jacobian`, which is S times dv'/dxi
    formed from A(xi) and b(xi).
    """
    K = contact_count(A, b)
    mu = friction_per_contact(mu, K)
    if K == 1:
        lam_rho = _relaxed_impulse_single(A, b, mu[0], modes, signs, rho, rho_sep)
        v = ca.mtimes(A, lam_rho) + b
    else:
        lam_rho, v = _relaxed_coupled(A, b, mu, modes, signs, rho, rho_sep)
    stick, slip_coefficient, _ = _frozen_modes(modes, signs, mu, rho, rho_sep)
    return lam_rho, _implicit_sensitivity(A, lam_rho, v, stick, slip_coefficient)


# ----------------------------------------------------------------- small dense solves
def _solve(M, R, floor):
    """X with M X = R, M an n x n list of SX rows, R n x m: elimination without row exchanges.

    A pivot of magnitude <= ``floor`` is replaced by ``floor`` (so that every
    branch stays finite). Returns X (n x m lists) and an SX flag, true when
    no pivot was replaced.
    """
    n = len(M)
    M = [list(row) for row in M]
    R = [list(row) for row in R]
    regular = ca.SX(1)
    inverse_pivots = []
    for k in range(n):
        pivot_ok = ca.fabs(M[k][k]) > floor
        regular = ca.logic_and(regular, pivot_ok)
        inverse_pivots.append(1 / ca.if_else(pivot_ok, M[k][k], floor))
        for i in range(k + 1, n):
            factor = M[i][k] * inverse_pivots[k]
            for j in range(k + 1, n):
                M[i][j] = M[i][j] - factor * M[k][j]
            R[i] = [R[i][j] - factor * R[k][j] for j in range(len(R[i]))]
    X = [None] * n
    for k in reversed(range(n)):
        X[k] = [(R[k][j] - sum(M[k][i] * X[i][j] for i in range(k + 1, n))) * inverse_pivots[k]
                for j in range(len(R[k]))]
    return X, regular


# ----------------------------------------------------------------- K contacts: hard
# A contact's choice in the enumeration: (mode, slip sign).
_CHOICES = ((OPEN, 0), (STICK, 0), (SLIP, 1), (SLIP, -1))


def _priority_order(K):
    """All 4^K choice tuples, the preferred first (see the module docstring)."""
    indices = itertools.product(range(len(_CHOICES)), repeat=K)
    ordered = sorted(indices, key=lambda c: (sum(i != 0 for i in c), sum(i >= 2 for i in c), c))
    return [tuple(_CHOICES[i] for i in c) for c in ordered]


def _combination_impulse(A, b, mu, combination, pivot_tol):
    """lam (2K list of SX) satisfying one combination's equalities, and whether the solve was regular.

    The unknowns are each closed contact's free impulse components, as
    columns of lam: stick (lam_n, lam_t), slip lam_n along (1, s mu).
    Sticking contacts come first, so that the leading block is a principal
    submatrix of A (positive definite).
    """
    columns, rows = [], []  # columns: {lam index: coefficient}; rows: components of v' that vanish
    for i, (mode, _) in enumerate(combination):
        if mode == STICK:
            columns += [{2 * i: 1.0}, {2 * i + 1: 1.0}]
            rows += [2 * i, 2 * i + 1]
    for i, (mode, s) in enumerate(combination):
        if mode == SLIP:
            columns.append({2 * i: 1.0, 2 * i + 1: s * mu[i]})
            rows.append(2 * i)
    lam = [ca.SX(0)] * (2 * len(combination))
    if not columns:
        return lam, ca.SX(1)
    M = [[sum(c * A[r, j] for j, c in column.items()) for column in columns] for r in rows]
    z, regular = _solve(M, [[-b[r]] for r in rows], pivot_tol)
    for k, column in enumerate(columns):
        for j, c in column.items():
            lam[j] = lam[j] + c * z[k][0]
    return lam, regular


def _combination_feasible(A, b, mu, combination, lam, v_tol, lam_tol):
    """The inequalities of one combination at its lam (its equalities hold by construction)."""
    n = 2 * len(combination)

    def velocity(r):
        return sum(A[r, j] * lam[j] for j in range(n)) + b[r]

    ok = ca.SX(1)
    for i, (mode, s) in enumerate(combination):
        lam_n, lam_t = lam[2 * i], lam[2 * i + 1]
        if mode == OPEN:
            ok = ca.logic_and(ok, velocity(2 * i) >= -v_tol)
        elif mode == STICK:
            ok = ca.logic_and(ok, ca.fabs(lam_t) <= mu[i] * lam_n + lam_tol)
        else:
            ok = ca.logic_and(ok, lam_n >= -lam_tol)
            ok = ca.logic_and(ok, s * velocity(2 * i + 1) <= v_tol)  # sliding opposes lam_t
    return ok


def _hard_impulse_enumerated(A, b, mu):
    """(lam, modes, signs, found): the first feasible combination in priority order.

    ``found`` is false when no combination passed (then lam = 0, all open).
    """
    K = len(mu)
    if K > MAX_CONTACTS:
        raise ValueError(f"the hard impulse enumerates 4^K mode combinations; "
                         f"at most {MAX_CONTACTS} contacts, got {K}")
    a_scale = sum(A[j, j] for j in range(2 * K)) / (2 * K)
    v_tol = _FEASIBILITY_TOL * ca.mmax(ca.fabs(b))
    lam_tol = v_tol / a_scale
    lam = ca.SX.zeros(2 * K)
    # The chosen combination as one number, sum_i choice_i 4^i (choice: index in
    # _CHOICES): one if_else per combination instead of one per mode and sign.
    chosen = ca.SX(0)  # all open
    found = ca.SX(0)
    # Built from the least preferred up, so the outermost if_else is the most preferred.
    for combination in reversed(_priority_order(K)):
        lam_c, regular = _combination_impulse(A, b, mu, combination, _PIVOT_TOL * a_scale)
        feasible = ca.logic_and(regular, _combination_feasible(A, b, mu, combination, lam_c, v_tol, lam_tol))
        lam = ca.if_else(feasible, ca.vertcat(*lam_c), lam)
        number = sum(_CHOICES.index(choice) * 4 ** i for i, choice in enumerate(combination))
        chosen = ca.if_else(feasible, number, chosen)
        found = ca.logic_or(found, feasible)
    choice = [ca.fmod(ca.floor(chosen / 4 ** i), 4) for i in range(K)]  # 0 open, 1 stick, 2 slip+, 3 slip-
    modes = ca.vertcat(*[ca.fmin(c, SLIP) for c in choice])
    signs = ca.vertcat(*[(c == 2) - (c == 3) for c in choice])
    return lam, modes, signs, found


# ----------------------------------------------------------------- K contacts: relaxed
def _frozen_modes(modes, signs, mu, rho, rho_sep):
    """Per contact, as SX: stick indicator (0/1), slip coefficient s mu (0 unless slipping), relaxation."""
    K = len(mu)
    stick = [modes[i] == STICK for i in range(K)]
    slip_coefficient = [(modes[i] == SLIP) * signs[i] * mu[i] for i in range(K)]
    relaxation = [ca.if_else(modes[i] == OPEN, rho_sep, rho) for i in range(K)]
    return stick, slip_coefficient, relaxation


def _tangential_rows(A, stick, slip_coefficient):
    """Coefficients of the frozen tangential equations, T lam_t + C lam_n + d(b) = 0 (K x K each).

    Row i: stick ``v'_t,i = 0``; otherwise ``lam_t,i - c_i lam_n,i = 0``
    (c_i = s_i mu_i when slipping, 0 when open).
    """
    K = len(stick)
    T = [[stick[i] * A[2 * i + 1, 2 * j + 1] + (1 - stick[i] if i == j else 0) for j in range(K)]
         for i in range(K)]
    C = [[stick[i] * A[2 * i + 1, 2 * j] - (slip_coefficient[i] if i == j else 0) for j in range(K)]
         for i in range(K)]
    return T, C


def _relaxed_coupled(A, b, mu, modes, signs, rho, rho_sep):
    """(lam_rho SX (2K,), v' at lam_rho SX (2K,)) for K >= 2 contacts, modes frozen."""
    K = len(mu)
    stick, slip_coefficient, relaxation = _frozen_modes(modes, signs, mu, rho, rho_sep)
    T, C = _tangential_rows(A, stick, slip_coefficient)
    d = [stick[i] * b[2 * i + 1] for i in range(K)]
    # lam_t = P lam_n + p. T's pivots are those of the sticking contacts' A_tt block: positive.
    X, _ = _solve(T, [[-C[i][j] for j in range(K)] + [-d[i]] for i in range(K)], _RELAXED_PIVOT_FLOOR)
    P = [row[:K] for row in X]
    p = [row[K] for row in X]
    # Normal velocity as an affine function of the normal impulses: v'_n = At lam_n + bt.
    At = [[A[2 * i, 2 * j] + sum(A[2 * i, 2 * k + 1] * P[k][j] for k in range(K)) for j in range(K)]
          for i in range(K)]
    bt = [b[2 * i] + sum(A[2 * i, 2 * k + 1] * p[k] for k in range(K)) for i in range(K)]

    relaxation = [ca.fmax(r, _MIN_RELAXATION) for r in relaxation]
    lam_n = _relaxed_normal_impulse(At, bt, [1 - (modes[i] == OPEN) for i in range(K)], relaxation)
    lam_t = [sum(P[i][j] * lam_n[j] for j in range(K)) + p[i] for i in range(K)]
    lam = ca.vertcat(*[c for i in range(K) for c in (lam_n[i], lam_t[i])])
    return lam, ca.mtimes(A, lam) + b


def _relaxed_normal_impulse(At, bt, closed, relaxation):
    """lam_n > 0 (K list of SX) with lam_n,i (At lam_n + bt)_i = relaxation_i for every contact.

    Warm start: the frozen modes' hard normal impulse (closed: v'_n = 0,
    open: lam_n = 0), then one sweep of each contact's own closed-form root
    with the others held. Then :data:`CENTERING_STEPS` interior-point
    centring steps: Newton on ``lam_n v_n = rho``, ``v_n = At lam_n + bt``
    with v_n a separate unknown, each step shortened to stay a fraction
    ``_TO_BOUNDARY`` of the way inside lam_n, v_n > 0. Newton on
    ``lam_n (At lam_n + bt) = rho`` alone stalls at the boundary when the
    relaxed root is far from the hard one (coupled contacts, large rho).
    """
    K = len(closed)
    H = [[closed[i] * At[i][j] + (1 - closed[i] if i == j else 0) for j in range(K)] for i in range(K)]
    lam_n = [row[0] for row in _solve(H, [[-closed[i] * bt[i]] for i in range(K)], _RELAXED_PIVOT_FLOOR)[0]]
    # The closed-form root continues the hard impulse when At_ii > 0. A closed
    # contact with At_ii <= 0 (slipping, near Painleve's paradox) keeps its hard
    # impulse, kept positive.
    for i in range(K):
        beta = bt[i] + sum(At[i][j] * lam_n[j] for j in range(K) if j != i)
        own_root = relaxed_root(ca.fmax(At[i][i], _CURVATURE_FLOOR), beta, relaxation[i])
        painleve = ca.logic_and(closed[i], At[i][i] <= 0)
        lam_n[i] = ca.if_else(painleve, ca.fmax(lam_n[i], _MIN_IMPULSE), own_root)
    v_n = [relaxation[i] / lam_n[i] for i in range(K)]
    for _ in range(CENTERING_STEPS):
        gap = [bt[i] + sum(At[i][j] * lam_n[j] for j in range(K)) - v_n[i] for i in range(K)]
        newton = [[lam_n[i] * At[i][j] + (v_n[i] if i == j else 0) for j in range(K)] for i in range(K)]
        rhs = [[relaxation[i] - lam_n[i] * (v_n[i] + gap[i])] for i in range(K)]
        d_lam = [row[0] for row in _solve(newton, rhs, _RELAXED_PIVOT_FLOOR)[0]]
        d_v = [sum(At[i][j] * d_lam[j] for j in range(K)) + gap[i] for i in range(K)]
        step = ca.SX(1)
        for value, change in zip(lam_n + v_n, d_lam + d_v):
            inside = _TO_BOUNDARY * value
            step = ca.fmin(step, inside / ca.fmax(-change, inside))
        lam_n = [lam_n[i] + step * d_lam[i] for i in range(K)]
        v_n = [v_n[i] + step * d_v[i] for i in range(K)]
    return lam_n


def _implicit_jacobians(A, b, mu, modes, signs, rho, rho_sep, wrts):
    """S d(A lam + b)/dwrt at fixed lam = lam_rho, for each wrt: the implicit formula."""
    lam_rho, S = relaxed_sensitivity(A, b, mu, modes, signs, rho, rho_sep)
    lam_fixed = ca.SX.sym("lam_fixed", 2 * len(mu))
    velocity = ca.mtimes(A, lam_fixed) + b
    return [ca.mtimes(S, ca.substitute(ca.jacobian(velocity, w), lam_fixed, lam_rho)) for w in wrts]


def _implicit_sensitivity(A, lam, v, stick, slip_coefficient):
    """-(dF/dlam)^-1 diag(w) at (lam, v = A lam + b), SX (2K, 2K).

    F, per contact: ``lam_n v'_n - rho_i`` (normal row), and ``v'_t`` (stick)
    or ``lam_t - c lam_n`` (otherwise). With v' = A lam + b linear in A and b,
    dF/dxi = diag(w) dv'/dxi at fixed lam, w = (lam_n,i, stick_i).
    """
    K = len(stick)
    F_lam = [[None] * (2 * K) for _ in range(2 * K)]
    for i in range(K):
        n, t = 2 * i, 2 * i + 1
        for j in range(2 * K):
            F_lam[n][j] = lam[n] * A[n, j] + (v[n] if j == n else 0)
            F_lam[t][j] = stick[i] * A[t, j] + (1 - stick[i] if j == t else 0) \
                - (slip_coefficient[i] if j == n else 0)
    weights = [w for i in range(K) for w in (lam[2 * i], stick[i])]
    # Eliminate the tangential unknowns first: their pivots are 1 or those of A_tt (positive).
    order = [2 * i + 1 for i in range(K)] + [2 * i for i in range(K)]
    M = [[F_lam[r][c] for c in order] for r in order]
    R = [[-weights[r] if c == r else 0 for c in order] for r in order]
    X, _ = _solve(M, R, _RELAXED_PIVOT_FLOOR)
    S = ca.SX(2 * K, 2 * K)
    for a, r in enumerate(order):
        for c_index, c in enumerate(order):
            S[r, c] = X[a][c_index]
    return S
