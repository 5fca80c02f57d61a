"""K point contacts (planner/contact.py): the enumerated hard impulse against an
independent LCP solver, the relaxed root's residual, the relaxed gradient against
the implicit formula (Kim et al., eq. 17) and, as rho -> 0, against central
differences of the hard step; the one-contact closed form against the general path.

The test robot, built here so that nothing but planner.contact is under test: a
planar walker, a bar (the body) with a leg at each end, each leg a hip angle and
a telescopic length ending in a point foot with mass.
q = (x, z, pitch, a_0, r_0, a_1, r_1), u = (hip torque, leg force) per leg;
contact i is foot i on the ground z = 0.
Conventions as in the model: lam and v' ordered (n_0, t_0, n_1, t_1, ...),
v' = A lam + b, A = J M^-1 J^T, b = J (qd + dt M^-1 (B u - c)) + (phi_i/dt, 0).
"""

from __future__ import annotations

import itertools
from collections import Counter

import casadi as ca
import numpy as np
import pytest

from ciddp.planner import contact

DT = 0.005
GRAVITY = 9.81
MU = (0.8, 0.6)
BAR_MASS, BAR_INERTIA, HALF_LENGTH, FOOT_MASS = 4.0, 0.12, 0.3, 0.25
NAMES = {0: "open", 1: "stick", 2: "slip"}
TOL = 1e-9


def feet(q):
    """World (x, z) of the two feet: leg i hangs from the bar's end d_i at angle a_i from the bar's normal."""
    x, z, pitch = q[0], q[1], q[2]
    points = []
    for d, angle, length in ((-1, q[3], q[4]), (1, q[5], q[6])):
        hip = ca.vertcat(x + d * HALF_LENGTH * ca.cos(pitch), z + d * HALF_LENGTH * ca.sin(pitch))
        points.append(hip + length * ca.vertcat(ca.sin(pitch + angle), -ca.cos(pitch + angle)))
    return points


