"""Go2: the robot from its MJCF with four feet, its derived nominal control, and its scenarios' rates.

The closed-loop rates need a planner build of two to three minutes each, beyond the default suite's
budget: the stand's and the rear's (one build) are marked exhaustive (CI runs them in its second
step, `-m exhaustive`), the gaits' (a build each) `gaits` (`python -m pytest -m gaits`)."""

from __future__ import annotations


import numpy as np
import pytest

import ciddp.controller  # noqa: F401  (registers the MJCF reader a RobotFromMJCF needs)
from ciddp.controller.scenario import load_scenario
from ciddp.planner.model import ModelSettings
from ciddp.planner.robots import load
from samples import sweep_rows

ROBOT = load("go2")
LEGS = ("FL", "FR", "RL", "RR")


def test_the_robot_is_read_from_its_mjcf_with_four_feet():
    assert (ROBOT.nq, ROBOT.nu, ROBOT.dim) == (18, 12, 3)
    assert [c.name for c in ROBOT.contacts] == list(LEGS)
    assert all(c.mu == pytest.approx(0.8 / np.sqrt(2), abs=1e-3) and c.radius == 0.022 for c in ROBOT.contacts)
    assert sum(b.mass for b in ROBOT.tree.bodies) == pytest.approx(15.205, abs=1e-9)
    limits = dict(zip((a.name for a in ROBOT.actuators), ROBOT.u_max))
    assert limits["FL_abduct"] == 23.7 and limits["RR_flex"] == 23.7 and limits["RL_knee"] == 45.43


def test_the_derived_nominal_control_holds_the_standing_pose_in_the_model():
    """planner.statics: the torques that hold the keyframe on four feet, with no friction force.
    Stepped from rest under them, the model stays within a millimetre and a milliradian for 0.5 s;
    with no torque it sinks."""
    model = ROBOT.model(ModelSettings(dt=0.01, jacobian="inverse_dynamics"))  # the step alone matters here
    x0 = np.array(ROBOT.standing, dtype=float)
    x0[ROBOT.joint_index("z")] += 1e-5  # on the ground, not in it
    u = np.array(ROBOT.nominal_control)
    knees = [ROBOT.joint_index(f"{leg}_knee") for leg in LEGS]
    assert np.all(u[[ROBOT.actuators.index(a) for a in ROBOT.actuators if a.joint.endswith("knee")]] > 5.0)
    x = x0.copy()
    for _ in range(50):
        x = model.step(x, u)
    assert np.abs(x[:model.nq] - x0[:model.nq]).max() < 1e-3
    sunk = x0.copy()
    for _ in range(50):
        sunk = model.step(sunk, np.zeros(model.nu))
    assert sunk[ROBOT.joint_index("z")] < x0[ROBOT.joint_index("z")] - 0.01
    assert all(abs(sunk[k] - x0[k]) > 0.01 for k in knees)


def test_a_scenario_naming_a_foot_the_robot_lacks_is_one_line():
    from ciddp.controller.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"cost.height_pairs\[0\]: unknown contact 'LF'"):
        load_scenario("go2_stand", overrides=['cost.height_pairs=[["LF", "RR"]]', "cost.height_pair_weights=[1.0]"])
    with pytest.raises(ScenarioError, match=r"one per pair"):
        load_scenario("go2_stand", overrides=['cost.height_pairs=[["FL", "RR"]]'])
    with pytest.raises(ScenarioError, match=r"cost.support_groups.*both groups"):
        load_scenario("go2_stand", overrides=['cost.support_groups=[["FL", "RR"], ["FL", "RL"]]'])
    with pytest.raises(ScenarioError, match=r"cost.placement_contacts\[0\]: unknown contact 'LF'"):
        load_scenario("go2_stand", overrides=['cost.placement_contacts=["FL", "LF"]'])
    with pytest.raises(ScenarioError, match=r"cost.placement_contacts\[0\]: different contacts"):
        load_scenario("go2_stand", overrides=['cost.placement_contacts=["FL", "FL"]'])
    with pytest.raises(ScenarioError, match=r"cost.placement_weight.*>= 0"):
        load_scenario("go2_stand", overrides=['cost.placement_contacts=["FL"]', "cost.placement_weight=-1.0"])
    with pytest.raises(ScenarioError, match=r"cost.slip_contacts\[0\]: unknown contact 'LF'"):
        load_scenario("go2_stand", overrides=['cost.slip_contacts=["LF"]'])
    with pytest.raises(ScenarioError, match=r"cost.slip_height.*> 0"):
        load_scenario("go2_stand", overrides=['cost.slip_contacts=["FL"]', "cost.slip_height=0.0"])


