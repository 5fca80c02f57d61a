"""`ciddp check-robot`: the planner's robot file against MuJoCo's compiled MJCF.

The planner's model is built from the robot's MJCF; the plant simulates an
MJCF too, by default the same file, or another one (``--mjcf``: a perturbed
plant). Any difference between the two is a model mismatch nobody asked for,
and a robot file's own choices (the joints' sign map, the contacts, the
standing state) could be wrong against either. This compares them item by
item:

- each joint's range and armature, each actuator's limit against ``ctrlrange``, each
  contact's friction against its geom's, the total mass;
- each contact's geom: that its contype / conaffinity let it touch a ground plane
  (z = 0, facing up), and that at the standing pose its lowest point is the
  contact point (a geom elsewhere, another radius, a point beside the geom);
- at ``samples`` random configurations inside the joint ranges: the mass
  matrix M(q), the bias c(q, qd) (gravity, Coriolis, centrifugal), every named
  point that has a same-named site, and each contact's Jacobian (normal and
  tangential rows) against MuJoCo's: ``mj_jacSite`` at a point foot's site,
  ``mj_jac`` of the sphere geom's body at its lowest point (a rolling foot) or
  at its centre (``rolling=False``);
- every MJCF feature that changes the plant's dynamics and that the planner does not model
  (``FEATURE_ITEMS``: flags, condim, contact margins, other collisions, other actuators, gravcomp,
  equalities, passive and fluid forces), read from the compiled model.

Every item reports its worst absolute error; an item fails above ``tolerance``.
A NaN error is a mismatch, never a pass: a first item names the first NaN among
the MJCF's compiled numbers of bodies, joints, actuators, geom frictions and
sites (MuJoCo accepts ``nan`` in an attribute with only a warning), and every
item that a NaN reaches reports nan. A mismatch meant on purpose (a perturbed plant) is accepted by
the item's name (``allow``, the command line's ``--allow``): it is reported as allowed, not as ok.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ciddp.controller.plant import MujocoMap, load_mjcf
from ciddp.planner.model import rigid_body_system
from ciddp.planner.robot import Robot

TOLERANCE = 1e-9
UNLIMITED_SLIDE_M = 1.0      # samples of an unlimited slide joint: +-1 m
UNLIMITED_HINGE_RAD = math.pi


@dataclass
class Item:
    """One compared quantity: its worst absolute error and where it was found."""

    name: str           # e.g. "body 'base' mass", "mass matrix"
    worst: float        # worst absolute error (SI units)
    where: str          # what to look at: a body, joint, point, or the configuration
    ok: bool
    allowed: bool = False   # a mismatch the user asked for by name (--allow): the check still passes


class CheckRobotError(ValueError):
    """A bad request of check-robot (an --allow naming no item): one line for the user."""


def sample_configurations(robot: Robot, rng: np.random.Generator, n: int) -> np.ndarray:
    """Q[n, nq] uniform inside the joint ranges (unlimited: +-1 m or +-pi)."""
    columns = []
    for joint in robot.joints:
        span = UNLIMITED_HINGE_RAD if joint.angle else UNLIMITED_SLIDE_M
        lo = joint.lower if math.isfinite(joint.lower) else -span
        hi = joint.upper if math.isfinite(joint.upper) else span
        columns.append(rng.uniform(lo, hi, n))
    return np.column_stack(columns)


class _Comparison:
    """The two models side by side, in the planner's coordinates."""

    def __init__(self, robot: Robot, mjcf: Path):
        import mujoco

        self.mj, self.robot = mujoco, robot
        self.model = load_mjcf(mjcf)
        self.data = mujoco.MjData(self.model)
        self.map = MujocoMap(robot, self.model, mjcf)
        system = rigid_body_system(robot)
        q, qd = system.q, system.qd
        self.M = ca.Function("M", [q], [system.mass_matrix])
        self.c = ca.Function("c", [q, qd], [system.bias])
        self.points, self.point_names = robot.point_function(), robot.point_names
        # the world axes of a planner point: (x, z) for a planar robot, (x, y, z) for a 3-D one
        self.axes = [0, 2] if robot.dim == 2 else [0, 1, 2]
        # rows (normal z, tangential x) per contact, as the planner uses them
        self.J = ca.Function("J", [q], [ca.densify(system.contact.jacobian)]) if system.contact else None
        # The model from the MJCF's tree has that MJCF's joint springs and dampers in c
        # (planner.tree.passive_force): {joint: (stiffness, damping, springref)}.
        self.planner_passive = {j.name: (j.stiffness, j.damping, j.springref) for j in robot.tree.joints}

    def set(self, q, qd) -> None:
        self.map.set_state(self.data, np.concatenate([q, qd]))
        self.mj.mj_forward(self.model, self.data)

    def mujoco_M_and_bias(self) -> tuple[np.ndarray, np.ndarray]:
        idx, s = self.map.dof_index, self.map.signs
        M = np.zeros((self.model.nv, self.model.nv))
        self.mj.mj_fullM(self.model, self.data, M)
        return M[np.ix_(idx, idx)] * np.outer(s, s), s * (self.data.qfrc_bias - self._modelled_passive())[idx]

    def _modelled_passive(self) -> np.ndarray:
        """(nv,) the planner's own springs and dampers at MuJoCo's state: what its c holds beyond qfrc_bias
        (a spring or damper it lacks is the passive-forces item's, not the bias's)."""
        m, d, force = self.model, self.data, np.zeros(self.model.nv)
        for j in range(m.njnt):
            name = self.mj.mj_id2name(m, self.mj.mjtObj.mjOBJ_JOINT, j)
            if name in self.planner_passive:
                stiffness, damping, springref = self.planner_passive[name]
                dof, adr = int(m.jnt_dofadr[j]), int(m.jnt_qposadr[j])
                force[dof] = -damping * d.qvel[dof] - stiffness * (d.qpos[adr] - springref)
        return force

    def site_jacobian(self, site: int) -> np.ndarray:
        """d(site x, z)/dq (or x, y, z) in planner coordinates, (dim, nq)."""
        jacp = np.zeros((3, self.model.nv))
        self.mj.mj_jacSite(self.model, self.data, jacp, None, site)
        return jacp[self.axes][:, self.map.dof_index] * self.map.signs

    def points_at(self, q) -> dict[str, np.ndarray]:
        """The planner's named points at q: {name: (x, z) or (x, y, z)}."""
        return dict(zip(self.point_names, np.asarray(self.points(q)).T))

    def contact_jacobian(self, k: int, contact) -> np.ndarray | None:
        """MuJoCo's d(x, z)/dq (or x, y, z) in planner coordinates, (dim, nq), of the point the planner's
        contact k puts friction on: its site (None if the MJCF has none of that name), or on the sphere
        geom's body the material point at the sphere's lowest point (rolling) or at its centre."""
        if contact.site is not None:
            site = self.map.site(contact.site)
            return self.site_jacobian(site) if site >= 0 else None
        geom = int(self.map.contact_geoms[k])
        point = self.data.geom_xpos[geom].copy()
        if contact.rolling:
            point[2] -= self.model.geom_size[geom, 0]
        jacp = np.zeros((3, self.model.nv))
        self.mj.mj_jac(self.model, self.data, jacp, None, point, int(self.model.geom_bodyid[geom]))
        return jacp[self.axes][:, self.map.dof_index] * self.map.signs


