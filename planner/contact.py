"""One point contact on flat ground: the hard impulse and its relaxed gradient.

Everything here builds CasADi SX expressions. The contact velocity after the
step is ``v' = A lam + b`` with ``A = J M^-1 J^T`` (2x2, normal row first, then
tangential) and ``b = J (qd + dt M^-1 (B u - c)) + [phi/dt, 0]`` (drift
compensation: ``v'_n >= -phi/dt`` keeps the foot out of the ground).

The hard impulse (used in every rollout) solves the complementarity problem
``0 <= lam_n _|_ v'_n >= 0``, ``|lam_t| <= mu lam_n`` with maximal dissipation,
exactly, in one of three modes:

- open  (``b_n >= 0``): ``lam = 0``;
- stick: ``lam = -A^-1 b`` when it lies in the friction cone;
- slip:  ``lam_t = s mu lam_n``, ``lam_n = -b_n / (A_nn + s mu A_nt)``,
  ``s = sign(stick lam_t)``.

The relaxed impulse (Kim et al.) replaces ``lam_n v'_n = 0`` by
``lam_n v'_n = rho``. In each mode the normal velocity is affine in ``lam_n``,
``v'_n = a lam_n + beta``, so the relaxed root solves
``a lam_n^2 + beta lam_n - rho = 0``, a smooth function of (x, u). Its
algorithmic derivative is exactly the implicit-function formula
``dlam/dxi = -(A + rho D)^-1 (dA/dxi lam + db/dxi)``, ``D = diag(1/lam_n^2, 0)``,
evaluated at the relaxed root. The mode is frozen at the hard solution's mode;
separating contacts (open) use ``rho_sep`` and relax the normal impulse only.
``rho = rho_sep = 0`` gives the exact hard-contact gradient.
"""

from __future__ import annotations

import casadi as ca

OPEN, STICK, SLIP = 0, 1, 2
MODE_NAMES = {OPEN: "open", STICK: "stick", SLIP: "slip"}

# Added under square roots so that the derivative stays finite at b = 0 when
# rho = 0 (CasADi's if_else evaluates every branch, and a NaN in an unused
# branch still poisons derivatives). sqrt(1e-30) = 1e-15 N s: far below any
# impulse the robots produce.
_SQRT_FLOOR = 1e-30


def _stick_reduction(A, b):
    """Normal velocity as an affine function of lam_n when v'_t = 0 is enforced."""
    a = A[0, 0] - A[0, 1] * A[1, 0] / A[1, 1]
    beta = b[0] - A[0, 1] * b[1] / A[1, 1]
    return a, beta


def _slip_reduction(A, b, s, mu):
    """Normal velocity as an affine function of lam_n when lam_t = s mu lam_n."""
    a = A[0, 0] + s * mu * A[0, 1]
    return a, b[0]


def hard_impulse(A, b, mu):
    """Exact impulse (lam_n, lam_t) and mode (0 open, 1 stick, 2 slip), as SX."""
    a_st, beta_st = _stick_reduction(A, b)
    lam_n_stick = -beta_st / a_st
    lam_t_stick = -(A[1, 0] * lam_n_stick + b[1]) / A[1, 1]
    in_cone = ca.fabs(lam_t_stick) <= mu * lam_n_stick

    s = ca.sign(lam_t_stick)
    a_sl, beta_sl = _slip_reduction(A, b, s, mu)
    lam_n_slip = -beta_sl / ca.fmax(a_sl, 1e-12)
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


def relaxed_impulse(A, b, mu, mode, s, rho, rho_sep):
    """Relaxed impulse whose derivative is the gradient DDP uses, as SX.

    ``mode`` and ``s`` come from :func:`hard_impulse` at the same point and
    are treated as constants by differentiation (the mode is frozen).
    """
    a_st, beta_st = _stick_reduction(A, b)
    ln_stick = relaxed_root(a_st, beta_st, rho)
    lt_stick = -(A[1, 0] * ln_stick + b[1]) / A[1, 1]

    a_sl, beta_sl = _slip_reduction(A, b, s, mu)
    ln_slip = relaxed_root(ca.fmax(a_sl, 1e-12), beta_sl, rho)
    lt_slip = s * mu * ln_slip

    ln_open = relaxed_root(A[0, 0], b[0], rho_sep)

    lam_n = ca.if_else(mode == OPEN, ln_open, ca.if_else(mode == STICK, ln_stick, ln_slip))
    lam_t = ca.if_else(mode == OPEN, 0, ca.if_else(mode == STICK, lt_stick, lt_slip))
    return ca.vertcat(lam_n, lam_t)
