"""A robot from its MJCF: the robot file says only what the MJCF cannot.

``RobotFromMJCF(...)`` is what a robot file assigns to ``ROBOT`` (see
``planner/robots/hopper.py`` for a planar robot, ``planner/robots/hopper3d.py`` for a
3-D one): the MJCF, which geoms touch the ground and with what friction, the base
body, the standing state (a keyframe's name, or numbers), the nominal control
(numbers, or ``"standing"``: the torques that hold the standing state on its
contacts, :func:`ciddp.planner.statics.standing_control`), the fall limits, the
summary's pitch and roll joints, the drawing and the scenario defaults, and ``dim``:
3 for a robot moving in space, 2 for a planar one (every hinge about +-y and every
slide in x-z at qpos0: it moves in the x-z plane). Everything else is read from the
compiled MJCF's kinematic tree (``controller/mjcf_tree.py``: plain data) and built by
:mod:`ciddp.planner.tree`:

- joints (names, world axes at qpos0, ranges, armature) and motors (limits =
  gear * ctrlrange, so that u is the joint's generalised force, as the plant maps it);
  the planner's q is the MJCF's qpos;
- M(q) by CRBA, c(q, qd) by RNEA (with damping and springs);
- named points: every site and the lowest point of each contact sphere (named
  ``<contact>_contact``), and for a drawing derived from the geoms the ends of
  capsule geoms and the centres of box geoms (``<geom>_from``, ``<geom>_to``,
  ``<geom>``): (x, y, z), or (x, z) for a planar robot;
- per contact the Jacobian rows (normal +z, tangential +x, and +y in 3-D) of the
  material point at the sphere's lowest point (rolling with its body), of the sphere's
  centre (``rolling=False``: the lowest point slides with it), or of a site (a point foot).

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
    """A point contact by MJCF geom: a sphere touching at its lowest point, or (``site`` given) a
    point foot at that site. ``mu``: the planner's friction (3-D: its box's half-width; None: the
    geom's own friction). ``rolling``: friction acts on the sphere's material point at the contact,
    which rolls with its body; False: on a point that slides with the sphere's centre (no rolling
    term, docs/design.md (C0))."""

    name: str
    geom: str
    mu: float | None = None
    site: str | None = None
    rolling: bool = True

    def __post_init__(self):
        if self.mu is not None and not self.mu >= 0:
            raise ValueError(f"contact {self.name!r}: mu must be >= 0, got {self.mu}")


@dataclass(frozen=True)
class RobotFromMJCF:
    """What a robot file says; ``located(file)`` (the registry calls it) reads the MJCF and gives the Robot."""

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
    dim: int = 3                               # 3: in space; 2: planar, in the x-z plane

    def __post_init__(self):
        if self.dim not in (2, 3):
            raise ValueError(f"robot {self.name!r}: dim must be 2 (planar, in x-z) or 3, got {self.dim!r}")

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
        try:
            return build_robot(self, tree, file, path)
        except MJCFRobotError:
            raise
        except ValueError as exc:  # the Robot's own data check: a field of the robot file
            raise MJCFRobotError(f"{file}: {exc}") from None


def build_robot(spec: RobotFromMJCF, tree, file: Path | None = None, path: Path | None = None) -> Robot:
    """The Robot of a spec on a tree (plain data shaped like controller.mjcf_tree.Tree)."""
    where = path or spec.mjcf

    def fail(message):
        raise MJCFRobotError(f"{where}: {message} (robot {spec.name!r})")

    if spec.base_body not in [b.name for b in tree.bodies]:
        fail(f"no body named {spec.base_body!r} (the base_body)")
    joints = _joints(tree)
    if spec.dim == 2:
        _check_planar(joints, fail)
    contacts = tuple(_contact(c, tree, fail) for c in spec.contacts)
    actuators = _actuators(tree, fail)
    base_point = spec.base_point or spec.base_body
    drawing = spec.drawing or _drawing(tree, base_point, spec, contacts)
    points = _point_function(tree, contacts, spec.dim, geom_points=spec.drawing is None)
    _check_named_points(spec, points(ca.SX.sym("q", len(joints))), drawing, base_point, fail)
    held = spec.nominal_control == "standing"
    robot = Robot(
        name=spec.name, joints=joints, actuators=actuators, points=points,
        contacts=contacts, mjcf=str(Path(spec.mjcf)), base_body=spec.base_body,
        base_point=base_point, standing=_standing(spec, tree, fail),
        nominal_control=(0.0,) * len(actuators) if held else tuple(spec.nominal_control),
        drawing=drawing, tree=tree, dim=spec.dim, gravity=float(-tree.gravity[2]), pitch=spec.pitch,
        roll=spec.roll, yaw=spec.yaw, fall_height=spec.fall_height, fall_pitch=spec.fall_pitch, goals=spec.goals,
        scenario_defaults=dict(spec.scenario_defaults), file=file)
    if not held:
        return robot
    try:
        return dataclasses.replace(robot, nominal_control=tuple(float(v) for v in standing_control(robot)))
    except ValueError as exc:
        fail(str(exc))


def _contact(c: GroundContact, tree, fail) -> Contact:
    """The planner's contact of a GroundContact: its geom, point, friction and sphere radius."""
    if c.geom not in [g.name for g in tree.geoms]:
        fail(f"contact {c.name!r}: no geom named {c.geom!r}")
    geom = tree.geom(c.geom)
    if c.site is not None:
        if c.site not in [s.name for s in tree.sites]:
            fail(f"contact {c.name!r}: no site named {c.site!r}")
    elif geom.kind != "sphere":
        fail(f"contact {c.name!r}: geom {c.geom!r} is a {geom.kind}; a contact is a sphere geom "
             f"or a point site (GroundContact(site=...))")
    radius = 0.0 if c.site is not None else float(geom.size[0])
    return Contact(name=c.name, point=c.site or f"{c.name}_contact", geom=c.geom,
                   mu=float(geom.friction if c.mu is None else c.mu), site=c.site, radius=radius,
                   rolling=c.rolling)


