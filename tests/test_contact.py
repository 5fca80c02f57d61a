"""The hopper's contact: hard-contact Jacobians against finite differences,
the relaxed (Kim et al.) gradient, and the hard impulse's complementarity
conditions on random states.

Conventions (planner/contact.py): lam = (normal, tangential) impulse in N s
over one step; A = J M^-1 J^T with J = (d foot_z/dq; d foot_x/dq);
b = J (qd + dt M^-1 (B u - c)) + (phi/dt, 0); the contact velocity after the
step is v' = A lam + b.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ciddp.planner.model import ModelSettings
from ciddp.planner.robots import load
from samples import mjcf_numbers

DT = 0.005
HP = mjcf_numbers(load("hopper"))
MU = HP.mu
W_LEG = (HP.base_mass + HP.thigh_mass) * HP.gravity
HOPPER = load("hopper")


@pytest.fixture(scope="module")
def exact():
    """Hard contact in the step and the exact (rho = rho_sep = 0) gradient."""
    return HOPPER.model(ModelSettings(dt=DT, rho=0, rho_sep=0))


@pytest.fixture(scope="module")
def relaxed():
    return HOPPER.model(ModelSettings(dt=DT, rho=0.1, rho_sep=0.01))


def impulse(model, x, u):
    """The foot's hard impulse (lam_n, lam_t) in N s and its mode name."""
    lam, modes = model.impulse(x, u)
    return float(lam[0, 0]), float(lam[0, 1]), modes[0]


def foot_geometry(model):
    """q -> (phi, J): the foot's height (m) and its contact Jacobian rows (normal, tangential), numpy."""
    c = model.system.contact
    f = ca.Function("foot", [model.system.q], [c.phi, c.jacobian])

    def geometry(q):
        phi, J = f(q)
        return float(phi), np.asarray(J)
    return geometry


def on_ground(theta, r, phi, qd, x=0.0):
    """A state whose foot is at height phi (m) with leg angle theta and length r."""
    return np.array([x, phi + r * np.cos(theta), theta, r, *qd], dtype=float)


# A state per mode, away from the mode switches (checked below, including
# at every finite-difference point).
CASES = {
    "open": (np.array([0.1, 0.6, 0.2, 0.3, 0.3, -0.5, 1.0, 0.2]), np.array([1.0, 20.0])),
    "stick": (on_ground(0.1, 0.3 / np.cos(0.1), -0.001, (0.1, -0.3, 0.2, 0.1)), np.array([0.5, W_LEG])),
    "slip": (on_ground(0.5, 0.3 / np.cos(0.5), -0.0001, (1.5, -0.3, 0.0, 0.0)), np.array([0.0, W_LEG])),
}


def central_differences(model, x, u, h=1e-6):
    nx, nu = model.nx, model.nu
    Fx, Fu = np.zeros((nx, nx)), np.zeros((nx, nu))
    for i in range(nx):
        e = np.zeros(nx)
        e[i] = h
        Fx[:, i] = (model.step(x + e, u) - model.step(x - e, u)) / (2 * h)
    for i in range(nu):
        e = np.zeros(nu)
        e[i] = h
        Fu[:, i] = (model.step(x, u + e) - model.step(x, u - e)) / (2 * h)
    return Fx, Fu


def modes_around(model, x, u, h):
    """The contact mode at x, u and at every point a central difference visits."""
    modes = {impulse(model, x, u)[2]}
    for i in range(model.nx):
        for sign in (-1, 1):
            e = np.zeros(model.nx)
            e[i] = sign * h
            modes.add(impulse(model, x + e, u)[2])
    for i in range(model.nu):
        for sign in (-1, 1):
            e = np.zeros(model.nu)
            e[i] = sign * h
            modes.add(impulse(model, x, u + e)[2])
    return modes


def relative_error(F, F_ref):
    return float(np.abs(F - F_ref).max() / np.abs(F_ref).max())


