"""A robot as data: what the planner, the plant, the logs and the summaries know of one robot.

A robot file (``planner/robots/hopper.py`` is the worked example) assigns
``ROBOT = RobotFromMJCF(...)`` (:mod:`ciddp.planner.mjcf_robot`): the MJCF and
what it cannot say. The registry turns it into a :class:`Robot`, read from the
compiled MJCF's kinematic tree:

- ``joints``: the planner coordinates q, the MJCF's joints in qpos order, with
  the world axis along which +q moves at qpos0 (the sign map to MuJoCo), the
  range and the armature;
- ``actuators``: the controls u, the MJCF's motors, each on one joint with a limit;
- ``points``: named points (sites, contact points) as a function of q (CasADi
  SX in, SX (x, z) or (x, y, z) out). Kinematics are derived from these once:
  contact heights, pushes, drawings, summaries and the MuJoCo checks;
- ``tree``: the MJCF's kinematic tree as plain data: M(q), c(q, qd) and the
  contact Jacobians come from it (:mod:`ciddp.planner.tree`);
- ``dim``: 2 for a planar robot (points (x, z); contact rows normal, x), 3 in space;
- ``contacts``: point contacts with the ground z = 0, by point name, with the
  MJCF geom that touches the floor and the friction coefficient;
- the MJCF file (relative to the robot file), the body that ``mass_scale``
  and pushes act on (``base_body``), the standing state and nominal control,
  how to draw it, and the scenario defaults it needs.

``ROBOT.model(settings)`` is the planner :class:`~planner.model.Model`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

# A robot's name names its planner's compiled functions, which CasADi allows only this shape of name.
NAME_PATTERN = re.compile(r"[A-Za-z][A-Za-z0-9_]*")

Points = Callable[[ca.SX], dict]  # q (nq SX) -> {name: SX (dim,) world (x, z) or (x, y, z)}


@dataclass(frozen=True)
class Joint:
    """A planner coordinate and the MJCF joint of the same name."""

    name: str
    axis: tuple[float, float, float]  # world axis of +q at qpos0 (slide: direction; hinge: rotation axis)
    lower: float = -math.inf          # joint range (m or rad); +-inf: unlimited
    upper: float = math.inf
    angle: bool = False               # a hinge: summaries wrap it, and it may be a pitch
    armature: float = 0.0             # reflected rotor inertia on this coordinate (kg m^2 or kg): M += armature


@dataclass(frozen=True)
class Actuator:
    """A control: a motor on one joint (N or N m); the MJCF actuator of the same name.

    ``limit`` is either one number L (-L <= u <= L) or a pair (lower, upper).
    """

    name: str
    joint: str
    limit: float | tuple[float, float]

    @property
    def lower(self) -> float:
        return float(self.limit[0]) if isinstance(self.limit, tuple) else -float(self.limit)

    @property
    def upper(self) -> float:
        return float(self.limit[1]) if isinstance(self.limit, tuple) else float(self.limit)


@dataclass(frozen=True)
class Contact:
    """A point contact with the ground z = 0.

    A point foot: the contact point is a site, and friction acts there. A
    sphere foot of radius r touches the ground at its lowest point, which moves
    with the sphere's centre, but the body's material point there, on which
    friction acts, also moves with the body's turning: its tangential velocity
    is the lowest point's plus r times the body's angular velocity (the
    rolling term, docs/design.md (C0)). ``rolling=False`` leaves it out: the
    foot is a point sliding with the sphere's centre (a model mismatch of lever
    r against a rolling MJCF sphere).
    """

    name: str        # e.g. "foot", "front"
    point: str       # the named point that touches the ground (a site, or a sphere foot's lowest point)
    geom: str        # the MJCF geom that touches the floor (its friction is the plant's mu)
    mu: float        # friction coefficient
    site: str | None = None  # a point foot's site (None: a sphere foot, the geom)
    radius: float = 0.0      # m: a sphere foot's radius (0: a point foot)
    rolling: bool = True     # a sphere foot's friction acts on its rolling material point


@dataclass(frozen=True)
class Goal:
    """A region of configuration the summary reports reaching: each joint within a tolerance of a value.

    The summary gives ``<name>_at_s`` (the first time the region is entered and
    held for ``hold_s``, or until the end) and ``<name>_held_s`` (the longest stay).
    """

    name: str                                  # e.g. "upright"
    targets: tuple[tuple[str, float, float], ...]  # (joint, value, tolerance); angles are wrapped
    hold_s: float = 1.0


@dataclass(frozen=True)
class Drawing:
    """How the 3D scene and the video show the robot (points by name)."""

    links: tuple[tuple[str, ...], ...]         # polylines through named points
    boxes: tuple[tuple[str, tuple[float, float, float]], ...] = ()  # (point, half sizes) boxes
    reference_point: str = "base"              # the point whose reference position is marked
    camera_height: float = 0.5                 # m, the side view's look-at height
    camera_distance: float = 2.0               # m


@dataclass(frozen=True)
class Robot:
    """Everything the planner, the plant, the logs and the summaries know of one robot."""

    name: str
    joints: tuple[Joint, ...]
    actuators: tuple[Actuator, ...]
    points: Points
    contacts: tuple[Contact, ...]
    mjcf: str                                  # path of the MJCF, relative to the robot file
    base_body: str                             # the body mass_scale scales and pushes push
    base_point: str                            # its COM point: base height, x drift, pushes
    standing: tuple[float, ...]                # x (nx) at rest: a plant's reset state
    nominal_control: tuple[float, ...]         # u that holds `standing` (a solver's first guess)
    drawing: Drawing
    tree: object                               # the compiled MJCF's kinematic tree (plain data): M, c, J
    dim: int = 3                               # 2: planar (points (x, z), contact rows n, x); 3: in space
    gravity: float = 9.81
    pitch: str | None = None                   # the joint that is the base's pitch, if any
    fall_height: float = 0.15                  # m: a base point below this has fallen (a run's "fell")
    fall_pitch: float = 1.0                    # rad: so has a base pitched beyond this (with `pitch`)
    goals: tuple[Goal, ...] = ()
    scenario_defaults: dict = field(default_factory=dict)  # {"mpc.horizon": 50, ...}
    file: Path | None = None                   # set by the registry: where the robot was loaded from
    roll: str | None = None                    # the joint that is the base's roll, if any (fell: |roll| > fall_pitch)
    yaw: str | None = None                     # the joint that is the base's yaw, if any (the summary's turn rate)

    def __post_init__(self):
        check_robot_data(self)

    # ------------------------------------------------------------ dimensions
    @property
    def nq(self) -> int:
        return len(self.joints)

    @property
    def nx(self) -> int:
        return 2 * self.nq

    @property
    def nu(self) -> int:
        return len(self.actuators)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.joint_names + tuple(f"{n}d" for n in self.joint_names)

    @property
    def control_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actuators)

    @property
    def contact_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.contacts)

    @property
    def u_min(self) -> np.ndarray:
        return np.array([a.lower for a in self.actuators], dtype=float)

    @property
    def u_max(self) -> np.ndarray:
        return np.array([a.upper for a in self.actuators], dtype=float)

    @property
    def total_mass(self) -> float:
        return float(sum(b.mass for b in self.tree.bodies))

    def joint_index(self, name: str) -> int:
        return self.joint_names.index(name)

    @property
    def mjcf_path(self) -> Path:
        """The MJCF file, resolved relative to the robot file."""
        base = self.file.parent if self.file is not None else Path.cwd()
        return (base / self.mjcf).resolve()

    # ------------------------------------------------------------ variants
    def located(self, file: Path) -> "Robot":
        """The same robot, knowing the file it was loaded from (its MJCF is relative to it)."""
        return dataclasses.replace(self, file=Path(file))

    def with_mass_scale(self, scale: float) -> "Robot":
        """The same robot with the base body's mass and inertia scaled (a plant perturbation)."""
        if scale == 1.0:
            return self
        from ciddp.planner.mjcf_robot import tree_with_mass_scale
        return dataclasses.replace(self, tree=tree_with_mass_scale(self.tree, self.base_body, scale))

    def with_friction(self, mu: float | None) -> "Robot":
        """The same robot with every contact's friction set to mu (None: unchanged)."""
        if mu is None:
            return self
        return dataclasses.replace(self, contacts=tuple(dataclasses.replace(c, mu=float(mu))
                                                        for c in self.contacts))

    # ------------------------------------------------------------ symbolic
    def symbols(self) -> tuple[ca.SX, ca.SX]:
        return ca.SX.sym("q", self.nq), ca.SX.sym("qd", self.nq)

    def actuation(self) -> np.ndarray:
        """B (nq x nu): actuator k drives its joint with unit gain."""
        B = np.zeros((self.nq, self.nu))
        for k, a in enumerate(self.actuators):
            B[self.joint_index(a.joint), k] = 1.0
        return B

    def point_function(self) -> ca.Function:
        """q -> every named point stacked as (2, P) columns, in `point_names` order."""
        return self._point_evaluator.function

    @functools.cached_property
    def _point_evaluator(self) -> "PointEvaluator":
        # Built once per robot (a frozen dataclass: the cache sits in its __dict__).
        return PointEvaluator(self)

    def point_array(self, Q: np.ndarray) -> np.ndarray:
        """Every named point along a trajectory: Q[T, nq] -> [T, P, dim] ((x, z) or (x, y, z), m), `point_names` order."""
        return self._point_evaluator(np.asarray(Q, dtype=float))

    def points_along(self, Q: np.ndarray) -> dict[str, np.ndarray]:
        """Every named point along a trajectory: Q[T, nq] -> {name: [T, 2] (x, z)}."""
        P = self.point_array(Q)
        return {name: P[:, k] for k, name in enumerate(self.point_names)}

    @property
    def point_names(self) -> tuple[str, ...]:
        return self._point_evaluator.names

    def energy_function(self) -> ca.Function:
        """x -> kinetic plus potential energy (J), for conservation checks."""
        from ciddp.planner.mjcf_robot import potential_energy
        from ciddp.planner.model import rigid_body_system
        system = rigid_body_system(self)
        q, qd = system.q, system.qd
        kinetic = 0.5 * ca.dot(qd, ca.mtimes(system.mass_matrix, qd))
        return ca.Function("energy", [ca.vertcat(q, qd)], [kinetic + potential_energy(self.tree, q)])

    def model(self, settings=None):
        """The planner's Model of this robot (hard contact in the step, relaxed gradient)."""
        from ciddp.planner.model import Model, ModelSettings, rigid_body_system
        return Model(self.name, rigid_body_system(self), settings or ModelSettings(),
                     u_min=self.u_min, u_max=self.u_max, nominal_control=self.nominal_control,
                     contact_names=self.contact_names)