class Walker:
    """The walker with the contacts ``contacts`` (foot indices), and CasADi Functions of it.

    step (x, u) -> x_next; impulse -> (lam, modes, signs); linearize (x, u, rho,
    rho_sep) -> (Fx, Fu) the way the model builds it (the direct terms at the hard
    impulse, d lam/d(x, u) relaxed), linearize_shared the same through
    relaxed_sensitivity; problem -> (A, b, dA/dxi, db/dxi) with
    xi = (x, u); relaxed -> lam_rho; gradient -> (d lam_rho/dx, d lam_rho/du).
    """

    def __init__(self, contacts=(0, 1)):
        q, qd, u = ca.SX.sym("q", 7), ca.SX.sym("qd", 7), ca.SX.sym("u", 4)
        x = ca.vertcat(q, qd)
        points = feet(q)
        M = ca.SX(np.diag([0, 0, BAR_INERTIA, 0, 0, 0, 0]))
        c = ca.SX.zeros(7)
        for mass, point in ((BAR_MASS, q[:2]), (FOOT_MASS, points[0]), (FOOT_MASS, points[1])):
            Jp = ca.jacobian(point, q)
            M += mass * Jp.T @ Jp
            c += mass * Jp.T @ (ca.jacobian(Jp @ qd, q) @ qd) + mass * GRAVITY * ca.jacobian(point[1], q).T
        B = np.zeros((7, 4))
        B[3:, :] = np.eye(4)
        self.K = K = len(contacts)
        self.mu = tuple(MU[i] for i in contacts)
        J = ca.vertcat(*[ca.vertcat(ca.jacobian(points[i][1], q), ca.jacobian(points[i][0], q))
                         for i in contacts])
        drift = ca.vertcat(*[ca.vertcat(points[i][1] / DT, 0) for i in contacts])
        Minv = ca.inv(M)
        qd_free = qd + DT * Minv @ (B @ u - c)
        A = J @ Minv @ J.T
        b = J @ qd_free + drift
        rho, rho_sep, lam = ca.SX.sym("rho"), ca.SX.sym("rho_sep"), ca.SX.sym("lam", 2 * K)
        lam_hard, modes, signs = contact.hard_impulse(A, b, self.mu)
        qd_next = qd_free + Minv @ J.T @ lam
        x_next = ca.vertcat(q + DT * qd_next, qd_next)
        dlam_dx, dlam_du = contact.relaxed_jacobian(A, b, self.mu, modes, signs, rho, rho_sep, [x, u])
        Fx = ca.jacobian(x_next, x) + ca.jacobian(x_next, lam) @ dlam_dx
        Fu = ca.jacobian(x_next, u) + ca.jacobian(x_next, lam) @ dlam_du
        Fx, Fu = (ca.substitute(F, lam, lam_hard) for F in (Fx, Fu))
        # The same through relaxed_sensitivity, with dv'/d(x, u) formed from the step's own
        # d qd'/d(x, u): v' = J qd' + phi/dt at fixed lam, evaluated at lam_rho.
        lam_rho, S = contact.relaxed_sensitivity(A, b, self.mu, modes, signs, rho, rho_sep)
        w = ca.SX.sym("w", 7)
        dqd_dx, dqd_du = ca.jacobian(qd_next, x), ca.jacobian(qd_next, u)
        dv_dx = J @ dqd_dx + ca.substitute(ca.jacobian(J @ w, x), w, qd_next) + ca.jacobian(drift, x)
        dv_du = J @ dqd_du
        dv_dx, dv_du = (ca.substitute(d, lam, lam_rho) for d in (dv_dx, dv_du))
        shared = [ca.vertcat(DT * G, G) for G in (dqd_dx + Minv @ J.T @ S @ dv_dx, dqd_du + Minv @ J.T @ S @ dv_du)]
        shared[0] = shared[0] + ca.DM(np.block([[np.eye(7), np.zeros((7, 7))], [np.zeros((7, 14))]]))
        shared = [ca.substitute(F, lam, lam_hard) for F in shared]
        xi = ca.vertcat(x, u)
        self.nx, self.nu = 14, 4
        self.step = ca.Function("step", [x, u], [ca.substitute(x_next, lam, lam_hard)])
        self.impulse = ca.Function("impulse", [x, u], [lam_hard, modes, signs])
        self.linearize = ca.Function("linearize", [x, u, rho, rho_sep], [Fx, Fu], {"cse": True})
        self.linearize_shared = ca.Function("linearize_shared", [x, u, rho, rho_sep], shared, {"cse": True})
        self.problem = ca.Function("problem", [x, u], [A, b, ca.jacobian(ca.vec(A), xi), ca.jacobian(b, xi)])
        self.gradient = ca.Function("gradient", [x, u, rho, rho_sep], [dlam_dx, dlam_du])
        self.relaxed = ca.Function("relaxed", [x, u, rho, rho_sep],
                                   [contact.relaxed_impulse(A, b, self.mu, modes, signs, rho, rho_sep)])
        self.velocity = ca.Function("velocity", [x], [J @ qd + drift])  # v' of a state's own velocity

    def hard(self, x, u):
        lam, modes, signs = (np.asarray(v).ravel() for v in self.impulse(x, u))
        return lam, modes.astype(int), signs

    def modes_around(self, x, u, h):
        """The mode tuples at x, u and at every point a central difference of size h visits."""
        seen = {tuple(self.hard(x, u)[1])}
        for n, shift in ((self.nx, lambda e: (x + e, u)), (self.nu, lambda e: (x, u + e))):
            for i, sign in itertools.product(range(n), (-1, 1)):
                e = np.zeros(n)
                e[i] = sign * h
                seen.add(tuple(self.hard(*shift(e))[1]))
        return seen

    def central_differences(self, x, u, h=1e-6):
        columns = []
        for n, shift in ((self.nx, lambda e: (x + e, u)), (self.nu, lambda e: (x, u + e))):
            for i in range(n):
                e = np.zeros(n)
                e[i] = h
                difference = np.asarray(self.step(*shift(e))) - np.asarray(self.step(*shift(-e)))
                columns.append(difference.ravel() / (2 * h))
        F = np.column_stack(columns)
        return F[:, :self.nx], F[:, self.nx:]


@pytest.fixture(scope="module")
def walker():
    return Walker((0, 1))


@pytest.fixture(scope="module")
def one_foot():
    return Walker((0,))