@pytest.mark.parametrize("mode", ["open", "stick", "slip"])
def test_hard_jacobians_match_central_differences(exact, mode):
    x, u = CASES[mode]
    h = 1e-6
    assert modes_around(exact, x, u, 1e-4) == {mode}  # far from a switch, not only within h
    lam_n, lam_t, _ = impulse(exact, x, u)
    if mode == "stick":
        assert lam_n > 0.05 and abs(lam_t) < 0.5 * MU * lam_n
    if mode == "slip":
        assert lam_n > 0.05 and abs(abs(lam_t) - MU * lam_n) < 1e-12
    Fx, Fu = (F[0] for F in exact.linearize(x[None], u[None]))
    Fx_fd, Fu_fd = central_differences(exact, x, u, h)
    ex, eu = relative_error(Fx, Fx_fd), relative_error(Fu, Fu_fd)
    print(f"{mode}: FD relative error Fx {ex:.2e}, Fu {eu:.2e}")
    assert ex < 1e-5 and eu < 1e-5
    # element by element too, scaled by the largest entry of the column block
    np.testing.assert_allclose(Fx, Fx_fd, rtol=1e-5, atol=1e-7 * np.abs(Fx).max())
    np.testing.assert_allclose(Fu, Fu_fd, rtol=1e-5, atol=1e-7 * np.abs(Fu).max())


def test_contact_changes_the_jacobian(exact):
    """The stick Jacobian is not the free-flight one (the FD test above would pass for either)."""
    x, u = CASES["stick"]
    Fx_contact, Fu_contact = (F[0] for F in exact.linearize(x[None], u[None]))
    x_air = x.copy()
    x_air[1] += 0.5
    Fx_air, Fu_air = (F[0] for F in exact.linearize(x_air[None], u[None]))
    assert relative_error(Fu_air, Fu_contact) > 0.1
    assert relative_error(Fx_air, Fx_contact) > 0.1


def _relaxed_impulse_and_du(model):
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    rho, rho_sep = ca.SX.sym("rho"), ca.SX.sym("rho_sep")
    lam = model.relaxed_impulse_function(x, u, rho, rho_sep)
    return ca.Function("dlam", [x, u, rho, rho_sep], [lam, ca.jacobian(lam, u)])


@pytest.mark.parametrize("height", [0.001, 0.005])
def test_relaxed_gradient_reaches_through_the_air(relaxed, height):
    """A foot just above the ground: the exact gradient of the impulse is zero,
    the relaxed one says "pushing the leg down would press on the ground"."""
    x = on_ground(0.0, 0.3, height, (0, 0, 0, 0))
    u = np.zeros(2)
    lam_n, lam_t, mode = impulse(relaxed, x, u)
    assert mode == "open" and lam_n == 0 and lam_t == 0
    dlam = _relaxed_impulse_and_du(relaxed)
    lam_rho, dlam_du = (np.asarray(a) for a in dlam(x, u, relaxed.rho, relaxed.rho_sep))
    lam_0, dlam_du_0 = (np.asarray(a) for a in dlam(x, u, 0.0, 0.0))
    print(f"foot at {height * 1e3:.0f} mm: relaxed lam_n {lam_rho[0, 0]:.4f} N s, "
          f"d lam_n/d f {dlam_du[0, 1]:.3e} (exact {dlam_du_0[0, 1]:.1e})")
    assert np.all(np.isfinite(dlam_du))
    assert np.all(dlam_du_0 == 0) and lam_0[0, 0] < 1e-12
    assert dlam_du[0, 1] > 1e-4       # more leg force -> more (relaxed) normal impulse
    assert dlam_du[1, :].tolist() == [0, 0]  # separating: the tangential impulse is not relaxed
    # ... and it reaches the state Jacobian: d rd'/d f (the leg's own velocity)
    # is smaller than in free flight, since the ground would push back.
    _, Fu_rho = (F[0] for F in relaxed.linearize(x[None], u[None]))
    _, Fu_0 = (F[0] for F in relaxed.with_settings(rho=0, rho_sep=0).linearize(x[None], u[None]))
    rd, f = 7, 1
    print(f"  d rd'/d f relaxed {Fu_rho[rd, f]:.5f}, exact {Fu_0[rd, f]:.5f}")
    assert np.isfinite(Fu_rho).all()
    assert Fu_rho[rd, f] < Fu_0[rd, f] - 1e-4
    np.testing.assert_allclose(Fu_rho[:4, :], Fu_0[:4, :] + DT * (Fu_rho[4:, :] - Fu_0[4:, :]), atol=1e-15)