def test_the_placement_term_is_built_in_the_heading_frame_of_the_named_feet():
    """(H7)'s compiled part: the named feet's indices, the yaw joint's index (the heading frame) and
    two horizontal axes; not named, the cost is unshaped and the build has no placement. (H9)'s: its
    feet, two rows each."""
    from ciddp.controller.experiment import height_shaping

    s = load_scenario("go2_stand", overrides=['cost.placement_contacts=["FR", "RL"]', "cost.placement_weight=5.0"])
    shaping = height_shaping(s)
    assert shaping.placement == (1, 2) and shaping.heading == ROBOT.joint_index("yaw") == 3
    assert shaping.horizontal_axes == 2 and shaping.rows == 4 and s.cost.shaped
    assert not height_shaping(load_scenario("go2_stand")) and not load_scenario("go2_stand").cost.shaped
    slipping = height_shaping(load_scenario("go2_stand", overrides=['cost.slip_contacts=["FL", "RR"]']))
    assert slipping.slip == (0, 3) and slipping.placement == () and slipping.rows == 4


def test_the_feet_places_are_under_the_hips_and_turn_with_the_trunk():
    """d_i(q) of (H7) on the model's own geometry: at the standing state each foot is on its own
    corner (FL ahead and left, RR behind and right) within the trunk's footprint; moving the base
    and turning its yaw leave d unchanged, and a foot moved 5 cm along world x while the trunk is
    turned 90 degrees moves 5 cm to the right in the heading frame."""
    import casadi as ca

    from ciddp.planner import cost

    model = ROBOT.model(ModelSettings(dt=0.02, jacobian="inverse_dynamics"))
    g, q = model.system.contact, model.system.q
    yaw = ROBOT.joint_index("yaw")
    d = ca.Function("d", [q], [cost.heading_offsets(g.horizontal, g.base_horizontal, q, yaw)])
    q0 = np.array(ROBOT.standing[:ROBOT.nq])
    d0 = np.asarray(d(q0))
    signs = {"FL": (1, 1), "FR": (1, -1), "RL": (-1, 1), "RR": (-1, -1)}
    for k, leg in enumerate(LEGS):
        assert tuple(np.sign(d0[k])) == signs[leg] and 0.05 < abs(d0[k, 0]) < 0.25 and 0.05 < abs(d0[k, 1]) < 0.2
    moved = q0.copy()
    moved[[0, 1, yaw]] = [0.4, -0.3, 0.7]
    np.testing.assert_allclose(np.asarray(d(moved)), d0, atol=1e-12)
    world = ca.Function("p", [q], [g.horizontal, g.base_horizontal])
    turned = q0.copy()
    turned[yaw] = np.pi / 2
    feet, base = (np.asarray(v) for v in world(turned))
    heading = cost.heading_offsets(ca.DM(feet + [0.05, 0.0]), ca.DM(base), ca.DM(turned), yaw)
    np.testing.assert_allclose(np.asarray(heading) - np.asarray(d(turned)), [[0.0, -0.05]] * 4, atol=1e-12)


def test_the_slip_velocities_are_the_feet_horizontal_velocities():
    """v(x) of (H9) on the model: the trunk translating at (0.3, -0.2, 0.1) m/s with the legs held moves
    every foot at (0.3, -0.2) horizontally; a knee turning moves its foot alone (along x, with the leg
    under the trunk), and a trunk yawing at 1 rad/s moves each foot at r perpendicular to its offset,
    plus the sphere's rolling term (radius 0.022 m times the yaw rate, which is along z: none)."""
    import casadi as ca

    from ciddp.planner.ddp import tangential_velocities

    model = ROBOT.model(ModelSettings(dt=0.02, jacobian="inverse_dynamics"))
    x = ca.SX.sym("x", model.nx)
    v = ca.Function("v", [x], [tangential_velocities(model, x)])
    g = model.system.contact
    p = ca.Function("p", [model.system.q], [g.horizontal, g.base_horizontal])
    x0 = np.array(ROBOT.standing, dtype=float)
    moving = x0.copy()
    moving[ROBOT.nq:ROBOT.nq + 3] = [0.3, -0.2, 0.1]
    np.testing.assert_allclose(np.asarray(v(moving)), [[0.3, -0.2]] * 4, atol=1e-12)
    knee = x0.copy()
    knee[ROBOT.nq + ROBOT.joint_index("RL_knee")] = 2.0
    vk = np.asarray(v(knee))
    assert abs(vk[2, 0]) > 0.1 and abs(vk[2, 1]) < 1e-9 and np.all(vk[[0, 1, 3]] == 0)
    yawing = x0.copy()
    yawing[ROBOT.nq + ROBOT.joint_index("yaw")] = 1.0
    feet, base = (np.asarray(a) for a in p(x0[:ROBOT.nq]))
    rel = feet - base.ravel()
    # about the yaw axis through the base's x, y (the base point's own offset from the axis: zero at rest)
    np.testing.assert_allclose(np.asarray(v(yawing)), np.stack([-rel[:, 1], rel[:, 0]], axis=1), atol=1e-9)


