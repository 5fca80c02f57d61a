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
def test_pronk_is_a_pronk_with_five_flights_on_every_seed(tmp_path):
    """runs/sweeps/go2_pronk_seeds.toml's rows: >= 5 flights, gait.pattern pronk, no fall on every seed
    (measured 20 of 20). Its full criteria are met on none: the feet leave 37 ms apart at the median,
    not within 20 ms (README, "Go2-class quadruped")."""
    rows = sweep_rows("go2_pronk_seeds", tmp_path)
    assert all(r["gait.pattern"] == "pronk" and r["flights.n"] >= 5 and r["fell"] is False for r in rows)


@pytest.mark.gaits
def test_turn_meets_its_criteria_on_enough_seeds(tmp_path):
    """runs/sweeps/go2_turn_seeds.toml: the mean yaw rate over the last 2 s within 20 % of 0.5 rad/s at
    0.3 m/s, no fall (measured 20 of seeds 0-19, bounding while it turns)."""
    met = sorted(r["seed"] for r in sweep_rows("go2_turn_seeds", tmp_path) if r["success"] is True)
    print(f"go2_turn: criteria met on seeds {met}")
    assert len(met) >= 8