def random_walker_states(rng, n, one_foot_only=False):
    """States with foot 0 within 3 mm of the ground and foot 1 near it or (a third) up to 5 cm above,
    at slow (with leg forces near standing), medium and fast speeds (random controls)."""
    X, U = [], []
    for _ in range(n):
        pitch, a0, a1 = rng.uniform(-0.2, 0.2), rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4)
        r0, h0 = rng.uniform(0.22, 0.38), rng.uniform(-0.003, 0.003)
        lifted = one_foot_only or rng.uniform() < 1 / 3
        h1 = rng.uniform(0.003, 0.05) if lifted else rng.uniform(-0.003, 0.003)
        z = h0 + HALF_LENGTH * np.sin(pitch) + r0 * np.cos(pitch + a0)
        r1 = (z + HALF_LENGTH * np.sin(pitch) - h1) / np.cos(pitch + a1)
        speed = rng.choice([0.02, 0.3, 1.5])
        qd = speed * rng.uniform(-1, 1, 7) * np.array([1, 1, 2, 2, 1, 2, 1])
        X.append([0.0, z, pitch, a0, r0, a1, r1, *qd])
        # slow states get leg forces near standing (each leg about half the weight)
        if speed < 0.1:
            U.append([rng.uniform(-1, 1), rng.uniform(10, 25), rng.uniform(-1, 1), rng.uniform(10, 25)])
        else:
            U.append([rng.uniform(-5, 5), rng.uniform(-40, 60), rng.uniform(-5, 5), rng.uniform(-40, 60)])
    return np.array(X), np.array(U)


# ----------------------------------------------------------------- an independent LCP solver
def lcp_solutions(A, b, mu):
    """Every impulse solving the contact LCP, by brute force over complementary bases.

    The Stewart-Trinkle form, per contact z = (lam_n, beta+, beta-, gamma) >= 0,
    w = (v_n, gamma + v_t, gamma - v_t, mu lam_n - beta+ - beta-) >= 0, z.w = 0,
    lam_t = beta+ - beta- (gamma: the sliding speed). A different formulation from
    the module's (friction directions as separate variables), solved another way.
    """
    K = len(mu)
    n = 4 * K
    E = np.zeros((2 * K, n))  # lam = E z
    for i in range(K):
        E[2 * i, 4 * i] = E[2 * i + 1, 4 * i + 1] = 1
        E[2 * i + 1, 4 * i + 2] = -1
    AE = A @ E
    M, q = np.zeros((n, n)), np.zeros(n)
    for i in range(K):
        M[4 * i], q[4 * i] = AE[2 * i], b[2 * i]
        M[4 * i + 1], q[4 * i + 1] = AE[2 * i + 1], b[2 * i + 1]
        M[4 * i + 2], q[4 * i + 2] = -AE[2 * i + 1], -b[2 * i + 1]
        M[4 * i + 1, 4 * i + 3] = M[4 * i + 2, 4 * i + 3] = 1
        M[4 * i + 3, 4 * i], M[4 * i + 3, 4 * i + 1], M[4 * i + 3, 4 * i + 2] = mu[i], -1, -1
    # w = M z + q; for a basis (z_j basic or w_j basic), solve [M_basic | -I_nonbasic] y = -q.
    bases = np.array(list(itertools.product([0, 1], repeat=n)), dtype=bool)
    columns = np.where(bases[:, None, :], M[None], -np.eye(n)[None])
    solvable = np.abs(np.linalg.det(columns)) > 1e-12
    y = np.linalg.solve(columns[solvable], np.broadcast_to(-q, (solvable.sum(), n))[..., None])[..., 0]
    feasible = y.min(axis=1) >= -1e-10
    z = np.where(bases[solvable][feasible], y[feasible], 0.0)
    return [E @ zz for zz in z]


def consistent_choices(A, b, mu, lam, v_scale, lam_scale):
    """For each contact, the choices (0 open, 1 stick, 2 slip+, 3 slip-) a solution lam is consistent with."""
    tol_v, tol_lam = TOL * v_scale, TOL * lam_scale
    v = A @ lam + b
    per_contact = []
    for i, m in enumerate(mu):
        ln, lt, vn, vt = lam[2 * i], lam[2 * i + 1], v[2 * i], v[2 * i + 1]
        options = []
        if abs(ln) <= tol_lam and abs(lt) <= tol_lam and vn >= -tol_v:
            options.append(0)
        if abs(vn) <= tol_v and abs(vt) <= tol_v and abs(lt) <= m * ln + tol_lam:
            options.append(1)
        for choice, s in ((2, 1), (3, -1)):
            if abs(vn) <= tol_v and ln >= -tol_lam and abs(lt - s * m * ln) <= tol_lam and s * vt <= tol_v:
                options.append(choice)
        per_contact.append(options)
    return per_contact


def priority(choices):
    """The module's documented order: fewest closed contacts, fewest slipping, then by contact."""
    return sum(c != 0 for c in choices), sum(c >= 2 for c in choices), tuple(choices)


def choice_of(mode, sign):
    return {0: 0, 1: 1}.get(int(mode), 2 if sign > 0 else 3)