def _worst(errors: dict[str, float]) -> tuple[float, str]:
    """(largest error, its key); a NaN is worse than any number (max() alone would pass over it)."""
    key = max(errors, key=lambda k: (math.isnan(errors[k]), errors[k])) if errors else "-"
    return (errors.get(key, 0.0), key)


def _worse(a: float, b: float) -> float:
    """The larger of two errors, NaN if either is."""
    return math.nan if math.isnan(a) or math.isnan(b) else max(a, b)


def _mjcf_numbers(mj, model):
    """(what, values) for the compiled numbers the comparison reads or simulates, named as in the MJCF."""
    def name(kind, i: int) -> str:
        return repr(mj.mj_id2name(model, kind, i) or f"#{i}")

    obj = mj.mjtObj
    yield "option gravity", model.opt.gravity
    for b in range(model.nbody):
        body = f"body {name(obj.mjOBJ_BODY, b)}"
        yield f"{body} pos", model.body_pos[b]
        yield f"{body} quat", model.body_quat[b]
        yield f"{body} inertial pos", model.body_ipos[b]
        yield f"{body} inertial orientation", model.body_iquat[b]
        yield f"{body} mass", model.body_mass[b]
        yield f"{body} inertia", model.body_inertia[b]
    for j in range(model.njnt):
        joint = f"joint {name(obj.mjOBJ_JOINT, j)}"
        yield f"{joint} pos", model.jnt_pos[j]
        yield f"{joint} axis", model.jnt_axis[j]
        yield f"{joint} range", model.jnt_range[j]
        yield f"{joint} armature", model.dof_armature[model.jnt_dofadr[j]]
    for a in range(model.nu):
        actuator = f"actuator {name(obj.mjOBJ_ACTUATOR, a)}"
        yield f"{actuator} gear", model.actuator_gear[a]
        yield f"{actuator} gain", model.actuator_gainprm[a, 0]
        yield f"{actuator} ctrlrange", model.actuator_ctrlrange[a]
    for g in range(model.ngeom):
        yield f"geom {name(obj.mjOBJ_GEOM, g)} friction", model.geom_friction[g]
    for s in range(model.nsite):
        site = f"site {name(obj.mjOBJ_SITE, s)}"
        yield f"{site} pos", model.site_pos[s]
        yield f"{site} quat", model.site_quat[s]


