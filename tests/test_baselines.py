"""The MuJoCo finite-difference baseline measures the same thing as the planner's linearisation."""

import dataclasses

import numpy as np
import pytest

from ciddp.controller import baselines
from ciddp.planner.model import ModelSettings
from ciddp.planner.robots import load

HOPPER = load("hopper")


def test_finite_differences_of_the_mjcf_are_the_planners_jacobians_in_flight():
    """In flight (no contact, joints inside their ranges) MuJoCo's Euler step at
    the planner's dt is the planner's semi-implicit step: the baseline's A, B
    are the planner's exact Fx, Fu (rho = 0: the relaxed gradient sees the
    ground even in flight) up to the finite-difference error."""
    model = HOPPER.model(ModelSettings(dt=0.005, rho=0.0, rho_sep=0.0))
    m, d = baselines.mjcf_at_planner_step(HOPPER.mjcf_path, model.dt)
    n = 2 * m.nv
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = np.array([0.1, 0.8, rng.uniform(-0.5, 0.5), rng.uniform(0.2, 0.4), *rng.normal(size=4) * 0.5])
        u = rng.uniform(-1, 1, 2) * model.u_max * 0.5
        assert HOPPER.points_along(x[None, :4])["foot"][0, 1] > 0.2, "in flight"
        A, B = np.zeros((n, n)), np.zeros((n, 2))
        baselines.transition_fd(m, d, x, u, A, B)
        Fx, Fu = model.linearize(x[None, :], u[None, :])
        np.testing.assert_allclose(A, Fx[0], atol=1e-4)
        np.testing.assert_allclose(B, Fu[0], atol=1e-4 * np.abs(Fu).max())


def test_the_baseline_reports_its_ratio():
    r = baselines.fd_linearize(repetitions=2)
    assert r["N"] == 50 and r["dt"] == 0.005 and r["scenario"] == "hop_in_place"
    assert r["ratio"] == r["fd_ms"] / r["hot_ms"] and r["fd_ms"] > 0 and r["hot_ms"] > 0


@pytest.mark.parametrize("scenario_name", [baselines.FD_SCENARIO_3D,
                                           pytest.param(baselines.FD_SCENARIO_GO2, marks=pytest.mark.exhaustive)])
def test_on_3d_robots_finite_differences_are_the_planners_jacobians_in_flight(scenario_name):
    """The same check on the 3-D hopper and on go2, whose models come from their MJCFs: in flight,
    MuJoCo's step at the planner's dt is the planner's semi-implicit step (centred differences
    here, so the tolerance is well below the Jacobian's small entries); go2's damped joints
    too, both steps taking the damping implicitly."""
    import mujoco

    from ciddp.controller.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    robot = scenario.robot_spec
    model = robot.model(dataclasses.replace(scenario.model, rho=0.0, rho_sep=0.0))
    m, d = baselines.mjcf_at_planner_step(robot.mjcf_path, model.dt)
    nq, nu = robot.nq, robot.nu
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = np.array(robot.standing, dtype=float)
        x[2] = 0.8                                              # the base high up: the feet in flight
        x[3:nq] += rng.uniform(-0.3, 0.3, nq - 3)               # yaw, pitch, roll, the leg joints
        for k, joint in enumerate(robot.joints[6:], start=6):  # a slide leg: inside its range
            if not joint.angle:
                x[k] = joint.lower + rng.uniform(0.2, 0.8) * (joint.upper - joint.lower)
        x[nq:] = rng.normal(size=nq) * 0.3
        points = robot.points_along(x[None, :nq])
        assert all(points[c.point][0, -1] > 0.2 for c in robot.contacts), "in flight"
        u = rng.uniform(-0.5, 0.5, nu) * np.asarray(model.u_max)
        A, B = np.zeros((2 * m.nv, 2 * m.nv)), np.zeros((2 * m.nv, nu))
        d.qpos[:], d.qvel[:], d.ctrl[:] = x[:nq], x[nq:], u
        mujoco.mjd_transitionFD(m, d, 1e-6, True, A, B, None, None)
        Fx, Fu = model.linearize(x[None, :], u[None, :])
        np.testing.assert_allclose(A, Fx[0], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(B, Fu[0], rtol=1e-6, atol=1e-7 * np.abs(Fu).max())


def test_the_3d_baseline_reports_its_ratio():
    from ciddp.controller.scenario import load_scenario

    r = baselines.fd_linearize(repetitions=2, scenario=baselines.FD_SCENARIO_3D)
    scenario = load_scenario(baselines.FD_SCENARIO_3D)
    assert r["scenario"] == baselines.FD_SCENARIO_3D and r["N"] == scenario.mpc.horizon
    assert r["dt"] == scenario.model.dt and r["ratio"] == r["fd_ms"] / r["hot_ms"] and r["hot_ms"] > 0

