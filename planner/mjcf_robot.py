"""A 3-D robot from its MJCF: the robot file says only what the MJCF cannot.

``RobotFromMJCF(...)`` is what such a robot file assigns to ``ROBOT`` (see
``planner/robots/hopper3d.py``): the MJCF, which geoms touch the ground and with
what friction, the base body, the standing state (a keyframe's name, or numbers),
the nominal control (numbers, or ``"standing"``: the torques that hold the standing
state on its contacts, :func:`ciddp.planner.statics.standing_control`), the fall limits, the summary's pitch and roll joints and the
scenario defaults. Everything else is read from the compiled MJCF's kinematic tree
(``controller/mjcf_tree.py``: plain data) and built by :mod:`ciddp.planner.tree`:

- joints (names, world axes at qpos0, ranges, armature) and motors (limits =
  gear * ctrlrange, so that u is the joint's generalised force, as the plant maps it);
- M(q) by CRBA, c(q, qd) by RNEA (with damping and springs);
- named points: every site, the lowest point of each contact sphere (named
  ``<contact>_contact``) and, for the drawing, the ends of capsule geoms and the
  centres of box geoms (``<geom>_from``, ``<geom>_to``, ``<geom>``), all (x, y, z);
- per contact three Jacobian rows (normal +z, tangential +x, +y) of the material
  point at the sphere's lowest point (rolling with its body), or of a site (a point foot).

The planner never imports MuJoCo: the tree is read by whoever loads the robot file,
through the reader the controller registers (:func:`set_mjcf_reader`); without one,
loading such a robot is one error line saying so.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ciddp.planner.robot import Actuator, Contact, Drawing, Goal, Joint, Robot
from ciddp.planner.statics import standing_control
from ciddp.planner.tree import RigidBodyTree, quat_to_matrix

_reader = None  # path -> tree (plain data); set by ciddp.controller (MuJoCo compiles the MJCF)


def set_mjcf_reader(reader) -> None:
    """Register the function that compiles an MJCF into plain tree data (controller.mjcf_tree.read_tree)."""
    global _reader
    _reader = reader


class MJCFRobotError(ValueError):
    """A robot file and its MJCF that do not fit together: one line naming what."""


@dataclass(frozen=True)
class GroundContact:
    """A 3-D point contact by MJCF geom: a sphere touching at its lowest point, or (``site`` given) a
    point foot at that site. ``mu``: the planner's box half-width (None: the geom's own friction)."""

    name: str
    geom: str
    mu: float | None = None
    site: str | None = None


@dataclass(frozen=True)
class RobotFromMJCF:
    """What a 3-D robot file says; ``located(file)`` (the registry calls it) reads the MJCF and gives the Robot."""

    name: str
    mjcf: str                                  # relative to the robot file
    base_body: str
    contacts: tuple[GroundContact, ...]
    nominal_control: tuple[float, ...] | str   # u, or "standing": the torques that hold it (planner.statics)
    standing: str | tuple[float, ...] = "stand"  # a keyframe's name (its qpos, qvel) or the state x
    base_point: str | None = None              # default: the site named as the base body
    pitch: str | None = None
    roll: str | None = None
    yaw: str | None = None
    fall_height: float = 0.15
    fall_pitch: float = 1.0
    goals: tuple[Goal, ...] = ()
    drawing: Drawing | None = None             # default: derived from the geoms
    camera_height: float = 0.4
    camera_distance: float = 1.5
    scenario_defaults: dict = field(default_factory=dict)
    params: object = None

    def located(self, file: Path) -> Robot:
        path = (Path(file).parent / self.mjcf).resolve()
        if _reader is None:
            raise MJCFRobotError(f"robot {self.name!r}: a robot from an MJCF needs ciddp.controller to read "
                                 f"{path} (MuJoCo compiles it); import ciddp.controller first")
        if not path.is_file():
            raise MJCFRobotError(f"{path}: MJCF file not found (robot {self.name!r})")
        try:
            tree = _reader(path)
        except ValueError as exc:  # UnsupportedMJCF, or MuJoCo's own compile error
            raise MJCFRobotError(f"{path}: {' '.join(str(exc).split())}") from None
        return build_robot(self, tree, file, path)


def build_robot(spec: RobotFromMJCF, tree, file: Path | None = None, path: Path | None = None) -> Robot:
    """The Robot of a spec on a tree (plain data shaped like controller.mjcf_tree.Tree)."""
    where = path or spec.mjcf

    def fail(message):
        raise MJCFRobotError(f"{where}: {message} (robot {spec.name!r})")

    names = {what: [x.name for x in getattr(tree, what)] for what in ("bodies", "geoms", "sites")}
    if spec.base_body not in names["bodies"]:
        fail(f"no body named {spec.base_body!r} (the base_body)")
    contacts = []
    for c in spec.contacts:
        if c.geom not in names["geoms"]:
            fail(f"contact {c.name!r}: no geom named {c.geom!r}")
        geom = tree.geom(c.geom)
        if c.site is not None:
            if c.site not in names["sites"]:
                fail(f"contact {c.name!r}: no site named {c.site!r}")
        elif geom.kind != "sphere":
            fail(f"contact {c.name!r}: geom {c.geom!r} is a {geom.kind}; a contact is a sphere geom "
                 f"or a point site (GroundContact(site=...))")
        radius = 0.0 if c.site is not None else float(geom.size[0])
        contacts.append(Contact(name=c.name, point=f"{c.name}_contact", geom=c.geom,
                                mu=float(geom.friction if c.mu is None else c.mu),
                                site=c.site, radius=radius))
    if isinstance(spec.standing, str):
        keys = {k[0]: k for k in getattr(tree, "keyframes", ())}
        if spec.standing not in keys:
            fail(f"no keyframe named {spec.standing!r} (the standing state; keyframes: {', '.join(keys) or 'none'})")
        _, qpos, qvel = keys[spec.standing]
        standing = tuple(qpos) + tuple(qvel)
    else:
        standing = tuple(float(v) for v in spec.standing)
    joints = _joints(tree)
    actuators = []
    for a in tree.actuators:
        lo, hi = sorted((a.gear * a.lower, a.gear * a.upper))
        if not a.limited:
            fail(f"actuator {a.name!r}: needs a ctrlrange (the planner's control limits)")
        actuators.append(Actuator(a.name, tree.joints[a.joint].name, (lo, hi)))
    base_point = spec.base_point or spec.base_body
    drawing = spec.drawing or _drawing(tree, base_point, spec)
    held = spec.nominal_control == "standing"
    robot = Robot(
        name=spec.name, joints=joints, actuators=tuple(actuators),
        points=lambda q: tree_points(tree, contacts, q), angles=lambda q: {},
        bodies=(), contacts=tuple(contacts), mjcf=str(Path(spec.mjcf)), base_body=spec.base_body,
        base_point=base_point, standing=standing,
        nominal_control=(0.0,) * len(actuators) if held else tuple(spec.nominal_control),
        drawing=drawing, gravity=float(-tree.gravity[2]), pitch=spec.pitch, roll=spec.roll, yaw=spec.yaw,
        fall_height=spec.fall_height, fall_pitch=spec.fall_pitch, goals=spec.goals,
        scenario_defaults=dict(spec.scenario_defaults), params=spec.params, file=file, tree=tree)
    if not held:
        return robot
    try:
        return dataclasses.replace(robot, nominal_control=tuple(float(v) for v in standing_control(robot)))
    except ValueError as exc:
        fail(str(exc))


def _joints(tree) -> tuple[Joint, ...]:
    """The planner's joints: the tree's, with each one's world axis at qpos0 (the plant's sign map)."""
    model = RigidBodyTree(tree)
    q0 = np.array([j.ref for j in tree.joints])
    joints = []
    for j in tree.joints:
        if j.kind == "hinge":
            column = ca.Function("w", [model.q], [model.angular_jacobian(j.body)[:, j.index]])
        else:
            column = ca.Function("v", [model.q], [model.point_jacobian(j.body, (0, 0, 0))[:, j.index]])
        axis = np.asarray(column(q0)).ravel()
        joints.append(Joint(j.name, tuple(float(a) for a in axis), j.lower, j.upper, angle=j.kind == "hinge",
                            armature=j.armature))
    return tuple(joints)


def _geom_points(tree):
    """Drawing points from the geoms: (name, body, local position): capsule ends and box centres."""
    out = []
    for g in tree.geoms:
        if g.body < 0:
            continue
        if g.kind in ("capsule", "cylinder"):  # along its frame's z, half length size[1]
            axis = quat_to_matrix(getattr(g, "quat", (1.0, 0.0, 0.0, 0.0)))[:, 2] * g.size[1]
            out.append((f"{g.name}_from", g.body, tuple(np.asarray(g.pos) + axis)))
            out.append((f"{g.name}_to", g.body, tuple(np.asarray(g.pos) - axis)))
        elif g.kind == "box":
            out.append((g.name, g.body, g.pos))
    return out


def tree_points(tree, contacts, q) -> dict:
    """Every named point (x, y, z) as SX of q: sites, the contacts' lowest points, the geoms' drawing points
    (numbers, DM, for a numeric q)."""
    if not isinstance(q, ca.SX):
        q_sym = ca.SX.sym("q", len(tree.joints))
        points = tree_points(tree, contacts, q_sym)
        values = ca.Function("points", [q_sym], list(points.values()))(ca.DM(q))
        return dict(zip(points, values if isinstance(values, (list, tuple)) else [values]))
    model = RigidBodyTree(tree, q)
    points = {s.name: model.site_position(s.name) for s in tree.sites}
    for c in contacts:
        points[c.point] = contact_point(model, tree, c)
    for name, body, local in _geom_points(tree):
        points.setdefault(name, model.point(body, local))
    return points


def contact_point(model: RigidBodyTree, tree, contact: Contact) -> ca.SX:
    """A contact's point in the world: its site, or its sphere's lowest point (centre - radius z)."""
    if contact.site is not None:
        return model.site_position(contact.site)
    geom = tree.geom(contact.geom)
    return model.point(geom.body, geom.pos) - ca.SX(np.array([0.0, 0.0, contact.radius]))


def contact_rows(model: RigidBodyTree, tree, contact: Contact) -> ca.SX:
    """(3, nq): the normal (+z), x and y rows of the velocity of the body's material point at the contact."""
    if contact.site is not None:
        J = model.site_jacobian(contact.site)
    else:
        geom = tree.geom(contact.geom)
        J = model.material_point_jacobian(geom.body, geom.pos, (0.0, 0.0, -contact.radius))
    return ca.vertcat(J[2, :], J[0, :], J[1, :])


