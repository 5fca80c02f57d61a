"""Quadratic tracking cost with soft state ranges, and an optional foot-gap term.

Stage cost  l(x, u) = 1/2 (x - x_ref)^T P (x - x_ref) + 1/2 u^T R u + pen(x) [+ gap(x)]
terminal    l_N(x)  = 1/2 (x - x_ref)^T P_N (x - x_ref) + pen(x)
with diagonal P, R, P_N and the soft range penalty
pen(x) = w/2 * sum_i (max(0, x_i - hi_i)^2 + max(0, lo_i - x_i)^2),
which keeps states (a joint angle, a leg length) inside a range
without a hard constraint. The weights are runtime inputs of the compiled
functions: changing them never recompiles.

The foot-gap term (optional; design.md "The foot-gap term", eq. (S1)-(S3)).
It is a function of the state alone (no time, phase or contact schedule):
with d(q) = c^T phi(q) the front contacts' mean height minus the hind ones'
(c_k = +1/n_front for a front contact, -1/n_hind for a hind one, from the
robot's standing pose) and d' = (d phi/d q c)^T qd its rate,

    r(x)     = (d^2 + s^2 d'^2 - h^2) / (2 h)                             (S1)
    gap(x)   = w_g/2 r^2

target h > 0 (m), rate scale s >= 0 (s). With s = 0, r ~ |d| - h near
|d| = h: the term rewards one end's foot being h above the other's, either
way round, and penalises both at the same height (r = -h/2 at d = 0).
With s > 0 the residual is zero on the ellipse d^2 + s^2 d'^2 = h^2: a
front-hind see-saw of amplitude h (a held rear, d' = 0 at |d| < h, is not
on it). Its derivatives, with g = d r / d x (dense in the nq positions and,
for s > 0, velocities),

    gap_x  = w_g r g                                                       (S2)
    gap_xx ~ (sqrt(w_g) g) (sqrt(w_g) g)^T        (Gauss-Newton, rank one)   (S3)

The exact Hessian w_g (g g^T + r d^2 r / dx^2) is indefinite where r < 0
(|d| < h: at d = 0 it is -w_g/2 dd/dq dd/dq^T in the positions, a maximum of
the cost); (S3) drops the second term, i.e. clips that negative curvature to
zero, so l_xx stays positive semi-definite and no extra regularisation is
needed. The backward pass takes (S3) as the factor ``lxr = sqrt(w_g) g``
beside the diagonal l_xx (Q_xx += lxr lxr^T). The term is on the stage cost
only.

The term exists in the generated code only when a planner is built with a
gap (``gap`` below, the coefficients c; the scenario's weight w_g > 0): its two
parameters (w_g, h, s) then follow the others in the parameter vector, and
with no gap the functions, the parameter vector and the generated C are
exactly those without the term.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.settings import check as check_settings
from planner.settings import length_of, setting

# Bounds beyond this are "no bound"; kept finite so 0 * bound is never NaN.
NO_BOUND = 1e9


@dataclass(frozen=True)
class CostWeights:
    """Diagonal weights and soft state ranges. Scenario table: [cost]."""

    state: tuple[float, ...] = setting(rule=">= 0", length="nx")          # diag(P)
    control: tuple[float, ...] = setting(rule="> 0", length="nu")         # diag(R): positive definite
    terminal: tuple[float, ...] | None = setting(None, ">= 0", length="nx")  # diag(P_N); None: as state
    state_lower: tuple[float, ...] | None = setting(None, finite=False, length="nx")  # soft bounds; None: none
    state_upper: tuple[float, ...] | None = setting(None, finite=False, length="nx")
    range_weight: float = setting(1000.0, ">= 0")                         # w of the soft range penalty
    # The foot-gap term (S1): absent (and out of the generated code) at weight 0.
    foot_gap_weight: float = setting(0.0, ">= 0")                         # w_g
    foot_gap_target: float = setting(0.05, "> 0")                         # h (m)
    foot_gap_rate_scale: float = setting(0.0, ">= 0")                     # s (s): 0, the heights only

    @property
    def shaped(self) -> bool:
        """Whether the foot-gap term is on (its planner must be built with a gap)."""
        return self.foot_gap_weight > 0

    def check(self, nx: int, nu: int) -> None:
        """Raise ValueError naming the field when a length or a rule is broken."""
        lengths = {"nx": nx, "nu": nu}
        for f in dataclasses.fields(self):
            value, n = getattr(self, f.name), lengths.get(length_of(f))
            if value is not None and n is not None and len(value) != n:
                raise ValueError(f"cost.{f.name}: must have {n} entries, got {len(value)}")
        check_settings(self, "cost")

    def vector(self, nx: int, nu: int, shaped: bool = False) -> np.ndarray:
        """The flat parameter vector the compiled functions take: [P, R, P_N, lo, hi, w]
        (shaped: a planner with the foot-gap term, [..., w_g, h, s])."""
        self.check(nx, nu)
        if self.shaped and not shaped:
            raise ValueError("cost.foot_gap_weight > 0 needs a planner built with the foot-gap term")
        lo = np.full(nx, -NO_BOUND) if self.state_lower is None else np.clip(self.state_lower, -NO_BOUND, NO_BOUND)
        hi = np.full(nx, NO_BOUND) if self.state_upper is None else np.clip(self.state_upper, -NO_BOUND, NO_BOUND)
        terminal = self.state if self.terminal is None else self.terminal
        gap = [self.foot_gap_weight, self.foot_gap_target, self.foot_gap_rate_scale] if shaped else []
        return np.concatenate([self.state, self.control, terminal, lo, hi, [self.range_weight], gap]).astype(float)


GAP_PARAMETERS = 3  # w_g, h, s


def parameter_count(nx: int, nu: int, shaped: bool = False) -> int:
    return 4 * nx + nu + 1 + (GAP_PARAMETERS if shaped else 0)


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


def gap_residual(x, d, h, s):
    """r(x) of (S1) and its gradient g = dr/dx, as SX. d: SX function (q) -> the foot gap d(q)."""
    nx = x.numel()
    q, qd = x[:nx // 2], x[nx // 2:]
    gap = d(q)
    rate = ca.mtimes(ca.jacobian(gap, q), qd)   # d' = (dd/dq) qd
    r = (gap * gap + s * s * rate * rate - h * h) / (2 * h)
    return r, ca.jacobian(r, x).T


def gap_term(x, w, nx: int, nu: int, d):
    """(value, gradient, Gauss-Newton factor lxr) of the foot-gap term (S1)-(S3), as SX."""
    base = parameter_count(nx, nu)
    wg, h, s = w[base], w[base + 1], w[base + 2]
    r, g = gap_residual(x, d, h, s)
    return 0.5 * wg * r * r, wg * r * g, ca.sqrt(wg) * g


def stage(x, u, x_ref, w, nx: int, nu: int, ranged=None, gap=None):
    """(l, l_x, l_u, diag l_xx, diag l_uu) of the stage cost, as SX; with a gap, a sixth: lxr,
    the Gauss-Newton factor of the foot-gap term's Hessian (l_xx = diag + lxr lxr^T).

    ranged: the state indices the soft range penalty may act on (None: all).
    gap: None (no foot-gap term), or the SX function q -> d(q) of (S1); w then has its parameters.
    """
    P, R, _, lo, hi, weight = split(w, nx, nu)
    e = x - x_ref
    pen, pen_x, pen_xx = _range_penalty(x, lo, hi, weight, range(nx) if ranged is None else ranged)
    value = 0.5 * ca.dot(P * e, e) + 0.5 * ca.dot(R * u, u) + pen
    if gap is None:
        return value, P * e + pen_x, R * u, P + pen_xx, R
    g_value, g_x, lxr = gap_term(x, w, nx, nu, gap)
    return value + g_value, P * e + pen_x + g_x, R * u, P + pen_xx, R, lxr


def terminal(x, x_ref, w, nx: int, nu: int, ranged=None):
    """(l_N, l_N x, diag l_N xx) of the terminal cost, as SX."""
    _, _, PN, lo, hi, weight = split(w, nx, nu)
    e = x - x_ref
    pen, pen_x, pen_xx = _range_penalty(x, lo, hi, weight, range(nx) if ranged is None else ranged)
    return 0.5 * ca.dot(PN * e, e) + pen, PN * e + pen_x, PN + pen_xx