def _nan_in_mjcf(mj, model) -> dict[str, float]:
    """{the first of the MJCF's numbers that is NaN, with its values: nan}, or {} if there is none."""
    for what, values in _mjcf_numbers(mj, model):
        values = np.atleast_1d(values)
        if np.isnan(values).any():
            return {f"{what} {values.tolist()}": math.nan}
    return {}


def _ground_planes(cmp) -> list[int]:
    """The MJCF's planes that are the planner's ground: fixed to the world, at z = 0, facing +z."""
    model, data, mj = cmp.model, cmp.data, cmp.mj
    return [g for g in range(model.ngeom)
            if model.geom_type[g] == mj.mjtGeom.mjGEOM_PLANE and model.geom_bodyid[g] == 0
            and abs(data.geom_xpos[g][2]) <= TOLERANCE and data.geom_xmat[g][8] >= 1 - TOLERANCE]


def _collide(model, a: int, b: int) -> bool:
    """MuJoCo's contype / conaffinity test: can geoms a and b make contacts?"""
    return bool(model.geom_contype[a] & model.geom_conaffinity[b] or model.geom_contype[b] & model.geom_conaffinity[a])


def _contact_geom_items(cmp, robot: Robot, add) -> None:
    """Each contact's geom can touch the ground, and at the standing pose its lowest point (the
    nearest to the ground) is the contact point: the planner's contact is where the plant's is."""
    standing = np.asarray(robot.standing[:robot.nq], float)
    cmp.set(standing, np.zeros(robot.nq))
    point_at = cmp.points_at(standing)
    ground = _ground_planes(cmp)
    for k, contact in enumerate(robot.contacts):
        geom = cmp.map.contact_geoms[k]
        planes = [g for g in ground if _collidable(cmp, geom, g)]
        where = f"contact {contact.name!r} (geom {contact.geom!r})"
        add(f"contact {contact.name!r} geom meets the ground",
            {f"{where}: its contype / conaffinity meet no plane at z = 0 facing up": math.inf} if not planes else {})
        if planes:
            fromto = np.zeros(6)
            cmp.mj.mj_geomDistance(cmp.model, cmp.data, geom, planes[0], 1e3, fromto)
            lowest = fromto[cmp.axes]  # the geom's point nearest the plane: (x, z) or (x, y, z)
            add(f"contact {contact.name!r} point at its geom's lowest point",
                {f"{where} at the standing pose, lowest point {np.round(lowest, 6).tolist()}":
                 float(np.abs(lowest - point_at[contact.point]).max())})


