"""The plant: MJCF replicas against the planner's tables, contact stiffness, perturbations, errors."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ciddp.controller.check_robot import check_robot
from ciddp.controller.plant import (ContactReading, ModelPlant, MujocoPlant, Plant, PlantDiverged, PlantError, PlantSettings,
                              Push, make_plant)
from ciddp.planner import compiled
from ciddp.planner.model import ModelSettings
from ciddp.planner.robots import load
from samples import mjcf_numbers

REPO_ROOT = Path(__file__).resolve().parent.parent
HOPPER, CARTPOLE = load("hopper"), load("cartpole")
HP, CP = mjcf_numbers(HOPPER), mjcf_numbers(CARTPOLE)
G = 9.81
SUPPORTED = (HP.base_mass + HP.thigh_mass) * G   # the leg carries base + thigh; the shank rests on the ground
TOTAL_WEIGHT = HOPPER.total_mass * G


def standing() -> np.ndarray:
    return np.array(HOPPER.standing)


def hopper_plant(kind="mujoco", seed=0, **settings):
    return make_plant(HOPPER, PlantSettings(kind=kind, **settings), seed)


def normal_force(c: ContactReading) -> float:
    return float(c.force[0, 0])


def tangential_force(c: ContactReading) -> float:
    return float(c.force[0, 1])


def foot_z(c: ContactReading) -> float:
    return float(c.height[0])


def leg_controller(x, k=2000.0, c=120.0, r0=0.3):
    """A springy leg (feed-forward weight + PD on r) and a PD hip holding theta = 0."""
    tau = -30.0 * x[2] - 2.0 * x[6]
    return np.array([tau, SUPPORTED + k * (r0 - x[3]) - c * x[7]])


def run(plant, controller, steps):
    """X[steps+1, nx], U_applied[steps, nu], contact readings after each step."""
    X, U, C = [plant.state()], [], []
    for _ in range(steps):
        U.append(plant.step(controller(X[-1])))
        X.append(plant.state())
        C.append(plant.contact())
    return np.array(X), np.array(U), C


# ---------------------------------------------------------------------- the tables
def planner_frame(plant: MujocoPlant):
    """Index arrays and signs that take MuJoCo dof quantities to planner coordinates."""
    return plant.dof_index, plant.signs


def mujoco_dynamics(plant, q, qd):
    """MuJoCo's M (mj_fullM) and bias (qfrc_bias) at (q, qd), in the planner's coordinates and signs."""
    idx, s = planner_frame(plant)
    m, d = plant.model, plant.data
    plant.set_state(np.concatenate([q, qd]))
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M[np.ix_(idx, idx)] * np.outer(s, s), s * d.qfrc_bias[idx]


@pytest.mark.parametrize("robot", [HOPPER, CARTPOLE], ids=lambda r: r.name)
def test_planner_and_mujoco_agree_at_random_configurations(robot):
    """M, bias, sites and contact Jacobians (tests/test_robots.py has the tool's own tests)."""
    items = {item.name: item for item in check_robot(robot, samples=50, seed=7)}
    print(robot.name, {name: f"{item.worst:.1e}" for name, item in items.items()})
    assert all(item.ok for item in items.values()), [i for i in items.values() if not i.ok]
    assert {"mass matrix M(q)", "bias c(q, qd)", "sites of named points"} <= set(items)


def test_cartpole_conventions_hanging_upright_and_tip_direction():
    plant = MujocoPlant(CARTPOLE, PlantSettings(), 0)
    d = plant.data
    for theta, expect_dx_sign, expect_dz_sign in ((0.0, 0, -1), (0.4, 1, -1), (math.pi, 0, 1)):
        plant.set_state([0.0, theta, 0.0, 0.0])
        rel = d.body("pole").xipos - d.body("cart").xpos
        assert np.isclose(np.hypot(rel[0], rel[2]), CP.pole_com, atol=1e-12)
        assert np.sign(np.round(rel[0], 12)) == expect_dx_sign and np.sign(rel[2]) == expect_dz_sign
    # The gravity torque pulls theta back towards hanging: bias = +m g l sin(theta).
    plant.set_state([0.0, 0.4, 0.0, 0.0])
    assert np.isclose(d.qfrc_bias[plant.dof_index[1]], CP.pole_mass * G * CP.pole_com * math.sin(0.4))


def test_mjcf_options_limits_and_foot_geometry():
    plant = MujocoPlant(HOPPER, PlantSettings(), 0)
    m = plant.model
    assert m.opt.timestep == 0.001 and np.allclose(m.opt.gravity, [0, 0, -9.81])
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    np.testing.assert_array_equal(plant.u_max, HOPPER.u_max)
    np.testing.assert_array_equal(plant.u_min, -HOPPER.u_max)
    assert np.allclose(m.jnt_range[m.joint("theta").id], [-HP.theta_max, HP.theta_max])
    assert np.allclose(m.jnt_range[m.joint("r").id], [HP.r_min, HP.r_max])
    assert not m.dof_damping.any() and not m.dof_armature.any()
    foot = m.geom("foot").id
    assert m.geom_friction[foot, 0] == HP.mu
    # The sphere's lowest point is the foot site when the leg is vertical.
    plant.set_state(standing())
    lowest = plant.data.geom_xpos[foot][2] - m.geom_size[foot, 0]
    assert abs(lowest - plant.data.site("foot").xpos[2]) < 1e-12
    assert abs(plant.data.site("foot").xpos[2]) < 1e-12
    cart = MujocoPlant(CARTPOLE, PlantSettings(), 0)
    np.testing.assert_array_equal(cart.u_max, CARTPOLE.u_max)
    assert cart.contact().force.shape == (0, 2) and cart.contact().height.shape == (0,)
    assert isinstance(plant, Plant) and isinstance(ModelPlant(CARTPOLE), Plant)


def test_flipped_joint_axes_are_converted_by_the_plant(tmp_path):
    """An MJCF whose theta and r point the other way gives the same planner trajectory."""
    path = flipped_hopper_mjcf(tmp_path)
    flipped = path.read_text()
    assert flipped.count('axis="0 1 0"') == 1 and 'range="-0.45 -0.15"' in flipped
    plain, other = MujocoPlant(HOPPER), MujocoPlant(HOPPER, PlantSettings(mjcf=str(path)))
    np.testing.assert_array_equal(other.signs, [1, 1, -1, -1])
    x0 = np.array([0.0, 0.6, 0.1, 0.3, 0.2, 0.0, -0.5, 0.1])
    controls = np.random.default_rng(3).uniform(-1, 1, (300, 2)) * [3.0, 20.0]
    for p in (plain, other):
        p.reset(x0)
    for u in controls:
        plain.step(u), other.step(u)
    error = np.abs(plain.state() - other.state()).max()
    print(f"flipped-axis MJCF vs plain, planner state after 0.3 s: {error:.2e}")
    assert error < 1e-9


def test_joint_limits_are_hard_stops():
    """Full leg force then full hip torque in the air: the MJCF's stops hold r and theta."""
    plant = hopper_plant("mujoco")
    X, _, _ = run(plant, lambda x: np.array([HP.tau_max if plant.steps > 300 else 0.0,
                                              HP.f_max if plant.steps < 150 else -30 * (x[3] - 0.3)]), 600)
    r_over, theta_over = X[:, 3].max() - HP.r_max, X[:, 2].max() - HP.theta_max
    print(f"joint stops: r overshoot {r_over * 1e3:.2f} mm, theta overshoot {theta_over:.4f} rad")
    assert 0 < r_over < 3e-3 and 0 < theta_over < 0.01  # reached, and held


# ---------------------------------------------------------------------- twin agreement
def test_free_flight_model_and_mujoco_agree():
    # MuJoCo's Euler is semi-implicit like the planner, so only round-off separates them.
    x0 = np.array([0.1, 1.0, 0.2, 0.3, 0.5, 0.5, 1.0, 0.1])
    plants = [hopper_plant("mujoco"), hopper_plant("model")]
    for p in plants:
        p.reset(x0)
    error = lowest = math.inf
    error = 0.0
    for _ in range(300):
        for p in plants:
            p.step(np.zeros(2))
        error = max(error, np.abs(plants[0].state() - plants[1].state()).max())
        lowest = min(lowest, foot_z(plants[0].contact()))
    print(f"hopper free flight 0.3 s: max |x_mujoco - x_model| = {error:.2e}, lowest foot {lowest:.3f} m")
    assert lowest > 0.1  # never near the ground: this is free flight
    assert error < 1e-6

    # Cart-pole under random forces for 1 s.
    cart = [make_plant(CARTPOLE, PlantSettings(kind=k), 0) for k in ("mujoco", "model")]
    for p in cart:
        p.reset([0.1, 2.5, 0.5, -3.0])
    for u in np.random.default_rng(4).uniform(-30, 30, (1000, 1)):
        for p in cart:
            p.step(u)
    error = np.abs(cart[0].state() - cart[1].state()).max()
    print(f"cart-pole 1 s random forces: |x_mujoco - x_model| = {error:.2e}")
    assert error < 1e-6


def test_push_is_the_same_impulse_in_both_plants():
    """MuJoCo delivers the impulse as a force over one step, ModelPlant as a velocity jump
    M^-1 [px, pz, 0, 0] at the start of the step (so that contact in that step sees it).
    Both are exact in their own terms; their states then differ by O(dt), because MuJoCo
    evaluates that step's Coriolis forces before the jump and ModelPlant after it."""
    x0 = np.array([0.0, 1.0, 0.0, 0.3, 0, 0, 0, 0])
    p = np.array([0.6, 0.9])
    model = HOPPER.model(ModelSettings(dt=0.001))
    generalized = np.array([p[0], p[1], 0.0, 0.0])
    states = {}
    for kind in ("mujoco", "model"):
        pushed, unpushed = hopper_plant(kind, pushes=(Push(0.02, tuple(p)),)), hopper_plant(kind)
        X = {}
        for plant in (pushed, unpushed):
            plant.reset(x0)
            X[plant] = run(plant, lambda x: np.zeros(2), 100)[0]
        if kind == "mujoco":  # force p/dt for one step: M (qd_pushed - qd) = J_base^T p exactly
            before = X[pushed][20]
            jump = model.mass_matrix(before[:4]) @ (X[pushed][21, 4:] - X[unpushed][21, 4:])
            np.testing.assert_allclose(jump, generalized, rtol=0, atol=1e-12)
        states[kind] = X[pushed]
    # ModelPlant: a push at t = 0 is the same as starting with the jumped velocity, bit for bit.
    twin = hopper_plant("model", pushes=(Push(0.0, tuple(p)),))
    twin.reset(x0)
    jumped = x0.copy()
    jumped[4:] += np.linalg.solve(model.mass_matrix(x0[:4]), generalized)
    started = hopper_plant("model")
    started.reset(jumped)
    assert np.array_equal(run(twin, lambda x: np.zeros(2), 50)[0][1:], run(started, lambda x: np.zeros(2), 50)[0][1:])
    error = np.abs(states["mujoco"] - states["model"]).max()
    size = np.abs(jumped[4:]).max()
    print(f"push in free flight: |x_mujoco - x_model| after 0.1 s = {error:.2e} "
          f"(velocity jump {size:.2f}: relative {error / size:.1e}, O(dt))")
    assert error < 2e-3 * size


# ---------------------------------------------------------------------- contact stiffness
def test_standing_hopper_holds_its_height_and_weight():
    plant = hopper_plant("mujoco")
    X, _, C = run(plant, lambda x: np.array([0.0, SUPPORTED]), 1000)
    height_error = np.abs(X[:, 1] - HP.stand_z).max()
    heights = np.array([foot_z(c) for c in C])
    # The first step has no contact force yet (the foot just touches): the leg force drives
    # the light shank into the floor for 1 ms, then the contact settles.
    sink_max, sink_steady = -heights.min(), -heights[-500:].mean()
    normal = normal_force(C[-1])
    print(f"standing 1 s: max |z - 0.3| = {height_error * 1e3:.4f} mm, foot sink max {sink_max * 1e6:.1f} um "
          f"(steady {sink_steady * 1e6:.2f} um), ground normal force {normal:.4f} N vs weight "
          f"{TOTAL_WEIGHT:.4f} N")
    # z alone cannot see the ground here (the leg force balances base + thigh exactly), so the
    # leg length, which the floor's give changes, is held to the same bound.
    assert height_error < 2e-3 and np.abs(X[:, 3] - HP.stand_r).max() < 1e-3
    assert 0 < sink_steady <= sink_max < 1e-3
    assert abs(normal - TOTAL_WEIGHT) < 0.01 * TOTAL_WEIGHT
    assert abs(tangential_force(C[-1])) < 1e-6
    twin = run(hopper_plant("model"), lambda x: np.array([0.0, SUPPORTED]), 10)[2][-1]
    assert abs(normal_force(twin) - TOTAL_WEIGHT) < 1e-9  # the hard model carries exactly the weight


def test_touchdown_penetration_drop_and_hop():
    # Drop: foot 0.1 m above the ground, springy leg.
    plant = hopper_plant("mujoco")
    x0 = standing()
    x0[1] += 0.1
    plant.reset(x0)
    _, _, C = run(plant, leg_controller, 500)
    drop = -min(foot_z(c) for c in C)
    assert max(normal_force(c) for c in C) > 0  # it did land
    # Hop: full leg force for 0.1 s, then the springy leg catches the landing.
    plant = hopper_plant("mujoco")
    _, _, C = run(plant, lambda x: np.array([0.0, 80.0]) if plant.steps < 100 else leg_controller(x), 1000)
    heights = np.array([foot_z(c) for c in C])
    apex = heights.max()
    landing = -heights[np.argmax(heights):].min()
    print(f"touchdown penetration: drop from 0.1 m {drop * 1e3:.3f} mm; "
          f"hop (foot apex {apex:.3f} m) {landing * 1e3:.3f} mm")
    assert apex > 0.1  # a real flight phase
    assert 0 < drop < 1e-2 and 0 < landing < 1e-2


# ---------------------------------------------------------------------- perturbations
def test_noise_and_pushes_are_reproducible_bit_for_bit():
    settings = dict(actuator_noise=(2.0, 10.0), pushes=(Push(0.05, (0.5, 0.0)), Push(0.12, (-0.3, 0.2))))
    for kind in ("mujoco", "model"):
        a, b, c = (hopper_plant(kind, seed, **settings) for seed in (11, 11, 12))
        Xa, Ua, _ = run(a, leg_controller, 200)
        Xb, Ub, _ = run(b, leg_controller, 200)
        Xc, Uc, _ = run(c, leg_controller, 200)
        assert np.array_equal(Xa, Xb) and np.array_equal(Ua, Ub)
        assert not np.array_equal(Ua, Uc) and np.abs(Xa - Xc).max() > 1e-4
        a.reset()  # reset restarts the random stream
        Xr, Ur, _ = run(a, leg_controller, 200)
        assert np.array_equal(Xa, Xr) and np.array_equal(Ua, Ur)


def test_actuator_noise_is_uniform_within_amplitude_and_limits():
    amplitude = np.array([2.0, 10.0])
    plant = hopper_plant("model", seed=5, actuator_noise=tuple(amplitude))
    commanded = np.array([1.0, HP.f_max])   # at the limit: noise may not push past it
    applied = np.array([plant.step(commanded) for _ in range(2000)])
    err = applied - commanded
    assert np.all(np.abs(err[:, 0]) <= amplitude[0])
    assert err[:, 0].max() > 0.95 * amplitude[0] and err[:, 0].min() < -0.95 * amplitude[0]
    assert abs(err[:, 0].mean()) < 0.1 and abs(err[:, 0].std() - amplitude[0] / math.sqrt(3)) < 0.05
    assert applied[:, 1].max() == HP.f_max and err[:, 1].min() < -9.0
    assert plant.saturated_steps == 0  # the command itself was within limits


def test_heavier_base_sinks_lower_under_the_same_leg_law():
    scale, k = 1.5, 2000.0
    expected = (scale - 1) * HP.base_mass * G / k   # extra weight over the leg spring
    for kind in ("mujoco", "model"):
        z, normal = [], []
        for s in (1.0, scale):
            plant = hopper_plant(kind, mass_scale=s)
            X, _, C = run(plant, leg_controller, 1500)
            z.append(X[-1, 1])
            normal.append(normal_force(C[-1]))
        print(f"{kind}: heavier base sits {1e3 * (z[0] - z[1]):.4f} mm lower (spring: {1e3 * expected:.4f} mm)")
        assert abs((z[0] - z[1]) - expected) < 0.01 * expected
        heavy_weight = TOTAL_WEIGHT + (scale - 1) * HP.base_mass * G
        assert abs(normal[1] - heavy_weight) < 0.01 * heavy_weight


def test_lower_friction_slides_further_under_a_sideways_push():
    push = (Push(0.01, (1.0, 0.0)),)
    for kind in ("mujoco", "model"):
        slide = {}
        for mu in (0.8, 0.1):
            plant = hopper_plant(kind, friction=mu, pushes=push)
            X, _, _ = run(plant, leg_controller, 300)
            foot_x = X[:, 0] + X[:, 3] * np.sin(X[:, 2])
            slide[mu] = abs(foot_x[-1] - foot_x[0])
        print(f"{kind}: foot slide after a 1 N s push: mu 0.8 {slide[0.8] * 1e3:.4f} mm, "
              f"mu 0.1 {slide[0.1] * 1e3:.2f} mm")
        assert slide[0.8] < 1e-4 and slide[0.1] > 1e-2


def test_latency_delays_the_applied_control_by_exactly_k_steps():
    k = 3
    rng = np.random.default_rng(2)
    commanded = rng.uniform(-1, 1, (200, 2)) * [5.0, 30.0] + [0.0, SUPPORTED]
    for kind in ("mujoco", "model"):
        late, prompt = hopper_plant(kind, latency_steps=k), hopper_plant(kind)
        applied = np.array([late.step(u) for u in commanded])
        np.testing.assert_array_equal(applied[:k], 0.0)
        np.testing.assert_array_equal(applied[k:], commanded[:-k])
        # The late plant's trajectory is the prompt plant's under the shifted sequence.
        shifted = np.vstack([np.zeros((k, 2)), commanded[:-k]])
        for u in shifted:
            prompt.step(u)
        assert np.array_equal(late.state(), prompt.state())


def test_clipping_is_applied_and_counted():
    plant = hopper_plant("mujoco")
    commanded = np.tile([0.0, SUPPORTED], (20, 1))
    commanded[[2, 5, 6]] = [15.0, 0.0]      # hip torque over 10 N m
    commanded[[9, 12]] = [0.0, -120.0]      # leg force under -80 N
    commanded[15] = [-11.0, 95.0]           # both: one saturated step
    applied = np.array([plant.step(u) for u in commanded])
    assert plant.saturated_steps == 6
    np.testing.assert_array_equal(applied, np.clip(commanded, -HOPPER.u_max, HOPPER.u_max))
    assert np.all(np.abs(plant.data.ctrl) <= HOPPER.u_max)


def flipped_hopper_mjcf(directory: Path) -> Path:
    """The hopper's MJCF with theta and r pointing the other way (signs -1 in the plant's map)."""
    text = (REPO_ROOT / "mjcf" / "hopper.xml").read_text()
    path = directory / "hopper_flipped.xml"
    path.write_text(text.replace('axis="0 -1 0" range="-0.8 0.8"', 'axis="0 1 0" range="-0.8 0.8"')
                        .replace('axis="0 0 -1" range="0.15 0.45"', 'axis="0 0 1" range="-0.45 -0.15"')
                        .replace('qpos="0 0.3 0 0.3"', 'qpos="0 0.3 0 -0.3"'))
    return path


PERTURBED = dict(actuator_noise=(2.0, 10.0), latency_steps=2, mass_scale=1.15, friction=0.3,
                 pushes=(Push(0.05, (0.8, 0.0)), Push(0.3, (-0.5, 0.3))))


def run_both(c_step, python_step, x0, controller, steps):
    """Both plants from x0 under fresh controllers; asserts bit-identical runs and returns the C step's
    contact readings."""
    runs = []
    for plant in (c_step, python_step):
        plant.reset(x0)
        runs.append(run(plant, controller(), steps))
    (X1, U1, C1), (X2, U2, C2) = runs
    assert np.array_equal(X1, X2) and np.array_equal(U1, U2)
    assert np.array_equal([c.force for c in C1], [c.force for c in C2])
    assert np.array_equal([c.height for c in C1], [c.height for c in C2])
    return C1


@pytest.mark.parametrize("case", ["plain", "perturbed", "flipped axes"])
def test_the_step_in_c_is_the_python_step_bit_for_bit(case, tmp_path):
    settings = {"plain": {}, "perturbed": PERTURBED, "flipped axes": {"mjcf": str(flipped_hopper_mjcf(tmp_path))}}[case]
    c_step = MujocoPlant(HOPPER, PlantSettings(**settings), seed=4)
    python_step = MujocoPlant(HOPPER, PlantSettings(**settings), seed=4, native=False)
    assert c_step._native is not None and python_step._native is None
    rng = np.random.default_rng(1)
    kicks = rng.uniform(-1, 1, (800, 2)) * [12.0, 120.0] * (rng.random((800, 1)) < 0.1)  # some beyond the limits

    def hopping():  # a springy leg whose rest length swings (flight, landing, stance), kicked now and then
        steps = iter(range(len(kicks)))

        def control(x):
            j = next(steps)
            return leg_controller(x, r0=0.3 + 0.08 * math.sin(j / 40.0)) + kicks[j]
        return control

    C1 = run_both(c_step, python_step, np.array([0.02, 0.45, 0.1, 0.3, 0.0, 0.0, 0.0, 0.0]), hopping, len(kicks))
    assert c_step.saturated_steps == python_step.saturated_steps > 20
    in_contact = np.array([c.force[0, 0] > 0 for c in C1])
    assert 50 < in_contact.sum() < 790  # both flight and stance were stepped


def test_without_a_compiler_the_plant_steps_in_python_and_says_so(monkeypatch, tmp_path):
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(compiled, "_warned", set())
    with pytest.warns(RuntimeWarning, match=r"stepping MuJoCo from Python \(slower\): no C compiler found"):
        plant = MujocoPlant(HOPPER)
    assert plant._native is None
    X, _, C = run(plant, leg_controller, 300)
    assert abs(X[-1, 1] - X[0, 1]) < 0.01 and normal_force(C[-1]) > 0.9 * TOTAL_WEIGHT


@pytest.mark.parametrize("what", ["no headers", "unloadable"])
def test_a_c_step_that_cannot_be_built_or_loaded_falls_back_with_a_warning(monkeypatch, tmp_path, what):
    import ctypes

    if what == "no headers":  # a mujoco package without its C library and include/
        monkeypatch.setattr(mujoco, "__file__", str(tmp_path / "mujoco" / "__init__.py"))
        expected = r"the mujoco package at .* has no C library or headers"
    else:
        def refuse(*args, **kwargs):
            raise OSError("libmujoco.so: cannot open shared object file")
        monkeypatch.setattr(ctypes, "CDLL", refuse)
        expected = r"cannot load .*libmujoco.so: cannot open"
    with pytest.warns(RuntimeWarning, match=r"stepping MuJoCo from Python \(slower\): " + expected):
        plant = MujocoPlant(HOPPER)
    assert plant._native is None
    X, _, _ = run(plant, leg_controller, 50)
    assert np.isfinite(X).all()


def test_the_step_in_c_is_the_python_step_for_two_contacts_too():
    """The quadruped (two feet: the geom-to-contact map, each foot's own sums), dropped from 8 cm
    onto a PD leg posture, with noise, latency, a push and kicks beyond the torque limits."""
    quadruped = load("quadruped")
    settings = PlantSettings(actuator_noise=(1.0, 1.0, 1.0, 1.0), latency_steps=2, pushes=(Push(0.25, (0.6, 0.2)),))
    c_step, python_step = MujocoPlant(quadruped, settings, seed=3), MujocoPlant(quadruped, settings, seed=3, native=False)
    assert c_step._native is not None and python_step._native is None
    standing, nominal = np.array(quadruped.standing), np.array(quadruped.nominal_control)
    kicks = np.random.default_rng(2).uniform(-40, 40, (600, 4)) * (np.arange(600)[:, None] % 37 == 0)

    def posture():
        steps = iter(range(len(kicks)))

        def control(x):  # PD on the four leg joints towards the standing posture
            return nominal + 60.0 * (standing[3:7] - x[3:7]) - 2.0 * x[10:14] + kicks[next(steps)]
        return control

    C1 = run_both(c_step, python_step, standing + np.r_[0.0, 0.08, np.zeros(12)], posture, len(kicks))
    assert c_step.saturated_steps == python_step.saturated_steps > 0
    touching = np.array([c.force[:, 0] > 0 for c in C1])  # [steps, foot]
    assert np.all((touching.sum(axis=0) > 50) & (touching.sum(axis=0) < 590))  # each foot in flight and down


# ---------------------------------------------------------------------- errors
@pytest.mark.parametrize("kind", ["mujoco", "mujoco, python step", "model"])
def test_non_finite_control_raises_naming_step_and_value(kind):
    plant = (MujocoPlant(HOPPER, native=False) if kind == "mujoco, python step" else hopper_plant(kind))
    for _ in range(4):
        plant.step([0.0, SUPPORTED])
    plant.step([20.0, SUPPORTED])  # a clipped hip torque: one saturated step, which a refused control must not add to
    with pytest.raises(PlantError, match=r"step 5: control u = \[0\.0, nan\]"):
        plant.step([0.0, float("nan")])
    with pytest.raises(PlantError, match=r"step 5: .*inf"):
        plant.step([float("inf"), 0.0])
    assert plant.saturated_steps == 1


@pytest.mark.parametrize("native", [True, False], ids=["step in C", "python step"])
def test_non_finite_state_raises_instead_of_resetting(monkeypatch, tmp_path, native, capfd):
    monkeypatch.chdir(tmp_path)  # where MuJoCo's default handler would write ./MUJOCO_LOG.TXT
    plant = MujocoPlant(HOPPER, native=native)
    plant.step([0.0, SUPPORTED])
    plant.data.qvel[0] = np.nan     # what a diverging simulation looks like
    # MuJoCo < 4.2 flags the NaN acceleration; 4.2 skips the step's integration, so the state check sees it
    with pytest.raises(PlantDiverged, match=r"step 1: (MuJoCo acceleration diverged: qacc = \[nan|state is not finite)"):
        plant.step([0.0, SUPPORTED])
    # MuJoCo's own warning of it is left to the error: no line on stdout, no MUJOCO_LOG.TXT here
    assert "QACC" not in capfd.readouterr().out and not (tmp_path / "MUJOCO_LOG.TXT").exists()
    plant.reset()
    plant.data.qvel[0] = 2e10       # a base flying off sideways: finite accelerations, a state beyond 1e10
    with pytest.raises(PlantError, match=r"step 0: state is not finite \(or beyond 1e\+10\) after the step: x = "):
        plant.step([0.0, SUPPORTED])
    assert plant.steps == 1
    twin = hopper_plant("model")
    twin._x[5] = np.inf
    with pytest.raises(PlantError, match=r"step 0: state is not finite"):
        twin.step([0.0, SUPPORTED])


def test_missing_and_malformed_mjcf_raise_naming_the_file(tmp_path):
    missing = tmp_path / "nowhere.xml"
    with pytest.raises(PlantError, match="nowhere.xml: MJCF file not found") as info:
        MujocoPlant(HOPPER, PlantSettings(mjcf=str(missing)))
    assert "\n" not in str(info.value)
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body><joint type='hinge'/></body></worldbody>")
    with pytest.raises(PlantError, match="broken.xml: cannot load MJCF") as info:
        MujocoPlant(HOPPER, PlantSettings(mjcf=str(bad)))
    assert "\n" not in str(info.value) and info.value.__cause__ is None
    nameless = tmp_path / "nameless.xml"
    nameless.write_text((REPO_ROOT / "mjcf" / "hopper.xml").read_text().replace('"theta"', '"hip"'))
    with pytest.raises(PlantError, match="nameless.xml: no joint named 'theta'"):
        MujocoPlant(HOPPER, PlantSettings(mjcf=str(nameless)))


def test_bad_names_and_settings_raise_value_error():
    from ciddp.planner.robots import RobotError
    with pytest.raises(RobotError, match="unknown robot 'walker'"):
        load("walker")
    with pytest.raises(ValueError, match="'real'"):
        make_plant(HOPPER, PlantSettings(kind="real"), 0)
    with pytest.raises(ValueError, match="actuator_noise"):
        make_plant(HOPPER, PlantSettings(actuator_noise=(1.0,)), 0)
    with pytest.raises(ValueError, match="friction"):
        make_plant(CARTPOLE, PlantSettings(friction=0.5), 0)
    with pytest.raises(ValueError, match="latency_steps"):
        make_plant(HOPPER, PlantSettings(kind="model", latency_steps=-1), 0)
    with pytest.raises(ValueError, match=r"plant.pushes.time: must be >= 0"):
        make_plant(HOPPER, PlantSettings(kind="model", pushes=(Push(-1.0, (0.0, 0.0)),)), 0)


def test_model_plant_reports_both_force_components_in_newtons():
    """Sliding under a sideways shove: the tangential force is the impulse / dt, like the normal one."""
    plant = hopper_plant("model", friction=0.3, pushes=(Push(0.0, (2.0, 0.0)),))
    plant.reset(standing())
    plant.step([0.0, SUPPORTED])
    reading = plant.contact()
    lam, _ = plant.model.impulse(*plant._last)
    np.testing.assert_allclose(reading.force, lam / plant.dt, rtol=1e-12)
    # Slipping: the friction force is mu times the normal force, opposing the slide (in N, not N s).
    assert normal_force(reading) > 30.0
    assert abs(tangential_force(reading)) == pytest.approx(0.3 * normal_force(reading), rel=1e-9)
