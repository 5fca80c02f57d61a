"""Read a compiled MJCF's kinematic tree into plain data (floats and tuples, no MuJoCo objects).

The one job of this module: ``read_tree(path)`` compiles the MJCF with
MuJoCo's own compiler (``mujoco.MjModel.from_xml_path``: defaults, classes,
``fromto``, inertia from geoms, ``autolimits`` are all resolved there) and
copies what the planner's rigid-body model needs into frozen dataclasses,
which :mod:`ciddp.planner.tree` turns into CasADi expressions without importing
MuJoCo.

Frames and conventions are MuJoCo's, unchanged:

- a body's frame sits at ``pos`` in its parent body's frame, rotated by
  ``quat`` (w, x, y, z); the world is body 0 and is not listed;
- a body's joints act in order, each in the body frame after the joints
  before it: a hinge turns about ``axis`` through the point ``pos`` by
  q - ref, a slide moves along ``axis`` by q - ref (``ref`` is MuJoCo's
  qpos0); ``axis`` is a unit vector in the body frame;
- ``inertia`` is the full 3 x 3 rotational inertia about the centre of mass
  ``com``, in the body frame (MuJoCo's principal ``body_inertia`` turned by
  ``body_iquat``);
- passive joint forces are MuJoCo's: -damping qd - stiffness (q - springref).

Only hinge and slide joints are read: a floating base is written in the
MJCF as six 1-DoF joints (three slides, then yaw, pitch and roll hinges), so
q and qd have the same length and qd is dq/dt. A free or ball joint, a
non-joint transmission, a non-motor actuator or a MuJoCo feature that adds
passive forces the model would miss (gravity compensation, nonlinear springs
or dampers, tendons, fluid forces) is one :class:`UnsupportedMJCF` naming
what and where. Frictionloss, joint limits and equality constraints are
constraints in MuJoCo, not forces of the smooth dynamics: they are not read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]          # (w, x, y, z)
Mat3 = tuple[Vec3, Vec3, Vec3]                    # rows


class UnsupportedMJCF(ValueError):
    """The MJCF uses something the planner's model cannot express; the message is one line naming it."""


@dataclass(frozen=True)
class Joint:
    """A 1-DoF joint; its coordinate is q[index] (MuJoCo's qpos and dof address, equal here)."""

    name: str
    kind: str            # "hinge" (rad) or "slide" (m)
    body: int            # index into Tree.bodies
    index: int           # its coordinate in q
    axis: Vec3           # unit axis in the body frame
    pos: Vec3            # hinge anchor in the body frame (m); unused by a slide
    ref: float           # q at which the joint is at its zero displacement (MuJoCo's qpos0)
    lower: float         # range; -inf, inf when not limited
    upper: float
    armature: float      # reflected rotor inertia, added to M's diagonal (kg m^2 or kg)
    damping: float       # N m s / rad or N s / m: passive force -damping qd
    stiffness: float     # N m / rad or N / m: passive force -stiffness (q - springref)
    springref: float


@dataclass(frozen=True)
class Body:
    """A rigid body; its frame is placed in its parent's frame by (pos, quat), then moved by its joints."""

    name: str
    parent: int          # index into Tree.bodies, -1 for a child of the world
    pos: Vec3            # origin in the parent's frame (m)
    quat: Quat           # rotation from this frame to the parent's, (w, x, y, z)
    mass: float          # kg
    com: Vec3            # centre of mass in this frame (m)
    inertia: Mat3        # kg m^2 about the centre of mass, in this frame
    joints: tuple[int, ...]  # indices into Tree.joints, in the order MuJoCo applies them


@dataclass(frozen=True)
class Site:
    name: str
    body: int
    pos: Vec3            # in the body frame (m)


@dataclass(frozen=True)
class Geom:
    name: str
    kind: str            # "plane", "sphere", "capsule", "box", ... (MuJoCo's mjtGeom without the prefix)
    body: int            # -1: the world
    pos: Vec3            # in the body frame (m)
    size: Vec3           # MuJoCo's geom_size (a sphere's radius is size[0])
    friction: float      # the sliding coefficient
    quat: Quat = (1.0, 0.0, 0.0, 0.0)  # its frame in the body frame (a capsule lies along its z)


@dataclass(frozen=True)
class Actuator:
    """A motor on one joint: generalised force gear * u on that joint's coordinate."""

    name: str
    joint: int           # index into Tree.joints
    gear: float
    lower: float         # ctrlrange; -inf, inf when not limited
    upper: float
    limited: bool
    force_lower: float = -np.inf   # forcerange: MuJoCo clamps gear * u to it; -inf, inf when not limited
    force_upper: float = np.inf