# ----------------------------------------------------------------------------- what the planner does not model
# The planner's plant is rigid bodies (M, c, armature), ideal motors, hard point contacts with Coulomb
# friction in the plane (condim 3) against the ground z = 0, and gravity. Each MJCF feature below adds a
# force or a constraint the planner lacks; each is one named item, so that a perturbed plant is asked for
# (`check-robot --allow NAME`) rather than found out from a run.
FEATURE_ITEMS = ("simulation flags", "contact condim", "contact margin and gap", "collision pairs",
                 "actuators (motors only)", "gravity compensation", "equality constraints", "passive forces",
                 "fluid forces")
PLANNER_CONDIM = 3   # normal + sliding friction (elliptic cone; its y row is zero in the plane): the planner's cone


def _disabled(cmp, flag: str) -> bool:
    return bool(cmp.model.opt.disableflags & int(getattr(cmp.mj.mjtDisableBit, f"mjDSBL_{flag}")))


def _name(cmp, kind: str, i: int) -> str:
    return repr(cmp.mj.mj_id2name(cmp.model, getattr(cmp.mj.mjtObj, f"mjOBJ_{kind}"), i) or f"#{i}")


def _flag_errors(cmp, robot: Robot) -> dict[str, float]:
    """Disable flags that switch off something the planner models, and the enable flag that overrides
    the contact parameters compared here (autoreset, warmstart, ... change no dynamics the planner has)."""
    limited = any(math.isfinite(j.lower) or math.isfinite(j.upper) for j in robot.joints)
    needed = {"CONTACT": bool(robot.contacts), "CONSTRAINT": bool(robot.contacts) or limited, "LIMIT": limited,
              "GRAVITY": robot.gravity != 0, "ACTUATION": bool(robot.actuators)}
    errors = {f'<flag {flag.lower()}="disable"/>': math.inf
              for flag, used in needed.items() if used and _disabled(cmp, flag)}
    if cmp.model.opt.enableflags & int(cmp.mj.mjtEnableBit.mjENBL_OVERRIDE):
        errors['<flag override="enable"/> (contact margin, solref, friction from <option>)'] = math.inf
    return errors


def _ground_pair(cmp, geom: int, plane: int, field: str) -> float:
    """A contact parameter of a geom with a plane as MuJoCo mixes it: condim from the geom of higher
    priority (the larger if equal); margin and gap are always the larger of the two."""
    m = cmp.model
    values = getattr(m, f"geom_{field}")
    if field == "condim" and m.geom_priority[geom] != m.geom_priority[plane]:
        return float(values[geom] if m.geom_priority[geom] > m.geom_priority[plane] else values[plane])
    return float(max(values[geom], values[plane]))


def _contact_parameter_errors(cmp, robot: Robot, ground: list[int]) -> tuple[dict, dict]:
    """({where: |condim - 3|}, {where: the larger of margin and gap}) of each contact with each ground plane."""
    condim, margin = {}, {}
    for k, contact in enumerate(robot.contacts):
        geom = cmp.map.contact_geoms[k]
        for plane in (g for g in ground if _collidable(cmp, geom, g)):
            where = f"contact {contact.name!r} (geom {contact.geom!r}) on {_name(cmp, 'GEOM', plane)}"
            c = _ground_pair(cmp, geom, plane, "condim")
            if c != PLANNER_CONDIM:
                condim[f"{where}: condim {c:g}, the planner's friction is condim {PLANNER_CONDIM}"] = \
                    abs(c - PLANNER_CONDIM)
            mg, gap = _ground_pair(cmp, geom, plane, "margin"), _ground_pair(cmp, geom, plane, "gap")
            if mg or gap:
                margin[f"{where}: margin {mg:g}, gap {gap:g} (the planner's contact is at distance 0)"] = \
                    max(abs(mg), abs(gap))
    return condim, margin