def check_robot_data(robot: Robot) -> None:
    """Raise ValueError naming the first field of a Robot that is inconsistent with the others.

    What MuJoCo can check (masses against the MJCF, sites) is for
    ``ciddp check-robot``; this is what the robot file alone must get right.
    """
    def fail(message):
        raise ValueError(f"robot {robot.name!r}: {message}")

    def unique(kind, names):
        seen = set()
        for n in names:
            if n in seen:
                fail(f"two {kind} named {n!r}")
            seen.add(n)

    def known(what, name, names, kind):
        if name not in names:
            fail(f"{what}: {name!r} is not one of the {kind} ({', '.join(names)})")

    if not NAME_PATTERN.fullmatch(robot.name):
        fail("name must be a letter then letters, digits or underscores (it names the planner's "
             "compiled functions)")
    unique("joints", robot.joint_names)
    unique("actuators", robot.control_names)
    unique("contacts", robot.contact_names)
    if robot.dim not in (2, 3):
        fail(f"dim must be 2 (planar) or 3, got {robot.dim!r}")
    q = ca.SX.sym("q", robot.nq)
    points = robot.points(q)
    dim = robot.dim
    bad_points = [n for n, v in points.items() if not (isinstance(v, ca.SX) and v.numel() == dim)]
    if bad_points:
        value = points[bad_points[0]]
        got = f"{type(value).__name__} of shape {getattr(value, 'shape', '?')}"
        fail(f"point {bad_points[0]!r}: points(q) must map each name to an SX of {dim} entries "
             f"({'x, z' if dim == 2 else 'x, y, z'}), got a {got}")
    point_names = tuple(points)
    for j in robot.joints:
        if not j.lower < j.upper:
            fail(f"joint {j.name!r}: lower ({j.lower}) must be below upper ({j.upper})")
        if j.armature < 0:
            fail(f"joint {j.name!r}: armature must be >= 0, got {j.armature}")
    for a in robot.actuators:
        known(f"actuator {a.name!r} joint", a.joint, robot.joint_names, "joints")
        if not (a.lower < a.upper and math.isfinite(a.lower) and math.isfinite(a.upper)):
            fail(f"actuator {a.name!r}: limit must be a finite L > 0 or a pair lower < upper, got {a.limit}")
    for c in robot.contacts:
        known(f"contact {c.name!r} point", c.point, point_names, "points")
        if not c.mu >= 0:
            fail(f"contact {c.name!r}: mu must be >= 0, got {c.mu}")
        if not (c.radius >= 0 and math.isfinite(c.radius)):
            fail(f"contact {c.name!r}: radius must be a finite number >= 0, got {c.radius}")
    known("base_body", robot.base_body, [b.name for b in robot.tree.bodies], "bodies")
    known("base_point", robot.base_point, point_names, "points")
    for role in ("pitch", "roll", "yaw"):
        joint = getattr(robot, role)
        if joint is not None:
            known(role, joint, robot.joint_names, "joints")
            if not robot.joints[robot.joint_index(joint)].angle:
                fail(f"{role}: joint {joint!r} is not an angle (angle=True): the summary reads it in rad")
    if not (math.isfinite(robot.fall_height) and robot.fall_pitch > 0):
        fail(f"fall_height must be finite and fall_pitch > 0, got {robot.fall_height}, {robot.fall_pitch}")
    for field_name, n in (("standing", robot.nx), ("nominal_control", robot.nu)):
        value = np.asarray(getattr(robot, field_name), dtype=float)
        if value.shape != (n,) or not np.all(np.isfinite(value)):
            fail(f"{field_name}: must be {n} finite numbers, got {getattr(robot, field_name)}")
    drawn = [p for link in robot.drawing.links for p in link] + [p for p, _ in robot.drawing.boxes]
    for name in drawn + [robot.drawing.reference_point]:
        known("drawing point", name, point_names, "points")
    for g in robot.goals:
        for joint, _, _ in g.targets:
            known(f"goal {g.name!r} joint", joint, robot.joint_names, "joints")