def check_conditions(A, b, mu, lam, modes, signs, worst, v_scale=1.0, lam_scale=1.0):
    """Complementarity, the friction cone and maximal dissipation of one hard impulse.

    To TOL (m/s, N s) for a robot; for random problems velocities are judged
    relative to v_scale and impulses to lam_scale (rounding grows with them).
    """
    tol_v, tol_lam = TOL * v_scale, TOL * lam_scale
    v = A @ lam + b
    for i, m in enumerate(mu):
        ln, lt, vn, vt = lam[2 * i], lam[2 * i + 1], v[2 * i], v[2 * i + 1]
        assert ln >= -tol_lam and vn >= -tol_v and abs(ln * vn) <= TOL * v_scale * lam_scale
        assert abs(lt) <= m * ln + tol_lam
        if modes[i] == contact.OPEN:
            assert ln == 0 and lt == 0
        elif modes[i] == contact.STICK:
            assert abs(vn) <= tol_v and abs(vt) <= tol_v
        else:
            assert abs(vn) <= tol_v and abs(lt - signs[i] * m * ln) <= tol_lam
            assert lt * vt <= TOL * v_scale * lam_scale  # the friction impulse opposes the sliding
        worst["complementarity"] = max(worst["complementarity"], abs(ln * vn) / (v_scale * lam_scale),
                                       -vn / v_scale, -ln / lam_scale)
        worst["cone"] = max(worst["cone"], (abs(lt) - m * ln) / lam_scale)


def random_problems(rng, K, n):
    """Random symmetric positive definite A (some ill-conditioned, some strongly coupled) and b."""
    problems = []
    for k in range(n):
        G = rng.normal(size=(2 * K, 2 * K))
        if k % 3 == 1:
            G[:, -1] *= 1e-2
        if k % 3 == 2:
            G += 2 * rng.normal(size=(1, 2 * K))
        b = rng.normal(size=2 * K) * rng.choice([0.01, 1.0, 10.0])
        problems.append((G @ G.T + 1e-3 * np.eye(2 * K), b))
    return problems


def symbolic_hard(K, mu):
    A, b = ca.SX.sym("A", 2 * K, 2 * K), ca.SX.sym("b", 2 * K)
    return ca.Function("hard", [A, b], list(contact._hard_impulse_enumerated(A, b, mu)))


@pytest.mark.parametrize("K, count", [(2, 600), (3, 40)])
def test_hard_impulse_is_the_first_lcp_solution_in_priority_order(K, count):
    """Random problems: the impulse is a solution of the independent LCP solver, and of
    all its solutions (non-unique with friction) the one the documented order prefers."""
    mu = (0.8, 0.5, 1.0)[:K]
    hard = symbolic_hard(K, mu)
    rng = np.random.default_rng(20260101 + K)
    combos, non_unique, worst = Counter(), 0, dict(complementarity=0.0, cone=0.0, distance=0.0)
    for A, b in random_problems(rng, K, count):
        lam, modes, signs, found = (np.asarray(v).ravel() for v in hard(A, b))
        assert found[0] == 1
        v_scale, lam_scale = max(1.0, np.abs(b).max()), max(1.0, np.abs(lam).max())
        check_conditions(A, b, mu, lam, modes, signs, worst, v_scale, lam_scale)
        solutions = lcp_solutions(A, b, mu)
        distances = [np.abs(lam - s).max() for s in solutions]
        assert min(distances) < TOL * lam_scale
        worst["distance"] = max(worst["distance"], min(distances) / lam_scale)
        best = min(priority(c) for s in solutions
                   for c in itertools.product(*consistent_choices(A, b, mu, s, v_scale, lam_scale)))
        assert priority([choice_of(m, s) for m, s in zip(modes, signs)]) == best
        non_unique += max(np.abs(s - solutions[0]).max() for s in solutions) > 1e-6
        combos[tuple(NAMES[int(m)] for m in modes)] += 1
    print(f"K = {K}: {count} problems, {non_unique} with more than one solution; worst "
          + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()) + f"; mode combinations {dict(combos)}")
    if K == 2:
        assert len(combos) == 9 and min(combos.values()) >= 10  # every pair of modes, often
        assert non_unique > 0  # the tie-break was exercised
    else:
        assert {m for c in combos for m in c} == {"open", "stick", "slip"}