def _collidable(cmp, a: int, b: int) -> bool:
    """Whether MuJoCo's broad phase lets geoms a and b collide: contype / conaffinity, not one body (or
    bodies welded together), not parent and child (unless filterparent is disabled or one is the world),
    no <exclude>, and not two planes (MuJoCo has no plane-plane collision)."""
    m, mj = cmp.model, cmp.mj
    if not _collide(m, a, b):
        return False
    plane = mj.mjtGeom.mjGEOM_PLANE
    if m.geom_type[a] == plane and m.geom_type[b] == plane:
        return False
    body_a, body_b = int(m.geom_bodyid[a]), int(m.geom_bodyid[b])
    weld_a, weld_b = int(m.body_weldid[body_a]), int(m.body_weldid[body_b])
    if weld_a == weld_b:
        return False
    parent_a, parent_b = (int(m.body_weldid[m.body_parentid[w]]) for w in (weld_a, weld_b))
    if (not _disabled(cmp, "FILTERPARENT") and weld_a and weld_b
            and (weld_a == parent_b or weld_b == parent_a)):
        return False
    low, high = sorted((body_a, body_b))
    return ((low << 16) + high) not in set(int(s) for s in m.exclude_signature)


def _pair_errors(cmp, robot: Robot, ground: list[int]) -> dict[str, float]:
    """Every pair of geoms that can touch in the plant other than a contact geom on a ground plane:
    the planner knows no other collision. An explicit <pair> sets its own condim, friction and margin,
    which the items here do not read: it is named too."""
    if _disabled(cmp, "CONTACT") or _disabled(cmp, "CONSTRAINT"):
        return {}
    m = cmp.model
    modelled = {frozenset((int(g), p)) for g in cmp.map.contact_geoms for p in ground}
    errors = {}
    for a in range(m.ngeom):
        for b in range(a + 1, m.ngeom):
            if frozenset((a, b)) not in modelled and _collidable(cmp, a, b):
                errors[f"geoms {_name(cmp, 'GEOM', a)} and {_name(cmp, 'GEOM', b)} collide "
                       f"(contype / conaffinity)"] = math.inf
    for p in range(m.npair):
        a, b = (_name(cmp, "GEOM", g) for g in (m.pair_geom1[p], m.pair_geom2[p]))
        errors[f"<pair> of geoms {a} and {b}"] = math.inf
    return errors


def _actuator_errors(cmp, robot: Robot) -> dict[str, float]:
    """Actuators the robot file does not declare (a <position> servo, a second motor) and force limits
    that clip a declared motor inside its control limit. The declared ones are plain motors on their
    joints: MujocoMap refuses any other kind (gain, bias and dynamics types) before this runs."""
    m, errors = cmp.model, {}
    declared = set(int(a) for a in cmp.map.actuator_ids)
    for a in range(m.nu):
        if a not in declared:
            errors[f"actuator {_name(cmp, 'ACTUATOR', a)} is not in the robot file"] = math.inf
    for k, actuator in enumerate(robot.actuators):
        a, j = int(cmp.map.actuator_ids[k]), robot.joint_index(actuator.joint)
        sign, jid = cmp.map.signs[j], int(cmp.map.joint_ids[j])
        ranges = []  # in planner units: forcerange bounds the actuator's force (times gear on the joint),
        if m.actuator_forcelimited[a]:  # actuatorfrcrange the sum of the actuators' forces on the joint
            ranges.append(("forcerange", m.actuator_forcerange[a] * m.actuator_gear[a, 0] * sign))
        if m.jnt_actfrclimited[jid]:
            ranges.append((f"joint {actuator.joint!r} actuatorfrcrange", m.jnt_actfrcrange[jid] * sign))
        for what, bounds in ranges:
            lo, hi = sorted(bounds)
            cut = max(lo - cmp.map.u_min[k], cmp.map.u_max[k] - hi, 0.0)  # how far inside the limit it clips
            if cut > 0:
                errors[f"actuator {actuator.name!r} {what} [{lo:g}, {hi:g}] clips its limit "
                       f"[{cmp.map.u_min[k]:g}, {cmp.map.u_max[k]:g}]"] = float(cut)
    return errors