def test_relaxed_impulse_grows_as_the_foot_approaches(relaxed):
    dlam = _relaxed_impulse_and_du(relaxed)
    values = [float(dlam(on_ground(0.0, 0.3, h, (0, 0, 0, 0)), np.zeros(2), 0.1, 0.01)[0][0])
              for h in (0.02, 0.01, 0.005, 0.002, 0.001)]
    assert all(v > 0 for v in values)
    assert np.all(np.diff(values) > 0)


@pytest.mark.parametrize("mode", ["stick", "slip"])
def test_relaxed_gradient_tends_to_the_exact_one(exact, mode):
    x, u = CASES[mode]
    assert impulse(exact, x, u)[2] == mode
    Fx0, Fu0 = (np.asarray(F) for F in exact.jacobian_function(x, u, 0.0, 0.0))
    errors = []
    for rho in 10.0 ** -np.arange(1, 7):
        Fx, Fu = (np.asarray(F) for F in exact.jacobian_function(x, u, rho, rho))
        errors.append(max(relative_error(Fx, Fx0), relative_error(Fu, Fu0)))
    print(f"{mode}: relative Jacobian error at rho = 1e-1..1e-6: " + ", ".join(f"{e:.1e}" for e in errors))
    assert np.all(np.diff(errors) < 0)
    assert errors[0] > 1e-3       # rho = 0.1 really changes the gradient
    assert errors[-1] < 1e-4      # rho = 1e-6: the exact gradient
    # roughly linear in rho
    assert 5 < errors[-2] / errors[-1] < 20


def contact_problem_derivatives(model):
    """(x, u) -> (A, b, d vec(A)/d(x, u), db/d(x, u)), built from the model's equations of motion."""
    x, u, A, b = contact_problem_sx(model)
    xi = ca.vertcat(x, u)
    return ca.Function("problem", [x, u], [A, b, ca.jacobian(ca.vec(A), xi), ca.jacobian(b, xi)])


def contact_problem_sx(model):
    """(x, u, A, b) as SX: the contact problem v' = A lam + b of the model's equations of motion."""
    s = model.system
    x, u = ca.vertcat(s.q, s.qd), ca.SX.sym("u", model.nu)
    J = s.contact.jacobian
    Minv = ca.inv(s.mass_matrix)
    A = J @ Minv @ J.T
    b = J @ (s.qd + DT * Minv @ (s.actuation @ u - s.bias)) + ca.vertcat(s.contact.phi / DT, 0)
    return x, u, A, b


def kims_formula(A, dA, db, lam, mode, slip_sign, rho, rho_sep):
    """d lam/d xi by Kim et al.'s eq. (17) at the relaxed impulse lam, numpy.

    stick: -(A + rho D)^-1 (dA/dxi lam + db/dxi), D = diag(1/lam_n^2, 0); slip
    and open replace the tangential row by lam_t = s mu lam_n and lam_t = 0
    (open: rho_sep). dA: (2, 2, n), db: (2, n).
    """
    dv = np.einsum("ijk,j->ik", dA, lam) + db
    if mode == "stick":
        return -np.linalg.solve(A + np.diag([rho / lam[0] ** 2, 0.0]), dv)
    r = rho if mode == "slip" else rho_sep
    rows = np.array([[A[0, 0] + r / lam[0] ** 2, A[0, 1]],
                     [-slip_sign * MU if mode == "slip" else 0.0, 1.0]])
    return -np.linalg.solve(rows, np.vstack([dv[0], np.zeros_like(dv[0])]))


@pytest.mark.parametrize("mode", ["open", "stick", "slip"])
def test_relaxed_gradient_is_kims_formula(relaxed, samples, mode):
    """The model's relaxed impulse, differentiated, is eq. (17) at the relaxed root (rho 0.1, rho_sep 0.01)."""
    xs, us, rho, rho_sep = ca.SX.sym("x", relaxed.nx), ca.SX.sym("u", relaxed.nu), 0.1, 0.01
    lam_rho = relaxed.relaxed_impulse_function(xs, us, rho, rho_sep)
    gradient = ca.Function("gradient", [xs, us], [lam_rho, ca.jacobian(lam_rho, ca.vertcat(xs, us))])
    problem = contact_problem_derivatives(relaxed)
    X, U, LAM = samples[mode]
    worst = 0.0
    for x, u, lam_hard in list(zip(X, U, LAM))[:100]:
        A, b, dA, db = (np.asarray(v) for v in problem(x, u))
        lam, dlam = (np.asarray(v) for v in gradient(x, u))
        lam = lam.ravel()
        slip_sign = np.sign(lam_hard[1])
        expected = kims_formula(A, dA.reshape(2, 2, -1, order="F"), db, lam, mode, slip_sign, rho, rho_sep)
        worst = max(worst, np.abs(dlam - expected).max() / np.abs(expected).max())
    print(f"{mode}: relaxed gradient vs eq. (17), worst relative error over 100 states {worst:.1e}")
    assert worst < 1e-9