def test_hard_impulse_on_walker_states(walker):
    """Complementarity, cone and maximal dissipation on 1500 random walker states,
    every pair of modes occurring; the step realises the same contact velocity."""
    rng = np.random.default_rng(7)
    X, U = random_walker_states(rng, 1500)
    combos, worst = Counter(), dict(complementarity=0.0, cone=0.0)
    for x, u in zip(X, U):
        A, b = (np.asarray(v) for v in walker.problem(x, u)[:2])
        b = b.ravel()
        lam, modes, signs = walker.hard(x, u)
        check_conditions(A, b, walker.mu, lam, modes, signs, worst)
        x_next = np.asarray(walker.step(x, u)).ravel()
        v_step = np.asarray(walker.velocity(np.concatenate([x[:7], x_next[7:]]))).ravel()
        np.testing.assert_allclose(v_step, A @ lam + b, atol=1e-9)
        combos[tuple(NAMES[m] for m in modes)] += 1
    print(f"walker: worst {worst}; mode combinations {dict(combos)}")
    assert len(combos) == 9 and min(combos.values()) >= 5


def test_hard_impulse_with_a_singular_A():
    """A rigid bar touching with both ends: 4 contact rows, 3 DOF, so A is singular
    (the sticking tangential impulses are indeterminate). The enumeration skips the
    singular combinations and still returns an impulse satisfying every condition."""
    q = ca.SX.sym("q", 3)
    M = np.diag([2.0, 2.0, 2.0 * 0.6 ** 2 / 12])
    ends = [ca.vertcat(q[0] + d * 0.3 * ca.cos(q[2]), q[1] + d * 0.3 * ca.sin(q[2])) for d in (-1, 1)]
    rows = [ca.vertcat(ca.jacobian(e[1], q), ca.jacobian(e[0], q)) for e in ends]
    J = ca.Function("J", [q], [ca.vertcat(*rows)])
    hard = symbolic_hard(2, MU)
    rng = np.random.default_rng(3)
    combos, worst = Counter(), dict(complementarity=0.0, cone=0.0)
    for _ in range(300):
        Jn = np.asarray(J(np.array([0, 0, rng.uniform(-0.05, 0.05)])))
        A = Jn @ np.linalg.solve(M, Jn.T)
        assert np.linalg.matrix_rank(A) == 3
        qd = rng.uniform(-1, 1, 3) * rng.choice([0.01, 1.0]) - np.array([0, DT * GRAVITY, 0])
        b = Jn @ qd + np.repeat(rng.uniform(-0.003, 0.003, 2) / DT, 2) * np.array([1, 0, 1, 0])
        lam, modes, signs, found = (np.asarray(v).ravel() for v in hard(A, b))
        assert found[0] == 1 and np.all(np.isfinite(lam))
        check_conditions(A, b, MU, lam, modes.astype(int), signs, worst)
        combos[tuple(NAMES[int(m)] for m in modes)] += 1
    print(f"rigid bar: worst {worst}; mode combinations {dict(combos)}")
    # both ends held: one sticks, the other slips at the cone's edge (stick-stick is singular)
    assert ("stick", "slip") in combos or ("slip", "stick") in combos
    assert ("stick", "stick") not in combos


# ----------------------------------------------------------------- the relaxed root
def reduced_normal_matrix(A, mu, modes, signs):
    """A~ with v'_n = A~ lam_n + b~ once the frozen tangential equations are eliminated (numpy)."""
    K = len(mu)
    T, C = np.zeros((K, K)), np.zeros((K, K))
    for i in range(K):
        if modes[i] == contact.STICK:
            T[i], C[i] = A[2 * i + 1, 1::2], A[2 * i + 1, 0::2]
        else:
            T[i, i] = 1
            C[i, i] = -signs[i] * mu[i] if modes[i] == contact.SLIP else 0
    return A[0::2, 0::2] - A[0::2, 1::2] @ np.linalg.solve(T, C)


def relaxed_residual(A, b, mu, modes, signs, lam, rho, rho_sep):
    """The frozen-mode relaxed system at lam: (normal, tangential, min lam_n, min v_n).

    normal: the worst |lam_n v_n - rho_i| in units of the error allowed,
    1e-8 rho_i + 1e-13 lam_n (|A| |lam| + |b|)_n (the second term is rounding,
    which dominates for large impulses); tangential: the worst residual of the
    frozen tangential equation (v_t relative to max|b|, or lam_t in N s).
    """
    v = A @ lam + b
    allowed = 1e-13 * np.abs(lam) * (np.abs(A) @ np.abs(lam) + np.abs(b))
    normal, tangential = 0.0, 0.0
    for i, m in enumerate(mu):
        r = rho_sep if modes[i] == contact.OPEN else rho
        normal = max(normal, abs(lam[2 * i] * v[2 * i] - r) / (1e-8 * r + allowed[2 * i]))
        if modes[i] == contact.STICK:
            tangential = max(tangential, abs(v[2 * i + 1]) / np.abs(b).max())
        else:
            target = signs[i] * m * lam[2 * i] if modes[i] == contact.SLIP else 0.0
            tangential = max(tangential, abs(lam[2 * i + 1] - target))
    return normal, tangential, lam[0::2].min(), v[0::2].min()


