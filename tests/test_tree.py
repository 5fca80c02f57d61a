"""ciddp.planner.tree against MuJoCo: M, c, site positions and Jacobians, body poses, at 100 random states.

The models: the shipped planar MJCFs, the 3-D hopper (a floating base as six
1-DoF joints, a universal hip, a slide leg) and tests/mjcf/skew.xml, written to reach
every path of the reader and the algorithms: rotated body frames, a
fullinertia, inertia from geoms, a hinge about a skew axis through an
off-origin anchor, two joints in one body, a welded body, a branch, a joint
reference (qpos0), armature, damping, springs and a skew gravity.

Every comparison is relative to the largest entry of MuJoCo's quantity:
max |ours - MuJoCo| <= 1e-9 max |MuJoCo|.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import mujoco
import numpy as np
import pytest

from ciddp.controller.mjcf_tree import Tree, UnsupportedMJCF, read_tree
from ciddp.planner.tree import RigidBodyTree

REPO = Path(__file__).resolve().parents[1]
STATES = 100
RTOL = 1e-9

SKEW_PATH = Path(__file__).parent / "mjcf" / "skew.xml"
SKEW = SKEW_PATH.read_text()

MODELS = ["hopper", "cartpole", "quadruped", "hopper3d", "skew"]


def mjcf_path(name: str) -> Path:
    return SKEW_PATH if name == "skew" else REPO / "mjcf" / f"{name}.xml"


class Compared:
    """One MJCF as MuJoCo has it and as planner.tree builds it, with one function of every quantity."""

    def __init__(self, path: Path):
        self.mj = mujoco.MjModel.from_xml_path(str(path))
        self.data = mujoco.MjData(self.mj)
        self.tree = read_tree(path)
        rb = RigidBodyTree(self.tree)
        self.rb = rb
        sites = [s.name for s in self.tree.sites]
        bodies = range(len(self.tree.bodies))
        outputs = {"M": rb.mass_matrix(), "c": rb.bias(),
                   "site_xpos": ca.horzcat(*[rb.site_position(s) for s in sites]).T,
                   "jacp": ca.vertcat(*[rb.site_jacobian(s) for s in sites]),
                   "jacr": ca.vertcat(*[rb.angular_jacobian(self.tree.sites[k].body) for k in range(len(sites))]),
                   "xpos": ca.horzcat(*[rb.body_pose(b)[1] for b in bodies]).T,
                   "xmat": ca.horzcat(*[ca.reshape(rb.body_pose(b)[0].T, 9, 1) for b in bodies]).T}
        self.names = list(outputs)
        self.function = ca.Function("tree", [rb.q, rb.qd], list(outputs.values()), ["q", "qd"], self.names)

    def random_state(self, rng) -> tuple[np.ndarray, np.ndarray]:
        """q within each joint's range (unlimited: +-pi rad, +-1 m), qd in +-3."""
        q = np.empty(self.tree.nq)
        for j in self.tree.joints:
            lo, hi = (j.lower, j.upper) if np.isfinite(j.lower) else ((-np.pi, np.pi) if j.kind == "hinge" else (-1, 1))
            q[j.index] = rng.uniform(lo, hi)
        return q, rng.uniform(-3, 3, self.tree.nq)

    def ours(self, q, qd) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in zip(self.names, self.function(q, qd))}

    def mujoco(self, q, qd) -> dict[str, np.ndarray]:
        m, d = self.mj, self.data
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_forward(m, d)
        M = full_mass_matrix(m, d)
        jacp, jacr = [], []
        for s in range(m.nsite):
            p, r = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, p, r, s)
            jacp.append(p)
            jacr.append(r)
        return {"M": M, "c": (d.qfrc_bias - d.qfrc_passive)[:, None], "site_xpos": d.site_xpos.copy(),
                "jacp": np.vstack(jacp), "jacr": np.vstack(jacr), "xpos": d.xpos[1:].copy(),
                "xmat": d.xmat[1:].copy()}