_planar_trees: dict[tuple[str, int, int], object] = {}  # (path, mtime_ns, size) -> tree


def read_planar_tree(path: Path, robot_name: str):
    """A planar robot's MJCF as plain tree data (dynamics_from_mjcf), read once per file content."""
    path = Path(path)
    if _reader is None:
        raise MJCFRobotError(f"robot {robot_name!r}: its dynamics come from {path}, which ciddp.controller "
                             f"reads (MuJoCo compiles it); import ciddp.controller first")
    if not path.is_file():
        raise MJCFRobotError(f"{path}: MJCF file not found (robot {robot_name!r})")
    stat = path.stat()
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    if key not in _planar_trees:
        try:
            _planar_trees[key] = _reader(path)
        except ValueError as exc:
            raise MJCFRobotError(f"{path}: {' '.join(str(exc).split())}") from None
    return _planar_trees[key]


def _planar_map(robot: Robot, tree) -> list[tuple[int, float]]:
    """Per planner coordinate: (the tree joint of the same name, the sign of +q along its qpos)."""
    names = [j.name for j in tree.joints]
    if sorted(names) != sorted(robot.joint_names):
        raise MJCFRobotError(f"{robot.mjcf_path}: joints {names} are not the robot's {list(robot.joint_names)} "
                             f"(robot {robot.name!r}: its dynamics come from the MJCF)")
    axes = {j.name: np.asarray(j.axis) for j in _joints(tree)}
    out = []
    for joint in robot.joints:
        s = float(np.dot(axes[joint.name], joint.axis))
        if abs(abs(s) - 1.0) > 1e-9:
            raise MJCFRobotError(f"{robot.mjcf_path}: joint {joint.name!r} moves along {axes[joint.name].tolist()} "
                                 f"at qpos0, not +-{list(joint.axis)} (robot {robot.name!r})")
        out.append((names.index(joint.name), 1.0 if s > 0 else -1.0))
    return out