def _gravcomp_errors(cmp) -> dict[str, float]:
    m = cmp.model
    errors = {f"body {_name(cmp, 'BODY', b)} gravcomp {m.body_gravcomp[b]:g}": abs(float(m.body_gravcomp[b]))
              for b in range(m.nbody) if m.body_gravcomp[b] != 0}
    errors.update({f"joint {_name(cmp, 'JOINT', j)} actuatorgravcomp": math.inf
                   for j in range(m.njnt) if m.jnt_actgravcomp[j]})
    return errors


def _equality_errors(cmp) -> dict[str, float]:
    if _disabled(cmp, "EQUALITY") or _disabled(cmp, "CONSTRAINT"):
        return {}
    m, mj = cmp.model, cmp.mj
    kind = [mj.mjtEq(int(t)).name.removeprefix("mjEQ_").lower() for t in m.eq_type]  # connect, weld, joint, ...
    return {f"<equality> {_name(cmp, 'EQUALITY', e)} ({kind[e]})": math.inf for e in range(m.neq)}


def _passive_errors(cmp) -> dict[str, float]:
    """Joint and tendon springs, dampers and dry friction (each unless its flag is disabled) that the
    planner lacks: a joint spring or damper of a model from its MJCF's tree counts by its difference."""
    m, errors = cmp.model, {}
    springs, dampers = not _disabled(cmp, "SPRING"), not _disabled(cmp, "DAMPER")
    friction = not (_disabled(cmp, "FRICTIONLOSS") or _disabled(cmp, "CONSTRAINT"))
    for j in range(m.njnt):
        name, dof = cmp.mj.mj_id2name(m, cmp.mj.mjtObj.mjOBJ_JOINT, j), int(m.jnt_dofadr[j])
        modelled_stiffness, modelled_damping, _ = cmp.planner_passive.get(name, (0.0, 0.0, 0.0))
        for used, what, value, modelled in ((springs, "stiffness", m.jnt_stiffness[j], modelled_stiffness),
                                            (dampers, "damping", m.dof_damping[dof], modelled_damping),
                                            (friction, "frictionloss", m.dof_frictionloss[dof], 0.0)):
            if used and value != modelled:
                errors[f"joint {_name(cmp, 'JOINT', j)} {what} {value:g}"] = abs(float(value) - modelled)
    for t in range(m.ntendon):
        tendon = f"tendon {_name(cmp, 'TENDON', t)}"
        for used, what, value in ((springs, "stiffness", m.tendon_stiffness[t]),
                                  (dampers, "damping", m.tendon_damping[t]),
                                  (friction, "frictionloss", m.tendon_frictionloss[t])):
            if used and value != 0:
                errors[f"{tendon} {what} {value:g}"] = abs(float(value))
    return errors


def _fluid_errors(cmp) -> dict[str, float]:
    """Fluid drag (density, viscosity); a wind acts only through them."""
    opt = cmp.model.opt
    errors = {f"<option> {what} {value:g}": abs(float(value))
              for what, value in (("density", opt.density), ("viscosity", opt.viscosity)) if value != 0}
    if errors and np.any(opt.wind != 0):
        errors[f"<option> wind {opt.wind.tolist()}"] = float(np.abs(opt.wind).max())
    return errors


def _feature_items(cmp, robot: Robot, add) -> None:
    """The FEATURE_ITEMS, in that order: each lists what in the MJCF the planner does not model."""
    cmp.set(np.asarray(robot.standing[:robot.nq], float), np.zeros(robot.nq))  # _ground_planes reads geom_xpos
    ground = _ground_planes(cmp)
    condim, margin = _contact_parameter_errors(cmp, robot, ground)
    errors = (_flag_errors(cmp, robot), condim, margin, _pair_errors(cmp, robot, ground),
              _actuator_errors(cmp, robot), _gravcomp_errors(cmp), _equality_errors(cmp), _passive_errors(cmp),
              _fluid_errors(cmp))
    for name, found in zip(FEATURE_ITEMS, errors):
        add(name, found)


