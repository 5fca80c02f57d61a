"""Control-limited iLQR (Gauss-Newton DDP) with a compiled hot path.

One iteration, each step one call into CasADi-generated C (the line search
one call per batch of step sizes; functions and arguments are bound by name,
see compiled.FastCall):

1. ``linearize``: the velocity rows G = d qd'/d(x, u) of (Fx, Fu) along
   (X, U) with the model's relaxed contact gradient (the position rows follow
   from the integrator, Fx = E + T Gx, Fu = T Gu), and the cost's l_x, l_u,
   diag l_xx, diag l_uu;
2. ``backward``, N steps unrolled: the Q terms of Kim et al.'s eqs. (20)-(24)
   (Gauss-Newton, no dynamics Hessians; (23) corrected to Q_ux = l_ux + Fu^T V_xx' Fx),
   Tassa's regularisation V_xx' + mu I, the box QP on the
   regularised Q_uu with the clamped rows of K zeroed, the value function
   (see ``value_gradient`` in DDPSettings) and the predicted-reduction terms;
3. ``line_search``: rollouts of the policy u = ubar + alpha d + K (x - xbar)
   (clipped to the limits) for a batch of step sizes, each with its cost,
   and the choice of the largest alpha passing Armijo's test
   ``J' < J - gamma * expected(alpha)``, ``expected(alpha) = -(alpha dV1 +
   alpha^2 dV2)`` (dV1 = sum d^T Q_u, dV2 = sum 1/2 d^T Q_uu d: the quadratic
   model's predicted reduction at that step size). The largest step sizes
   are tried first (``first_batch`` of them); the others only if none passes
   (in one call, or ``later_batch`` at a time).

With ``shooting = "multiple"`` (feasibility-driven DDP, docs/design.md
(M1)-(M6)) a problem may be loaded with a state guess X0 that breaks the
dynamics: ``defects`` evaluates its cost and defects, and while any defect is
nonzero the iteration uses ``gapped_backward`` (the defects in the value
gradient) and ``gapped_line_search`` (a step alpha closes a fraction alpha of
every defect; the expected reduction has the gap terms). After a full step
the trajectory is a rollout again and the single-shooting functions take over.

Python runs Tassa's Levenberg-Marquardt schedule on mu and the stopping
tests. All arrays are preallocated once and bound to the compiled functions
through ``Function.buffer()``; the output arrays of one function are the
input arrays of the next, so nothing is allocated per iteration. Arrays are
time-major: X[N+1, nx], U[N, nu], Gx[N, nq, nx], Gu[N, nq, nu], K[N, nu, nx],
d[N, nu].

The public steps: ``load`` a problem, ``iterate`` once (or ``linearize``,
``backward_pass``, ``line_search`` one by one), ``snapshot`` / ``restore``
the solver's state; ``solve`` is load + iterate until a stop.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from ciddp.planner import boxqp, cost
from ciddp.planner.compiled import FastCall, compile_functions, inputs_key, load_by_inputs
from ciddp.planner.cost import NO_SHAPING
from ciddp.planner.model import CSE, Model
from ciddp.planner.settings import check as check_settings
from ciddp.planner.settings import check_rule, compile_key, compile_time, run_time, same_compiled_code

# The six derivative arrays of linearize, in this order everywhere (function
# arguments, DDP attributes): dynamics velocity rows, then the cost's.
DERIVATIVES = ("Gx", "Gu", "lx", "lu", "lxx", "luu")
# With height terms (planner.cost (H3)) a seventh: the Gauss-Newton factor of their Hessian.
HEIGHT_FACTOR = "lxr"
VALUE_GRADIENTS = ("model", "first_order")
SHOOTINGS = ("single", "multiple")
RHO_SCHEDULE_ON = ("accepted", "iteration", "rejected")
# Multiple shooting: a step whose quadratic model predicts a cost increase
# (closing gaps can cost) is accepted while the actual increase is below this
# multiple of the predicted one (Crocoddyl's th_acceptnegstep).
NEGATIVE_STEP_FACTOR = 2.0
# The horizon N's rule, its one definition: MPCSettings.horizon (the scenario's key) is
# horizon_setting(), and DDP checks its N against the same rule. The generated C grows with N
# (the backward pass is unrolled over it).
HORIZON_RULE = "in [1, 1000]"
# Floor of |J| in the relative stopping tests (reduction < tolerance * max(|J|, this)): a cost
# of exactly 0 (a problem solved at its reference) stops on a reduction below tolerance * 1e-12
# instead of never; far below any cost the scenarios' weights produce.
COST_SCALE_FLOOR = 1e-12
# A backward pass whose steps d sum to this or more in absolute value has overflowed: it fails
# (the comparison is false for NaN and Inf too). Just below the largest double, 1.8e308.
STEP_OVERFLOW = 1e300
# A trajectory with an entry beyond this is "diverged" (the plant's divergence bound, MAX_VALUE
# in controller/plant.py): never accepted as a plan.
DIVERGED_STATE = 1e10


def horizon_setting(default: int = 50):
    """The horizon N as a settings field (MPCSettings.horizon): compile-time, HORIZON_RULE."""
    return compile_time(default, HORIZON_RULE)


class StopReason(enum.StrEnum):
    """Why a solve stopped (a str: ``StopReason.CONVERGED == "converged"``)."""

    CONVERGED = "converged"                  # predicted or actual reduction below the tolerance
    MAX_ITER = "max_iter"
    REGULARIZATION_MAX = "regularization_max"  # Q_uu not positive definite for any mu up to reg_max
    NO_DESCENT = "no_descent"                # no step size passed Armijo's test for any mu up to reg_max
    INITIAL_ROLLOUT_DIVERGED = "initial_rollout_diverged"  # the starting controls give no finite cost


# After these the regularisation starts afresh at the next solve.
GIVE_UPS = frozenset({StopReason.REGULARIZATION_MAX, StopReason.NO_DESCENT, StopReason.INITIAL_ROLLOUT_DIVERGED})


@dataclass(frozen=True)
class DDPSettings:
    """Solver settings. Scenario table: [ddp].

    Compile-time: decides the generated C (DDP.fresh() needs it unchanged). Run-time: read by
    the Python iteration, or an argument of the compiled functions."""

    # run-time (Python): iterations per solve() unless the caller says otherwise
    max_iter: int = run_time(100, ">= 1")
    # run-time (Python): stop when the relative cost reduction falls below this
    tolerance: float = run_time(1e-6, ">= 0")
    # run-time (the line search's "armijo" argument): accept J' < J - gamma * expected reduction
    armijo_gamma: float = run_time(0.01, "in (0, 1)")
    # compile-time: line-search step sizes, 1 .. min_alpha geometrically (with the two batches below,
    # the line-search functions' batch sizes)
    n_alphas: int = compile_time(8, "in [1, 64]")
    # run-time (the "alphas" argument): the smallest step size
    min_alpha: float = run_time(1e-3, "in (0, 1]")
    # compile-time: step sizes tried in the line search's first call (the largest); the others only
    # if none passes
    first_batch: int = compile_time(1, ">= 1")
    # compile-time: step sizes per later call, largest first, until one passes (0: all the others
    # in one call)
    later_batch: int = compile_time(0, ">= 0")
    # run-time (Python): Levenberg-Marquardt mu at the first solve and after a give-up
    reg_init: float = run_time(1e-6, ">= 0")
    # run-time (Python): Tassa's schedule: mu below this is set to 0
    reg_min: float = run_time(1e-6, ">= 0")
    # run-time (Python): give up above this
    reg_max: float = run_time(1e10, "> 0")
    # run-time (Python): Tassa's dmu step
    reg_factor: float = run_time(1.6, "> 1")
    # compile-time: box QPs of at most this many controls are solved exactly by enumerating their
    # 3^nu active sets (0: never); larger ones by projected Newton
    boxqp_enumeration_max: int = compile_time(boxqp.ENUMERATION_MAX, "in [0, 3]")
    # compile-time: projected-Newton iterations (unrolled; 3 solve 92 % of random 4-D QPs exactly,
    # the rest approximately: boxqp.py)
    boxqp_iterations: int = compile_time(3, "in [1, 20]")
    # The value gradient V_x the backward pass hands to the previous step:
    # "model": Q_x + K^T Q_uu d + K^T Q_u + Q_ux^T d (Tassa et al.), the
    #   gradient of the quadratic model's value under the new policy: the
    #   full step is the model's optimum, so a control moving onto its limit
    #   is anticipated upstream in the same iteration;
    # "first_order": Q_x + K^T Q_u (as Crocoddyl), for which dV1 is the exact
    #   derivative of the cost along the line search's path, so every step is
    #   a descent direction; it takes far fewer iterations when controls jump
    #   between their limits (a swing-up from rest). The two agree
    #   without clamped controls and regularisation.
    # compile-time: the backward pass's (B1)
    value_gradient: str = compile_time("model", choices=VALUE_GRADIENTS)
    # "single": every iterate is a rollout of its controls from x0 (feasible);
    # "multiple": feasibility-driven DDP (Mastalli et al. 2020, Crocoddyl's
    #   SolverFDDP): the states are decision variables too, a warm start may
    #   carry defects f(x_k, u_k) - x_k+1 (and x0 - X_0), and a step of size
    #   alpha closes a fraction alpha of every defect; see (M1)-(M6) in
    #   docs/design.md. Iterates without defects are single-shooting ones.
    # compile-time: "multiple" builds the gapped functions too
    shooting: str = compile_time("single", choices=SHOOTINGS)
    # The relaxation tightened within a solve (docs/studies.md, "1. Stalling"): each solve starts
    # at the model's (rho, rho_sep) and divides both by rho_schedule_factor after the line searches
    # rho_schedule_on names, each down to rho_schedule_floor (or its start, if lower), so that the
    # relaxed gradient comes closer to the hard rollout the line search measures.
    # run-time (the "rho" argument): 1 = off, the relaxation fixed
    rho_schedule_factor: float = run_time(1.0, ">= 1")
    # run-time (the "rho" argument): the smallest rho the schedule reaches
    rho_schedule_floor: float = run_time(1e-4, ">= 0")
    # run-time (Python): when the schedule divides rho: "accepted" after each accepted step (as the
    # solve converges); "iteration" after every iteration with a line search, a rejected one too
    # (then the stalled iteration is retried with a tighter, less wrong gradient); "rejected" after
    # a rejected line search only (rho stays as it is while steps are accepted)
    rho_schedule_on: str = run_time("accepted", choices=RHO_SCHEDULE_ON)


@dataclass
class DDPResult:
    """What solve() returns. Every array is finite (a diverging rollout is never accepted)."""

    X: np.ndarray            # [N+1, nx] state trajectory
    U: np.ndarray            # [N, nu] controls
    K: np.ndarray            # [N, nu, nx] feedback gains (clamped rows zero)
    cost: float              # J(X, U); +inf when no finite trajectory exists (ok = False)
    ok: bool                 # False only when no finite trajectory could be produced
    stop_reason: StopReason
    iterations: int
    impulses: np.ndarray     # [N, K, 2] hard contact impulses (N s) along (X, U), (normal, tangential)
                             # per contact (impulse_shape)
    costs: list = field(default_factory=list)      # cost after each accepted step (index 0: initial)
    expected: list = field(default_factory=list)   # expected reduction of each accepted step
    actual: list = field(default_factory=list)     # actual reduction of each accepted step
    alphas: list = field(default_factory=list)     # step size of each line search (0: rejected)
    regularization: list = field(default_factory=list)  # mu used in each iteration
    solve_s: float = 0.0
    gap: float = 0.0         # largest |defect| of (X, U) at the end (multiple shooting; 0: a rollout)


@dataclass(frozen=True)
class Iteration:
    """What one iterate() did."""

    cost: float                  # J after the iteration (unchanged unless a step was accepted)
    alpha: float | None          # the accepted step size; 0.0: every one rejected; None: no line search
    expected: float              # predicted reduction of the accepted step (0 if none)
    actual: float                # J before minus J after
    regularization: float        # the mu the backward pass used
    stop: StopReason | None      # set when a solve stops after this iteration


@dataclass(frozen=True)
class SolverState:
    """A snapshot of everything the next iteration depends on (restore() puts it back)."""

    x0: np.ndarray
    X_ref: np.ndarray
    weights: np.ndarray
    X: np.ndarray
    U: np.ndarray
    d_warm: np.ndarray
    cost: float
    mu: float
    dmu: float
    gaps: np.ndarray        # multiple shooting's defects [N+1, nx] (zeros for a rollout)
    impulses: np.ndarray    # [N, K, 2] the hard impulses along (X, U)


# ---------------------------------------------------------------- symbolic pieces
def derivative_names(shaped: bool = False) -> tuple[str, ...]:
    """The arrays linearize gives and backward takes: DERIVATIVES, and lxr with height terms."""
    return DERIVATIVES + ((HEIGHT_FACTOR,) if shaped else ())


def _parameters(model: Model, rocking, shaping) -> ca.SX:
    return ca.SX.sym("w", cost.parameter_count(model.nx, model.nu, rocking is not None, shaping))


def _stage_cost(model: Model, x, u, xr, w, ranged, rocking, shaping):
    """(l, l_x, l_u, diag l_xx, diag l_uu, lxr) of the stage cost with its optional terms; lxr:
    the height terms' Gauss-Newton factor (shaping.rows x nx; None without them)."""
    l, lx, lu, lxx, luu = cost.stage(x, u, xr, w, model.nx, model.nu, ranged, rocking)
    if not shaping:
        return l, lx, lu, lxx, luu, None
    geometry, q = model.system.contact, model.system.q
    heights = ca.substitute(geometry.phi, q, x[:model.nq])
    offsets = offsets_ref = None
    if shaping.placement:  # (H7): d(q) at the state and at the reference
        if geometry.horizontal is None or geometry.base_horizontal is None:
            raise ValueError(f"{model.name}: the placement term needs the contacts' horizontal positions")
        d = cost.heading_offsets(geometry.horizontal, geometry.base_horizontal, q, shaping.heading)
        offsets, offsets_ref = ca.substitute(d, q, x[:model.nq]), ca.substitute(d, q, xr[:model.nq])
    slips = tangential_velocities(model, x) if shaping.slip else None
    value, grad, rows = cost.height_terms(x, w, model.nx, model.nu, heights, shaping, rocking is not None,
                                          offsets, offsets_ref, slips)
    return l + value, lx + grad, lu, lxx, luu, rows