# ---------------------------------------------------------------------- the scenarios' rates
@pytest.mark.exhaustive
def test_stand_meets_its_criteria_on_enough_seeds(tmp_path):
    """runs/sweeps/go2_stand_seeds.toml: four feet loaded throughout, |roll|, |pitch| < 0.15 rad, drift
    < 5 cm, against 3 N s sideways and 3 N s forward. Measured 20 of seeds 0-19; the issue's floor is
    16 of 20, so 8 of 10 here."""
    met = sorted(r["seed"] for r in sweep_rows("go2_stand_seeds", tmp_path) if r["success"] is True)
    print(f"go2_stand: criteria met on seeds {met}")
    assert len(met) >= 8


@pytest.mark.exhaustive
def test_rear_meets_its_criteria_on_enough_seeds(tmp_path):
    """runs/sweeps/go2_rear_seeds.toml: both front feet unloaded >= 0.5 s at a stretch, pitch 0.3 rad
    front up, both front feet back down, no fall. Measured 20 of seeds 0-19 (the stand's build)."""
    met = sorted(r["seed"] for r in sweep_rows("go2_rear_seeds", tmp_path) if r["success"] is True)
    print(f"go2_rear: criteria met on seeds {met}")
    assert len(met) >= 8


@pytest.mark.gaits
def test_bound_meets_its_criteria_on_enough_seeds(tmp_path):
    """runs/sweeps/go2_bound_seeds.toml: each pair lands together, the pairs 0.5 +- 0.2 stride apart,
    front-only and hind-only support, 0.5 m/s within 20 %, no fall."""
    met = sorted(r["seed"] for r in sweep_rows("go2_bound_seeds", tmp_path) if r["success"] is True)
    print(f"go2_bound: criteria met on seeds {met}")
    assert len(met) >= 8


@pytest.mark.gaits
def test_pronk_meets_its_criteria_on_enough_seeds(tmp_path):
    """runs/sweeps/go2_pronk_seeds.toml: >= 5 flights, the feet leaving within 20 ms of each other in
    every flight, |pitch| < 0.3 rad, drift < 5 cm, no fall (measured 9 of seeds 0-9, 17 of 0-19),
    and a pronk by the forces wherever it meets them."""
    rows = sweep_rows("go2_pronk_seeds", tmp_path)
    met = sorted(r["seed"] for r in rows if r["success"] is True)
    print(f"go2_pronk: criteria met on seeds {met}")
    assert len(met) >= 7
    assert all(r["gait.pattern"] == "pronk" for r in rows if r["success"] is True)


@pytest.mark.gaits
def test_turn_meets_its_criteria_on_enough_seeds(tmp_path):
    """runs/sweeps/go2_turn_seeds.toml: the mean yaw rate over the last 2 s within 20 % of 0.5 rad/s at
    0.3 m/s, no fall (measured 20 of seeds 0-19, bounding while it turns)."""
    met = sorted(r["seed"] for r in sweep_rows("go2_turn_seeds", tmp_path) if r["success"] is True)
    print(f"go2_turn: criteria met on seeds {met}")
    assert len(met) >= 8


@pytest.mark.gaits
def test_trot_meets_its_criteria_on_enough_seeds_as_a_trot_by_its_forces(tmp_path):
    """runs/sweeps/go2_trot_seeds.toml: the diagonal pairs each landing within 0.1 stride, the pairs
    0.5 +- 0.15 stride apart, 0.5 m/s within 15 %, no fall, and the gait table's pattern "trot"
    (measured 20 of seeds 0-19, 60 of seeds 0-59)."""
    rows = sweep_rows("go2_trot_seeds", tmp_path)
    met = sorted(r["seed"] for r in rows if r["success"] is True)
    print(f"go2_trot: criteria met on seeds {met}")
    assert len(met) >= 8


@pytest.mark.gaits
def test_perturbed_trot_keeps_trotting_on_enough_seeds(tmp_path):
    """runs/sweeps/go2_trot_perturbed_seeds.toml: the trot's planner on a heavier trunk, mu 0.6, 2 ms
    latency, joint friction, actuator noise and two pushes; a trot by the gait table over the last 2 s
    and no fall (measured 19 of seeds 0-19), none falling."""
    rows = sweep_rows("go2_trot_perturbed_seeds", tmp_path)
    met = sorted(r["seed"] for r in rows if r["success"] is True)
    print(f"go2_trot_perturbed: criteria met on seeds {met}")
    assert len(met) >= 8
    assert not any(r["fell"] for r in rows)


@pytest.mark.gaits
def test_the_trot_on_its_own_model_meets_its_criteria_as_a_trot(tmp_path):
    """runs/sweeps/go2_trot_twin_seeds.toml: the trot's criteria, the gait table's "trot" among them,
    with the planner's own model as the plant (measured 20 of seeds 0-19)."""
    rows = sweep_rows("go2_trot_twin_seeds", tmp_path)
    met = sorted(r["seed"] for r in rows if r["success"] is True)
    print(f"go2_trot_twin: criteria met on seeds {met}")
    assert len(met) >= 8