RHOS = (1e-6, 1e-3, 0.1, 1.0)


def test_relaxed_root_residual_on_walker_states(walker):
    rng = np.random.default_rng(11)
    X, U = random_walker_states(rng, 300)
    worst = {rho: [0.0, 0.0] for rho in RHOS}
    for x, u in zip(X, U):
        A, b = (np.asarray(v) for v in walker.problem(x, u)[:2])
        _, modes, signs = walker.hard(x, u)
        for rho in RHOS:
            lam = np.asarray(walker.relaxed(x, u, rho, rho / 10)).ravel()
            normal, tangential, lam_min, v_min = relaxed_residual(A, b.ravel(), walker.mu, modes, signs, lam,
                                                                  rho, rho / 10)
            assert lam_min > 0 and v_min > 0
            worst[rho] = [max(worst[rho][0], normal), max(worst[rho][1], tangential)]
    print("walker relaxed root, worst normal residual (in units of 1e-8 rho + rounding) and tangential: "
          + ", ".join(f"rho {rho:g}: {n:.1e} / {t:.1e}" for rho, (n, t) in worst.items()))
    for normal, tangential in worst.values():
        assert normal < 1 and tangential < 1e-12


def test_relaxed_root_residual_on_random_problems():
    """Random problems whose frozen-mode reduced matrix is a P-matrix (then the relaxed
    root exists and is unique); the others (Painleve-like slip) are counted, not judged."""
    K, mu = 2, MU
    A_, b_, m_, s_ = ca.SX.sym("A", 4, 4), ca.SX.sym("b", 4), ca.SX.sym("m", 2), ca.SX.sym("s", 2)
    rho_, rho_sep_ = ca.SX.sym("rho"), ca.SX.sym("rho_sep")
    relaxed = ca.Function("relaxed", [A_, b_, m_, s_, rho_, rho_sep_],
                          [contact.relaxed_impulse(A_, b_, mu, m_, s_, rho_, rho_sep_)])
    hard = symbolic_hard(K, mu)
    rng = np.random.default_rng(5)
    worst, skipped = {rho: 0.0 for rho in RHOS + (10.0,)}, 0
    for A, b in random_problems(rng, K, 900):
        _, modes, signs, _ = (np.asarray(v).ravel() for v in hard(A, b))
        At = reduced_normal_matrix(A, mu, modes, signs)
        if not (At[0, 0] > 0 and At[1, 1] > 0 and np.linalg.det(At) > 0):
            skipped += 1
            continue
        for rho in worst:
            lam = np.asarray(relaxed(A, b, modes, signs, rho, rho / 10)).ravel()
            normal, tangential, lam_min, v_min = relaxed_residual(A, b, mu, modes, signs, lam, rho, rho / 10)
            assert lam_min > 0 and v_min > 0 and tangential < 1e-10
            worst[rho] = max(worst[rho], normal)
    print(f"random problems ({skipped} of 900 not P, skipped): worst normal residual "
          "(in units of 1e-8 rho + rounding) " + ", ".join(f"rho {r:g}: {e:.1e}" for r, e in worst.items()))
    assert skipped < 90
    assert max(worst.values()) < 1


# ----------------------------------------------------------------- the relaxed gradient
def implicit_formula(A, dA, db, lam, mu, modes, signs, rho, rho_sep):
    """Kim et al.'s eq. (17) generalised to K contacts and frozen modes, in numpy.

    Rows per contact: normal, (A + r D)_n with D = diag(1/lam_n^2) on the normal
    entries, r = rho (rho_sep when open); tangential, A_t (stick), e_t - s mu e_n
    (slip) or e_t (open). Right-hand side dA/dxi lam + db/dxi on the normal and
    sticking tangential rows, zero on the others. dA: (2K, 2K, n), db: (2K, n).
    """
    K = len(mu)
    rows, rhs = np.zeros((2 * K, 2 * K)), np.zeros((2 * K, db.shape[1]))
    dv = np.einsum("ijk,j->ik", dA, lam) + db
    for i in range(K):
        n, t = 2 * i, 2 * i + 1
        r = rho_sep if modes[i] == contact.OPEN else rho
        rows[n] = A[n]
        rows[n, n] += r / lam[n] ** 2
        rhs[n] = dv[n]
        if modes[i] == contact.STICK:
            rows[t], rhs[t] = A[t], dv[t]
        else:
            rows[t, t] = 1
            rows[t, n] = -signs[i] * mu[i] if modes[i] == contact.SLIP else 0
    return -np.linalg.solve(rows, rhs)