@pytest.mark.parametrize("mode", ["open", "stick", "slip"])
def test_one_contacts_implicit_gradient_is_the_closed_forms_derivative(relaxed, samples, mode):
    """For one contact, relaxed_jacobian (the implicit formula at the relaxed root, as for K >= 2)
    equals the algorithmic derivative of relaxed_impulse's closed-form root."""
    from ciddp.planner import contact

    mu = relaxed.system.contact.mu
    x, u, A, b = contact_problem_sx(relaxed)
    rho, rho_sep = ca.SX.sym("rho"), ca.SX.sym("rho_sep")
    _, modes, signs = contact.hard_impulse(A, b, mu)
    closed_form = contact.relaxed_impulse(A, b, mu, modes, signs, rho, rho_sep)
    both = ca.Function("both", [x, u, rho, rho_sep],
                       [ca.jacobian(closed_form, ca.vertcat(x, u)),
                        ca.horzcat(*contact.relaxed_jacobian(A, b, mu, modes, signs, rho, rho_sep, [x, u]))])
    X, U, _ = samples[mode]
    worst = 0.0
    for x_, u_ in list(zip(X, U))[:100]:
        for r in ((0.1, 0.01), (1e-4, 1e-4), (0.0, 0.0)):
            derivative, implicit = (np.asarray(v) for v in both(x_, u_, *r))
            worst = max(worst, np.abs(implicit - derivative).max() / max(np.abs(derivative).max(), 1e-300))
    print(f"{mode}: implicit vs closed-form derivative, worst relative difference {worst:.1e}")
    assert worst < 1e-10


@pytest.mark.parametrize("mode", ["open", "stick", "slip"])
def test_models_relaxed_linearisation_is_the_chain_rule_through_the_relaxed_impulse(relaxed, samples, mode):
    """The model's (Fx, Fu) at rho > 0 (design.md, G1-G3) against the chain rule written out from
    the equations of motion: dx'/d(x, u) at the hard impulse + dx'/dlam d lam_rho/d(x, u), with
    d lam_rho/d(x, u) the derivative of the model's relaxed impulse (eq. (17), the test above)."""
    s = relaxed.system
    x, u, _, _ = contact_problem_sx(relaxed)   # the symbols; A and b enter through the model's impulse
    lam = ca.SX.sym("lam", 2)
    Minv = ca.inv(s.mass_matrix)
    qd_next = s.qd + DT * Minv @ (s.actuation @ u - s.bias) + Minv @ s.contact.jacobian.T @ lam
    x_next = ca.vertcat(s.q + DT * qd_next, qd_next)           # semi-implicit Euler
    xi = ca.vertcat(x, u)
    lam_rho = relaxed.relaxed_impulse_function(x, u, 0.1, 0.01)
    chain = ca.jacobian(x_next, xi) + ca.jacobian(x_next, lam) @ ca.jacobian(lam_rho, xi)
    reference = ca.Function("reference", [x, u, lam], [chain])
    X, U, LAM = samples[mode]
    worst = 0.0
    for x_, u_, lam_hard in list(zip(X, U, LAM))[:100]:
        Fx, Fu = (np.asarray(F) for F in relaxed.jacobian_function(x_, u_, 0.1, 0.01))
        expected = np.asarray(reference(x_, u_, lam_hard))
        worst = max(worst, np.abs(np.hstack([Fx, Fu]) - expected).max() / np.abs(expected).max())
    print(f"{mode}: the model's relaxed linearisation vs the chain rule, worst relative error {worst:.1e}")
    assert worst < 1e-9