def tangential_velocities(model: Model, x) -> ca.SX:
    """v(x) of planner.cost (H9), (K, dim - 1) as SX of x: each contact's tangential rows of the contact
    Jacobian (the velocity of the point friction acts on, along x and, in 3-D, y) times qd."""
    geometry, dim, nq = model.system.contact, model.contact_dim, model.nq
    J = ca.substitute(geometry.jacobian, model.system.q, x[:nq])
    return ca.horzcat(*[J[[dim * i + a for i in range(geometry.count)], :] @ x[nq:] for a in range(1, dim)])


def _stage_functions(model: Model, ranged, rocking=None, shaping=NO_SHAPING):
    nx, nu = model.nx, model.nu
    x, u, xr = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("x_ref", nx)
    w = _parameters(model, rocking, shaping)
    l, lx, lu, lxx, luu, lxr = _stage_cost(model, x, u, xr, w, ranged, rocking, shaping)
    lN, lNx, lNxx = cost.terminal(x, xr, w, nx, nu, ranged)
    x_next = model.step_function(x, u)
    # The hard impulse is an intermediate of the step: with CSE, outputting it costs a store.
    lam = model.impulse_function(x, u)[0]
    roll_step = ca.Function("roll_step", [x, u, xr, w], [x_next, l, lam],
                            ["x", "u", "x_ref", "w"], ["x_next", "l", "lam"], CSE)
    terminal = ca.Function("terminal", [x, xr, w], [lN, ca.densify(lNx), ca.densify(lNxx)],
                           ["x", "x_ref", "w"], ["l", "lx", "lxx"], CSE)
    rho = ca.SX.sym("rho", 2)
    Gx, Gu = model.velocity_jacobian_function(x, u, rho[0], rho[1])
    outputs = [Gx.T, Gu.T, ca.densify(lx), ca.densify(lu), ca.densify(lxx), ca.densify(luu)]
    if shaping:  # transposed: the numpy view comes out as [N, rows, nx]
        outputs.append(ca.densify(lxr.T))
    lin_step = ca.Function("lin_step", [x, u, xr, w, rho], outputs,
                           ["x", "u", "x_ref", "w", "rho"], list(derivative_names(bool(shaping))), CSE)
    return roll_step, terminal, lin_step