@pytest.mark.parametrize("contacts", [(0,), (0, 1)])
def test_relaxed_gradient_is_the_implicit_formula(contacts):
    """At rho = 0.1, rho_sep = 0.01: d lam/d(x, u) equals eq. (17) at the relaxed root,
    on 200 random states (every mode), K = 1 and K = 2."""
    K = len(contacts)
    body = Walker(contacts)
    rho, rho_sep = 0.1, 0.01
    rng = np.random.default_rng(17 + K)
    X, U = random_walker_states(rng, 200, one_foot_only=(K == 1))
    seen, worst = Counter(), 0.0
    for xs, us in zip(X, U):
        A, b, dA, db = (np.asarray(v) for v in body.problem(xs, us))
        _, modes, signs = body.hard(xs, us)
        lam = np.asarray(body.relaxed(xs, us, rho, rho_sep)).ravel()
        dA = dA.reshape(2 * K, 2 * K, -1, order="F")  # vec(A) is column-major
        expected = implicit_formula(A, dA, db, lam, body.mu, modes, signs, rho, rho_sep)
        got = np.hstack([np.asarray(g) for g in body.gradient(xs, us, rho, rho_sep)])
        error = np.abs(got - expected).max() / np.abs(expected).max()
        assert error < 1e-8, (modes, error)
        worst = max(worst, error)
        seen[tuple(NAMES[m] for m in modes)] += 1
    print(f"K = {K}: relaxed gradient vs eq. (17), worst relative error {worst:.1e}; modes {dict(seen)}")
    assert {m for c in seen for m in c} == {"open", "stick", "slip"}


@pytest.mark.parametrize("contacts", [(0,), (0, 1)])
def test_relaxed_sensitivity_gives_the_same_linearisation(contacts):
    """S dv'/d(x, u), with dv'/d(x, u) formed from the step's own d qd'/d(x, u), is the
    relaxed_jacobian gradient (the cheaper assembly a model can use)."""
    body = Walker(contacts)
    X, U = random_walker_states(np.random.default_rng(31), 100, one_foot_only=len(contacts) == 1)
    worst = 0.0
    for x, u in zip(X, U):
        for rho, rho_sep in ((0.1, 0.01), (1e-4, 1e-4), (0.0, 0.0)):
            one = [np.asarray(F) for F in body.linearize(x, u, rho, rho_sep)]
            other = [np.asarray(F) for F in body.linearize_shared(x, u, rho, rho_sep)]
            worst = max(worst, max(np.abs(a - b).max() / np.abs(a).max() for a, b in zip(one, other)))
    print(f"K = {len(contacts)}: relaxed_sensitivity vs relaxed_jacobian linearisation, worst relative {worst:.1e}")
    assert worst < 1e-12


def find_state(body, wanted, rng, tries=4000):
    """A random state whose modes are ``wanted`` at every central-difference point within 1e-4,
    with closed contacts pressing (lam_n >= 0.05 N s) and open ones leaving (v'_n >= 0.05 m/s)."""
    for _ in range(tries):
        X, U = random_walker_states(rng, 1, one_foot_only=(body.K == 1))
        x, u = X[0], U[0]
        lam, modes, _ = body.hard(x, u)
        A, b = (np.asarray(v) for v in body.problem(x, u)[:2])
        v_n = (A @ lam + b.ravel())[0::2]
        if (tuple(NAMES[m] for m in modes) != wanted or np.any(lam[0::2][modes != 0] < 0.05)
                or np.any(v_n[modes == 0] < 0.05)):
            continue
        if body.modes_around(x, u, 1e-4) == {tuple(modes)}:
            return x, u
    raise AssertionError(f"no state with modes {wanted} away from a switch")


GRADIENT_CASES = [((0,), ("stick",)), ((0,), ("slip",)),
                  ((0, 1), ("stick", "stick")), ((0, 1), ("slip", "slip")), ((0, 1), ("stick", "slip")),
                  ((0, 1), ("stick", "open")), ((0, 1), ("open", "slip"))]


