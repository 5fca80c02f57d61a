"""mjcf/go2.xml (issue 25): Unitree Go2's published numbers, and planner.tree against MuJoCo on it.

The numbers checked here are the ones the MJCF was written from (its header
comment): masses, inertias, centres of mass, joint placements and axes,
ranges, motor limits, armature and damping, the feet, what collides, and the
standing pose. planner.tree's M, c and the foot sites' positions and
Jacobians are held against MuJoCo at 100 random states to 1e-9 of each
quantity's largest entry, as tests/test_tree.py does for the other models.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import casadi as ca
import mujoco
import numpy as np
import pytest

from ciddp.controller.mjcf_tree import read_tree
from ciddp.planner.tree import RigidBodyTree
from test_tree import RTOL, Compared, worst_errors

REPO = Path(__file__).resolve().parents[1]
GO2 = REPO / "mjcf" / "go2.xml"
VARIANT = REPO / "mjcf" / "go2_frictionloss.xml"
LEGS = ("FL", "FR", "RL", "RR")
BASE = ["x", "y", "z", "yaw", "pitch", "roll"]
RADIUS = 0.022
STAND_JOINTS = (0.0, 0.9, -1.8)
PUBLISHED_HEIGHT = 0.27


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(GO2))


@pytest.fixture(scope="module")
def tree():
    return read_tree(GO2)


def test_the_mjcf_loads_with_a_six_joint_floating_base_and_twelve_motors(model, tree):
    assert (model.nq, model.nv, model.nu) == (18, 18, 12)
    names = BASE + [f"{leg}_{j}" for leg in LEGS for j in ("abduct", "flex", "knee")]
    assert [j.name for j in tree.joints] == names
    assert [j.kind for j in tree.joints] == ["slide"] * 3 + ["hinge"] * 15
    assert [j.axis for j in tree.joints[:6]] == [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0)]
    assert all(j.ref == 0 for j in tree.joints)
    assert (model.opt.timestep, model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET) == (
        0.001, mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    assert tree.gravity == (0.0, 0.0, -9.81)


def test_the_total_mass_is_go2s(model, tree):
    assert sum(b.mass for b in tree.bodies) == pytest.approx(6.921 + 4 * (0.678 + 1.152 + 0.241), abs=1e-12)
    assert sum(b.mass for b in tree.bodies) == pytest.approx(15.2, abs=0.01)
    assert float(np.sum(model.body_mass)) == pytest.approx(15.205, abs=1e-12)


def test_the_bodies_are_the_published_ones(tree):
    body = {b.name: b for b in tree.bodies}
    trunk = body["trunk"]
    assert (trunk.mass, trunk.com) == (6.921, (0.021, 0.0, 0.0))
    assert np.allclose(trunk.inertia, np.diag([0.0245, 0.0981, 0.1070]), rtol=0, atol=1e-15)
    assert tree.geom("trunk").kind == "box"
    assert np.allclose(2 * np.array(tree.geom("trunk").size), [0.376, 0.0935, 0.114], rtol=0, atol=1e-15)
    for leg in LEGS:
        front, left = (1 if leg[0] == "F" else -1), (1 if leg[1] == "L" else -1)
        hip, thigh, calf = (body[f"{leg}_{part}"] for part in ("hip", "thigh", "calf"))
        assert hip.pos == pytest.approx((0.1934 * front, 0.0465 * left, 0), abs=1e-15)
        assert thigh.pos == pytest.approx((0, 0.0955 * left, 0), abs=1e-15)
        assert calf.pos == pytest.approx((0, 0, -0.213), abs=1e-15)
        assert (hip.mass, thigh.mass, calf.mass) == (0.678, 1.152, 0.241)
        assert thigh.com == pytest.approx((0, -0.022 * left, -0.033), abs=1e-15)   # 0.022 m inboard
        assert calf.com == pytest.approx((0, 0, -0.141), abs=1e-15)
        for b, diagonal in ((hip, (0.00048, 0.00088, 0.00060)), (thigh, (0.0058, 0.0059, 0.0009)),
                            (calf, (0.0015, 0.0015, 0.00005))):
            assert np.allclose(b.inertia, np.diag(diagonal), rtol=0, atol=1e-15), b.name
        axes = [tree.joints[j].axis for b in (hip, thigh, calf) for j in b.joints]
        assert axes == [(1, 0, 0), (0, 1, 0), (0, 1, 0)]
        assert tree.site(f"{leg}_foot").pos == pytest.approx((0, 0, -0.213), abs=1e-15)
        foot = tree.geom(leg)
        assert (foot.kind, foot.body, foot.size[0], foot.friction) == ("sphere", tree.body_index(f"{leg}_calf"),
                                                                       RADIUS, 0.8)
        assert foot.pos == pytest.approx((0, 0, -0.213), abs=1e-15)


def test_joint_ranges_motor_limits_armature_and_damping_are_published(model, tree):
    for leg in LEGS:
        abduct, flex, knee = (tree.joints[tree.joint_index(f"{leg}_{j}")] for j in ("abduct", "flex", "knee"))
        assert (abduct.lower, abduct.upper) == (-1.047, 1.047)
        assert (flex.lower, flex.upper) == ((-1.571, 3.491) if leg[0] == "F" else (-0.524, 4.538))
        assert (knee.lower, knee.upper) == (-2.723, -0.838)
    for j in tree.joints:
        leg = j.name[:2] in LEGS
        assert (j.armature, j.damping, j.stiffness) == ((0.01, 2.0, 0.0) if leg else (0.0, 0.0, 0.0)), j.name
        assert leg or (j.lower, j.upper) == (-math.inf, math.inf)
    assert not np.any(model.dof_frictionloss), "frictionloss only in the plant-mismatch variant"
    limits = {a.name: (tree.joints[a.joint].name, a.gear, a.lower, a.upper, a.limited) for a in tree.actuators}
    assert list(limits) == [f"{leg}_{j}" for leg in LEGS for j in ("abduct", "flex", "knee")]
    for name, (joint, gear, lower, upper, limited) in limits.items():
        torque = 45.43 if name.endswith("knee") else 23.7
        assert (joint, gear, lower, upper, limited) == (name, 1.0, -torque, torque, True)
    B = RigidBodyTree(tree).actuation()
    assert np.array_equal(B, np.vstack([np.zeros((6, 12)), np.eye(12)]))


def test_only_the_feet_collide_and_only_with_the_floor(model):
    def name(g):
        return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)

    can_touch = set()
    for a, b in itertools.combinations(range(model.ngeom), 2):
        if model.geom_bodyid[a] == model.geom_bodyid[b]:
            continue
        if (model.geom_contype[a] & model.geom_conaffinity[b]) or (model.geom_contype[b] & model.geom_conaffinity[a]):
            can_touch.add(frozenset((name(a), name(b))))
    assert can_touch == {frozenset(("floor", leg)) for leg in LEGS}
    assert model.npair == 0 and model.nexclude == 0
    for leg in LEGS:
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, leg)
        floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        assert model.geom_priority[g] > model.geom_priority[floor]
        assert list(model.geom_solref[g]) == [0.002, 1.0] and list(model.geom_solimp[g]) == [0.99, 0.999, 0.001, 0.5, 2]


def _standing(height: float) -> np.ndarray:
    return np.array([0, 0, height, 0, 0, 0, *STAND_JOINTS * 4])


def test_the_stand_keyframe_puts_the_feet_on_the_ground(model, tree):
    """The keyframe: the published joint angles, the trunk at the height that puts the foot centres at the radius.

    The published trunk height 0.27 m would put them at 0.27 - 2 (0.213 cos 0.9) = 0.0052 m: 16.8 mm into the
    ground (docs/design.md, "Go2: the model probe")."""
    key = model.key("stand").qpos
    assert np.array_equal(key[6:], _standing(0)[6:])
    rb = RigidBodyTree(tree)
    feet = ca.Function("feet", [rb.q], [ca.horzcat(*[rb.site_position(f"{leg}_foot") for leg in LEGS])])
    standing = np.asarray(feet(key))
    assert np.abs(standing[2] - RADIUS).max() < 1e-3
    assert np.allclose(standing[0], [0.1934, 0.1934, -0.1934, -0.1934], rtol=0, atol=1e-15)  # under the hips
    assert np.allclose(standing[1], [0.142, -0.142, 0.142, -0.142], rtol=0, atol=1e-15)
    published = np.asarray(feet(_standing(PUBLISHED_HEIGHT)))[2]
    assert np.allclose(published, PUBLISHED_HEIGHT - 2 * 0.213 * math.cos(0.9), rtol=0, atol=1e-15)
    assert RADIUS - published[0] == pytest.approx(0.0168, abs=1e-4)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    for leg in LEGS:
        assert data.geom(leg).xpos[2] == pytest.approx(RADIUS, abs=1e-3)
    assert data.ncon == 4


def test_the_tree_matches_mujoco_at_random_states():
    """M (with armature) against mj_fullM, c against qfrc_bias - qfrc_passive, every site's position (the four
    feet and the trunk's) and mj_jacSite, the bodies' poses: 100 random states, 1e-9 of the largest entry."""
    compared = Compared(GO2)
    assert [s.name for s in compared.tree.sites] == ["base"] + [f"{leg}_foot" for leg in LEGS]
    worst = worst_errors(compared, np.random.default_rng(25))
    assert max(worst.values()) <= RTOL, worst


def test_the_frictionloss_variant_is_go2_with_joint_friction_only():
    main, variant = GO2.read_text(), VARIANT.read_text()
    header, _, body = variant.partition("-->\n")
    assert "plant-mismatch" in header
    assert body == main.replace('<mujoco model="go2">', '<mujoco model="go2_frictionloss">').replace(
        '<joint armature="0.01" damping="2"/>', '<joint armature="0.01" damping="2" frictionloss="0.2"/>')
    model = mujoco.MjModel.from_xml_path(str(VARIANT))
    assert list(model.dof_frictionloss) == [0.0] * 6 + [0.2] * 12


@pytest.mark.exhaustive  # 8 s of symbolic differentiation: the probe measures, the planner does not depend on it
def test_the_probes_jacobians_agree_and_its_table_prints(capsys):
    """controller/go2_probe.py: every way to G gives naive G's numbers (checked inside measure), and the table has
    every row; instruction counts only (compiling the large Jacobians takes minutes)."""
    from ciddp.controller import go2_probe
    go2_probe.main(["--no-time", "--models", "go2.xml", "hopper3d.xml"])
    out = capsys.readouterr().out
    for name in ("go2", "hopper3d"):
        agreement = next(line for line in out.splitlines() if line.startswith(f"{name}: the G variants agree"))
        assert float(agreement.rsplit(" ", 1)[1]) < 1e-9
    rows = {line.split(" | ")[0].lstrip("| "): line for line in out.splitlines() if line.startswith("| ")}
    assert set(go2_probe.ROWS) <= set(rows)
    counts = {row: int(rows[row].split(" | ")[1]) for row in go2_probe.ROWS}
    assert counts["G, RNEA partials"] < counts["G, LDL leaves first, forward"] < counts["G naive, forward"]
    assert counts["G naive, forward"] < counts["G naive"]