def check_robot(robot: Robot, *, mjcf: Path | None = None, samples: int = 100, seed: int = 0,
                allow: tuple[str, ...] = ()) -> list[Item]:
    """Compare the robot file with its MJCF; the items in the order they are checked.

    `allow` names items whose mismatch is meant (a perturbed plant): they are marked allowed, not ok."""
    if samples < 1:
        raise ValueError(f"samples: must be >= 1, got {samples}")
    cmp = _Comparison(robot, Path(mjcf) if mjcf is not None else robot.mjcf_path)
    items: list[Item] = []
    allow = tuple(allow)

    def add(name: str, errors: dict[str, float]) -> None:
        worst, where = _worst(errors)
        ok = bool(worst <= TOLERANCE)
        items.append(Item(name, float(worst), where, ok, allowed=not ok and name in allow))

    # First, so that a NaN is named where it is written rather than only by the items it spoils.
    add("MJCF numbers (no NaN)", _nan_in_mjcf(cmp.mj, cmp.model))
    for k, joint in enumerate(robot.joints):
        jid, s = cmp.map.joint_ids[k], cmp.map.signs[k]
        limited = bool(cmp.model.jnt_limited[jid])
        lo, hi = sorted(s * cmp.model.jnt_range[jid]) if limited else (-math.inf, math.inf)
        add(f"joint {joint.name!r} range", {f"joint {joint.name!r}": _limit_error((lo, hi), (joint.lower, joint.upper))})
        dof = cmp.map.dof_index[k]
        add(f"joint {joint.name!r} armature", {f"joint {joint.name!r}": abs(cmp.model.dof_armature[dof] - joint.armature)})
    for k, actuator in enumerate(robot.actuators):
        # The MJCF's limit on u is ctrlrange times gear and gain: a wrong gear shows here.
        a = cmp.map.actuator_ids[k]
        scaled = (f"ctrlrange {cmp.model.actuator_ctrlrange[a].tolist()} x gear {cmp.model.actuator_gear[a, 0]:g}"
                  f" x gain {cmp.model.actuator_gainprm[a, 0]:g} = [{cmp.map.u_min[k]:g}, {cmp.map.u_max[k]:g}]")
        add(f"actuator {actuator.name!r} limit",
            {f"actuator {actuator.name!r} ({scaled})": _limit_error((cmp.map.u_min[k], cmp.map.u_max[k]),
                                                                   (actuator.lower, actuator.upper))})
    for k, contact in enumerate(robot.contacts):  # the contact geoms have priority: their friction is the plant's
        geom = cmp.map.contact_geoms[k]
        mu = float(cmp.model.geom_friction[geom, 0])
        if robot.dim == 2:
            error = abs(mu - contact.mu)
        else:  # a 3-D contact's box pyramid lies between the cone's inscribed (mu/sqrt 2) and circumscribed (mu) boxes
            error = max(0.0, mu / math.sqrt(2) - contact.mu - 1e-3, contact.mu - mu)
        add(f"contact {contact.name!r} friction", {f"contact {contact.name!r} (geom {contact.geom!r})": error})
    # Every body of the MJCF, so that one the robot file does not know of shows here.
    add("total mass", {"all bodies": abs(float(cmp.model.body_mass.sum()) - robot.total_mass)})
    if robot.contacts:
        _contact_geom_items(cmp, robot, add)
    _feature_items(cmp, robot, add)

    rng = np.random.default_rng(seed)
    Q = sample_configurations(robot, rng, samples)
    QD = rng.normal(scale=2.0, size=Q.shape)
    errors = {name: {} for name in ("M", "bias", "points", "jacobian")}
    sites = {name: cmp.map.site(name) for name in cmp.point_names}
    for q, qd in zip(Q, QD):
        cmp.set(q, qd)
        where = f"q = {np.round(q, 4).tolist()}"
        M_mj, bias_mj = cmp.mujoco_M_and_bias()
        _keep_worst(errors["M"], where, np.abs(M_mj - np.asarray(cmp.M(q))).max())
        _keep_worst(errors["bias"], where, np.abs(bias_mj - np.asarray(cmp.c(q, qd)).ravel()).max())
        point_at = cmp.points_at(q)
        for name, site in sites.items():
            if site >= 0:
                _keep_worst(errors["points"], f"point {name!r}",
                            np.abs(cmp.data.site_xpos[site][cmp.axes] - point_at[name]).max())
        if cmp.J is not None:
            J = np.asarray(cmp.J(q))
            for i, contact in enumerate(robot.contacts):
                rows = cmp.contact_jacobian(i, contact)
                if rows is None:  # the contact's kinematics would go unchecked: a mismatch, not a pass
                    errors["jacobian"][f"contact {contact.name!r} (the MJCF has no site {contact.site!r})"] = math.inf
                    continue
                dim = robot.dim
                mj_rows = rows[[1, 0]] if dim == 2 else rows[[2, 0, 1]]  # normal, then x (, y)
                _keep_worst(errors["jacobian"], f"contact {contact.name!r}",
                            np.abs(mj_rows - J[dim * i:dim * i + dim]).max())
    add("mass matrix M(q)", errors["M"])
    add("bias c(q, qd)", errors["bias"])
    add("sites of named points", errors["points"])
    add("contact Jacobians", errors["jacobian"])
    unknown = [name for name in allow if name not in {i.name for i in items}]
    if unknown:  # a misspelt --allow would otherwise pass silently as "allowed nothing"
        raise CheckRobotError(f"--allow {unknown[0]!r}: no such item (the items: {', '.join(i.name for i in items)})")
    return items