# ----------------------------------------------------------------- complementarity
def contact_problem(model, geometry, x, u):
    """(A, b, J) in numpy from the model's mass matrix, bias and the foot geometry."""
    q, qd = x[:4], x[4:]
    M = model.mass_matrix(q)
    phi, J = geometry(q)                   # J rows: normal (d foot_z/dq), tangential (d foot_x/dq)
    B = model.system.actuation
    qd_free = qd + DT * np.linalg.solve(M, B @ u - model.bias(q, qd))
    A = J @ np.linalg.solve(M, J.T)
    b = J @ qd_free + np.array([phi / DT, 0.0])
    return A, b, J


def random_near_ground(rng, n):
    theta = rng.uniform(-0.7, 0.7, n)
    r = rng.uniform(0.18, 0.42, n)
    phi = rng.uniform(-0.003, 0.003, n)
    X = np.column_stack([rng.uniform(-1, 1, n), phi + r * np.cos(theta), theta, r,
                         rng.uniform(-2, 2, n), rng.uniform(-2, 1, n), rng.uniform(-3, 3, n),
                         rng.uniform(-1, 1, n)])
    U = np.column_stack([rng.uniform(-10, 10, n), rng.uniform(-80, 80, n)])
    return X, U


@pytest.fixture(scope="module")
def samples(exact):
    """300 random near-ground states per contact mode, with their hard impulses."""
    rng = np.random.default_rng(20220612)
    X, U = random_near_ground(rng, 4000)
    lam, mode = exact.impulse_function.map(len(X))(X.T, U.T)
    lam, mode = np.asarray(lam).T, np.asarray(mode).ravel().astype(int)
    by_mode = {}
    for code, name in ((0, "open"), (1, "stick"), (2, "slip")):
        idx = np.flatnonzero(mode == code)[:300]
        # Here, not in one test: every test over these samples must see all 300 of each mode.
        assert len(idx) == 300, f"only {len(idx)} {name} samples"
        by_mode[name] = (X[idx], U[idx], lam[idx])
    return by_mode


@pytest.mark.parametrize("mode", ["open", "stick", "slip"])
def test_hard_impulse_complementarity_and_cone(exact, samples, mode):
    X, U, LAM = samples[mode]
    tol = 1e-9
    worst = dict(vn=np.inf, product=0.0, cone=0.0, vt=0.0)
    geometry = foot_geometry(exact)
    for x, u, lam in zip(X, U, LAM):
        A, b, J = contact_problem(exact, geometry, x, u)
        v = A @ lam + b
        # the model's step realises the same contact velocity
        x_next = exact.step(x, u)
        phi = geometry(x[:4])[0]
        np.testing.assert_allclose(J @ x_next[4:] + [phi / DT, 0], v, atol=1e-9)
        assert lam[0] >= 0
        assert v[0] >= -tol
        assert abs(lam[0] * v[0]) <= tol
        assert abs(lam[1]) <= MU * lam[0] * (1 + 1e-12) + 1e-15
        worst["vn"] = min(worst["vn"], v[0])
        worst["product"] = max(worst["product"], abs(lam[0] * v[0]))
        if mode == "open":
            assert lam.tolist() == [0.0, 0.0] and b[0] >= 0
        elif mode == "stick":
            assert lam[0] > 0
            assert abs(v[1]) <= tol
            assert abs(v[0]) <= tol  # in contact: the foot lands exactly on the ground
            worst["vt"] = max(worst["vt"], abs(v[1]))
        else:
            assert lam[0] > 0
            assert abs(abs(lam[1]) - MU * lam[0]) <= 1e-12 * lam[0]
            assert abs(v[0]) <= tol
            assert lam[1] * v[1] <= tol        # friction opposes the sliding
            assert abs(v[1]) > 1e-9            # and it does slide
            # maximal dissipation: sticking would need a force outside the cone
            lam_stick = -np.linalg.solve(A, b)
            assert abs(lam_stick[1]) > MU * lam_stick[0]
            worst["cone"] = max(worst["cone"], abs(abs(lam[1]) - MU * lam[0]))
    print(f"{mode}: min v'_n {worst['vn']:.1e}, max |lam_n v'_n| {worst['product']:.1e}, "
          f"max |v'_t| (stick) {worst['vt']:.1e}, max ||lam_t| - mu lam_n| (slip) {worst['cone']:.1e}")


def test_open_in_the_air(exact):
    x = on_ground(0.3, 0.3, 0.05, (0.5, -1.0, 2.0, -0.5))
    for f in (-80.0, 0.0, 80.0):
        assert impulse(exact, x, np.array([0.0, f]))[:2] == (0.0, 0.0)
