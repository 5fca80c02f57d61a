"""The Model every robot satisfies: discrete dynamics with K point contacts (K >= 0).

A :class:`ciddp.planner.robot.Robot` becomes a :class:`RigidBodySystem` of CasADi
SX expressions (:func:`rigid_body_system`: M(q), c(q, qd), B and, for its
contacts, the heights phi(q) and the contact Jacobian). :class:`Model` turns
that into the discrete step, semi-implicit Euler by default (docs/design.md, (6')):

    qd' = qd + dt M^-1 (B u - c) + M^-1 J^T lam,     q' = q + dt qd'

with M + dt D in place of M for a robot whose joints have damping D (implicit in the
damping, as MuJoCo's Euler; (6''))

with the hard impulse ``lam`` of :mod:`ciddp.planner.contact` (C1, C2), and into
the Jacobians (Fx, Fu) built from the *relaxed* impulse (Kim et al.; (17), G1, G2).

Arrays are time-major: ``X[N+1, nx]``, ``U[N, nu]``, ``Fx[N, nx, nx]``,
``Fu[N, nx, nu]``.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ciddp.planner import contact, contact3d
from ciddp.planner.compiled import short_hash
from ciddp.planner.settings import check as check_settings
from ciddp.planner.settings import compile_key, compile_time, run_time, same_compiled_code

INTEGRATORS = ("semi_implicit", "explicit")
# How the velocity rows G = d qd'/d(x, u) are differentiated (docs/design.md, (G3)):
# "direct": CasADi's derivative of the step's expression; "inverse_dynamics": from the
# partials of f(q, qd, a) = M a + c at the step's acceleration and one multi-column solve
# (a RigidBodySystem without its inverse dynamics, one made by hand, takes "direct").
JACOBIANS = ("direct", "inverse_dynamics")
# Common-subexpression elimination when building SX functions: the derived
# expressions repeat sin/cos products many times (about 20 % fewer operations).
CSE = {"cse": True}


@dataclass(frozen=True)
class ContactGeometry:
    """K point contacts on flat ground: heights phi(q) and Jacobian rows (normal, tangential) per contact."""

    phi: ca.SX        # (K,) height of each contact point above the ground
    jacobian: ca.SX   # dim K x nq, rows (n_0, t_0, n_1, t_1, ...): normal (+z), then tangential (+x);
                      # in 3-D (n_0, t1_0, t2_0, ...): normal (+z), then +x, +y
    mu: tuple[float, ...]  # friction coefficient of each contact (3-D: the box pyramid's half-width)
    dim: int = 2      # rows per contact: 2 planar (planner.contact), 3 in 3-D (planner.contact3d)
    # (K, dim - 1): each contact point's horizontal world position, x (planar) or (x, y), and
    # (dim - 1,): the robot's base point's; for the foot-placement term (planner.cost (H7)); None: not known
    horizontal: ca.SX | None = None
    base_horizontal: ca.SX | None = None

    @property
    def count(self) -> int:
        return self.phi.numel()


@dataclass(frozen=True)
class RigidBodySystem:
    """Symbolic equations of motion M(q) qdd + c(q, qd) = B u (+ J^T lam_force)."""

    q: ca.SX
    qd: ca.SX
    mass_matrix: ca.SX
    bias: ca.SX
    actuation: np.ndarray  # B, nq x nu
    contact: ContactGeometry | None = None
    # Joint damping D (nq,), included in `bias` as D qd; the step takes it implicitly (Model._build)
    damping: np.ndarray | None = None
    # (a, f): f = M(q) a + c(q, qd) as SX of q, qd and the symbol a (nq), by RNEA; None: not known
    inverse_dynamics: tuple[ca.SX, ca.SX] | None = None


def rigid_body_system(robot) -> RigidBodySystem:
    """M, c, B and the contact geometry of a :class:`ciddp.planner.robot.Robot`, from its MJCF's tree:
    M by CRBA, c by RNEA (planner.tree); per contact the normal row (+z), then the tangential x (and,
    in 3-D, y) of the velocity of the point friction acts on (planner.mjcf_robot.contact_rows)."""
    from ciddp.planner.mjcf_robot import contact_point, contact_rows
    from ciddp.planner.tree import RigidBodyTree
    q, qd = robot.symbols()
    tree = RigidBodyTree(robot.tree, q, qd)
    contact = None
    if robot.contacts:
        points = [contact_point(tree, robot.tree, c) for c in robot.contacts]
        phi = ca.vertcat(*[p[2] for p in points])
        J = ca.vertcat(*[contact_rows(tree, robot.tree, c)[:robot.dim, :] for c in robot.contacts])
        axes = [0] if robot.dim == 2 else [0, 1]   # the horizontal axes: x, or x and y (robot.points' (x, z) or (x, y, z))
        horizontal = ca.horzcat(*[p[axes] for p in points]).T
        base = robot.points(q)[robot.base_point][axes]
        contact = ContactGeometry(phi=phi, jacobian=J, mu=tuple(c.mu for c in robot.contacts), dim=robot.dim,
                                  horizontal=horizontal, base_horizontal=base)
    damping = np.array([j.damping for j in robot.tree.joints], dtype=float)
    a = ca.SX.sym("a", robot.nq)
    armature = ca.DM([j.armature for j in robot.tree.joints])
    f = tree.inverse_dynamics(a) + armature * a - tree.passive_force()     # M a + c
    return RigidBodySystem(q, qd, tree.mass_matrix(), tree.bias(), robot.actuation(), contact, damping, (a, f))


# robot -> its fingerprint, with the robot kept so that its id stays its own
_fingerprints: dict[int, tuple[object, str]] = {}


def system_fingerprint(s: RigidBodySystem) -> str:
    """A hash of a RigidBodySystem's equations, exactly (CasADi's serialisation, not its rounded
    printing): M(q), c(q, qd), the inverse dynamics, B, damping, the contact heights, Jacobian rows,
    horizontal positions and friction."""
    inputs, outputs = [s.q, s.qd], [s.mass_matrix, s.bias]
    if s.inverse_dynamics is not None:
        inputs.append(s.inverse_dynamics[0])
        outputs.append(s.inverse_dynamics[1])
    if s.contact is not None:
        outputs += [s.contact.phi, s.contact.jacobian]
        outputs += [ca.SX(0, 1) if f is None else f for f in (s.contact.horizontal, s.contact.base_horizontal)]
    function = ca.Function("system", inputs, outputs)
    parts = [function.serialize(), repr(s.actuation.tolist()),
             repr(None if s.damping is None else s.damping.tolist()),
             repr((s.contact.mu, s.contact.dim) if s.contact is not None else ())]
    return short_hash(parts)


def robot_fingerprint(robot) -> str:
    """A hash of what of a Robot enters the planner's compiled code: its name (the libraries'
    names), its equations (system_fingerprint) and the control limits. Drawings, goals, the
    standing state, the nominal control and the MJCF do not enter. Computed once per robot
    (a few ms: the symbolic system, no code generated)."""
    known = _fingerprints.get(id(robot))
    if known is not None and known[0] is robot:
        return known[1]
    parts = [robot.name, system_fingerprint(rigid_body_system(robot)),
             repr(tuple(map(float, robot.u_min))), repr(tuple(map(float, robot.u_max)))]
    fingerprint = short_hash(parts)
    _fingerprints[id(robot)] = (robot, fingerprint)
    return fingerprint


def contact3d_mode_codes(closed, signs) -> ca.SX:
    """ciddp.planner.contact's mode codes (OPEN, STICK, SLIP) of 3-D modes: a closed contact slips if either
    tangential direction does."""
    K = closed.numel()
    return ca.vertcat(*[ca.if_else(closed[i] == contact3d.OPEN, contact.OPEN,
                                   ca.if_else(ca.fabs(signs[2 * i]) + ca.fabs(signs[2 * i + 1]) > 0,
                                              contact.SLIP, contact.STICK)) for i in range(K)])


def symmetric_solve(M, B):
    """M^-1 B for a small symmetric positive definite SX matrix, by LDL^T.

    Written out scalar by scalar so that SX folds the structural zeros and
    constants of a mass matrix away: several times fewer operations in the
    generated C than a generic symbolic solve.
    """
    n = M.shape[0]
    L = [[None] * n for _ in range(n)]
    D, inv_D = [None] * n, [None] * n  # one division per pivot, multiplications elsewhere
    for j in range(n):
        D[j] = M[j, j] - sum(L[j][k] ** 2 * D[k] for k in range(j))
        inv_D[j] = 1 / D[j]
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum(L[i][k] * L[j][k] * D[k] for k in range(j))) * inv_D[j]
    columns = []
    for c in range(B.shape[1]):
        y = [None] * n
        for i in range(n):
            y[i] = B[i, c] - sum(L[i][k] * y[k] for k in range(i))
        z = [y[i] * inv_D[i] for i in range(n)]
        for i in reversed(range(n)):
            z[i] = z[i] - sum(L[k][i] * z[k] for k in range(i + 1, n))
        columns.append(ca.vertcat(*z))
    return ca.horzcat(*columns)


def leaves_first_solve(M, B):
    """M^-1 B by :func:`symmetric_solve` in the reverse coordinate order.

    A tree's coordinates come parents before children (MuJoCo's order), so the reverse eliminates
    each joint before its ancestors: the fill of eliminating a joint falls among its ancestors,
    which M couples already, and the zeros between branches stay zeros that SX folds away."""
    order = list(reversed(range(M.shape[0])))
    return symmetric_solve(M[order, order], B[order, :])[order, :]


def _symbolic(name: str) -> property:
    """A Model attribute that is one of its symbolic functions (Model._built)."""
    return property(lambda model: model._built()[name], doc=f"The symbolic function {name!r} (built on first use).")


class Model:
    """Discrete-time robot model: step, rollout, linearize, and the CasADi functions behind them.

    ``step_function``: (x, u) -> x_next with the hard impulse.
    ``jacobian_function``: (x, u, rho, rho_sep) -> (Fx, Fu), relaxed gradient.
    The relaxation (rho, rho_sep) is an argument of every function, never baked in: it
    has one owner, ``settings`` (``Model.rho`` reads it), and ``with_settings(rho=...)``
    is a copy on the same functions.
    ``velocity_jacobian_function``: the same as (Gx, Gu), the velocity rows only.
    ``impulse_function``: (x, u) -> (lam[2K], modes[K]), lam = (normal, tangential) per
    contact in N s, ordered (n_0, t_0, n_1, t_1, ...).
    """

    def __init__(self, name: str, system: RigidBodySystem, settings: "ModelSettings" = None, *,
                 u_min, u_max, nominal_control=None, contact_names: tuple[str, ...] | None = None):
        settings = settings or ModelSettings()
        check_settings(settings, "model")
        self.name = name
        self.system = system
        self.settings = settings
        self.dt = float(settings.dt)           # compile-time, baked into every function
        self.integrator = settings.integrator  # compile-time
        self.nq = system.q.numel()
        self.nx = 2 * self.nq
        self.nu = system.actuation.shape[1]
        self.u_min = np.asarray(u_min, dtype=float).reshape(self.nu)
        self.u_max = np.asarray(u_max, dtype=float).reshape(self.nu)
        self.has_contact = system.contact is not None
        self.n_contacts = system.contact.count if self.has_contact else 0
        self.contact_dim = system.contact.dim if self.has_contact else 2  # impulse rows per contact
        self.contact_names = tuple(contact_names) if contact_names is not None else tuple(
            f"contact{i}" for i in range(self.n_contacts))
        if len(self.contact_names) != self.n_contacts:
            raise ValueError(f"{len(self.contact_names)} contact names for {self.n_contacts} contacts")
        self._nominal = np.zeros(self.nu) if nominal_control is None else np.asarray(nominal_control, float)
        self._symbolic: dict[str, ca.Function] = {}  # _built(); shared by with_settings' copies
        self._fingerprint: str | None = None
        self._fast_step = None
        self._mass_matrix_function = self._bias_function = None
        self._made: dict = {}  # functions made once (_once), shared by with_settings' copies

    @property
    def rho(self) -> float:
        """The relaxation in contact (run-time): this model's settings' (their one owner)."""
        return float(self.settings.rho)

    @property
    def rho_sep(self) -> float:
        """The relaxation when separating (run-time): this model's settings'."""
        return float(self.settings.rho_sep)

    # ------------------------------------------------------------------ symbolic
    def _built(self) -> dict[str, ca.Function]:
        """The symbolic functions, built on first use (a planner loaded from the compile cache by
        its inputs never needs them) and shared with with_settings' copies."""
        if not self._symbolic:
            self._symbolic.update(self._build())
        return self._symbolic

    step_function = _symbolic("step")
    velocity_jacobian_function = _symbolic("velocity_jacobian")
    jacobian_function = _symbolic("jacobian")
    impulse_function = _symbolic("impulse")
    relaxed_impulse_function = _symbolic("relaxed_impulse")

    def fingerprint(self) -> str:
        """A hash of everything of this model that enters generated code: its name, equations
        (system_fingerprint), control limits and compile-time settings. Not its run-time settings."""
        if self._fingerprint is None:
            parts = [system_fingerprint(self.system), repr(self.name), repr(self.contact_names),
                     repr(tuple(map(float, self.u_min))), repr(tuple(map(float, self.u_max))),
                     repr(compile_key(self.settings))]
            self._fingerprint = short_hash(parts)
        return self._fingerprint

    def _build(self) -> dict[str, ca.Function]:
        s, dt = self.system, self.dt
        q, qd = s.q, s.qd
        x = ca.vertcat(q, qd)
        u = ca.SX.sym("u", self.nu)
        K, dim = self.n_contacts, self.contact_dim
        lam = ca.SX.sym("lam", dim * K)
        rho = ca.SX.sym("rho")
        rho_sep = ca.SX.sym("rho_sep")

        M = self._step_mass_matrix()
        free_acc = symmetric_solve(M, ca.mtimes(s.actuation, u) - s.bias)
        qd_free = qd + dt * free_acc
        if self.has_contact:
            # Contact velocity after the step: v' = A lam + b (design.md, eq. C1).
            J = s.contact.jacobian
            Minv_JT = symmetric_solve(M, J.T)
            A = ca.mtimes(J, Minv_JT)
            drift = ca.vertcat(*[ca.vertcat(s.contact.phi[i] / dt, ca.SX.zeros(dim - 1)) for i in range(K)])
            b = ca.mtimes(J, qd_free) + drift
            if dim == 2:
                lam_hard, mode, slip_sign = contact.hard_impulse(A, b, s.contact.mu)
                lam_relaxed, S = contact.relaxed_sensitivity(A, b, s.contact.mu, mode, slip_sign, rho, rho_sep)
            else:  # design.md, "Contact in 3-D": the same (C1)-(C3) with the box friction pyramid
                lam_hard, closed, slip_sign = contact3d.hard_impulse(A, b, s.contact.mu)
                lam_relaxed, S = contact3d.relaxed_sensitivity(A, b, s.contact.mu, closed, slip_sign, rho, rho_sep)
                mode = contact3d_mode_codes(closed, slip_sign)
            qd_next = qd_free + ca.mtimes(Minv_JT, lam)
            # d lam_rho / d(x, u) = S dv'/d(x, u), eq. (17) at the relaxed root (design.md, C3),
            # with dv'/d(x, u) of v' = J(q) qd' + phi/dt at fixed lam, evaluated at lam_rho:
            # it reuses d qd'/d(x, u), which the gradient needs anyway.
            w = ca.SX.sym("w", self.nq)
            dqd_dx, dqd_du = self._velocity_rows(qd_next, x, u, M, ca.mtimes(J.T, lam))
            dv_dx = (ca.mtimes(J, dqd_dx) + ca.substitute(ca.jacobian(ca.mtimes(J, w), x), w, qd_next)
                     + ca.jacobian(drift, x))
            dv_du = ca.mtimes(J, dqd_du)
            dv_dx, dv_du = (ca.substitute(dv, lam, lam_relaxed) for dv in (dv_dx, dv_du))
            Gx = dqd_dx + ca.mtimes([Minv_JT, S, dv_dx])
            Gu = dqd_du + ca.mtimes([Minv_JT, S, dv_du])
        else:
            lam_hard, mode = ca.SX.zeros(0), ca.SX.zeros(0)
            lam_relaxed = ca.SX.zeros(0)
            qd_next = qd_free
            Gx, Gu = self._velocity_rows(qd_next, x, u, M, ca.SX.zeros(self.nq))
        q_next = q + dt * (qd_next if self.integrator == "semi_implicit" else qd)
        x_next_of_lam = ca.vertcat(q_next, qd_next)

        # Rollout: the hard impulse substituted into the step.
        x_next = ca.substitute(x_next_of_lam, lam, lam_hard)
        step = ca.Function("step", [x, u], [x_next], ["x", "u"], ["x_next"], CSE)

        # Gradient (design.md, eqs. G1-G2, assembled as (G1') above), evaluated at the hard
        # impulse. Only the velocity rows are computed: the position rows follow from the
        # integrator, Fx = E + T Gx and Fu = T Gu (see integrator_structure), which the
        # backward pass exploits.
        Gx, Gu = (ca.densify(ca.substitute(G, lam, lam_hard)) for G in (Gx, Gu))
        velocity_jacobian = ca.Function(
            "velocity_jacobian", [x, u, rho, rho_sep], [Gx, Gu], ["x", "u", "rho", "rho_sep"], ["Gx", "Gu"], CSE)
        E, T = self.integrator_structure()
        jacobian = ca.Function("jacobian", [x, u, rho, rho_sep], [E + T @ Gx, T @ Gu],
                                             ["x", "u", "rho", "rho_sep"], ["Fx", "Fu"], CSE)
        impulse = ca.Function("impulse", [x, u], [ca.densify(lam_hard), ca.densify(mode)],
                                            ["x", "u"], ["lam", "mode"])
        relaxed_impulse = ca.Function(
            "relaxed_impulse", [x, u, rho, rho_sep], [ca.densify(lam_relaxed)])
        return {"step": step, "velocity_jacobian": velocity_jacobian, "jacobian": jacobian, "impulse": impulse,
                "relaxed_impulse": relaxed_impulse}

    def _velocity_rows(self, qd_next, x, u, M_step, impulse_force) -> tuple[ca.SX, ca.SX]:
        """G = (d qd'/dx, d qd'/du) at a fixed impulse, (nq x nx, nq x nu) (design.md (G3)).

        "inverse_dynamics": the step is f(q, qd, a) + dt D a = B u + J^T lam / dt with
        a = (qd' - qd) / dt and f = M a + c; so M_step da = -df/dq + d(J^T lam)/dq / dt (q),
        -df/dqd (qd), B (u), with the partials at fixed a, one solve with 2 nq + nu columns,
        M_step = M + dt D eliminated leaves first (no fill-in between a tree's branches)."""
        s = self.system
        if self.settings.jacobian == "direct" or s.inverse_dynamics is None:
            return ca.jacobian(qd_next, x), ca.jacobian(qd_next, u)
        q, qd, nq, dt = s.q, s.qd, self.nq, self.dt
        a_sym, f = s.inverse_dynamics
        a = (qd_next - qd) / dt
        partials = ca.horzcat(ca.jacobian(f, q) - ca.jacobian(impulse_force, q) / dt, ca.jacobian(f, qd))
        partials = ca.substitute(partials, a_sym, a)
        da = leaves_first_solve(M_step, ca.horzcat(-partials, ca.SX(s.actuation)))
        Gx = dt * da[:, :2 * nq] + ca.horzcat(ca.SX.zeros(nq, nq), ca.SX.eye(nq))
        return Gx, dt * da[:, 2 * nq:]

    def _step_mass_matrix(self) -> ca.SX:
        """M + dt D: the joint damping taken implicitly, as MuJoCo's Euler integrator does (design.md (6'')).

        M (qd' - qd) = dt (B u - c0 - D qd') + J^T lam, with c = c0 + D qd, is
        (M + dt D)(qd' - qd) = dt (B u - c) + J^T lam. Explicitly (M alone) a light link on a
        strong damper is unstable once dt D / M > 2: Go2's calf (about 0.016 kg m^2 on 2 N m s/rad)
        at dt = 20 ms is at 2.5."""
        s = self.system
        if s.damping is None or not np.any(s.damping):
            return s.mass_matrix
        return s.mass_matrix + self.dt * ca.diag(ca.DM(s.damping))

    def integrator_structure(self) -> tuple[np.ndarray, np.ndarray]:
        """(E, T) with Fx = E + T Gx, Fu = T Gu, G = d qd'/d(x, u) (nq rows).

        semi-implicit: q' = q + dt qd'  ->  E = [[I, 0], [0, 0]], T = [dt I; I]
        explicit:      q' = q + dt qd   ->  E = [[I, dt I], [0, 0]], T = [0; I]
        """
        nq, I = self.nq, np.eye(self.nq)
        E = np.zeros((self.nx, self.nx))
        E[:nq, :nq] = I
        if self.integrator == "semi_implicit":
            return E, np.vstack([self.dt * I, I])
        E[:nq, nq:] = self.dt * I
        return E, np.vstack([np.zeros((nq, nq)), I])

    # ------------------------------------------------------------------ numpy API
    def step(self, x, u) -> np.ndarray:
        """One step with the hard impulse from x (nx,) under u (nu,): x_next (nx,)."""
        if self._fast_step is None:
            from ciddp.planner.compiled import FastCall
            self._fast_step = FastCall(self.step_function, [self.nx, self.nu], [self.nx])
        f = self._fast_step
        f.inputs[0][:] = x
        f.inputs[1][:] = u
        return f()[0].copy()

    def _rollout(self, N: int) -> ca.Function:
        """The hard-contact rollout over N steps, made once per horizon: a CasADi mapaccum of the step
        (interpreted)."""
        return self._once(("rollout", N), lambda: self.step_function.mapaccum("rollout", N))

    def _linearization(self, N: int):
        """The linearisation over N steps, made once per horizon: the compiled one-step Jacobian
        mapped over the horizon (a loop of calls into its library)."""
        def make():
            from ciddp.planner.compiled import FastCall
            mapped = self._compiled_jacobian().map(f"model_linearize_{N}", "serial", N, [2], [])
            return FastCall(mapped, {"x": (N, self.nx), "u": (N, self.nu), "rho": (2,)},
                            {"FxT": (N, self.nx, self.nx), "FuT": (N, self.nx, self.nu)})
        return self._once(("linearize", N), make)

    def _compiled_jacobian(self) -> ca.Function:
        """The one-step Jacobian as compiled C (cached on disk). It takes (rho, rho_sep) as an argument
        and knows no horizon: one library for every relaxation and every horizon."""
        def make():
            from ciddp.planner.compiled import compile_functions
            x, u, rho = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("rho", 2)
            Fx, Fu = self.jacobian_function(x, u, rho[0], rho[1])
            # Transposed blocks: the mapped outputs' numpy views come out as [N, nx, nx] and [N, nx, nu].
            step = ca.Function("model_jacobian_T", [x, u, rho], [Fx.T, Fu.T], ["x", "u", "rho"], ["FxT", "FuT"],
                               CSE)
            compiled, _ = compile_functions([step], re.sub(r"\W", "_", f"ciddp_{self.name}_model"))
            return compiled[step.name()]
        return self._once("jacobian", make)

    def _once(self, key, make):
        """make(), made on the first call for key and kept (in the dict with_settings' copies share)."""
        if key not in self._made:
            self._made[key] = make()
        return self._made[key]

    def rollout(self, x0, U) -> np.ndarray:
        """X[N+1, nx] from x0 (nx,) under U[N, nu], hard contact."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        roll = self._rollout(U.shape[0])
        X_next = np.asarray(roll(np.asarray(x0, dtype=float), U.T)).T
        return np.vstack([np.asarray(x0, dtype=float)[None, :], X_next])

    def linearize(self, X, U) -> tuple[np.ndarray, np.ndarray]:
        """(Fx[N, nx, nx], Fu[N, nx, nu]) along X[:N], U, with this model's rho, rho_sep (compiled)."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        N = U.shape[0]
        fast = self._linearization(N)
        fast.inputs[0][:] = np.asarray(X, dtype=float)[:N]
        fast.inputs[1][:] = U
        fast.inputs[2][:] = (self.rho, self.rho_sep)
        Fx, Fu = fast()
        return Fx.copy(), Fu.copy()

    def impulse(self, x, u) -> tuple[np.ndarray, tuple[str, ...]]:
        """The hard impulse [K, dim] (normal, tangential (x[, y]) per contact, N s) over one step from
        x (nx,) under u (nu,), and the mode names."""
        lam, mode = self.impulse_function(np.asarray(x, dtype=float), np.asarray(u, dtype=float))
        modes = np.asarray(mode).ravel()
        return (np.asarray(lam).reshape(self.n_contacts, self.contact_dim),
                tuple(contact.MODE_NAMES[int(m)] for m in modes))

    def nominal_control(self) -> np.ndarray:
        """Controls that hold the robot at rest in its default posture (a solver's first guess)."""
        return self._nominal.copy()

    def with_settings(self, **changes) -> "Model":
        """A copy of this model with other dt / rho / rho_sep / integrator (each checked against its
        rule). Changing run-time settings only (rho, rho_sep) builds nothing: the copy shares this
        model's functions and compiled code; a compile-time one builds a new model."""
        settings = dataclasses.replace(self.settings, **changes)
        check_settings(settings, "model")
        if same_compiled_code(settings, self.settings):
            other = copy.copy(self)
            other.settings = settings
            return other
        return Model(self.name, self.system, settings, u_min=self.u_min, u_max=self.u_max,
                     nominal_control=self._nominal, contact_names=self.contact_names)

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) [nq, nq] at q (nq,)."""
        if self._mass_matrix_function is None:
            self._mass_matrix_function = ca.Function("mass_matrix", [self.system.q], [self.system.mass_matrix])
        return np.asarray(self._mass_matrix_function(np.asarray(q, float)))

    def bias(self, q, qd) -> np.ndarray:
        """c(q, qd) (nq,) at q, qd (nq,): Coriolis, centrifugal and gravity generalised forces."""
        if self._bias_function is None:
            s = self.system
            self._bias_function = ca.Function("bias", [s.q, s.qd], [s.bias])
        return np.asarray(self._bias_function(np.asarray(q, float), np.asarray(qd, float))).ravel()


@dataclass(frozen=True)
class ModelSettings:
    """The planner model's discretisation and relaxation. Scenario table: [model].

    Compile-time: baked into the generated C. Run-time: an argument of the compiled functions."""

    # compile-time: s, planner step (in every step, Jacobian and E, T of the integrator)
    dt: float = compile_time(0.005, "> 0")
    # run-time: relaxation in contact, lam_n v_n = rho (N s * m/s); 0 = exact; the "rho" argument
    rho: float = run_time(0.1, ">= 0")
    # run-time: relaxation when separating; the "rho" argument's second entry
    rho_sep: float = run_time(0.01, ">= 0")
    # compile-time: "semi_implicit" or "explicit" (the paper's eq. 6): q' = q + dt qd' or + dt qd
    integrator: str = compile_time("semi_implicit", choices=INTEGRATORS)
    # compile-time: how G = d qd'/d(x, u) is differentiated, "direct" or "inverse_dynamics" (JACOBIANS)
    jacobian: str = compile_time("direct", choices=JACOBIANS)
