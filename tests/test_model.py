"""The robot models: M, c against an independent Lagrangian derivation, the
LDL solve, the Jacobians' integrator structure, energy in free motion, and a
hopper dropped onto the ground."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ciddp.planner.model import ModelSettings, symmetric_solve
from ciddp.planner.robots import load
from samples import mjcf_numbers

HOPPER, CARTPOLE = load("hopper"), load("cartpole")
HP, CP = mjcf_numbers(HOPPER), mjcf_numbers(CARTPOLE)


@pytest.fixture(scope="module")
def hop():
    return HOPPER.model()


@pytest.fixture(scope="module")
def cart():
    return CARTPOLE.model(ModelSettings(dt=0.01))


def foot_height(x) -> float:
    return float(HOPPER.points_along(np.atleast_2d(x[:4]))["foot"][0, 1])


ENERGY = {robot.name: robot.energy_function() for robot in (HOPPER, CARTPOLE)}


def energy(x, robot=HOPPER) -> float:
    return float(ENERGY[robot.name](x))


# ------------------------------------------------------------- M and c
def lagrangian_reference(positions, q, qd, gravity):
    """(M, c) from T and V by Lagrange's equations, with CasADi AD.

    positions: (mass, (x, z) of the COM, inertia about the COM, angle) per
    body, written in the test from the robot's description. With
    L = T - V, d/dt dT/dqd - dT/dq + dV/dq = M qdd + c gives
    M = d^2 T / dqd^2 and c = d(dT/dqd)/dq qd - dT/dq + dV/dq.
    """
    T, V = 0, 0
    for mass, com, inertia, angle in positions:
        v = ca.jtimes(com, q, qd)
        w = ca.jtimes(angle, q, qd)
        T += 0.5 * mass * ca.dot(v, v) + 0.5 * inertia * w * w
        V += mass * gravity * com[1]
    dT_dqd = ca.gradient(T, qd)
    M = ca.jacobian(dT_dqd, qd)
    c = ca.mtimes(ca.jacobian(dT_dqd, q), qd) - ca.gradient(T, q) + ca.gradient(V, q)
    return ca.Function("reference", [q, qd], [M, c])


def hopper_reference(p):  # p: mjcf_numbers(HOPPER)
    q, qd = ca.SX.sym("q", 4), ca.SX.sym("qd", 4)
    x, z, th, r = q[0], q[1], q[2], q[3]
    bodies = [
        (p.base_mass, ca.vertcat(x, z), 0.0, 0 * th),
        (p.thigh_mass, ca.vertcat(x + p.thigh_com * ca.sin(th), z - p.thigh_com * ca.cos(th)), p.thigh_inertia, th),
        (p.shank_mass, ca.vertcat(x + r * ca.sin(th), z - r * ca.cos(th)), p.shank_inertia, th),
    ]
    return lagrangian_reference(bodies, q, qd, p.gravity)


def cartpole_reference(p):  # p: mjcf_numbers(CARTPOLE)
    q, qd = ca.SX.sym("q", 2), ca.SX.sym("qd", 2)
    x, th = q[0], q[1]
    bodies = [
        (p.cart_mass, ca.vertcat(x, 0), 0.0, 0 * th),
        (p.pole_mass, ca.vertcat(x + p.pole_com * ca.sin(th), -p.pole_com * ca.cos(th)), p.pole_inertia, th),
    ]
    return lagrangian_reference(bodies, q, qd, p.gravity)


def random_hopper_states(rng, n):
    q = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n),
                         rng.uniform(0.1, 0.6, n)])
    return q, rng.uniform(-3, 3, (n, 4))


def random_cartpole_states(rng, n):
    q = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2 * np.pi, 2 * np.pi, n)])
    return q, rng.uniform(-5, 5, (n, 2))


@pytest.mark.parametrize("robot", ["hopper", "cartpole"])
def test_mass_matrix_and_bias_match_lagrange(hop, cart, robot):
    rng = np.random.default_rng(7)
    model, ref, states = ((hop, hopper_reference(HP), random_hopper_states) if robot == "hopper"
                          else (cart, cartpole_reference(CP), random_cartpole_states))
    Q, QD = states(rng, 200)
    worst_M = worst_c = 0.0
    for q, qd in zip(Q, QD):
        M_ref, c_ref = (np.asarray(a) for a in ref(q, qd))
        M, c = model.mass_matrix(q), model.bias(q, qd)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 1e-4
        np.testing.assert_allclose(M, M_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(c, c_ref.ravel(), rtol=0, atol=1e-10)
        worst_M = max(worst_M, np.abs(M - M_ref).max())
        worst_c = max(worst_c, np.abs(c - c_ref.ravel()).max())
    print(f"{robot}: max |M - M_ref| {worst_M:.1e}, max |c - c_ref| {worst_c:.1e}")


def test_hopper_mass_matrix_numbers(hop):
    """At theta = 0 the mass matrix is a hand computation."""
    p = HP
    M = hop.mass_matrix([0, 0.3, 0, 0.3])
    m = HOPPER.total_mass
    assert M[0, 0] == pytest.approx(m) and M[1, 1] == pytest.approx(m)
    assert M[3, 3] == pytest.approx(p.shank_mass)
    assert M[2, 2] == pytest.approx(p.thigh_mass * p.thigh_com ** 2 + p.shank_mass * 0.09
                                    + p.thigh_inertia + p.shank_inertia)
    assert M[1, 3] == pytest.approx(-p.shank_mass)  # leg extension moves the foot down
    c = hop.bias([0, 0.3, 0, 0.3], [0, 0, 0, 0])
    np.testing.assert_allclose(c, [0, m * p.gravity, 0, -p.shank_mass * p.gravity], atol=1e-12)


# ------------------------------------------------------------- LDL solve
@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_symmetric_solve_matches_numpy(n):
    rng = np.random.default_rng(n)
    Ms, Bs = ca.SX.sym("M", n, n), ca.SX.sym("B", n, 3)
    solve = ca.Function("solve", [Ms, Bs], [symmetric_solve(Ms, Bs)])
    for _ in range(50):
        G = rng.normal(size=(n, n))
        M = G @ G.T + 10 ** rng.uniform(-3, 1) * np.eye(n)
        B = rng.normal(size=(n, 3))
        X = np.asarray(solve(M, B))
        np.testing.assert_allclose(X, np.linalg.solve(M, B), rtol=1e-9, atol=1e-9 * np.abs(X).max())


# ------------------------------------------------------------- Jacobian structure
@pytest.mark.parametrize("integrator", ["semi_implicit", "explicit"])
@pytest.mark.parametrize("robot", ["hopper", "cartpole"])
def test_jacobian_is_integrator_structure_times_velocity_rows(hop, cart, robot, integrator):
    model = (hop if robot == "hopper" else cart).with_settings(integrator=integrator)
    rng = np.random.default_rng(3)
    N = 20
    if robot == "hopper":
        Q, QD = random_hopper_states(rng, N)
        Q[:, 1] = Q[:, 3] * np.cos(Q[:, 2]) + rng.uniform(-0.002, 0.01, N)  # some in contact
        U = np.column_stack([rng.uniform(-10, 10, N), rng.uniform(-80, 80, N)])
    else:
        Q, QD = random_cartpole_states(rng, N)
        U = rng.uniform(-30, 30, (N, 1))
    X = np.hstack([Q, QD])
    Fx, Fu = model.linearize(X, U)
    E, T = model.integrator_structure()
    dt, nq = model.dt, model.nq
    if integrator == "semi_implicit":
        assert np.allclose(T[:nq], dt * np.eye(nq)) and np.allclose(E[:nq, nq:], 0)
    else:
        assert np.allclose(T[:nq], 0) and np.allclose(E[:nq, nq:], dt * np.eye(nq))
    for k in range(N):
        Gx, Gu = (np.asarray(a) for a in model.velocity_jacobian_function(X[k], U[k], model.rho, model.rho_sep))
        np.testing.assert_allclose(Fx[k], E + T @ Gx, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(Fu[k], T @ Gu, rtol=1e-12, atol=1e-15)
        # and the step's own structure: q' = q + dt qd' (or + dt qd)
        x_next = model.step(X[k], U[k])
        qd_used = x_next[nq:] if integrator == "semi_implicit" else X[k, nq:]
        np.testing.assert_allclose(x_next[:nq], X[k, :nq] + dt * qd_used, rtol=1e-14, atol=1e-14)


def test_linearize_is_time_major(hop):
    """linearize(X, U)[k] is the Jacobian at (X[k], U[k]) (compiled C against interpreted CasADi:
    equal to rounding, the compiler may fuse multiply-adds)."""
    x1, x2 = np.array(HOPPER.standing), np.array([0.2, 0.8, 0.3, 0.25, 1, -1, 2, 0.5])
    u1, u2 = np.array([0.0, 32.0]), np.array([3.0, -20.0])
    Fx, Fu = hop.linearize(np.vstack([x1, x2, x1]), np.vstack([u1, u2]))
    assert Fx.shape == (2, 8, 8) and Fu.shape == (2, 8, 2)
    for k, (x, u) in enumerate([(x1, u1), (x2, u2)]):
        F = hop.jacobian_function(x, u, hop.rho, hop.rho_sep)
        np.testing.assert_allclose(Fx[k], np.asarray(F[0]), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Fu[k], np.asarray(F[1]), rtol=1e-12, atol=1e-14)
    assert not np.allclose(Fx[0], Fx[1]), "the two steps differ: the blocks are not all one"


# ------------------------------------------------------------- energy
def energy_error(model, x0, seconds, dt):
    m = model.with_settings(dt=dt)
    n = int(round(seconds / dt))
    X = m.rollout(x0, np.zeros((n, m.nu)))
    E = np.array([energy(x) for x in X])
    return X, np.abs(E - E[0]).max() / abs(E[0]), E


def test_hopper_free_flight_conserves_energy(hop):
    # thrown up 4.9 m/s from 1 m, spinning the leg and extending it: up and
    # back down to the start height in 1 s; potential energy from the ground.
    x0 = np.array([0.0, 1.0, 0.1, 0.3, 0.5, 4.9, 2.0, 0.1])
    errors = {}
    for dt in (0.002, 0.001, 0.0005):
        X, errors[dt], _ = energy_error(hop, x0, 1.0, dt)
        feet = np.array([foot_height(x) for x in X])
        assert feet.min() > 0.5  # free flight all the way
    print("hopper free flight, max relative energy error over 1 s: "
          + ", ".join(f"dt {dt * 1e3:g} ms {e:.1e}" for dt, e in errors.items()))
    # Semi-implicit Euler: in a ballistic flight the energy error is exactly
    # m g dt (v0 - v)/2, first order in dt (~2e-3 of E0 at 1 ms here).
    assert errors[0.001] < 3e-3
    assert 0.45 < errors[0.0005] / errors[0.001] < 0.55
    assert 0.45 < errors[0.001] / errors[0.002] < 0.55


def test_cartpole_swinging_conserves_energy(cart):
    x0 = np.array([0.0, 1.0, 0.5, 0.0])
    p = CP
    scale = 2 * p.pole_mass * p.gravity * p.pole_com  # the potential energy range
    errors = {}
    for dt in (0.002, 0.001, 0.0005):
        m = cart.with_settings(dt=dt)
        n = int(round(1.0 / dt))
        X = m.rollout(x0, np.zeros((n, 1)))
        E = np.array([energy(x, CARTPOLE) for x in X])
        errors[dt] = np.abs(E - E[0]).max() / scale
    print("cart-pole swinging, max energy error / (2 m g l) over 1 s: "
          + ", ".join(f"dt {dt * 1e3:g} ms {e:.1e}" for dt, e in errors.items()))
    assert errors[0.001] < 1e-3
    assert errors[0.0005] < 0.6 * errors[0.001] and errors[0.001] < 0.6 * errors[0.002]
    # Over 10 s the error stays small and first order. (Semi-implicit Euler
    # in (q, qd) is not symplectic when M depends on q, so there is a slow
    # drift, ~2e-3 of 2 m g l per 10 s at 1 ms, halving with dt.)
    long = {}
    for dt in (0.001, 0.0005):
        m = cart.with_settings(dt=dt)
        X = m.rollout(x0, np.zeros((int(round(10 / dt)), 1)))
        E = np.array([energy(x, CARTPOLE) for x in X[::int(round(0.01 / dt))]])
        long[dt] = np.abs(E - E[0]).max() / scale
    print(f"  over 10 s: dt 1 ms {long[0.001]:.1e}, dt 0.5 ms {long[0.0005]:.1e}")
    assert long[0.001] < 5e-3
    assert 0.4 < long[0.0005] / long[0.001] < 0.6


# ------------------------------------------------------------- dropped hopper
def test_dropped_hopper_comes_to_rest_without_penetrating(hop):
    p = HP
    weight = (p.base_mass + p.thigh_mass) * p.gravity
    r_hold, theta0 = 0.3, 0.05
    x = np.array([0.0, 0.1 + r_hold * np.cos(theta0), theta0, r_hold, 0.3, 0.0, 0.0, 0.0])
    assert foot_height(x) == pytest.approx(0.1)
    feet, modes = [foot_height(x)], []
    X = [x]
    for _ in range(600):  # 3 s at 5 ms
        q, qd = x[:4], x[4:]
        u = np.clip([-20 * q[2] - 2 * qd[2], weight + 2000 * (r_hold - q[3]) - 100 * qd[3]], hop.u_min, hop.u_max)
        modes.append(hop.impulse(x, u)[1][0])
        x = hop.step(x, u)
        X.append(x)
        feet.append(foot_height(x))
    X, feet = np.array(X), np.array(feet)
    touchdown = int(np.argmax(feet < 1e-6))
    print(f"dropped from 0.1 m: touchdown at step {touchdown}, min foot height {feet.min():.2e} m, "
          f"final |qd| {np.abs(X[-1, 4:]).max():.1e}, final z {X[-1, 1]:.4f}")
    assert feet.min() >= -1e-3           # never more than 1 mm into the ground
    assert feet.min() >= -1e-6           # (in fact: drift compensation keeps it at ~1e-8)
    assert 20 < touchdown < 60           # it did fall (0.1 m: ~0.14 s, 28 steps, plus the leg extending)
    assert {"open", "stick"} <= set(modes)
    assert np.abs(X[-100:, 4:]).max() < 1e-3  # at rest over the last 0.5 s
    assert abs(X[-1, 3] - r_hold) < 1e-3 and abs(X[-1, 2]) < 1e-3
    assert abs(feet[-1]) < 1e-6          # standing on the ground


@pytest.fixture(scope="module")
def go2_model():
    # G from the inverse dynamics: the same step, built in a third of the direct derivative's time
    return load("go2").model(ModelSettings(dt=0.02, jacobian="inverse_dynamics"))


def _airborne_go2(model, knee_rate):
    """Go2 1 m above the ground (no contact), every knee turning at knee_rate."""
    robot = load("go2")
    x = np.array(robot.standing, dtype=float)
    x[robot.joint_index("z")] += 1.0
    for leg in ("FL", "FR", "RL", "RR"):
        x[model.nq + robot.joint_index(f"{leg}_knee")] = knee_rate
    return x


def test_the_step_takes_joint_damping_implicitly(go2_model):
    """(M + dt D)(qd' - qd) = dt (B u - c) in free flight (docs/design.md (6'')), to round-off."""
    model, robot = go2_model, load("go2")
    x = _airborne_go2(model, 3.0)
    u = np.linspace(-5.0, 5.0, model.nu)
    nq = model.nq
    x_next = model.step(x, u)
    D = np.diag(model.system.damping)
    assert D[robot.joint_index("FL_knee"), robot.joint_index("FL_knee")] == 2.0 and D[0, 0] == 0.0
    M, c = model.mass_matrix(x[:nq]), model.bias(x[:nq], x[nq:])
    lhs = (M + model.dt * D) @ (x_next[nq:] - x[nq:])
    rhs = model.dt * (model.system.actuation @ u - c)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-10 * np.abs(rhs).max())