def full_mass_matrix(m, d) -> np.ndarray:
    """mj_fullM: (m, d, dst) since MuJoCo 3.3's sparse inertia, (m, dst, d.qM) before."""
    M = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, M)
    except TypeError:
        mujoco.mj_fullM(m, M, d.qM)
    return M


@pytest.fixture(scope="module", params=MODELS)
def compared(request) -> Compared:
    return Compared(mjcf_path(request.param))


def relative_error(ours: np.ndarray, theirs: np.ndarray) -> float:
    return float(np.abs(ours - theirs).max() / np.abs(theirs).max())


def worst_errors(compared: Compared, rng, states: int = STATES) -> dict:
    """{quantity: worst relative error of ours against MuJoCo's} over `states` random states."""
    worst = dict.fromkeys(compared.names, 0.0)
    for _ in range(states):
        q, qd = compared.random_state(rng)
        ours, theirs = compared.ours(q, qd), compared.mujoco(q, qd)
        for k in compared.names:
            assert ours[k].shape == theirs[k].shape, k
            assert np.all(np.isfinite(ours[k])), k   # max() would drop a NaN error silently
            worst[k] = max(worst[k], relative_error(ours[k], theirs[k]))
    return worst


def test_every_quantity_matches_mujoco_at_random_states(compared):
    worst = worst_errors(compared, np.random.default_rng(24))
    assert max(worst.values()) <= RTOL, worst


def test_the_bias_includes_springs_and_dampers_with_mujocos_sign(tmp_path):
    """c = qfrc_bias - qfrc_passive: at rest without gravity, c is exactly the spring force stiffness (q - springref),
    and at qd with q at springref exactly damping qd (SKEW's h0 has both; other joints' zeros hold too)."""
    path = tmp_path / "skew.xml"
    path.write_text(SKEW.replace('gravity="0.7 -1.3 -9.6"', 'gravity="0 0 0"'))
    rb = RigidBodyTree(read_tree(path))
    h0, s1 = rb.tree.joint_index("h0"), rb.tree.joint_index("s1")
    bias = ca.Function("c", [rb.q, rb.qd], [rb.bias()])
    q = np.array([j.springref for j in rb.tree.joints])
    q[h0] += 0.25
    c = np.asarray(bias(q, np.zeros(rb.nq))).ravel()
    assert c[h0] == pytest.approx(3 * 0.25, rel=1e-12)
    assert np.abs(np.delete(c, h0)).max() < 1e-15
    qd = np.zeros(rb.nq)
    qd[s1] = 1e-4  # slow: the centrifugal terms (qd^2) are 1e-8 of the damping term's scale
    c = np.asarray(bias(np.array([j.springref for j in rb.tree.joints]), qd)).ravel()
    assert c[s1] == pytest.approx(0.0, abs=1e-12)  # s1 has no damping
    qd[:] = 0
    qd[h0] = 1e-4
    c = np.asarray(bias(np.array([j.springref for j in rb.tree.joints]), qd)).ravel()
    assert c[h0] == pytest.approx(0.4 * 1e-4, rel=1e-6)


def test_inverse_dynamics_is_m_qdd_plus_c():
    """RNEA with an acceleration against CRBA: the two algorithms share no code beyond the node frames."""
    rb = RigidBodyTree(read_tree(REPO / "mjcf" / "hopper3d.xml"))
    qdd = ca.SX.sym("qdd", rb.nq)
    M = rb.mass_matrix() - ca.diag(ca.vertcat(*[j.armature for j in rb.tree.joints]))
    residual = ca.Function("r", [rb.q, rb.qd, qdd], [rb.inverse_dynamics(qdd) - rb.inverse_dynamics()
                                                    - ca.mtimes(M, qdd)])
    rng = np.random.default_rng(1)
    for _ in range(10):
        r = np.asarray(residual(rng.uniform(-1, 1, rb.nq), rng.uniform(-3, 3, rb.nq), rng.uniform(-5, 5, rb.nq)))
        assert np.abs(r).max() < 1e-12