@pytest.mark.parametrize("contacts, wanted", GRADIENT_CASES)
def test_relaxed_gradient_tends_to_central_differences(contacts, wanted):
    """Away from mode switches, (Fx, Fu) with the relaxed gradient tends to the central
    differences of the hard step as rho = rho_sep -> 0, linearly, and equals them at 0."""
    body = Walker(contacts)
    x, u = find_state(body, wanted, np.random.default_rng(23))
    Fx_fd, Fu_fd = body.central_differences(x, u)
    errors = []
    for rho in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 0.0):
        Fx, Fu = (np.asarray(F) for F in body.linearize(x, u, rho, rho))
        assert np.all(np.isfinite(Fx)) and np.all(np.isfinite(Fu))
        errors.append(max(np.abs(Fx - Fx_fd).max() / np.abs(Fx_fd).max(),
                          np.abs(Fu - Fu_fd).max() / np.abs(Fu_fd).max()))
    print(f"{wanted}: relative error vs central differences at rho = 1e-1..1e-6, 0: "
          + ", ".join(f"{e:.1e}" for e in errors))
    assert np.all(np.diff(errors[:6]) < 0)
    assert errors[0] > 1e-3          # rho = 0.1 really changes the gradient
    assert errors[5] < 1e-3          # rho = 1e-6: close to the exact gradient
    assert 5 < errors[4] / errors[5] < 20  # linear in rho
    assert errors[6] < 1e-6          # rho = 0: the exact gradient (to the differences' accuracy)


# ----------------------------------------------------------------- one contact: closed form = general path
def test_one_contact_closed_form_agrees_with_the_general_path():
    """K = 1 keeps its closed form; the general (enumeration, interior-point root,
    implicit gradient) path gives the same impulse, mode, relaxed root and gradient."""
    A, b = ca.SX.sym("A", 2, 2), ca.SX.sym("b", 2)
    rho, rho_sep = ca.SX.sym("rho"), ca.SX.sym("rho_sep")
    mu = (0.8,)
    entries = ca.vertcat(ca.vec(A), b)
    lam, mode, sign = contact.hard_impulse(A, b, mu)
    lam_g, mode_g, sign_g, _ = contact._hard_impulse_enumerated(A, b, mu)
    closed_form = ca.Function("closed", [A, b, rho, rho_sep], [
        lam, mode, sign, contact.relaxed_impulse(A, b, mu, mode, sign, rho, rho_sep),
        contact.relaxed_jacobian(A, b, mu, mode, sign, rho, rho_sep, entries)])
    general = ca.Function("general", [A, b, rho, rho_sep], [
        lam_g, mode_g, sign_g, contact._relaxed_coupled(A, b, mu, mode_g, sign_g, rho, rho_sep)[0],
        contact._implicit_jacobians(A, b, mu, mode_g, sign_g, rho, rho_sep, [entries])[0]])
    rng = np.random.default_rng(29)
    modes, worst = Counter(), dict(hard=0.0, relaxed=0.0, gradient=0.0)
    for An, bn in random_problems(rng, 1, 600):
        for r in (1e-6, 0.1, 1.0):
            one = [np.asarray(v) for v in closed_form(An, bn, r, r / 10)]
            other = [np.asarray(v) for v in general(An, bn, r, r / 10)]
            assert one[1].item() == other[1].item()
            if one[1].item() == contact.SLIP:
                assert one[2].item() == other[2].item()
            for key, k in (("hard", 0), ("relaxed", 3), ("gradient", 4)):
                error = np.abs(one[k] - other[k]).max() / max(np.abs(one[k]).max(), 1e-300)
                worst[key] = max(worst[key], error)
        modes[NAMES[int(one[1].item())]] += 1
    print(f"K = 1, closed form vs general path: worst relative differences {worst}; modes {dict(modes)}")
    assert set(modes) == {"open", "stick", "slip"}
    assert max(worst.values()) < 1e-12


def test_contact_counts_refused():
    A, b = ca.SX.sym("A", 8, 8), ca.SX.sym("b", 8)
    with pytest.raises(ValueError, match="at most 3 contacts"):
        contact.hard_impulse(A, b, (0.5,) * 4)
    with pytest.raises(ValueError, match="2 friction coefficients for 4 contacts"):
        contact.hard_impulse(A, b, (0.5, 0.5))
    with pytest.raises(ValueError, match="2K x 2K"):
        contact.hard_impulse(ca.SX.sym("A", 3, 3), ca.SX.sym("b", 3), (0.5,))