def test_a_swinging_leg_on_its_damper_decays_at_a_long_step(go2_model):
    """At dt = 20 ms a knee on 2 N m s/rad is beyond explicit Euler's stability (dt D / M ~ 2.5):
    the implicit step slows it every step instead of blowing up."""
    model, robot = go2_model, load("go2")
    knee = model.nq + robot.joint_index("FL_knee")
    x = _airborne_go2(model, 10.0)
    rates = []
    for _ in range(10):
        x = model.step(x, np.zeros(model.nu))
        rates.append(abs(x[knee]))
    assert all(later < earlier for earlier, later in zip(rates, rates[1:]))
    assert rates[-1] < 0.1 * 10.0


@pytest.mark.parametrize("name", ["quadruped", "hopper3d",
                                  pytest.param("go2", marks=pytest.mark.exhaustive)])  # go2's direct G: 20 s
def test_the_inverse_dynamics_jacobian_is_the_direct_one_in_fewer_instructions(name):
    """ModelSettings.jacobian = "inverse_dynamics" (docs/design.md (G3)): G from the RNEA's partials
    and one leaves-first solve, at states in and out of contact, the direct derivative's to round-off."""
    robot = load(name)
    direct = robot.model(ModelSettings(dt=0.02))
    partials = robot.model(ModelSettings(dt=0.02, jacobian="inverse_dynamics"))
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = np.array(robot.standing, dtype=float)
        x[:robot.nq] += rng.normal(0.0, 0.05, robot.nq)
        x[robot.nq:] += rng.normal(0.0, 0.5, robot.nq)
        x[robot.joint_index("z")] += rng.choice([-0.002, 0.0, 0.01])  # in, at and off the ground
        u = 0.3 * rng.uniform(robot.u_min, robot.u_max)
        for a, b in zip(direct.velocity_jacobian_function(x, u, 0.1, 0.01),
                        partials.velocity_jacobian_function(x, u, 0.1, 0.01)):
            a, b = np.asarray(a), np.asarray(b)
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max()))
    assert partials.velocity_jacobian_function.n_instructions() < 0.8 * direct.velocity_jacobian_function.n_instructions()