class PointEvaluator:
    """Every named point of a robot for many states: Q[T, nq] -> [T, P, dim] ((x, z) or (x, y, z), m).

    One CasADi map over CHUNK states bound once to numpy buffers
    (Function.buffer): converting arguments per call would cost ten times the
    evaluation itself."""

    CHUNK = 64

    def __init__(self, robot: Robot):
        q = ca.SX.sym("q", robot.nq)
        points = robot.points(q)
        self.names = tuple(points)
        stacked = ca.densify(ca.horzcat(*points.values()))             # (dim, P)
        self.dim = dim = robot.dim
        self.function = ca.Function("points", [q], [stacked], ["q"], ["points"])
        mapped = self.function.map(self.CHUNK)                          # (nq, CHUNK) -> (dim, CHUNK * P)
        # C-order [CHUNK, nq] is CasADi's column-major (nq, CHUNK); [CHUNK * P, dim] is (dim, CHUNK * P).
        self._q = np.zeros((self.CHUNK, robot.nq))
        self._p = np.zeros((self.CHUNK * len(self.names), dim))
        self._buffer, self._evaluate = mapped.buffer()
        self._buffer.set_arg(0, memoryview(self._q))
        self._buffer.set_res(0, memoryview(self._p))

    def __call__(self, Q: np.ndarray) -> np.ndarray:
        T, P, dim = len(Q), len(self.names), self.dim
        out = np.empty((T, P, dim))
        for a in range(0, T, self.CHUNK):
            b = min(a + self.CHUNK, T)
            self._q[:b - a] = Q[a:b]
            self._evaluate()
            out[a:b] = self._p.reshape(self.CHUNK, P, dim)[:b - a]
        return out