def backward_step(model: Model, settings: DDPSettings, n_rows: int = 0) -> ca.Function:
    """One step of the backward pass, as the compiled backward unrolls it N times.

    (Vx_next, Vxx_next, Gx, Gu, lx, lu, lxx, luu, u, d_warm, mu[, lxr]) -> (Vx, Vxx, K, d, dV1, dV2, pd):
    Vx_next (nx), Vxx_next (nx x nx): the value function at the next step;
    Gx, Gu: the velocity rows of Fx, Fu; lxx, luu: diagonals; u: the current
    control; d_warm: the box QP's warm start; mu: the regularisation; lxr (n_rows > 0): the
    height terms' Gauss-Newton factor, transposed (nx x n_rows), whose lxr lxr^T Q_xx adds. Gx, Gu
    and K are in the hot path's memory layout, as CasADi matrices transposed
    (nx x nq, nu x nq, nx x nu), so that their C-order numpy views are
    Gx[nq, nx], Gu[nq, nu], K[nu, nx].
    """
    check_settings(settings, "ddp")  # value_gradient among VALUE_GRADIENTS, as every field's rule
    nx, nu, nq = model.nx, model.nu, model.nq
    Vx, Vxx = ca.SX.sym("Vx_next", nx), ca.SX.sym("Vxx_next", nx, nx)
    GxT, GuT = ca.SX.sym("GxT", nx, nq), ca.SX.sym("GuT", nu, nq)
    lx, lu, lxx, luu = ca.SX.sym("lx", nx), ca.SX.sym("lu", nu), ca.SX.sym("lxx", nx), ca.SX.sym("luu", nu)
    u, d_warm, mu = ca.SX.sym("u", nu), ca.SX.sym("d_warm", nu), ca.SX.sym("mu")
    lxrT = ca.SX.sym("lxr", nx, n_rows)
    # Fx = E + T Gx and Fu = T Gu with constant E, T (the integrator's
    # position rows). Multiplying through T and E by hand instead of forming
    # Fx removes about 40 % of the products below.
    E_np, T_np = model.integrator_structure()
    E, T = ca.sparsify(ca.DM(E_np)), ca.sparsify(ca.DM(T_np))
    TtT, TtE = ca.sparsify(ca.DM(T_np.T @ T_np)), ca.sparsify(ca.DM(T_np.T @ E_np))
    Gx, Gu = GxT.T, GuT.T
    Fx = E + ca.mtimes(T, Gx)
    VT = ca.mtimes(Vxx, T)                                # nx x nq
    V_Fx = ca.mtimes(Vxx, E) + ca.mtimes(VT, Gx)          # Vxx Fx
    Tt_V_Fx = ca.mtimes(T.T, V_Fx)                        # T^T Vxx Fx, nq x nx
    # (20) Q_x = l_x + Fx^T V_x;  (21) Q_u = l_u + Fu^T V_x  (docs/design.md, "DDP")
    Qx = lx + ca.mtimes(Fx.T, Vx)
    Qu = lu + ca.mtimes(Gu.T, ca.mtimes(T.T, Vx))
    Et_V_Fx = ca.mtimes(E.T, V_Fx)
    # (22) Q_xx = l_xx + Fx^T V_xx Fx: symmetric, upper triangle only
    Qxx = ca.SX.zeros(nx, nx)
    for i in range(nx):
        for j in range(i, nx):
            Qxx[i, j] = Et_V_Fx[i, j] + ca.dot(Gx[:, i], Tt_V_Fx[:, j]) + (lxx[i] if i == j else 0)
            if n_rows:  # (H3): the height terms' low-rank Gauss-Newton Hessian
                Qxx[i, j] += ca.dot(lxrT[i, :], lxrT[j, :])
            Qxx[j, i] = Qxx[i, j]
    # (24) Q_uu = l_uu + Fu^T V_xx Fu;  (23), corrected: Q_ux = l_ux + Fu^T V_xx Fx (l_ux = 0)
    Quu = ca.diag(luu) + ca.mtimes([Gu.T, T.T, VT, Gu])
    Qux = ca.mtimes(Gu.T, Tt_V_Fx)
    # Tassa 2012: regularise V_xx (a state-space penalty, mu Fu^T Fu and
    # mu Fu^T Fx) rather than Q_uu.
    Quu_reg = Quu + mu * ca.mtimes([Gu.T, TtT, Gu])
    Qux_reg = Qux + mu * ca.mtimes(Gu.T, TtE + ca.mtimes(TtT, Gx))
    # (25) as a box QP: min_d 1/2 d^T Q~_uu d + Q_u^T d within the limits; K = -Q~_uu,free^-1 Q~_ux
    d, free, pd, L = boxqp.solve_sx(Quu_reg, Qu, model.u_min - u, model.u_max - u, d_warm,
                                    settings.boxqp_iterations, enumeration_max=settings.boxqp_enumeration_max)
    K = -boxqp.cholesky_solve(L, ca.diag(free) @ Qux_reg)  # clamped rows: zero
    # (26') the expected reduction's terms: -(alpha dV1 + alpha^2 dV2) at step size alpha
    dV1 = ca.dot(d, Qu)
    dV2 = 0.5 * ca.dot(d, ca.mtimes(Quu, d))
    if settings.value_gradient == "model":  # (B1)
        Vx_new = Qx + ca.mtimes(K.T, ca.mtimes(Quu, d) + Qu) + ca.mtimes(Qux.T, d)
    else:
        Vx_new = Qx + ca.mtimes(K.T, Qu)
    # (B2) Vxx = Qxx + K^T Quu K + K^T Qux + Qux^T K, symmetric: upper triangle only.
    QuuK_Qux = ca.mtimes(Quu, K) + Qux
    Vxx_new = ca.SX.zeros(nx, nx)
    for i in range(nx):
        for j in range(i, nx):
            Vxx_new[i, j] = Qxx[i, j] + ca.dot(K[:, i], QuuK_Qux[:, j]) + ca.dot(Qux[:, i], K[:, j])
            Vxx_new[j, i] = Vxx_new[i, j]
    inputs = [Vx, Vxx, GxT, GuT, lx, lu, lxx, luu, u, d_warm, mu] + ([lxrT] if n_rows else [])
    names = ["Vx_next", "Vxx_next", "Gx", "Gu", "lx", "lu", "lxx", "luu", "u", "d_warm", "mu"]
    return ca.Function("back_step", inputs, [ca.densify(v) for v in (Vx_new, Vxx_new, K.T, d, dV1, dV2, pd)],
                       names + ([HEIGHT_FACTOR] if n_rows else []), ["Vx", "Vxx", "K", "d", "dV1", "dV2", "pd"], CSE)


def _policy_step(model: Model, ranged, gapped: bool = False, rocking=None, shaping=NO_SHAPING):
    """x_next, u, l and the hard impulse lam (2K) at (x, u) of the policy u = ubar + alpha d + K (x - xbar),
    clipped.

    gapped (multiple shooting): two more arguments, the defect gap_next =
    fbar_k+1 and Sf = V_xx,k fbar_k, and one more output c = (x - xbar)^T Sf;
    x_next = f(x, u) - (1 - alpha) fbar_k+1, (M4).
    """
    nx, nu = model.nx, model.nu
    x, xbar, ubar = ca.SX.sym("x", nx), ca.SX.sym("xbar", nx), ca.SX.sym("ubar", nu)
    KT, d, xr = ca.SX.sym("KT", nx, nu), ca.SX.sym("d", nu), ca.SX.sym("x_ref", nx)
    alpha, w = ca.SX.sym("alpha"), _parameters(model, rocking, shaping)
    u = ubar + alpha * d + ca.mtimes(KT.T, x - xbar)
    u = ca.fmin(ca.fmax(u, model.u_min), model.u_max)
    l = _stage_cost(model, x, u, xr, w, ranged, rocking, shaping)[0]
    lam = model.impulse_function(x, u)[0]
    if not gapped:
        return ca.Function("policy_step", [x, xbar, ubar, KT, d, xr, alpha, w],
                           [model.step_function(x, u), u, l, lam], CSE)
    gap_next, Sf = ca.SX.sym("gap_next", nx), ca.SX.sym("Sf", nx)
    x_next = model.step_function(x, u) - (1 - alpha) * gap_next  # (M4)
    return ca.Function("policy_step_gapped", [x, xbar, ubar, KT, d, xr, alpha, w, gap_next, Sf],
                       [x_next, u, l, lam, ca.dot(x - xbar, Sf)], CSE)


def _policy_step_batch(model: Model, n_alpha: int, ranged, gapped: bool = False, rocking=None, shaping=NO_SHAPING):
    """The policy step for n_alpha trajectories at once: states (nx, n_alpha)."""
    nx, nu = model.nx, model.nu
    single = _policy_step(model, ranged, gapped, rocking, shaping)
    Xs, xbar, ubar = ca.SX.sym("Xs", nx, n_alpha), ca.SX.sym("xbar", nx), ca.SX.sym("ubar", nu)
    KT, d, xr = ca.SX.sym("KT", nx, nu), ca.SX.sym("d", nu), ca.SX.sym("x_ref", nx)
    alphas, w = ca.SX.sym("alphas", n_alpha), _parameters(model, rocking, shaping)
    inputs = [Xs, xbar, ubar, KT, d, xr, alphas, w]
    extra = [ca.SX.sym("gap_next", nx), ca.SX.sym("Sf", nx)] if gapped else []
    steps = [single(Xs[:, a], xbar, ubar, KT, d, xr, alphas[a], w, *extra) for a in range(n_alpha)]
    n_out = 5 if gapped else 4
    return ca.Function("policy_batch", inputs + extra,
                       [ca.horzcat(*[s[i] for s in steps]) for i in range(n_out)], CSE)