def _actuators(tree, fail) -> tuple[Actuator, ...]:
    actuators = []
    for a in tree.actuators:
        if not a.limited:
            fail(f"actuator {a.name!r}: needs a ctrlrange (the planner's control limits)")
        lo, hi = sorted((a.gear * a.lower, a.gear * a.upper))
        actuators.append(Actuator(a.name, tree.joints[a.joint].name, (lo, hi)))
    return tuple(actuators)


def _standing(spec: RobotFromMJCF, tree, fail) -> tuple[float, ...]:
    """The standing state x: a keyframe's qpos and qvel, or the spec's numbers."""
    if not isinstance(spec.standing, str):
        return tuple(float(v) for v in spec.standing)
    keys = {k[0]: k for k in getattr(tree, "keyframes", ())}
    if spec.standing not in keys:
        fail(f"no keyframe named {spec.standing!r} (the standing state; keyframes: {', '.join(keys) or 'none'})")
    _, qpos, qvel = keys[spec.standing]
    return tuple(qpos) + tuple(qvel)


def _check_named_points(spec: RobotFromMJCF, points: dict, drawing: Drawing, base_point: str, fail) -> None:
    """Every point the spec names is one of the MJCF's (a site, a contact point, a geom's drawing point)."""
    named = [("base_point", base_point)] + [("drawing point", p) for link in drawing.links for p in link]
    named += [("drawing box", p) for p, _ in drawing.boxes] + [("drawing reference_point", drawing.reference_point)]
    for what, name in named:
        if name not in points:
            fail(f"{what} {name!r}: the MJCF has no site named {name!r}")


def _check_planar(joints: tuple[Joint, ...], fail) -> None:
    """A planar robot moves in x-z: each hinge turns about +-y, each slide moves in x-z (at qpos0, hence always)."""
    for j in joints:
        axis = np.asarray(j.axis)
        planar = abs(abs(axis[1]) - 1) < 1e-9 if j.angle else abs(axis[1]) < 1e-9
        if not planar:
            kind = "hinge turns about +-y" if j.angle else "slide moves in x-z"
            fail(f"joint {j.name!r}: its world axis at qpos0 is {np.round(axis, 6).tolist()}, but a planar "
                 f"robot's (dim = 2) {kind}")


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


def _point_function(tree, contacts, dim: int, geom_points: bool):
    """q (SX) -> every named point: the tree's points in space, or their (x, z) for a planar robot."""
    def symbolic(q):
        named = tree_points(tree, contacts, q, geom_points)
        return named if dim == 3 else {name: ca.vertcat(p[0], p[2]) for name, p in named.items()}

    def points(q):
        if isinstance(q, ca.SX):
            return symbolic(q)
        q_sym = ca.SX.sym("q", len(tree.joints))  # numbers in, numbers (DM) out
        named = symbolic(q_sym)
        values = ca.Function("points", [q_sym], list(named.values()))(ca.DM(q))
        return dict(zip(named, values if isinstance(values, (list, tuple)) else [values]))
    return points


def tree_points(tree, contacts, q: ca.SX, geom_points: bool = True) -> dict:
    """Every named point (x, y, z) as SX of q: sites, the contacts' lowest points and (geom_points) the geoms'
    drawing points."""
    model = RigidBodyTree(tree, q)
    points = {s.name: model.site_position(s.name) for s in tree.sites}
    for c in contacts:
        points[c.point] = contact_point(model, tree, c)
    for name, body, local in _geom_points(tree) if geom_points else ():
        points.setdefault(name, model.point(body, local))
    return points


def contact_point(model: RigidBodyTree, tree, contact: Contact) -> ca.SX:
    """A contact's point in the world: its site, or its sphere's lowest point (centre - radius z)."""
    if contact.site is not None:
        return model.site_position(contact.site)
    geom = tree.geom(contact.geom)
    return model.point(geom.body, geom.pos) - ca.SX(np.array([0.0, 0.0, contact.radius]))


def contact_rows(model: RigidBodyTree, tree, contact: Contact) -> ca.SX:
    """(3, nq): the normal (+z), x and y rows of the velocity of the point friction acts on: a site, the
    body's material point at a sphere's lowest point, or (not rolling) the sphere's centre."""
    if contact.site is not None:
        J = model.site_jacobian(contact.site)
    else:
        geom = tree.geom(contact.geom)
        J = (model.material_point_jacobian(geom.body, geom.pos, (0.0, 0.0, -contact.radius)) if contact.rolling
             else model.point_jacobian(geom.body, geom.pos))
    return ca.vertcat(J[2, :], J[0, :], J[1, :])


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


def _drawing(tree, base_point: str, spec: RobotFromMJCF, contacts) -> Drawing:
    """Links along the capsules (each from end to end), boxes at the box geoms (their half sizes)."""
    links, boxes = [], []
    for name, _, _ in _geom_points(tree):
        if name.endswith("_from"):
            links.append((name, name[:-5] + "_to"))
    for g in tree.geoms:
        if g.body >= 0 and g.kind == "box":
            boxes.append((g.name, tuple(float(v) for v in g.size)))
    if not links:  # at least the base to each contact
        links = [(base_point, c.point) for c in contacts]
    return Drawing(links=tuple(links), boxes=tuple(boxes), reference_point=base_point,
                   camera_height=spec.camera_height, camera_distance=spec.camera_distance)