def _limit_error(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Largest difference of two (lower, upper) pairs; infinite ends must match exactly, a NaN end is NaN."""
    worst = 0.0
    for x, y in zip(a, b):
        worst = _worse(worst, 0.0 if x == y else abs(x - y))  # x == y: inf - inf would be NaN
    return worst


def _keep_worst(errors: dict[str, float], where: str, value: float) -> None:
    errors[where] = _worse(errors.get(where, 0.0), float(value))


def format_report(robot: Robot, items: list[Item], mjcf: Path, samples: int) -> str:
    lines = [f"{robot.name}: {robot.file} against {mjcf} ({samples} random configurations)"]
    width = max(len(i.name) for i in items)
    for item in items:
        status = "ok" if item.ok else "allowed" if item.allowed else "MISMATCH"
        lines.append(f"  {item.name:<{width}}  worst {item.worst:9.2e}  {status:<8}  {item.where if not item.ok else ''}"
                     .rstrip())
    failed = [i for i in items if not (i.ok or i.allowed)]
    allowed = [i for i in items if i.allowed]
    if failed:
        lines.append(f"first mismatch: {failed[0].name} at {failed[0].where} (error {failed[0].worst:.3g})")
    elif allowed:
        lines.append(f"{len(items) - len(allowed)} of {len(items)} items agree to {TOLERANCE:g}; allowed (--allow): "
                     + "; ".join(f"{i.name} at {i.where}" for i in allowed))
    else:
        lines.append(f"all {len(items)} items agree to {TOLERANCE:g}")
    return "\n".join(lines)


def report_dict(robot: Robot, items: list[Item], mjcf: Path, samples: int) -> dict:
    failed = [i for i in items if not (i.ok or i.allowed)]
    return {"robot": robot.name, "file": str(robot.file), "mjcf": str(mjcf), "samples": samples,
            "tolerance": TOLERANCE, "ok": not failed, "items": [asdict(i) for i in items],
            "allowed": [i.name for i in items if i.allowed],
            "first_mismatch": asdict(failed[0]) if failed else None}