def _line_search_function(model: Model, N: int, n_alpha: int, ranged, terminal, name: str,
                          gapped: bool = False, rocking=None, shaping=NO_SHAPING) -> ca.Function:
    """Rollouts for n_alpha step sizes and the choice of the largest passing Armijo's test.

    gapped (multiple shooting): two more arguments, the defects "gaps" and
    "Sf" = V_xx,k fbar_k (both numpy [N+1, nx]); the rollouts close a
    fraction alpha of every defect (M4) and the expected reduction has the
    gap terms of (M6).
    """
    nx, nu = model.nx, model.nu
    sym = ca.MX.sym
    x0, X, U, Xref = sym("x0", nx), sym("X", nx, N + 1), sym("U", nu, N), sym("X_ref", nx, N + 1)
    w = sym("w", cost.parameter_count(nx, nu, rocking is not None, shaping))
    # All alphas advance together, one time step per call of the batched
    # step: the n_alpha independent dependency chains interleave in the C,
    # which runs several times faster than n_alpha rollouts one after another.
    policy = _policy_step_batch(model, n_alpha, ranged, gapped, rocking, shaping).mapaccum("policy", N)
    KT, D, alphas = sym("K", nx, nu * N), sym("d", nu, N), sym("alphas", n_alpha)
    if gapped:
        gaps, Sf = sym("gaps", nx, N + 1), sym("Sf", nx, N + 1)
        # (M4) at k = 0: x^_0 = x0 - (1 - alpha) fbar_0 (exactly x0 at alpha = 1)
        X0s = ca.repmat(x0, 1, n_alpha) - ca.mtimes(gaps[:, 0], (1 - alphas).T)
        X_ls, U_ls, l_ls, lam_ls, c_ls = policy(X0s, X[:, :N], U, KT, D, Xref[:, :N],
                                                ca.repmat(alphas, 1, N), ca.repmat(w, 1, N),
                                                gaps[:, 1:], Sf[:, :N])
    else:
        X0s = ca.repmat(x0, 1, n_alpha)
        X_ls, U_ls, l_ls, lam_ls = policy(X0s, X[:, :N], U, KT, D, Xref[:, :N], ca.repmat(alphas, 1, N),
                                          ca.repmat(w, 1, N))
    X_ls = ca.horzcat(X0s, X_ls)  # (nx, n_alpha (N+1)): numpy [N+1, n_alpha, nx]
    X_last = X_ls[:, N * n_alpha:]
    J_terminal = ca.vertcat(*[terminal(X_last[:, a], Xref[:, N], w)[0] for a in range(n_alpha)])
    J_ls = ca.sum2(ca.reshape(l_ls, n_alpha, N)) + J_terminal
    if gapped:
        # (M6) c(alpha) = sum_k (x^_k - X_k)^T V_xx,k fbar_k, k = 0 .. N
        c_terminal = ca.mtimes((X_last - ca.repmat(X[:, N], 1, n_alpha)).T, Sf[:, N])
        c = ca.sum2(ca.reshape(c_ls, n_alpha, N)) + c_terminal
    # Armijo's test and the choice of the largest passing alpha, in the C too:
    # J' < J - gamma * expected(alpha), expected = -(alpha dV1 + alpha^2 dV2).
    # A NaN cost fails the comparison, so a diverged rollout is never chosen;
    # if_else never lets a NaN of an unchosen branch through.
    armijo = sym("armijo", 4)  # (J, dV1, dV2, gamma)
    J, dV1, dV2, gamma = armijo[0], armijo[1], armijo[2], armijo[3]
    X_new, U_new, step = X, U, ca.vertcat(J, 0, 0)
    lam_new = ca.MX.zeros(lam_ls.shape[0], N)
    for a in reversed(range(n_alpha)):  # the largest alpha is tested last, so it wins
        expected = -(alphas[a] * dV1 + alphas[a] ** 2 * dV2)
        if gapped:
            # (M6): the trial term; a predicted increase (closing gaps can
            # cost) is accepted up to NEGATIVE_STEP_FACTOR times itself
            expected = expected + (1 - alphas[a]) * c[a]
            passes = J_ls[a] < J - ca.if_else(expected >= 0, gamma, NEGATIVE_STEP_FACTOR) * expected
        else:
            passes = J_ls[a] < J - gamma * expected
        X_new = ca.if_else(passes, X_ls[:, a::n_alpha], X_new)
        U_new = ca.if_else(passes, U_ls[:, a::n_alpha], U_new)
        lam_new = ca.if_else(passes, lam_ls[:, a::n_alpha], lam_new)
        step = ca.if_else(passes, ca.vertcat(J_ls[a], alphas[a], expected), step)
    inputs = [x0, X, U, KT, D, Xref, alphas, w, armijo]
    names = ["x0", "X", "U", "K", "d", "X_ref", "alphas", "w", "armijo"]
    if gapped:
        inputs, names = inputs + [gaps, Sf], names + ["gaps", "Sf"]
    impulses_new = _impulse_rows(lam_new, model.contact_dim)
    return ca.Function(name, inputs, [X_new, U_new, step, J_ls, impulses_new], names,
                       ["X_new", "U_new", "step", "J_alphas", "impulses_new"])