@dataclass(frozen=True)
class Tree:
    """A robot's kinematic tree: bodies with parents before children, q in MuJoCo's qpos order."""

    name: str
    bodies: tuple[Body, ...]
    joints: tuple[Joint, ...]
    sites: tuple[Site, ...]
    geoms: tuple[Geom, ...]
    actuators: tuple[Actuator, ...]
    gravity: Vec3        # m/s^2 in the world frame (zero if the MJCF disables gravity)
    keyframes: tuple[tuple[str, tuple[float, ...], tuple[float, ...]], ...] = ()  # (name, qpos, qvel)

    @property
    def nq(self) -> int:
        return len(self.joints)

    def body_index(self, name: str) -> int:
        return _index(self.bodies, name, "body")

    def joint_index(self, name: str) -> int:
        return _index(self.joints, name, "joint")

    def site(self, name: str) -> Site:
        return self.sites[_index(self.sites, name, "site")]

    def geom(self, name: str) -> Geom:
        return self.geoms[_index(self.geoms, name, "geom")]


def _index(items, name: str, kind: str) -> int:
    for i, item in enumerate(items):
        if item.name == name:
            return i
    raise KeyError(f"no {kind} named {name!r} (have {', '.join(it.name for it in items)})")


# ---------------------------------------------------------------- reading
def read_tree(path: str | Path) -> Tree:
    """The kinematic tree of the MJCF at ``path``, compiled by MuJoCo."""
    import mujoco
    model = mujoco.MjModel.from_xml_path(str(path))
    return tree_of_model(model)


def tree_of_model(model) -> Tree:
    """The kinematic tree of a compiled ``mujoco.MjModel``."""
    import mujoco
    _check_passive_forces(model, mujoco)
    disabled = int(model.opt.disableflags)
    no_spring, no_damper = (bool(disabled & _disable_bits(mujoco, flag)) for flag in ("SPRING", "DAMPER"))
    gravity = (0.0, 0.0, 0.0) if disabled & mujoco.mjtDisableBit.mjDSBL_GRAVITY else _vec(model.opt.gravity)
    joints = tuple(_joint(model, mujoco, j, no_spring, no_damper) for j in range(model.njnt))
    return Tree(
        name=model.names.split(b"\0", 1)[0].decode(),  # MuJoCo's names start with the model's
        bodies=tuple(_body(model, mujoco, b) for b in range(1, model.nbody)),
        joints=joints,
        sites=tuple(Site(_name(model, mujoco.mjtObj.mjOBJ_SITE, s), int(model.site_bodyid[s]) - 1,
                         _vec(model.site_pos[s])) for s in range(model.nsite)),
        geoms=tuple(_geom(model, mujoco, g) for g in range(model.ngeom)),
        actuators=tuple(_actuator(model, mujoco, a) for a in range(model.nu)),
        gravity=gravity,
        keyframes=tuple((_name(model, mujoco.mjtObj.mjOBJ_KEY, k), _vec(model.key_qpos[k]), _vec(model.key_qvel[k]))
                        for k in range(model.nkey)),
    )


def _disable_bits(mujoco, flag: str) -> int:
    """The disable flags that turn springs ("SPRING") or dampers ("DAMPER") off: mjDSBL_SPRING or
    mjDSBL_DAMPER since MuJoCo 3.3, mjDSBL_PASSIVE (both at once) before."""
    bits = mujoco.mjtDisableBit
    return int(getattr(bits, f"mjDSBL_{flag}", 0)) | int(getattr(bits, "mjDSBL_PASSIVE", 0))


def _nonzero(model, field: str, i: int) -> bool:
    """Whether model.<field>[i] is set; False where this MuJoCo has no such field (it came in a later one)."""
    values = getattr(model, field, None)
    return values is not None and bool(np.any(values[i]))


def _check_passive_forces(model, mujoco) -> None:
    """UnsupportedMJCF for a passive force of the whole model that planner.tree's c would not have."""
    if model.opt.density or model.opt.viscosity:
        raise UnsupportedMJCF("option density/viscosity: fluid forces are not supported")
    for t in range(model.ntendon):
        if model.tendon_stiffness[t] or model.tendon_damping[t]:
            raise UnsupportedMJCF(f"tendon {_name(model, mujoco.mjtObj.mjOBJ_TENDON, t)!r}: tendon springs and "
                                  f"dampers are not supported")


def _name(model, kind, i: int) -> str:
    import mujoco
    return mujoco.mj_id2name(model, kind, i) or f"{kind.name[6:].lower()}{i}"


def _vec(a) -> tuple[float, ...]:
    return tuple(float(x) for x in a)


