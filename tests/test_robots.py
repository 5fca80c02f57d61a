"""Robots as data: the registry, a user's robot kept outside the package, and check-robot."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ciddp.controller.check_robot import check_robot
from ciddp.planner import robots
from ciddp.planner.model import rigid_body_system
from ciddp.planner.robot import Robot

REPO = Path(__file__).resolve().parent.parent
GENERIC_CODE = sorted([*REPO.glob("controller/*.py"), *REPO.glob("controller/*/*.py"), *REPO.glob("planner/*.py")])

USER_ROBOT = '''
"""A hopper with a heavier base (its MJCF's 3.5 kg), kept in the user's own folder."""
import dataclasses

from ciddp.planner.robots.hopper import ROBOT as HOPPER

ROBOT = dataclasses.replace(HOPPER, name="heavy_hopper", mjcf="heavy_hopper.xml", fall_height=0.14)
'''

USER_SCENARIO = '''
extends = "hop_in_place"
description = "the heavy hopper hops in place"
robot = "heavy_hopper.py"
duration = 0.6
'''


def _code_under_test() -> str:
    """The child's import path: the caller's own first (a checkout linked as `ciddp` beside an installed one)."""
    import os
    return os.pathsep.join(p for p in (os.environ.get("PYTHONPATH"), str(REPO)) if p)


def ciddp(*args, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ciddp.controller.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env={"PYTHONPATH": _code_under_test(), "PATH": "/usr/bin:/bin",
                                                     **{k: v for k, v in __import__("os").environ.items()
                                                        if k in ("HOME", "CIDDP_CACHE_DIR", "CC")}})


@pytest.fixture(scope="module")
def user_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("my_robots")
    (folder / "heavy_hopper.py").write_text(USER_ROBOT)
    mjcf = (REPO / "mjcf" / "hopper.xml").read_text()
    heavy = mjcf.replace('<inertial pos="0 0 0" mass="3.0"', '<inertial pos="0 0 0" mass="3.5"')
    assert heavy != mjcf
    (folder / "heavy_hopper.xml").write_text(heavy)
    (folder / "hop.toml").write_text(USER_SCENARIO)
    return folder


def test_the_registry_discovers_the_robot_files():
    assert {"hopper", "cartpole"} <= set(robots.names())
    for name in robots.names():
        robot = robots.load(name)
        assert isinstance(robot, Robot) and robot.name == name
        assert robot.file == REPO / "planner" / "robots" / f"{name}.py"
        assert robot.mjcf_path.is_file()


def test_an_unknown_robot_is_an_error_not_another_robot():
    with pytest.raises(robots.RobotError, match=r"unknown robot 'walker' \(known: .*hopper"):
        robots.load("walker")


def test_a_broken_robot_file_is_one_line_naming_file_and_line(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import math\n\nROBOT = math.nope\n")
    with pytest.raises(robots.RobotError) as info:
        robots.load(str(bad))
    assert str(bad) in str(info.value) and "(line 3)" in str(info.value) and "\n" not in str(info.value)
    exits = tmp_path / "exits.py"
    exits.write_text("import sys\nsys.exit(3)\n")
    with pytest.raises(robots.RobotError, match=r"exits.py \(line 2\): cannot load robot file: SystemExit: 3"):
        robots.load(str(exits))
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(robots.RobotError, match="must define ROBOT"):
        robots.load(str(empty))


# (a change to the hopper's parameters, the message it must give)
INCONSISTENT_ROBOTS = [
    (dict(actuators=lambda r: (dataclasses.replace(r.actuators[0], joint="thetaa"),) + r.actuators[1:]),
     "actuator 'tau' joint: 'thetaa' is not one of the joints (x, z, theta, r)"),
    (dict(contacts=lambda r: (dataclasses.replace(r.contacts[0], point="toe"),)),
     "contact 'foot' point: 'toe' is not one of the points"),
    (dict(base_point=lambda r: "nowhere"), "base_point: 'nowhere' is not one of the points"),
    (dict(actuators=lambda r: r.actuators[:1] + (dataclasses.replace(r.actuators[1], limit=(5.0, -5.0)),)),
     "actuator 'f': limit must be a finite L > 0 or a pair lower < upper"),
    (dict(base_body=lambda r: "torso"), "base_body: 'torso' is not one of the bodies (base, thigh, shank)"),
    (dict(dim=lambda r: 4), "dim must be 2 (planar) or 3, got 4"),
    (dict(joints=lambda r: r.joints + (r.joints[0],)), "two joints named 'x'"),
    (dict(standing=lambda r: r.standing[:-1]), "standing: must be 8 finite numbers"),
    (dict(nominal_control=lambda r: (0.0, float("nan"))), "nominal_control: must be 2 finite numbers"),
    (dict(pitch=lambda r: "roll"), "pitch: 'roll' is not one of the joints"),
    (dict(pitch=lambda r: "z"), "pitch: joint 'z' is not an angle (angle=True)"),
    (dict(contacts=lambda r: (dataclasses.replace(r.contacts[0], radius=-0.02),)),
     "contact 'foot': radius must be a finite number >= 0, got -0.02"),
    (dict(points=lambda r: lambda q: {**r.points(q), "pivot": ca.vertcat(0, 0)}),
     "point 'pivot': points(q) must map each name to an SX of 2 entries (x, z), got a DM of shape (2, 1)"),
]


@pytest.mark.parametrize("name", ["my hopper/v2", "2legs", "hop-per", ""])
def test_a_robot_name_casadi_cannot_name_functions_with_is_rejected(name):
    with pytest.raises(ValueError, match="name must be a letter then letters, digits or underscores"):
        dataclasses.replace(robots.load("hopper"), name=name)


@pytest.mark.parametrize("change, message", INCONSISTENT_ROBOTS, ids=lambda v: v if isinstance(v, str) else "")
def test_an_inconsistent_robot_is_rejected_naming_the_field(change, message):
    hopper = robots.load("hopper")
    fields = {name: make(hopper) for name, make in change.items()}
    with pytest.raises(ValueError) as info:
        dataclasses.replace(hopper, **fields)
    assert str(info.value).startswith("robot 'hopper': ") and message in str(info.value)


# (an edit of the hopper's file that names what its MJCF lacks, the error line's words)
MISNAMED = [
    ('GroundContact("foot", geom="foot"', 'GroundContact("foot", geom="foott"', "contact 'foot': no geom named 'foott'"),
    ('site="foot"', 'site="toe"', "contact 'foot': no site named 'toe'"),
    ('base_body="base"', 'base_body="torso"', "no body named 'torso' (the base_body)"),
    ('links=(("base", "foot"),)', 'links=(("base", "heel"),)', "drawing point 'heel': the MJCF has no site named 'heel'"),
    ('fall_height=0.15', 'pitch="tilt", fall_height=0.15', "pitch: 'tilt' is not one of the joints (x, z, theta, r)"),
    ('standing="stand"', 'standing="crouch"', "no keyframe named 'crouch' (the standing state; keyframes: stand)"),
]


@pytest.mark.parametrize("old, new, words", MISNAMED, ids=[m[2].split(":")[0] for m in MISNAMED])
def test_a_robot_file_naming_what_its_mjcf_lacks_is_one_line_and_exit_2(old, new, words, tmp_path):
    text = (REPO / "planner" / "robots" / "hopper.py").read_text()
    broken = text.replace(old, new).replace('mjcf="../../mjcf/hopper.xml"', f'mjcf="{REPO / "mjcf" / "hopper.xml"}"')
    assert text.count(old) == 1
    (tmp_path / "my_hopper.py").write_text(broken)
    result = ciddp("check-robot", "my_hopper.py", cwd=tmp_path)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert words in result.stderr and "hopper" in result.stderr, result.stderr


@pytest.mark.parametrize("joint, axis, kind", [("theta", "1 0 0", "hinge turns about +-y"),
                                               ("x", "0 1 0", "slide moves in x-z")])
def test_a_planar_robot_whose_mjcf_leaves_the_plane_is_one_line_naming_the_joint(joint, axis, kind, tmp_path):
    mjcf = (REPO / "mjcf" / "hopper.xml").read_text()
    old = next(line for line in mjcf.splitlines() if f'<joint name="{joint}"' in line)
    (tmp_path / "hopper.xml").write_text(mjcf.replace(old, re.sub(r'axis="[^"]*"', f'axis="{axis}"', old)))
    text = (REPO / "planner" / "robots" / "hopper.py").read_text()
    (tmp_path / "my_hopper.py").write_text(text.replace('mjcf="../../mjcf/hopper.xml"', 'mjcf="hopper.xml"'))
    result = ciddp("check-robot", "my_hopper.py", cwd=tmp_path)
    assert result.returncode == 2 and result.stdout == "" and result.stderr.count("\n") == 1, result.stderr
    expected = [float(v) for v in axis.split()]
    assert f"joint {joint!r}: its world axis at qpos0 is {expected}, but a planar robot's (dim = 2) {kind}" \
        in result.stderr, result.stderr


def test_an_asymmetric_actuator_limit_reaches_the_model_plant_and_check(tmp_path):
    """A leg that can push 400 N but pull only 50 N: the bounds reach the planner model, and check-robot
    compares them with the MJCF's ctrlrange (and names the actuator when they differ)."""
    hopper = robots.load("hopper")
    leg = dataclasses.replace(hopper.actuators[1], limit=(-50.0, 400.0))
    robot = dataclasses.replace(hopper, actuators=(hopper.actuators[0], leg))
    assert list(robot.u_min) == [-hopper.u_max[0], -50.0] and list(robot.u_max) == [hopper.u_max[0], 400.0]
    model = robot.model()
    assert list(model.u_min) == [-hopper.u_max[0], -50.0] and list(model.u_max) == [hopper.u_max[0], 400.0]
    symmetric = f'ctrlrange="-{hopper.u_max[1]:g} {hopper.u_max[1]:g}"'
    items = check_with_edited_mjcf(robot, tmp_path, symmetric, symmetric)
    assert not items["actuator 'f' limit"].ok
    items = check_with_edited_mjcf(robot, tmp_path, symmetric, 'ctrlrange="-50 400"')
    assert all(item.ok for item in items.values()), [i for i in items.values() if not i.ok]


@pytest.mark.parametrize("name", robots.names())
def test_check_robot_passes_for_every_registered_robot(name):
    items = check_robot(robots.load(name), samples=100)
    assert all(item.ok for item in items), [i for i in items if not i.ok]


FOOT_RADIUS = 0.02  # m: mjcf/quadruped.xml's foot spheres


def rolling_quadruped(radius_factor=1.0):
    quadruped = robots.load("quadruped")
    assert all(c.radius == FOOT_RADIUS and not c.rolling for c in quadruped.contacts)
    return dataclasses.replace(quadruped, contacts=tuple(
        dataclasses.replace(c, radius=radius_factor * c.radius, rolling=True) for c in quadruped.contacts))


def test_a_rolling_sphere_foot_has_mujocos_contact_jacobian_and_check_robot_holds_it():
    """Friction acts on the shank's material point at the contact, whose x velocity is the
    sphere centre's plus radius times the shank's turning: MuJoCo's (mj_jac) has it."""
    item = next(i for i in check_robot(rolling_quadruped(), samples=20) if i.name == "contact Jacobians")
    assert item.ok and item.worst < 1e-12
    wrong = next(i for i in check_robot(rolling_quadruped(2.0), samples=20) if i.name == "contact Jacobians")
    assert not wrong.ok and wrong.worst == pytest.approx(FOOT_RADIUS, rel=1e-9)
    # The shipped quadruped's feet are points sliding with the spheres' centres (docs/design.md (C0)):
    # its tangential rows lack exactly the rolling term.
    def contact_jacobian(robot):
        system = rigid_body_system(robot)
        q = np.asarray(robot.standing[:robot.nq])
        return np.asarray(ca.Function("J", [system.q], [system.contact.jacobian])(q))
    J_point, J_roll = contact_jacobian(robots.load("quadruped")), contact_jacobian(rolling_quadruped())
    np.testing.assert_array_equal(J_point[0::2], J_roll[0::2])
    assert np.abs(J_roll[1::2] - J_point[1::2]).max() == pytest.approx(FOOT_RADIUS)


def test_a_user_robot_from_its_own_folder_checks_and_runs(user_folder, tmp_path):
    checked = ciddp("check-robot", "heavy_hopper.py", "--json", cwd=user_folder)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    report = json.loads(checked.stdout)
    assert report["ok"] and report["robot"] == "heavy_hopper" and report["samples"] == 100
    out = tmp_path / "summary.json"
    ran = ciddp("run", str(user_folder / "hop.toml"), "--no-log", "--json", str(out), cwd=tmp_path)
    assert ran.returncode == 0, ran.stderr
    summary = json.loads(out.read_text())
    assert summary["robot"] == "heavy_hopper" and summary["duration_s"] == pytest.approx(0.6)
    assert summary["hops"] >= 1, "the heavy hopper leaves the ground in its first 0.6 s"
    assert not summary["fell"]


def test_what_is_in_the_robot_file_and_the_mjcf_is_part_of_a_runs_identity(user_folder, tmp_path):
    """A sweep's resume compares this identity: an edited robot file or MJCF makes another study."""
    from ciddp.controller.scenario import load_scenario
    from ciddp.controller.sweep import scenario_hash

    def identity(folder):
        return scenario_hash(load_scenario(str(folder / "hop.toml")))

    copy = tmp_path / "copy"
    shutil.copytree(user_folder, copy)
    before = identity(copy)
    assert identity(copy) == before
    with open(copy / "heavy_hopper.py", "a") as f:
        f.write("# an edit\n")
    edited_robot = identity(copy)
    assert edited_robot != before
    mjcf = copy / "heavy_hopper.xml"
    mjcf.write_text(mjcf.read_text().replace('mass="3.5"', 'mass="3.6"', 1))
    assert identity(copy) not in (edited_robot, before)


def test_verify_of_a_log_whose_mjcf_was_edited_names_the_file(user_folder, tmp_path):
    folder = tmp_path / "robot"
    shutil.copytree(user_folder, folder)
    (folder / "hop.toml").write_text(USER_SCENARIO.replace("duration = 0.6", "duration = 0.1"))
    assert ciddp("run", "hop.toml", "--out", "hop.rrd", cwd=folder).returncode == 0
    assert ciddp("replay", "hop.rrd", "--verify", cwd=folder).returncode == 0
    mjcf = folder / "heavy_hopper.xml"
    mjcf.write_text(mjcf.read_text().replace('mass="3.5"', 'mass="3.7"', 1))
    verified = ciddp("replay", "hop.rrd", "--verify", cwd=folder)
    assert verified.returncode == 1, verified.stdout + verified.stderr
    note = verified.stdout.splitlines()[-1]
    assert note.startswith(f"note: the log was made with mjcf {mjcf} sha256:") and f"(here {mjcf} sha256:" in note
    assert "robot_file" not in note


def test_a_changed_mass_in_the_mjcf_is_the_planners_too(user_folder, tmp_path):
    """The hopper's masses live in its MJCF alone: an edited mass moves the planner's
    M(q) with the plant's, and check-robot still agrees."""
    folder = tmp_path / "changed"
    folder.mkdir()
    (folder / "heavy_hopper.py").write_text(USER_ROBOT)
    mjcf = (user_folder / "heavy_hopper.xml").read_text()
    changed = mjcf.replace('mass="0.3"', 'mass="0.35"')  # the thigh
    assert changed != mjcf
    (folder / "heavy_hopper.xml").write_text(changed)
    result = ciddp("check-robot", str(folder / "heavy_hopper.py"), cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert re.search(r"mass matrix M\(q\) +worst .* ok", result.stdout), result.stdout
    before, after = robots.load(str(user_folder / "heavy_hopper.py")), robots.load(str(folder / "heavy_hopper.py"))
    assert after.total_mass - before.total_mass == pytest.approx(0.05, abs=1e-12)
    standing = np.asarray(before.standing[:before.nq])
    assert after.model().mass_matrix(standing)[1, 1] - before.model().mass_matrix(standing)[1, 1] == \
        pytest.approx(0.05, abs=1e-12)


def test_the_hoppers_nominal_control_carries_its_mjcf_base_and_thigh():
    hopper = robots.load("hopper")
    masses = {b.name: b.mass for b in hopper.tree.bodies}
    assert hopper.nominal_control[1] == pytest.approx((masses["base"] + masses["thigh"]) * hopper.gravity, abs=1e-12)


def check_with_edited_mjcf(robot, folder: Path, old: str, new: str, samples: int = 5) -> dict:
    """check-robot's items ({name: Item}) for the robot against a copy of its MJCF with old replaced by new."""
    mjcf = robot.mjcf_path.read_text()
    assert mjcf.count(old) == 1
    path = folder / robot.mjcf_path.name
    path.write_text(mjcf.replace(old, new))
    return {i.name: i for i in check_robot(robot, mjcf=path, samples=samples)}


def test_a_moved_site_fails_check_robot_naming_the_point(tmp_path):
    items = check_with_edited_mjcf(robots.load("hopper"), tmp_path, '<site name="foot" pos="0 0 0"',
                                   '<site name="foot" pos="0 0 0.001"', samples=20)
    assert not items["sites of named points"].ok and items["sites of named points"].where == "point 'foot'"
    assert items["mass matrix M(q)"].ok


def test_a_contact_without_its_site_fails_check_robot_rather_than_going_unchecked(tmp_path):
    items = check_with_edited_mjcf(robots.load("hopper"), tmp_path, '<site name="foot" pos="0 0 0"',
                                   '<site name="toe" pos="0 0 0"')
    jacobians = items["contact Jacobians"]
    assert not jacobians.ok and jacobians.where == "contact 'foot' (the MJCF has no site 'foot')"


def test_a_foot_friction_other_than_the_robot_files_fails_check_robot(tmp_path):
    hopper = robots.load("hopper")
    foot = next(line.strip() for line in hopper.mjcf_path.read_text().splitlines()
                if line.strip().startswith("<geom") and 'friction="0.8' in line)
    items = check_with_edited_mjcf(hopper, tmp_path, foot, foot.replace('friction="0.8', 'friction="0.5'))
    friction = items["contact 'foot' friction"]
    assert not friction.ok and abs(friction.worst - 0.3) < 1e-12 and "geom" in friction.where
    assert items["mass matrix M(q)"].ok


FRONT_FOOT = '<geom name="front_foot" class="contact" type="sphere" pos="0 0 -0.2" size="0.02"'

# (an edit of the quadruped's MJCF that puts the plant's contact elsewhere than the planner's, the item, its error)
MISPLACED_CONTACTS = [
    (FRONT_FOOT, FRONT_FOOT.replace('size="0.02"', 'size="0.05"'), "contact 'front' point at its geom's lowest point",
     0.03),
    (FRONT_FOOT, FRONT_FOOT.replace('pos="0 0 -0.2"', 'pos="0 0 -0.19"'), "contact 'front' point at its geom's lowest point",
     0.01 * math.cos(0.7 - 1.4)),  # 1 cm up the shank, which stands at hip + knee = -0.7 rad
    (FRONT_FOOT, FRONT_FOOT + ' contype="0"', "contact 'front' geom meets the ground", math.inf),
]


@pytest.mark.parametrize("old, new, item, error", MISPLACED_CONTACTS, ids=["radius", "moved", "cannot collide"])
def test_a_contact_geom_elsewhere_than_the_contact_point_fails_check_robot(old, new, item, error, tmp_path):
    """A geom that is not where the planner's contact point is (another radius, moved) or that cannot
    touch the floor ran with exit 0 and wrong numbers (a sunken start, no contact force at all)."""
    items = check_with_edited_mjcf(robots.load("quadruped"), tmp_path, old, new)
    assert not items[item].ok and items[item].worst == pytest.approx(error, rel=1e-9)
    assert "geom 'front_foot'" in items[item].where
    other = "contact 'hind' point at its geom's lowest point"
    assert items[other].ok and items["contact 'hind' geom meets the ground"].ok


def test_a_joint_the_robot_file_lacks_is_named(tmp_path):
    from ciddp.controller.plant import PlantError
    floor = '<geom name="floor" class="contact" type="plane" size="0 0 0.05" material="grid"/>'
    extra = floor + ('<body name="flag" pos="1 0 1"><joint name="ankle" type="hinge" axis="0 1 0"/>'
                     '<inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/></body>')
    with pytest.raises(PlantError, match=r"the model has nq = 5, with joints the robot file lacks: \['ankle'\]"):
        check_with_edited_mjcf(robots.load("hopper"), tmp_path, floor, extra)


def test_an_actuators_gear_is_named_in_its_limits_mismatch(tmp_path):
    items = check_with_edited_mjcf(robots.load("hopper"), tmp_path, '<motor name="tau" joint="theta" ctrlrange="-10 10"/>',
                                   '<motor name="tau" joint="theta" ctrlrange="-10 10" gear="2"/>')
    limit = items["actuator 'tau' limit"]
    assert not limit.ok and limit.worst == 10.0
    assert limit.where == "actuator 'tau' (ctrlrange [-10.0, 10.0] x gear 2 x gain 1 = [-20, 20])"


def test_a_contact_naming_a_geom_that_is_not_the_foot_fails_check_robot(tmp_path):
    quadruped = robots.load("quadruped")
    on_the_shank = dataclasses.replace(quadruped, contacts=(dataclasses.replace(quadruped.contacts[0],
                                                                                geom="front_shank"),
                                                            quadruped.contacts[1]))
    items = {i.name: i for i in check_robot(on_the_shank, samples=5)}
    item = items["contact 'front' geom meets the ground"]  # a visual geom: it collides with nothing
    assert not item.ok and item.worst == math.inf and "contype / conaffinity" in item.where


def test_a_body_the_robot_file_does_not_know_of_fails_the_total_mass(tmp_path):
    hopper = robots.load("hopper")
    extra = '<body name="payload" pos="0 0 0.5"><inertial pos="0 0 0" mass="0.25" diaginertia="1e-4 1e-4 1e-4"/></body>'
    items = check_with_edited_mjcf(hopper, tmp_path, "</worldbody>", extra + "</worldbody>")
    assert not items["total mass"].ok and abs(items["total mass"].worst - 0.25) < 1e-12


def test_robots_lists_dimensions_contacts_files_and_scenarios():
    result = ciddp("robots", "--json", cwd=REPO)
    assert result.returncode == 0, result.stderr
    rows = {r["name"]: r for r in json.loads(result.stdout)}
    assert rows["hopper"]["nq"] == 4 and rows["hopper"]["nu"] == 2 and rows["hopper"]["contacts"] == ["foot"]
    assert "hop_in_place_perturbed" in rows["hopper"]["scenarios"]  # found through `extends`
    assert rows["cartpole"]["contacts"] == [] and rows["cartpole"]["mjcf"].endswith("mjcf/cartpole.xml")


@pytest.mark.parametrize("name", robots.names())
def test_points_along_a_trajectory_are_the_robot_files_points(name):
    """The buffer-bound, chunked evaluation against the robot file's formulas evaluated
    numerically, state by state."""
    import casadi as ca
    import numpy as np

    robot = robots.load(name)
    Q = np.random.default_rng(0).uniform(-0.5, 0.5, (150, robot.nq))   # not a multiple of the chunk
    got = robot.points_along(Q)
    assert tuple(got) == robot.point_names
    for t in (0, 63, 64, 149):
        for point, value in robot.points(ca.DM(Q[t])).items():
            assert np.allclose(got[point][t], np.asarray(value).ravel(), rtol=0, atol=1e-12), (point, t)


@pytest.mark.parametrize("path", GENERIC_CODE, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_generic_code_never_names_a_robot(path):
    text = path.read_text()
    for name in robots.names():
        assert not re.search(rf"[\"']{name}[\"']", text), f"{path.name} names the robot {name!r}"


# A NaN planted in a copy of the hopper's MJCF: (the attribute, with its NaN, the item it spoils, the number named)
NAN_IN_MJCF = [
    ('<inertial pos="0 0 -0.10" mass="0.3"', '<inertial pos="0 0 nan" mass="0.3"', "mass matrix M(q)",
     "body 'thigh' inertial pos [0.0, 0.0, nan]"),
    ('<motor name="f" joint="r" ctrlrange="-80 80"', '<motor name="f" joint="r" ctrlrange="nan 80"',
     "actuator 'f' limit", "actuator 'f' ctrlrange [nan, 80.0]"),
]


@pytest.mark.parametrize("old, new, spoiled, named", NAN_IN_MJCF, ids=["inertial pos", "ctrlrange"])
def test_a_nan_in_the_mjcf_is_a_mismatch_naming_the_number(old, new, spoiled, named, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning about the NaN into MUJOCO_LOG.TXT here
    items = check_with_edited_mjcf(robots.load("hopper"), tmp_path, old, new)
    first = next(iter(items.values()))
    assert first.name == "MJCF numbers (no NaN)" and not first.ok and first.where == named
    assert math.isnan(items[spoiled].worst) and not items[spoiled].ok


def test_check_robot_given_an_mjcf_with_a_nan_exits_1_naming_it(tmp_path):
    old, new, _, named = NAN_IN_MJCF[0]
    mjcf = (REPO / "mjcf" / "hopper.xml").read_text()
    (tmp_path / "hopper.xml").write_text(mjcf.replace(old, new))
    result = ciddp("check-robot", "hopper", "--mjcf", "hopper.xml", "--samples", "3", cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert re.search(r"mass matrix M\(q\) +worst +nan +MISMATCH", result.stdout), result.stdout
    assert result.stdout.strip().splitlines()[-1] == f"first mismatch: MJCF numbers (no NaN) at {named} (error nan)"


# Robot files in a registry of their own: (file text, the error line's end)
HOPPER_FILE = (REPO / "planner" / "robots" / "hopper.py").read_text()
BROKEN_ROBOT_FILES = [
    ("import math\n\nROBOT = (\n", "(line 3): cannot load robot file: SyntaxError: '(' was never closed"),
    (HOPPER_FILE.replace('site="foot")', 'site="foot", mu=-1.0)'),
     f"(line {next(i for i, line in enumerate(HOPPER_FILE.splitlines()) if 'GroundContact(' in line) + 1}): "
     "cannot load robot file: ValueError: contact 'foot': mu must be >= 0, got -1.0"),
]


@pytest.fixture(params=BROKEN_ROBOT_FILES, ids=["syntax error", "negative friction"])
def registry(request, tmp_path, monkeypatch):
    """(registry folder, the broken file's error line): a copy of the hopper as `good_bot` and a `broken_bot`."""
    folder = tmp_path / "robots"
    folder.mkdir()
    mjcf = 'mjcf="../../mjcf/hopper.xml"'
    good = HOPPER_FILE.replace('name="hopper"', 'name="good_bot"').replace(mjcf, f'mjcf="{REPO / "mjcf" / "hopper.xml"}"')
    assert good.count("good_bot") == 1 and mjcf not in good
    (folder / "good_bot.py").write_text(good)
    text, message = request.param
    (folder / "broken_bot.py").write_text(text.replace(mjcf, f'mjcf="{REPO / "mjcf" / "hopper.xml"}"'))
    monkeypatch.setattr(robots, "PACKAGE_DIR", folder)
    monkeypatch.setattr(robots, "_loaded", {})
    yield folder, f"{folder / 'broken_bot.py'} {message}"
    sys.modules.pop("ciddp.planner.robots.good_bot", None)  # registered files are modules of the package
    vars(robots).pop("good_bot", None)


def test_a_broken_registered_robot_file_is_one_line_naming_file_and_line(registry):
    folder, message = registry
    assert robots.names() == ("broken_bot", "good_bot")
    for name_or_path in ("broken_bot", str(folder / "broken_bot.py")):
        with pytest.raises(robots.RobotError) as info:
            robots.load(name_or_path)
        assert str(info.value) == message
    assert robots.load("good_bot").name == "good_bot"
    assert sys.modules["ciddp.planner.robots.good_bot"].__file__ == str(folder / "good_bot.py")


def test_robots_lists_the_good_robots_and_names_each_broken_one(registry, capsys):
    from ciddp.controller.cli import main
    _, message = registry
    assert main(["robots"]) == 2
    out, err = capsys.readouterr()
    assert out.startswith("good_bot ") and "broken_bot" not in out
    assert err == f"ciddp: error: {message}\n"
    assert main(["robots", "--json"]) == 2
    out, err = capsys.readouterr()
    assert [row["name"] for row in json.loads(out)] == ["good_bot"] and err == f"ciddp: error: {message}\n"


def test_check_robot_of_a_broken_registered_robot_is_one_line_and_exit_2(registry, capsys):
    from ciddp.controller.cli import main
    folder, message = registry
    for name_or_path in ("broken_bot", str(folder / "broken_bot.py")):
        assert main(["check-robot", name_or_path]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err == f"ciddp: error: {message}\n"


# ----------------------------------------------------------------------------- what the planner does not model
HOPPER_FOOT = '<geom name="foot" class="contact"'
HOPPER_FLAGS = '<flag autoreset="disable"/>'
HOPPER_SHANK = '<geom name="shank" class="visual"'
HOPPER_R = '<joint name="r" type="slide"'
HOPPER_OPTION = 'solver="Newton"'

# (an edit of the hopper's MJCF that adds a force or constraint the planner lacks, the item that names it,
#  a part of its `where`): each printed "all 25 items agree" before these items
UNMODELLED = [
    (HOPPER_FLAGS, '<flag autoreset="disable" contact="disable"/>', "simulation flags", 'contact="disable"'),
    (HOPPER_FLAGS, '<flag autoreset="disable" constraint="disable"/>', "simulation flags", 'constraint="disable"'),
    (HOPPER_FLAGS, '<flag autoreset="disable" gravity="disable"/>', "simulation flags", 'gravity="disable"'),
    (HOPPER_FLAGS, '<flag autoreset="disable" limit="disable"/>', "simulation flags", 'limit="disable"'),
    (HOPPER_FLAGS, '<flag autoreset="disable" override="enable"/>', "simulation flags", 'override="enable"'),
    (HOPPER_FOOT, HOPPER_FOOT + ' condim="1"', "contact condim", "condim 1"),
    (HOPPER_FOOT, HOPPER_FOOT + ' condim="6"', "contact condim", "condim 6"),
    (HOPPER_FOOT, HOPPER_FOOT + ' margin="0.01"', "contact margin and gap", "margin 0.01, gap 0"),
    (HOPPER_FOOT, HOPPER_FOOT + ' margin="0.01" gap="0.01"', "contact margin and gap", "margin 0.01, gap 0.01"),
    (HOPPER_SHANK, '<geom name="shank" contype="1" conaffinity="1"', "collision pairs", "'floor' and 'shank' collide"),
    ("</actuator>", '</actuator><contact><pair geom1="foot" geom2="floor"/></contact>', "collision pairs", "<pair>"),
    ("</actuator>", '<position name="servo" joint="r" kp="100" ctrlrange="0.15 0.45"/></actuator>',
     "actuators (motors only)", "actuator 'servo' is not in the robot file"),
    ('<motor name="f" joint="r" ctrlrange="-80 80"/>', '<motor name="f" joint="r" ctrlrange="-80 80" forcerange="-50 50"/>',
     "actuators (motors only)", "forcerange [-50, 50] clips its limit [-80, 80]"),
    (HOPPER_R, HOPPER_R + ' actuatorfrcrange="-60 60"', "actuators (motors only)",
     "joint 'r' actuatorfrcrange [-60, 60] clips its limit [-80, 80]"),
    ('<body name="base" pos="0 0 0">', '<body name="base" pos="0 0 0" gravcomp="1">', "gravity compensation",
     "body 'base' gravcomp 1"),
    ("</actuator>", '</actuator><equality><joint joint1="theta"/></equality>', "equality constraints", "(joint)"),
    (HOPPER_R, HOPPER_R + ' damping="0.5"', "passive forces", "joint 'r' damping 0.5"),
    (HOPPER_R, HOPPER_R + ' frictionloss="0.5"', "passive forces", "joint 'r' frictionloss 0.5"),
    (HOPPER_R, HOPPER_R + ' stiffness="10" springref="0.3"', "passive forces", "joint 'r' stiffness 10"),
    ("</actuator>", '</actuator><tendon><fixed name="spring" damping="2"><joint joint="r" coef="1"/></fixed></tendon>',
     "passive forces", "tendon 'spring' damping 2"),
    (HOPPER_OPTION, HOPPER_OPTION + ' density="1.2"', "fluid forces", "density 1.2"),
    (HOPPER_OPTION, HOPPER_OPTION + ' viscosity="1e-5"', "fluid forces", "viscosity 1e-05"),
]


@pytest.mark.parametrize("old, new, item, where", UNMODELLED, ids=[f"{u[2]}: {u[3]}" for u in UNMODELLED])
def test_an_mjcf_feature_the_planner_does_not_model_is_a_named_mismatch_unless_allowed(old, new, item, where,
                                                                                       tmp_path, capsys):
    from ciddp.controller.cli import main
    mjcf = (REPO / "mjcf" / "hopper.xml").read_text()
    assert mjcf.count(old) == 1
    (tmp_path / "hopper.xml").write_text(mjcf.replace(old, new))
    command = ["check-robot", "hopper", "--mjcf", str(tmp_path / "hopper.xml"), "--samples", "3"]
    assert main(command) == 1
    out = capsys.readouterr().out
    assert re.search(rf"\n  {re.escape(item)} +worst +\S+ +MISMATCH +.*{re.escape(where)}", out), out
    assert main([*command, "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    failed = [i for i in report["items"] if not i["ok"]]
    assert item in [i["name"] for i in failed] and not report["ok"] and report["allowed"] == []
    # Meant (a perturbed plant): the named items pass, each said to be allowed.
    allow = [arg for i in failed for arg in ("--allow", i["name"])]
    assert main([*command, *allow]) == 0
    out = capsys.readouterr().out
    assert re.search(rf"\n  {re.escape(item)} +worst +\S+ +allowed +.*{re.escape(where)}", out), out
    assert "MISMATCH" not in out
    last = out.strip().splitlines()[-1]
    assert re.fullmatch(rf"\d+ of \d+ items agree to 1e-09; allowed \(--allow\): .*{re.escape(item)} at .*", last), last
    assert main([*command, *allow, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and item in report["allowed"] and report["first_mismatch"] is None


def test_allowing_one_item_leaves_the_others_mismatches(tmp_path, capsys):
    from ciddp.controller.cli import main
    mjcf = (REPO / "mjcf" / "hopper.xml").read_text()
    edited = mjcf.replace(HOPPER_R, HOPPER_R + ' damping="0.5"').replace(HOPPER_FOOT, HOPPER_FOOT + ' condim="1"')
    (tmp_path / "hopper.xml").write_text(edited)
    command = ["check-robot", "hopper", "--mjcf", str(tmp_path / "hopper.xml"), "--samples", "3"]
    assert main([*command, "--allow", "passive forces"]) == 1
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1].startswith("first mismatch: contact condim at contact 'foot'")
    assert re.search(r"\n  passive forces +worst +5.00e-01 +allowed", out), out


def test_an_allow_naming_no_item_is_one_line_and_exit_2(capsys):
    from ciddp.controller.cli import main
    assert main(["check-robot", "hopper", "--samples", "2", "--allow", "passive force"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("ciddp: error: --allow 'passive force': no such item (the items: ")
    assert err.count("\n") == 1 and "passive forces" in err


def test_the_shipped_robots_have_no_feature_the_planner_does_not_model():
    from ciddp.controller.check_robot import FEATURE_ITEMS
    for name in robots.names():
        items = {i.name: i for i in check_robot(robots.load(name), samples=2)}
        for item in FEATURE_ITEMS:
            assert items[item].ok and items[item].where == "-", (name, items[item])


# ----------------------------------------------------------------------------- a robot that is not a Python file
NOT_A_ROBOT_FILE = ": not a robot file (expected a robot .py file defining ROBOT, or a registered robot name: "


@pytest.mark.parametrize("how", ["check-robot", "scenario", "--set"])
def test_a_robot_path_that_is_not_a_python_file_is_one_line_and_exit_2(how, tmp_path, monkeypatch, capsys):
    """importlib has no loader for an .xml: it was an AttributeError on None ('loader') each way."""
    from ciddp.controller.cli import main
    monkeypatch.chdir(tmp_path)
    shutil.copy(REPO / "mjcf" / "hopper.xml", tmp_path / "myhop.xml")
    (tmp_path / "s.toml").write_text('extends = "hop_in_place"\nrobot = "./myhop.xml"\n')
    argv = {"check-robot": ["check-robot", "./myhop.xml"], "scenario": ["run", "s.toml", "--no-log"],
            "--set": ["run", "hop_in_place", "--set", 'robot="./myhop.xml"', "--no-log"]}[how]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith("ciddp: error: "), err
    assert "myhop.xml" + NOT_A_ROBOT_FILE in err and "hopper" in err.split(NOT_A_ROBOT_FILE)[1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["myhop.xml", "s.toml"]


def test_an_edited_robot_file_loads_again_in_the_same_process(user_folder, tmp_path, monkeypatch):
    import os
    monkeypatch.setattr(sys, "dont_write_bytecode", False)  # as a user's Python does: a .pyc could be cached
    shutil.copy(user_folder / "heavy_hopper.xml", tmp_path)  # loading the robot reads its MJCF
    path = tmp_path / "heavy_hopper.py"
    path.write_text(USER_ROBOT)
    os.utime(path, (1e9, 1e9))
    first = robots.load(str(path))
    assert first.fall_height == 0.14 and robots.load(str(path)) is first  # unchanged: loaded once
    # The same length and mtime: neither the path nor the bytecode cache's (mtime, size) tells them apart.
    path.write_text(USER_ROBOT.replace("fall_height=0.14", "fall_height=0.13"))
    os.utime(path, (1e9, 1e9))
    edited = robots.load(str(path))
    assert edited.fall_height == 0.13 and robots.load(str(path)) is edited
    assert not (tmp_path / "__pycache__").exists(), "loading wrote into the user's folder"


def test_an_edited_registered_robot_file_loads_again(registry):
    folder, _ = registry
    assert robots.load("good_bot").fall_height == 0.15
    path = folder / "good_bot.py"
    path.write_text(path.read_text().replace("fall_height=0.15", "fall_height=0.16"))
    assert robots.load("good_bot").fall_height == 0.16
    assert sys.modules["ciddp.planner.robots.good_bot"].ROBOT.fall_height == 0.16


# ----------------------------------------------------------------------------- the tolerance and the first mismatch
# (the edit, the item it fails, the bounds of its error). The hopper's dynamics come from its own MJCF, so
# against an edited copy (--mjcf) a mass shows in the total mass and a COM offset in c(q, qd).
@pytest.mark.parametrize("old, new, item, lo, hi", [
    ('<inertial pos="0 0 -0.10" mass="0.3"', '<inertial pos="0 0 -0.10" mass="0.3000001"', "total mass",
     0.99e-7, 1.001e-7),
    # gravity and the velocity terms on the thigh's COM: 0.3 kg times 1e-7 m times (g, speeds^2 of a few rad/s)
    ('<inertial pos="0 0 -0.10" mass="0.3"', '<inertial pos="0 0 -0.1000001" mass="0.3"', "bias c(q, qd)",
     1e-8, 1e-5),
    # 1e-7 along the leg: its x or z part, at most 1e-7, at least 1e-7 cos(0.8) (the hip's range)
    ('<site name="thigh_com" pos="0 0 -0.10"', '<site name="thigh_com" pos="0 0 -0.1000001"', "sites of named points",
     0.69e-7, 1.001e-7),
], ids=["mass", "com", "site"])
def test_a_mismatch_of_a_ten_millionth_is_a_mismatch(old, new, item, lo, hi, tmp_path, capsys):
    """The tolerance is 1e-9: every other mismatch test has a large error, so one loosened to 1e-6 passed them."""
    from ciddp.controller.cli import main
    items = check_with_edited_mjcf(robots.load("hopper"), tmp_path, old, new, samples=20)
    assert not items[item].ok and lo < items[item].worst < hi, items[item]
    assert main(["check-robot", "hopper", "--mjcf", str(tmp_path / "hopper.xml"), "--samples", "20", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["tolerance"] == 1e-9 and not report["ok"] and item in [i["name"] for i in report["items"] if not i["ok"]]


def test_the_first_mismatch_is_the_first_failed_item_not_the_last(tmp_path, capsys):
    from ciddp.controller.cli import main
    mjcf = (REPO / "mjcf" / "hopper.xml").read_text()
    foot = next(line.strip() for line in mjcf.splitlines() if line.strip().startswith("<geom") and 'friction="0.8' in line)
    edited = mjcf.replace(foot, foot.replace('friction="0.8', 'friction="0.5')).replace(HOPPER_R, HOPPER_R + ' damping="0.5"')
    (tmp_path / "hopper.xml").write_text(edited)
    command = ["check-robot", "hopper", "--mjcf", str(tmp_path / "hopper.xml"), "--samples", "3"]
    assert main([*command, "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert [i["name"] for i in report["items"] if not i["ok"]] == ["contact 'foot' friction", "passive forces"]
    assert report["first_mismatch"]["name"] == "contact 'foot' friction"
    assert report["first_mismatch"]["worst"] == pytest.approx(0.3)
    assert main(command) == 1
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("first mismatch: contact 'foot' friction at ")