def planar_tree_coordinates(robot: Robot, tree, q: ca.SX) -> ca.SX:
    """The tree's qpos as SX of the planner's q (the plant's sign map: qpos_k = sign_i q_i)."""
    qm = [None] * len(tree.joints)
    for i, (k, s) in enumerate(_planar_map(robot, tree)):
        qm[k] = s * q[i]
    return ca.vertcat(*qm)


def planar_tree_dynamics(robot: Robot, tree, q: ca.SX, qd: ca.SX) -> tuple[ca.SX, ca.SX]:
    """M(q), c(q, qd) of a planar robot in its own coordinates from its MJCF's tree: CRBA and RNEA
    (planner.tree) in the tree's, M_ij = s_i s_j M_tree[k_i, k_j], c_i = s_i c_tree[k_i]."""
    index = _planar_map(robot, tree)
    model = RigidBodyTree(tree, planar_tree_coordinates(robot, tree, q), planar_tree_coordinates(robot, tree, qd))
    M_tree, c_tree = model.mass_matrix(), model.bias()
    n = len(index)
    M = ca.SX.zeros(n, n)
    c = ca.SX.zeros(n)
    for i, (k, s) in enumerate(index):
        c[i] = s * c_tree[k]
        for j, (l, t) in enumerate(index):
            M[i, j] = s * t * M_tree[k, l]
    return M, c