def test_the_3d_hopper_is_the_planned_robot():
    """mjcf/hopper3d.xml's numbers: masses, inertias, the hip's order, ranges, motors, the standing foot."""
    tree = read_tree(REPO / "mjcf" / "hopper3d.xml")
    assert [j.name for j in tree.joints] == ["x", "y", "z", "yaw", "pitch", "roll", "hip_roll", "hip_pitch", "r"]
    assert [j.kind for j in tree.joints] == ["slide"] * 3 + ["hinge"] * 5 + ["slide"]
    base, thigh, shank = (tree.bodies[tree.body_index(n)] for n in ("base", "thigh", "shank"))
    assert (base.mass, thigh.mass, shank.mass) == (3.0, 0.3, 0.2)
    assert np.allclose(base.inertia, np.diag([0.0125, 0.0125, 0.02]), rtol=0, atol=1e-15)
    assert np.allclose(thigh.inertia, np.diag([0.002, 0.002, 0.0002]), rtol=0, atol=1e-15)
    assert np.allclose(shank.inertia, np.diag([0.001, 0.001, 0.0001]), rtol=0, atol=1e-15)
    assert thigh.com == (0.0, 0.0, -0.1) and shank.com == (0.0, 0.0, 0.0)
    assert [tree.joints[j].axis for j in thigh.joints] == [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]
    assert [(j.lower, j.upper) for j in tree.joints[6:]] == [(-0.8, 0.8), (-0.8, 0.8), (0.15, 0.45)]
    assert [(tree.joints[a.joint].name, a.lower, a.upper) for a in tree.actuators] == [
        ("hip_roll", -10, 10), ("hip_pitch", -10, 10), ("r", -80, 80)]
    assert tree.geom("foot").kind == "sphere" and tree.geom("foot").size[0] == 0.02
    assert tree.geom("foot").friction == 0.8
    rb = RigidBodyTree(tree)
    standing = np.array([0, 0, 0.3, 0, 0, 0, 0, 0, 0.3])
    foot = ca.Function("foot", [rb.q], [rb.site_position("foot")])
    assert np.allclose(np.asarray(foot(standing)).ravel(), 0.0, atol=1e-15)
    # Roll first, then pitch about the rolled y: foot = base + Rx(roll) Ry(pitch) (0, 0, -r).
    q = standing.copy()
    q[6], q[7] = 0.5, 0.5
    p = np.asarray(foot(q)).ravel() - [0, 0, 0.3]
    assert np.allclose(p, 0.3 * np.array([-np.sin(0.5), np.cos(0.5) * np.sin(0.5), -np.cos(0.5) ** 2]), atol=1e-15)


def test_the_plain_data_holds_no_mujoco_objects():
    def plain(value):
        if dataclasses.is_dataclass(value):
            return all(plain(getattr(value, f.name)) for f in dataclasses.fields(value))
        if isinstance(value, tuple):
            return all(plain(v) for v in value)
        return type(value) in (float, int, str, bool)

    tree = read_tree(REPO / "mjcf" / "quadruped.xml")
    assert isinstance(tree, Tree) and plain(tree)
    with pytest.raises(dataclasses.FrozenInstanceError):
        tree.bodies[0].mass = 1.0  # type: ignore[misc]
    knee = tree.joints[tree.joint_index("knee_front")]
    assert (knee.kind, knee.armature, knee.lower, knee.upper, knee.axis) == ("hinge", 0.01, -2.6, -0.1, (0, -1, 0))
    assert tree.gravity == (0.0, 0.0, -9.81)


@pytest.mark.parametrize("kind", ["free", "ball"])
def test_a_joint_the_model_cannot_express_is_one_error_naming_it(tmp_path, kind):
    path = tmp_path / "bad.xml"
    path.write_text(f"""<mujoco><worldbody><body name="b"><joint name="wobbly" type="{kind}"/>
        <geom type="sphere" size="0.1"/></body></worldbody></mujoco>""")
    with pytest.raises(UnsupportedMJCF) as info:
        read_tree(path)
    message = str(info.value)
    assert isinstance(info.value, ValueError) and "\n" not in message
    assert message.startswith(f"joint 'wobbly': type {kind} is not supported")