def _impulse_rows(lam, dim: int):
    """(dim K, N) impulses, column k = (n_0, t_0, n_1, ...) at step k (dim rows per contact), as the
    (dim, K N) whose memory is numpy [N, K, dim]."""
    return ca.reshape(lam, dim, lam.shape[0] // dim * lam.shape[1])


def line_search_batches(settings: DDPSettings) -> list[int]:
    """The batch sizes of the line search's calls: the first_batch largest step sizes, then the
    others in calls of later_batch (0: in one call)."""
    first = min(settings.first_batch, settings.n_alphas)
    rest = settings.n_alphas - first
    later = settings.later_batch or rest
    return [first] + [min(later, rest - start) for start in range(0, rest, later)] if rest else [first]


def build_functions(model: Model, N: int, settings: DDPSettings, ranged=None, rocking=None,
                    shaping=NO_SHAPING) -> list[ca.Function]:
    """The hot-path functions for horizon N, as CasADi MX graphs (arguments named).

    ranged: the state indices with a soft range penalty (None: all states).
    rocking: the index of the pitch rate in x for the pitch-rate term (planner.cost (S1)); None:
    no term, and the functions are exactly those without it. With it, w has the term's two
    parameters (cost.parameter_count(nx, nu, True)); its Hessian is diagonal, in lxx.
    shaping: the height terms (planner.cost.HeightShaping: the contacts of (H1) and (H4)); NO_SHAPING
    none. With them w has their parameters last, linearize gives one more array, lxr [N, rows, nx]
    (their Gauss-Newton factor, (H3)), and backward (and gapped_backward) takes it after luu.

    rollout(x0, U0, X_ref, w) -> (X, U, J, impulses)
        U = U0 clipped to the limits; impulses: the hard impulses along (X, U), numpy [N, K, 2]
    linearize(X, U, X_ref, w, rho) -> (Gx, Gu, lx, lu, lxx, luu)
        G = d qd'/d(x, u), the velocity rows of (Fx, Fu): numpy [N, nq, nx], [N, nq, nu];
        lx, lxx [N+1, nx] (the last row: terminal), lu, luu [N, nu]
    backward(Gx, Gu, lx, lu, lxx, luu, U, d_warm, mu) -> (K, d, dV, ok)
    line_search_n for each batch size n of line_search_batches (one function per size, called
        with each batch's step sizes): (x0, X, U, K, d, X_ref, alphas, w, armijo)
        -> (X_new, U_new, step, J_alphas, impulses_new), step = (J', alpha, expected reduction);
        alpha = 0 and X_new = X when no alpha passes; impulses_new along (X_new, U_new) (zeros when none passes)
    with shooting = "multiple" also defects (_defects_function), gapped_backward (_backward_function) and
        gapped_line_search_n: as line_search_n with the arguments gaps and Sf.
    CasADi matrices are column-major, so an (nx, N+1) argument has the memory
    of a C-order X[N+1, nx]; blocks are transposed where that makes the
    numpy view come out as [N, rows, cols] (compiled.casadi_shape).
    """
    nx, nu = model.nx, model.nu
    n_w = cost.parameter_count(nx, nu, rocking is not None, shaping)
    roll_step, terminal, lin_step = _stage_functions(model, ranged, rocking, shaping)
    sym = ca.MX.sym
    x0, U, Xref, w = sym("x0", nx), sym("U", nu, N), sym("X_ref", nx, N + 1), sym("w", n_w)
    X = sym("X", nx, N + 1)

    U0 = sym("U0", nu, N)
    roll = roll_step.mapaccum("roll", N)
    U_clipped = _clipped(model, U0)
    X_next, l, lam = roll(x0, U_clipped, Xref[:, :N], ca.repmat(w, 1, N))
    X_roll = ca.horzcat(x0, X_next)
    J_roll = ca.sum2(l) + terminal(X_roll[:, N], Xref[:, N], w)[0]
    rollout = ca.Function("rollout", [x0, U0, Xref, w], [X_roll, U_clipped, J_roll, _impulse_rows(lam, model.contact_dim)],
                          ["x0", "U0", "X_ref", "w"], ["X", "U", "J", "impulses"])

    rho = sym("rho", 2)
    lin_map = lin_step.map("lin_map", "serial", N, [3, 4], [])
    Gx, Gu, lx, lu, lxx, luu, *lxr = lin_map(X[:, :N], U, Xref[:, :N], w, rho)
    _, lNx, lNxx = terminal(X[:, N], Xref[:, N], w)
    linearize = ca.Function("linearize", [X, U, Xref, w, rho],
                            [Gx, Gu, ca.horzcat(lx, lNx), lu, ca.horzcat(lxx, lNxx), luu, *lxr],
                            ["X", "U", "X_ref", "w", "rho"], list(derivative_names(bool(shaping))))

    back_step = backward_step(model, settings, shaping.rows)
    backward = _backward_function(model, N, back_step, n_rows=shaping.rows)

    sizes = sorted(set(line_search_batches(settings)))
    searches = [_line_search_function(model, N, n, ranged, terminal, f"line_search_{n}", rocking=rocking, shaping=shaping)
                for n in sizes]
    gapped = []
    if settings.shooting == "multiple":
        gapped = [_line_search_function(model, N, n, ranged, terminal, f"gapped_line_search_{n}", True, rocking, shaping)
                  for n in sizes]
        gapped += [_defects_function(model, N, roll_step, terminal, rocking is not None, shaping),
                   _backward_function(model, N, back_step, gapped=True, n_rows=shaping.rows)]

    return [rollout, linearize, backward, *searches, *gapped]


def _clipped(model: Model, U0):
    """U0 (nu, N) clipped to the control limits: min with u_max, then max with u_min."""
    N = U0.shape[1]
    return ca.fmax(ca.fmin(U0, ca.repmat(ca.DM(model.u_max), 1, N)), ca.repmat(ca.DM(model.u_min), 1, N))


def _backward_function(model: Model, N: int, back_step, gapped: bool = False, n_rows: int = 0) -> ca.Function:
    """The backward pass, N steps of (20)-(26') unrolled at build time (the C has no Python in it).

    backward(Gx, Gu, lx, lu, lxx, luu, U, d_warm, mu) -> (K, d, dV, ok), dV = (dV1, dV2);
    gapped (multiple shooting, docs/design.md): gapped_backward(..., gaps) -> (K, d, dV, Sf, ok)
        with the defects in the value gradient (M2), Sf[k] = V_xx,k fbar_k (numpy [N+1, nx])
        and dV = (d1, d2) of (M5).
    """
    nx, nu, nq = model.nx, model.nu, model.nq
    sym = ca.MX.sym
    bGx, bGu = sym("Gx", nx, nq * N), sym("Gu", nu, nq * N)
    blx, blu, blxx, bluu = sym("lx", nx, N + 1), sym("lu", nu, N), sym("lxx", nx, N + 1), sym("luu", nu, N)
    U, d_warm, mu, gaps = sym("U", nu, N), sym("d_warm", nu, N), sym("mu"), sym("gaps", nx, N + 1)
    blxr = sym(HEIGHT_FACTOR, nx, n_rows * N)
    Sf_cols = [None] * (N + 1)
    gap_terms = []  # per step: (V_x,k + V_xx,k fbar_k)^T fbar_k and fbar_k^T V_xx,k fbar_k, for (M5)

    def close_gap(k, Vx, Sf):
        # (M2) the value gradient handed to step k-1 is V_x,k + V_xx,k fbar_k:
        # the gradient of V_k where the full step puts the state (the defect closed)
        Sf_cols[k] = Sf
        Vx = Vx + Sf
        gap_terms.append((ca.dot(Vx, gaps[:, k]), ca.dot(gaps[:, k], Sf)))
        return Vx

    Vx, Vxx = blx[:, N], ca.diag(blxx[:, N])
    if gapped:
        Vx = close_gap(N, Vx, blxx[:, N] * gaps[:, N])
    KT_cols, d_cols = [None] * N, [None] * N
    dV1 = dV2 = 0
    pd_all = 1
    for k in reversed(range(N)):
        height_factor = {HEIGHT_FACTOR: blxr[:, k * n_rows:(k + 1) * n_rows]} if n_rows else {}
        out = back_step(Vx_next=Vx, Vxx_next=Vxx, Gx=bGx[:, k * nq:(k + 1) * nq], Gu=bGu[:, k * nq:(k + 1) * nq],
                        lx=blx[:, k], lu=blu[:, k], lxx=blxx[:, k], luu=bluu[:, k], u=U[:, k],
                        d_warm=d_warm[:, k], mu=mu, **height_factor)
        Vx, Vxx, KT_cols[k], d_cols[k] = out["Vx"], out["Vxx"], out["K"], out["d"]
        if gapped:
            Vx = close_gap(k, Vx, ca.mtimes(Vxx, gaps[:, k]))
        dV1, dV2, pd_all = dV1 + out["dV1"], dV2 + out["dV2"], pd_all * out["pd"]
    d_all = ca.horzcat(*d_cols)
    ok = pd_all * (ca.sum1(ca.sum2(ca.fabs(d_all))) < STEP_OVERFLOW)  # false for NaN and Inf too
    inputs = [bGx, bGu, blx, blu, blxx, bluu] + ([blxr] if n_rows else []) + [U, d_warm, mu]
    names = [*derivative_names(n_rows > 0), "U", "d_warm", "mu"]
    if not gapped:
        return ca.Function("backward", inputs, [ca.horzcat(*KT_cols), d_all, ca.vertcat(dV1, dV2), ok],
                           names, ["K", "d", "dV", "ok"])
    # (M5) d1 = sum Q_u^T d + sum (V_x + V_xx fbar)^T fbar, d2 = 1/2 sum d^T Q_uu d - 1/2 sum fbar^T V_xx fbar
    gradients, curvatures = zip(*gap_terms)  # from the terminal step back
    gap_gradient, gap_curvature = sum(gradients[1:], gradients[0]), sum(curvatures[1:], curvatures[0])
    dV = ca.vertcat(dV1 + gap_gradient, dV2 - 0.5 * gap_curvature)
    return ca.Function("gapped_backward", inputs + [gaps], [ca.horzcat(*KT_cols), d_all, dV, ca.horzcat(*Sf_cols), ok],
                       names + ["gaps"], ["K", "d", "dV", "Sf", "ok"])


def _defects_function(model: Model, N: int, roll_step, terminal, rocking: bool = False,
                      shaping=NO_SHAPING) -> ca.Function:
    """defects(x0, X, U0, X_ref, w) -> (J, gaps, U, impulses): U0 clipped to the limits (U), J(X, U)
    without a rollout, the defects (M1), numpy [N+1, nx]: gaps[0] = x0 - X_0, gaps[k+1] = f(X_k, U_k) - X_k+1,
    and the hard impulses along (X, U)."""
    nx, nu = model.nx, model.nu
    sym = ca.MX.sym
    x0, X, U0, Xref = sym("x0", nx), sym("X", nx, N + 1), sym("U0", nu, N), sym("X_ref", nx, N + 1)
    w = sym("w", cost.parameter_count(nx, nu, rocking, shaping))
    U = _clipped(model, U0)
    X_next, l, lam = roll_step.map("defect_map", "serial", N, [3], [])(X[:, :N], U, Xref[:, :N], w)
    gaps = ca.horzcat(x0 - X[:, 0], X_next - X[:, 1:])  # (M1)
    J = ca.sum2(l) + terminal(X[:, N], Xref[:, N], w)[0]
    return ca.Function("defects", [x0, X, U0, Xref, w], [J, gaps, U, _impulse_rows(lam, model.contact_dim)],
                       ["x0", "X", "U0", "X_ref", "w"], ["J", "gaps", "U", "impulses"])


def _bounded(X: np.ndarray) -> bool:
    """A trajectory every entry of which is finite and below DIVERGED_STATE (the plant's divergence bound)."""
    return bool(X.max() < DIVERGED_STATE and X.min() > -DIVERGED_STATE)  # False for NaN too


def impulse_shape(model: Model, N: int) -> tuple[int, int, int]:
    """The numpy shape of the impulses along a plan: [N, K, 2], (normal, tangential) per contact."""
    return (N, model.n_contacts, model.contact_dim)


# ---------------------------------------------------------------- the solver
class DDP:
    """Control-limited iLQR for one model and horizon N, with preallocated buffers.

    ``solve(x0, U0, X_ref, weights, max_iter)`` is a function of its arguments
    plus the regularisation mu carried over from the previous call (what a
    receding-horizon loop wants; not past a give-up, see GIVE_UPS); the work
    arrays are reused. The arrays X, U, K, d and the attribute ``mu`` are
    the solver's current state: read them, do not write them (``restore`` a
    snapshot instead).
    """

    def __init__(self, model: Model, N: int, settings: DDPSettings = DDPSettings(),
                 ranged_states: tuple[int, ...] | None = None, pitch_rate_state: int | None = None,
                 height_shaping: cost.HeightShaping = NO_SHAPING):
        """ranged_states: the states whose soft range penalty the weights may
        use (cost.bounded_states(weights, nx)); None allows all, at some cost.
        pitch_rate_state: the index in x of the pitch rate, for a planner with the pitch-rate
        term (planner.cost (S1)); None: no term (the generated code is that of a planner without it).
        height_shaping: the contacts of the height terms (planner.cost (H1), (H4)); NO_SHAPING: none."""
        check_rule("horizon", N, HORIZON_RULE)  # MPCSettings.horizon's rule
        check_settings(settings, "ddp")  # each field's rule, as the scenario loader applies them
        if pitch_rate_state is not None and not model.nq <= pitch_rate_state < model.nx:
            raise ValueError(f"pitch_rate_state must be a velocity index in [{model.nq}, {model.nx}), "
                             f"got {pitch_rate_state}")
        height_shaping.check(model.n_contacts)
        self._built_model = model  # what fresh() starts from (set_relaxation changes self.model only)
        self._configure(model, N, settings, tuple(range(model.nx)) if ranged_states is None else ranged_states,
                        pitch_rate_state, height_shaping)
        tag, inputs = f"ciddp_{model.name}_N{N}", self._inputs_key()
        t0 = time.perf_counter()
        loaded = load_by_inputs(tag, inputs)
        if loaded is None:
            functions = build_functions(model, N, settings, self.ranged_states, self.pitch_rate_state,
                                        self.shaping)
            t0 = time.perf_counter()  # load_s: the compile or cache look-up, not the graphs' build
            loaded = compile_functions(functions, tag, inputs)
        f, self.compile_info = loaded
        self.compile_info["load_s"] = time.perf_counter() - t0
        self._bind(f)

    def _inputs_key(self) -> str | None:
        """What this solver's graphs are built from (compiled.inputs_key): the model's fingerprint,
        the horizon, the compile-time settings, the ranged states, the pitch-rate state and the
        height terms' contacts."""
        return inputs_key(self.model.fingerprint(), repr(self.N), repr(compile_key(self.settings)),
                          repr(self.ranged_states), repr(self.pitch_rate_state), repr(self.shaping))

    def fresh(self, model_settings=None, settings: DDPSettings | None = None) -> "DDP":
        """A new solver on this one's compiled functions, in the state a new DDP of the same model
        (as this one was built with), horizon, settings and ranged states starts in (nothing is
        built, generated or loaded).

        model_settings (ModelSettings), settings: other run-time values (rho, the iteration
        limits, ...); ValueError if they change a compile-time one (planner.settings.compile_key).
        """
        model, settings = self._built_model, settings or self.settings
        if model_settings is not None:
            if not same_compiled_code(model_settings, model.settings):
                raise ValueError(f"fresh(): {model_settings} needs other compiled code than {model.settings}")
            model = model.with_settings(**asdict(model_settings))
        if not same_compiled_code(settings, self.settings):
            raise ValueError(f"fresh(): {settings} needs other compiled code than {self.settings}")
        check_settings(settings, "ddp")
        other = object.__new__(DDP)
        other._built_model = model
        other._configure(model, self.N, settings, self.ranged_states, self.pitch_rate_state, self.shaping)
        # The same library, nothing compiled or loaded for it ("reused": in this process).
        other.compile_info = {**self.compile_info, "cached": self.compile_info["compiled"], "seconds": 0.0,
                              "load_s": 0.0, "reused": True}
        other._bind(self._functions)
        return other

    def _configure(self, model: Model, N: int, settings: DDPSettings, ranged_states,
                   pitch_rate_state: int | None = None, shaping=NO_SHAPING) -> None:
        self.model, self.N, self.settings = model, N, settings
        self.nx, self.nu = model.nx, model.nu
        self.ranged_states = tuple(ranged_states)
        self.pitch_rate_state = None if pitch_rate_state is None else int(pitch_rate_state)
        self.rocking = self.pitch_rate_state is not None  # built with the pitch-rate term
        self.shaping = shaping                            # the height terms it is built with

    def compiled_calls(self) -> list[FastCall]:
        """Every compiled call this solver has bound (for a profiler to time, see planner.bench)."""
        return [c for value in vars(self).values() for c in (value if isinstance(value, list) else [value])
                if isinstance(c, FastCall)]

    def _bind(self, f: dict) -> None:
        """The work arrays, the compiled functions f (by name) bound to them, the initial state."""
        model, N, settings = self.model, self.N, self.settings
        nx, nu, nq, n_a = model.nx, model.nu, model.nq, settings.n_alphas
        self._functions = f
        z = np.zeros
        # Shared work arrays: outputs of one call are the inputs of the next.
        # The problem's inputs (x0, the controls as given U0, X_ref) are views of one
        # array, so that load() tests all of them for NaN and Inf with one sum.
        self._problem_inputs = z(nx + N * nu + (N + 1) * nx)
        self.x0 = self._problem_inputs[:nx]
        self.U0 = self._problem_inputs[nx:nx + N * nu].reshape(N, nu)
        self.X_ref = self._problem_inputs[nx + N * nu:].reshape(N + 1, nx)
        self.U, self.X = z((N, nu)), z((N + 1, nx))
        # The relaxation's buffer: a copy of model.settings' (rho, rho_sep), the one owner, written
        # only here and by set_relaxation (which replaces the model with one of the new settings).
        self.w = z(cost.parameter_count(nx, nu, self.rocking, self.shaping))
        self.rho = np.array([model.rho, model.rho_sep])
        self.J = z(1)
        self.Gx, self.Gu = z((N, nq, nx)), z((N, nq, nu))
        # explicit_knots (set_explicit_knots): the first k knots' hard dynamics rows, kept between
        # the two linearize calls
        self.explicit_knots = 0
        self._hard_Gx, self._hard_Gu = z((N, nq, nx)), z((N, nq, nu))
        self.lx, self.lu, self.lxx, self.luu = z((N + 1, nx)), z((N, nu)), z((N + 1, nx)), z((N, nu))
        self.lxr = z((N, self.shaping.rows, nx))  # (H3)'s factor; used only with height terms
        self.K, self.d, self.d_warm, self.dV, self.backward_ok, self.mu_in = (
            z((N, nu, nx)), z((N, nu)), z((N, nu)), z(2), z(1), z(1))
        self.alphas = np.geomspace(1.0, settings.min_alpha, n_a)
        self.X_new, self.U_new, self.step, self.J_alphas = z((N + 1, nx)), z((N, nu)), z(3), z(n_a)
        self.armijo = np.array([0.0, 0.0, 0.0, settings.armijo_gamma])
        # The hard impulses along (X, U): the rollout or the accepted line search gives them.
        self.impulses, self.impulses_new = z(impulse_shape(model, N)), z(impulse_shape(model, N))
        self.gaps, self.Sf = z((N + 1, nx)), z((N + 1, nx))  # multiple shooting: (M1), V_xx,k fbar_k
        self._gapped = False  # (X, U) has a nonzero defect: the iteration takes the gapped functions

        problem = {"x0": self.x0, "U0": self.U0, "X_ref": self.X_ref, "w": self.w}
        derivatives = {name: getattr(self, name) for name in derivative_names(bool(self.shaping))}
        self._rollout = FastCall(f["rollout"], problem,
                                 {"X": self.X, "U": self.U, "J": self.J, "impulses": self.impulses})
        self._linearize = FastCall(f["linearize"], {"X": self.X, "U": self.U, "X_ref": self.X_ref, "w": self.w,
                                                    "rho": self.rho}, derivatives)
        self._backward = FastCall(f["backward"], {**derivatives, "U": self.U, "d_warm": self.d_warm,
                                                  "mu": self.mu_in},
                                  {"K": self.K, "d": self.d, "dV": self.dV, "ok": self.backward_ok})
        self._line_searches = self._bind_line_searches(f, "line_search_")
        if settings.shooting == "multiple":
            self._bind_gapped(f, problem, derivatives)
        self._cost = math.nan
        self._linearized = False
        self._mu, self._dmu = settings.reg_init, 1.0
        self._weights_seen, self._weights_vector = None, None

    def _bind_gapped(self, f, problem, derivatives) -> None:
        self._defects = FastCall(f["defects"], {**problem, "X": self.X},
                                 {"J": self.J, "gaps": self.gaps, "U": self.U, "impulses": self.impulses})
        self._gapped_backward = FastCall(
            f["gapped_backward"], {**derivatives, "U": self.U, "d_warm": self.d_warm, "mu": self.mu_in,
                                   "gaps": self.gaps},
            {"K": self.K, "d": self.d, "dV": self.dV, "Sf": self.Sf, "ok": self.backward_ok})
        self._gapped_line_searches = self._bind_line_searches(f, "gapped_line_search_",
                                                              {"gaps": self.gaps, "Sf": self.Sf})

    def _bind_line_searches(self, f, prefix: str, extra_inputs=None) -> list[FastCall]:
        """One bound call per batch of line_search_batches, each on its slice of the step sizes."""
        calls, start = [], 0
        for n in line_search_batches(self.settings):
            calls.append(FastCall(
                f[f"{prefix}{n}"],
                {"x0": self.x0, "X": self.X, "U": self.U, "K": self.K, "d": self.d, "X_ref": self.X_ref,
                 "alphas": self.alphas[start:start + n], "w": self.w, "armijo": self.armijo, **(extra_inputs or {})},
                {"X_new": self.X_new, "U_new": self.U_new, "step": self.step,
                 "J_alphas": self.J_alphas[start:start + n], "impulses_new": self.impulses_new}))
            start += n
        return calls

    # ------------------------------------------------------------ state
    @property
    def gap(self) -> float:
        """The largest |defect| of the current (X, U): 0 for a rollout (always with single shooting)."""
        return float(np.abs(self.gaps).max()) if self._gapped else 0.0

    @property
    def mu(self) -> float:
        """The Levenberg-Marquardt regularisation the next backward pass starts from."""
        return self._mu

    @property
    def cost(self) -> float:
        """J of the current trajectory (X, U); nan before load()."""
        return self._cost

    def reset_regularization(self) -> None:
        """Start the regularisation afresh (mu = reg_init), as after a give-up."""
        self._mu, self._dmu = self.settings.reg_init, 1.0

    def snapshot(self) -> SolverState:
        """A copy of the solver's state: the loaded problem, the trajectory, the regularisation."""
        return SolverState(self.x0.copy(), self.X_ref.copy(), self.w.copy(), self.X.copy(), self.U.copy(),
                           self.d_warm.copy(), self._cost, self._mu, self._dmu, self.gaps.copy(),
                           self.impulses.copy())

    def restore(self, state: SolverState) -> None:
        """Put a snapshot back: the next iterate() repeats what it did after snapshot()."""
        self.x0[:], self.X_ref[:], self.w[:] = state.x0, state.X_ref, state.weights
        self.X[:], self.U[:], self.d_warm[:] = state.X, state.U, state.d_warm
        self._cost, self._mu, self._dmu = state.cost, state.mu, state.dmu
        self.gaps[:] = state.gaps
        self.impulses[:] = state.impulses
        self._gapped = bool(self.gaps.any())
        self._linearized = False

    def set_relaxation(self, rho: float, rho_sep: float) -> None:
        """Change the contact relaxation without recompiling (ablation: 0, 0).

        The model becomes ``model.with_settings(rho=rho, rho_sep=rho_sep)`` (the same compiled
        functions; the rules of ModelSettings checked there), so ``self.model.linearize`` and this
        solver's gradient agree. fresh() still starts from the model the solver was built with."""
        self.model = self.model.with_settings(rho=float(rho), rho_sep=float(rho_sep))
        self.rho[:] = (self.model.rho, self.model.rho_sep)
        self._linearized = False

    def set_explicit_knots(self, k: int) -> None:
        """Take the hard gradient (rho = 0) on the first k knots, the relaxed one beyond them.

        The compiled linearize has one rho for all knots: with k > 0 it runs twice, with rho = 0
        and with the model's rho, and the first k knots keep the rho = 0 dynamics rows (the
        cost's derivatives do not depend on rho). One more linearize per iteration; the generated
        C is the same. The hard gradient is that of each contact's mode along the current
        iterate: at an MPC update's first iteration, the previous plan's (docs/design.md)."""
        check_rule("explicit_knots", k, f"in [0, {self.N}]")
        self.explicit_knots = int(k)
        self._linearized = False

    def _linearize_knots(self) -> None:
        k = self.explicit_knots
        relaxed = self.rho.copy()
        self.rho[:] = 0.0
        self._linearize()
        self._hard_Gx[:k], self._hard_Gu[:k] = self.Gx[:k], self.Gu[:k]
        self.rho[:] = relaxed
        self._linearize()
        self.Gx[:k], self.Gu[:k] = self._hard_Gx[:k], self._hard_Gu[:k]

    def _tighten(self, floor: np.ndarray) -> None:
        """rho_schedule: rho divided by the factor, down to the floor; the next iteration linearizes
        with it (again at the same X, U after a rejected step), unless rho sat at the floor already."""
        tighter = np.maximum(self.rho / self.settings.rho_schedule_factor, floor)
        if not np.array_equal(tighter, self.rho):
            self.rho[:] = tighter
            self._linearized = False

    # ------------------------------------------------------------ regularisation (Tassa 2012)
    def _increase_mu(self) -> None:
        s = self.settings
        self._dmu = max(self._dmu * s.reg_factor, s.reg_factor)
        self._mu = max(self._mu * self._dmu, s.reg_min)

    def _decrease_mu(self) -> None:
        s = self.settings
        self._dmu = min(self._dmu / s.reg_factor, 1 / s.reg_factor)
        self._mu = self._mu * self._dmu if self._mu * self._dmu > s.reg_min else 0.0

    # ------------------------------------------------------------ the public steps
    def load(self, x0, U0, X_ref, weights, X0=None) -> float:
        """Set the problem and roll out U0 (clipped to the limits); returns its cost (inf if it diverges).

        x0: (nx,); U0: [N, nu]; X_ref: [N+1, nx]; weights: a CostWeights or its parameter vector.
        X0: [N+1, nx], only with shooting = "multiple": the states of the
        initial guess, kept as they are (no rollout), with their defects (M1).
        """
        # Lean on purpose: this runs at every MPC update (100-200 Hz).
        expected = ((self.nx,), (self.N, self.nu), (self.N + 1, self.nx))
        if (np.shape(x0), np.shape(U0), np.shape(X_ref)) != expected:
            raise ValueError(f"shapes: x0 {np.shape(x0)}, U0 {np.shape(U0)}, X_ref {np.shape(X_ref)}; "
                             f"expected {expected[0]}, {expected[1]}, {expected[2]}")
        self.x0[:] = x0
        self.U0[:] = U0
        self.X_ref[:] = X_ref
        if not math.isfinite(self._problem_inputs.sum()):  # a NaN or an Inf anywhere makes it non-finite
            self._check_finite_inputs()
        self.w[:] = self._weights(weights)
        self.d_warm[:] = 0.0
        self._gapped = False
        if X0 is not None:
            self._load_states(X0)
        else:
            self._rollout()
            self.gaps[:] = 0.0
        # J is finite only if X is: every state enters e^T P e, and NaN * 0 is NaN.
        J = float(self.J[0])
        self._cost = J if math.isfinite(J) else math.inf
        self._linearized = False
        return self._cost

    def _check_finite_inputs(self) -> None:
        # A sum of finite entries can overflow: only a NaN or an Inf is an error.
        for name, a in (("x0", self.x0), ("U0", self.U0), ("X_ref", self.X_ref)):
            if not np.isfinite(a).all():
                raise ValueError(f"{name} is not finite")

    def _load_states(self, X0) -> None:
        if self.settings.shooting != "multiple":
            raise ValueError('an initial state trajectory X0 needs shooting = "multiple"')
        if np.shape(X0) != (self.N + 1, self.nx):
            raise ValueError(f"shapes: X0 {np.shape(X0)}; expected {(self.N + 1, self.nx)}")
        self.X[:] = X0
        if not math.isfinite(self.X.sum()):
            raise ValueError("X0 is not finite")
        self._defects()
        # A NaN defect (the model diverging from a state of X0) leaves J finite
        # but makes the step meaningless: treat it like a diverged rollout.
        if not math.isfinite(self.gaps.sum()):
            self.J[0] = math.inf
        self._gapped = bool(self.gaps.any())

    def _weights(self, weights) -> np.ndarray:
        if isinstance(weights, np.ndarray):
            return weights
        if self._weights_seen is not weights:  # CostWeights is frozen: convert it once
            unsupported = set(cost.bounded_states(weights, self.nx)) - set(self.ranged_states)
            if unsupported:
                raise ValueError(f"soft ranges on states {sorted(unsupported)} need a DDP built "
                                 f"with ranged_states including them")
            self._weights_vector = weights.vector(self.nx, self.nu, self.rocking, self.shaping)
            self._weights_seen = weights
        return self._weights_vector

    def linearize(self) -> None:
        """Step 1: dynamics and cost derivatives along (X, U) into Gx, Gu, lx, lu, lxx, luu."""
        if self.explicit_knots:
            self._linearize_knots()
        else:
            self._linearize()
        self._linearized = True

    def backward_pass(self) -> bool:
        """Step 2: K, d and dV from the derivatives, raising mu until Q_uu is
        positive definite. False when it is not for any mu up to reg_max."""
        backward = self._gapped_backward if self._gapped else self._backward
        while True:
            self.mu_in[0] = self._mu
            backward()
            if self.backward_ok[0] > 0.5:  # Q_uu positive definite and d finite, checked in the C
                return True
            self._increase_mu()
            if self._mu > self.settings.reg_max:
                return False

    def line_search(self) -> tuple[float, float, float] | None:
        """Step 3: try the step sizes, largest first; accept the largest passing
        Armijo's test. Returns (J', alpha, expected reduction) with X, U
        updated, or None (nothing changed) when every step size fails."""
        self.armijo[0] = self._cost
        self.armijo[1:3] = self.dV
        for search in self._gapped_line_searches if self._gapped else self._line_searches:
            search()
            J_new, alpha, expected = self.step
            if alpha > 0.0:
                self.X[:] = self.X_new
                self.U[:] = self.U_new
                self.impulses[:] = self.impulses_new
                self.d_warm[:] = self.d
                self._cost = float(J_new)
                self._linearized = False
                if self._gapped:
                    self._shrink_gaps(float(alpha))
                return float(J_new), float(alpha), float(expected)
        return None

    def _shrink_gaps(self, alpha: float) -> None:
        # (M4) makes the new defects exactly (1 - alpha) fbar (up to rounding);
        # at alpha = 1 the trial is a rollout from x0: feasible from now on (M3).
        if alpha >= 1.0:
            self.gaps[:] = 0.0
            self._gapped = False
        else:
            self.gaps *= 1.0 - alpha

    def iterate(self) -> Iteration:
        """One iteration on the loaded problem: linearize (unless the last step
        was rejected: X, U did not move), backward pass, the convergence test
        on the predicted reduction, line search, and the regularisation update."""
        s = self.settings
        J = self._cost
        if not math.isfinite(J):
            return Iteration(J, None, 0.0, 0.0, self._mu, StopReason.INITIAL_ROLLOUT_DIVERGED)
        if not self._linearized:
            self.linearize()
        solved = self.backward_pass()
        mu = float(self.mu_in[0])
        if not solved:
            return Iteration(J, None, 0.0, 0.0, mu, StopReason.REGULARIZATION_MAX)
        # With defects the full step still closes them: never converged then.
        if not self._gapped and -(self.dV[0] + self.dV[1]) < s.tolerance * max(abs(J), COST_SCALE_FLOOR):
            if mu > s.reg_min:
                # A heavily regularised step predicts little only because mu is
                # large (carried over from earlier solves): relax mu and try again
                # instead of calling the problem solved.
                self._decrease_mu()
                return Iteration(J, None, 0.0, 0.0, mu, None)
            # The quadratic model predicts nothing left to gain even at alpha = 1:
            # converged (Armijo's strict test could no longer pass, and raising
            # mu until it gives up would call a solved problem "no descent").
            return Iteration(J, None, 0.0, 0.0, mu, StopReason.CONVERGED)
        accepted = self.line_search()
        if accepted is None:
            self._increase_mu()
            stop = StopReason.NO_DESCENT if self._mu > s.reg_max else None
            return Iteration(J, 0.0, 0.0, 0.0, mu, stop)
        J_new, alpha, expected = accepted
        self._decrease_mu()
        reduction = J - J_new
        converged = not self._gapped and reduction < s.tolerance * max(abs(J_new), COST_SCALE_FLOOR)
        stop = StopReason.CONVERGED if converged else None
        return Iteration(J_new, alpha, expected, reduction, mu, stop)

    # ------------------------------------------------------------ solve
    def solve(self, x0, U0, X_ref, weights, max_iter: int | None = None, X0=None) -> DDPResult:
        """Minimise the tracking cost from x0, starting from controls U0.

        x0: (nx,); U0: [N, nu] (clipped to the limits); X_ref: [N+1, nx];
        weights: a CostWeights or its parameter vector; X0: [N+1, nx], the
        initial states (shooting = "multiple" only; default: U0's rollout).
        """
        start = time.perf_counter()
        max_iter = self.settings.max_iter if max_iter is None else max_iter
        J = self.load(x0, U0, X_ref, weights, X0)
        result = DDPResult(self.X, self.U, self.K, J, True, StopReason.MAX_ITER, 0, self.impulses, costs=[J])
        if not math.isfinite(J):
            return self._finish(result, start, StopReason.INITIAL_ROLLOUT_DIVERGED)
        if self.settings.rho_schedule_factor > 1.0:
            on = self.settings.rho_schedule_on
            self._tighten_on_acceptance, self._tighten_on_rejection = on != "rejected", on != "accepted"
            relaxation = self.rho.copy()
            try:
                return self._iterations(result, start, max_iter, np.minimum(relaxation, self.settings.rho_schedule_floor))
            finally:  # the next solve starts from the model's relaxation again
                self.rho[:] = relaxation
                self._linearized = False
        return self._iterations(result, start, max_iter, None)

    def _iterations(self, result: DDPResult, start: float, max_iter: int, floor: np.ndarray | None) -> DDPResult:
        """solve()'s loop; floor: rho_schedule's floor of (rho, rho_sep) (None: rho fixed)."""
        for _ in range(max_iter):
            step = self.iterate()
            result.iterations += 1
            result.regularization.append(step.regularization)
            if step.alpha is not None:
                result.alphas.append(step.alpha)
            if step.alpha:
                result.costs.append(step.cost)
                result.expected.append(step.expected)
                result.actual.append(step.actual)
            if floor is not None and step.alpha is not None and (
                    self._tighten_on_rejection if step.alpha == 0.0 else self._tighten_on_acceptance):
                self._tighten(floor)
            if step.stop is not None:
                return self._finish(result, start, step.stop)
        return self._finish(result, start, StopReason.MAX_ITER)

    def _finish(self, result: DDPResult, start: float, reason: StopReason) -> DDPResult:
        ok = reason != StopReason.INITIAL_ROLLOUT_DIVERGED and _bounded(self.X)
        # A finite sum has no NaN or Inf in it: the entry-wise test only when it is not.
        if not math.isfinite(self.K.sum()) and not np.isfinite(self.K).all():
            # A backward pass that gave up (regularisation at its maximum) leaves
            # non-finite gains behind: the plan keeps its controls, without feedback.
            self.K[:] = 0.0
        if not ok:  # never hand back NaN: a flat trajectory at x0 with the given controls
            self.X[:] = self.x0
            self.gaps[:] = 0.0
            self._gapped = False
            self.K[:] = 0.0
            self.impulses[:] = 0.0
        result.X, result.U, result.K = self.X.copy(), self.U.copy(), self.K.copy()
        result.impulses = self.impulses.copy()
        result.cost = result.costs[-1] if ok else math.inf  # no finite trajectory: no finite cost
        result.ok, result.stop_reason = ok, reason
        result.gap = self.gap  # 0 when not ok: the flat trajectory has no defects
        result.solve_s = time.perf_counter() - start
        if reason in GIVE_UPS:
            # mu is carried from one solve to the next (a receding horizon wants
            # that), but not past a give-up: the next problem starts afresh.
            self.reset_regularization()
        return result

    def cost_of(self, x0, U, X_ref, weights) -> tuple[np.ndarray, float]:
        """(X [N+1, nx], J) of a rollout of U [N, nu] from x0 (nx,) (U clipped to the limits),
        against X_ref [N+1, nx], without optimising.

        This loads the problem: the next iterate() continues from it."""
        J = self.load(x0, U, X_ref, weights)
        return self.X.copy(), J