def _body(model, mujoco, b: int) -> Body:
    name = _name(model, mujoco.mjtObj.mjOBJ_BODY, b)
    if model.body_gravcomp[b] != 0:
        raise UnsupportedMJCF(f"body {name!r}: gravcomp changes the passive forces, which the model "
                              f"does not include")
    # The principal inertia diag(body_inertia) lives in the frame body_iquat turns into the body's.
    R = _rotation(model.body_iquat[b])
    inertia = R @ np.diag(model.body_inertia[b]) @ R.T
    first, count = int(model.body_jntadr[b]), int(model.body_jntnum[b])
    return Body(name=name, parent=int(model.body_parentid[b]) - 1, pos=_vec(model.body_pos[b]),
                quat=_vec(model.body_quat[b]), mass=float(model.body_mass[b]), com=_vec(model.body_ipos[b]),
                inertia=tuple(_vec(row) for row in inertia), joints=tuple(range(first, first + count)))


def _joint(model, mujoco, j: int, no_spring: bool, no_damper: bool) -> Joint:
    name = _name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
    kinds = {mujoco.mjtJoint.mjJNT_HINGE: "hinge", mujoco.mjtJoint.mjJNT_SLIDE: "slide"}
    kind = kinds.get(mujoco.mjtJoint(model.jnt_type[j]))
    if kind is None:
        raise UnsupportedMJCF(
            f"joint {name!r}: type {mujoco.mjtJoint(model.jnt_type[j]).name[6:].lower()} is not supported; "
            f"write a floating base as six 1-DoF joints (slides x, y, z, then hinges yaw, pitch, roll)")
    dof, adr = int(model.jnt_dofadr[j]), int(model.jnt_qposadr[j])
    if (_nonzero(model, "dof_dampingpoly", dof) or _nonzero(model, "jnt_stiffnesspoly", j)
            or _nonzero(model, "jnt_springyield", j)):
        raise UnsupportedMJCF(f"joint {name!r}: nonlinear springs or dampers (polynomial stiffness or damping, "
                              f"spring yield) are not supported")
    assert dof == adr == j, "hinges and slides only: joint, qpos and dof indices coincide"
    limited = bool(model.jnt_limited[j])
    return Joint(name=name, kind=kind, body=int(model.jnt_bodyid[j]) - 1, index=j,
                 axis=_vec(model.jnt_axis[j]), pos=_vec(model.jnt_pos[j]), ref=float(model.qpos0[adr]),
                 lower=float(model.jnt_range[j][0]) if limited else -np.inf,
                 upper=float(model.jnt_range[j][1]) if limited else np.inf,
                 armature=float(model.dof_armature[dof]),
                 damping=0.0 if no_damper else float(model.dof_damping[dof]),
                 stiffness=0.0 if no_spring else float(model.jnt_stiffness[j]),
                 springref=float(model.qpos_spring[adr]))


def _geom(model, mujoco, g: int) -> Geom:
    return Geom(name=_name(model, mujoco.mjtObj.mjOBJ_GEOM, g),
                kind=mujoco.mjtGeom(model.geom_type[g]).name[7:].lower(),
                body=int(model.geom_bodyid[g]) - 1, pos=_vec(model.geom_pos[g]),
                size=_vec(model.geom_size[g]), friction=float(model.geom_friction[g][0]),
                quat=_vec(model.geom_quat[g]))


def _actuator(model, mujoco, a: int) -> Actuator:
    name = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
    if mujoco.mjtTrn(model.actuator_trntype[a]) != mujoco.mjtTrn.mjTRN_JOINT:
        raise UnsupportedMJCF(f"actuator {name!r}: only joint transmissions are supported")
    # A motor: force = gear * gain * u with a constant gain of 1, no bias, no activation dynamics.
    motor = (model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
             and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
             and model.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
             and model.actuator_gainprm[a][0] == 1.0)
    if not motor:
        raise UnsupportedMJCF(f"actuator {name!r}: only motors (unit gain, no bias, no dynamics) are supported")
    limited = bool(model.actuator_ctrllimited[a])
    lower, upper = (float(x) for x in model.actuator_ctrlrange[a]) if limited else (-np.inf, np.inf)
    force_lower, force_upper = ((float(x) for x in model.actuator_forcerange[a])
                                if model.actuator_forcelimited[a] else (-np.inf, np.inf))
    return Actuator(name=name, joint=int(model.actuator_trnid[a][0]), gear=float(model.actuator_gear[a][0]),
                    lower=lower, upper=upper, limited=limited, force_lower=force_lower, force_upper=force_upper)


def _rotation(quat) -> np.ndarray:
    """The 3 x 3 rotation of a unit quaternion (w, x, y, z)."""
    import mujoco
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)