def tree_with_mass_scale(tree, body_name: str, scale: float):
    """The tree with one body's mass and inertia scaled."""
    bodies = tuple(dataclasses.replace(b, mass=b.mass * scale,
                                       inertia=tuple(tuple(v * scale for v in row) for row in b.inertia))
                   if b.name == body_name else b for b in tree.bodies)
    return dataclasses.replace(tree, bodies=bodies)


def potential_energy(tree, q) -> ca.SX:
    """-sum m g . p_com (J) as SX of q."""
    model = RigidBodyTree(tree, q)
    g = ca.SX(np.asarray(tree.gravity, dtype=float))
    return -sum(b.mass * ca.dot(g, model.point(i, b.com)) for i, b in enumerate(tree.bodies))


def _drawing(tree, base_point: str, spec: RobotFromMJCF) -> Drawing:
    """Links along the capsules (each from end to end), boxes at the box geoms (their half sizes)."""
    links, boxes = [], []
    for name, _, _ in _geom_points(tree):
        if name.endswith("_from"):
            links.append((name, name[:-5] + "_to"))
    for g in tree.geoms:
        if g.body >= 0 and g.kind == "box":
            boxes.append((g.name, tuple(float(v) for v in g.size)))
    if not links:  # at least the base to each contact
        links = [(base_point, f"{c.name}_contact") for c in spec.contacts]
    return Drawing(links=tuple(links), boxes=tuple(boxes), reference_point=base_point,
                   camera_height=spec.camera_height, camera_distance=spec.camera_distance)