@pytest.mark.parametrize("name", ["hopper3d", "quadruped"])
def test_a_sphere_foots_contact_point_moves_as_mujocos_material_point_there(name):
    """The lowest point of each foot sphere (centre - radius z) as a point of its body: mj_jac at that point."""
    compared = Compared(mjcf_path(name))
    tree, rb, m, d = compared.tree, compared.rb, compared.mj, compared.data
    feet = [g for g in tree.geoms if g.kind == "sphere" and g.body >= 0]
    assert feet
    jacobians = ca.Function("J", [rb.q], [ca.vertcat(*[rb.material_point_jacobian(g.body, g.pos, (0, 0, -g.size[0]))
                                                       for g in feet])])
    rng = np.random.default_rng(5)
    for _ in range(STATES):
        q, _ = compared.random_state(rng)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        theirs = []
        for g in feet:
            jacp = np.zeros((3, m.nv))
            gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g.name)
            point = d.geom_xpos[gid] + np.array([0.0, 0.0, -g.size[0]])
            mujoco.mj_jac(m, d, jacp, None, point, g.body + 1)
            theirs.append(jacp)
        theirs = np.vstack(theirs)
        assert relative_error(np.asarray(jacobians(q)), theirs) <= RTOL


UNSUPPORTED = {
    "gravcomp": ('<body name="b" gravcomp="1"><joint name="j"/>', "body 'b': gravcomp"),
    "polynomial spring": ('<body name="b"><joint name="j" stiffness="1 2"/>', "joint 'j': nonlinear springs"),
    "fluid": ('<body name="b"><joint name="j"/>', "option density/viscosity", '<option density="1.2"/>'),
}


@pytest.mark.parametrize("case", UNSUPPORTED, ids=str)
def test_a_passive_force_the_model_would_miss_is_one_error_naming_it(tmp_path, case):
    body, named, *option = UNSUPPORTED[case]
    if case == "polynomial spring" and not hasattr(mujoco.MjModel, "jnt_stiffnesspoly"):
        pytest.skip("this MuJoCo has no polynomial springs")
    path = tmp_path / "bad.xml"
    path.write_text(f"""<mujoco>{option[0] if option else ""}<worldbody>{body}
        <geom type="sphere" size="0.1"/></body></worldbody></mujoco>""")
    with pytest.raises(UnsupportedMJCF, match=f"^{named}"):
        read_tree(path)


def test_a_motors_ranges_are_read_and_a_servo_is_refused(tmp_path):
    path = tmp_path / "motors.xml"
    path.write_text("""<mujoco><worldbody><body><joint name="j"/><geom type="sphere" size="0.1"/></body></worldbody>
        <actuator><motor name="m" joint="j" gear="3" ctrlrange="-2 1" forcerange="-4 5"/></actuator></mujoco>""")
    (motor,) = read_tree(path).actuators
    assert (motor.joint, motor.gear, motor.lower, motor.upper, motor.limited) == (0, 3.0, -2.0, 1.0, True)
    assert (motor.force_lower, motor.force_upper) == (-4.0, 5.0)
    path.write_text(path.read_text().replace('<motor name="m" joint="j" gear="3" ctrlrange="-2 1" forcerange="-4 5"/>',
                                             '<position name="m" joint="j" kp="10"/>'))
    with pytest.raises(UnsupportedMJCF, match="^actuator 'm': only motors"):
        read_tree(path)


def test_the_planners_model_imports_neither_mujoco_nor_the_controller():
    """ciddp.planner.tree builds from the plain data alone (the rule: the planner never imports mujoco or rerun)."""
    code = ("import sys, planner.tree; bad = [m for m in ('mujoco', 'rerun', 'controller') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
