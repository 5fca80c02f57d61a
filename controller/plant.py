"""The plant: the robot the MPC drives. MujocoPlant (the "real robot") and
ModelPlant (the planner's own model: the no-mismatch twin).

Both speak the planner's coordinates and signs: ``x = [q; qd]`` with the
hopper's ``q = (x, z, theta, r)`` or the cart-pole's ``q = (x, theta)``, and
``u`` in N m / N. One step of either plant is one ``settings.dt`` (1 ms):

    commanded u --clip to limits--> latency (k steps) --+ noise, clip--> applied u

Every perturbation (noise, pushes, base mass, friction, latency) comes from
:class:`PlantSettings` and is seeded: the same seed gives a bit-identical
trajectory, and ``reset`` restarts the random stream.

This module is the only place in the project that steps MuJoCo.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from planner import cartpole, hopper
from planner.compiled import FastCall

REPO_ROOT = Path(__file__).resolve().parent.parent
KINDS = ("mujoco", "model")
MAX_VALUE = 1e10  # a state or acceleration entry beyond this has diverged (MuJoCo's mjMAXVAL)


class PlantError(RuntimeError):
    """The plant cannot go on: a bad MJCF file, a non-finite control or state."""


@dataclass(frozen=True)
class Push:
    """An impulse (N s) on the base at a time (s)."""

    time: float
    impulse: tuple[float, float]  # (x, z)


@dataclass(frozen=True)
class PlantSettings:
    """Scenario table: [plant]. Every perturbation is seeded by the scenario's seed."""

    kind: str = "mujoco"                        # "mujoco" | "model"
    dt: float = 0.001                           # s, plant step
    mjcf: str | None = None                     # path; None: mjcf/<robot>.xml
    actuator_noise: tuple[float, ...] | None = None  # uniform +-a per actuator (N m or N); None: none
    mass_scale: float = 1.0                     # scales the base mass
    friction: float | None = None               # foot-ground mu; None: the robot's table
    latency_steps: int = 0                      # control applied k plant steps late
    pushes: tuple[Push, ...] = field(default_factory=tuple)


class ContactReading(NamedTuple):
    """Ground force on the foot over the last step (N; normal +z, tangential +x)
    and the foot height now (m, the planner's phi: negative when penetrating).

    A NamedTuple rather than a frozen dataclass: it is made 1000 times a
    simulated second, and a tuple is several times cheaper to build."""

    normal: float
    tangential: float
    foot_height: float


NO_FOOT = ContactReading(0.0, 0.0, math.inf)


@runtime_checkable
class Plant(Protocol):
    """What the MPC loop needs of a robot. Arrays are (nx,) / (nu,), SI units."""

    dt: float
    nx: int
    nu: int
    u_min: np.ndarray
    u_max: np.ndarray
    time: float              # s, steps * dt
    steps: int               # plant steps since reset
    saturated_steps: int     # steps in which a commanded control was clipped

    def reset(self, x0) -> None: ...

    def step(self, u) -> np.ndarray:
        """Advance one dt; returns the control actually applied (latency, clip, noise)."""

    def state(self) -> np.ndarray: ...

    def contact(self) -> ContactReading: ...


# ---------------------------------------------------------------------- robots
@dataclass(frozen=True)
class _Robot:
    """How a robot's MJCF names map onto the planner's coordinates."""

    module: object                      # planner.hopper or planner.cartpole
    joints: tuple[str, ...]             # MJCF joint names in planner q order
    axes: tuple[tuple[float, float, float], ...]  # each joint's world axis for +q at qpos0
    actuators: tuple[str, ...]          # MJCF actuator names in planner u order
    actuated: tuple[str, ...]           # the joint each actuator drives
    base: str                           # body that mass_scale and pushes act on
    push_map: tuple[tuple[float, float], ...]  # d(base x, z)/dq transposed: (nq, 2)
    foot_geom: str | None = None
    foot_site: str | None = None


ROBOTS = {
    "hopper": _Robot(
        hopper, joints=("x", "z", "theta", "r"),
        # theta about -y swings a downward leg towards +x; r slides down the leg.
        axes=((1, 0, 0), (0, 0, 1), (0, -1, 0), (0, 0, -1)),
        actuators=("tau", "f"), actuated=("theta", "r"), base="base",
        push_map=((1, 0), (0, 1), (0, 0), (0, 0)), foot_geom="foot", foot_site="foot"),
    "cartpole": _Robot(
        cartpole, joints=("x", "theta"), axes=((1, 0, 0), (0, -1, 0)),
        actuators=("F",), actuated=("x",), base="cart", push_map=((1, 0), (0, 0))),
}


def _robot(name: str) -> _Robot:
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; expected one of {', '.join(ROBOTS)}")
    return ROBOTS[name]


def planner_params(robot: str, settings: PlantSettings):
    """The robot's parameter table with the plant's base mass and friction applied."""
    _robot(robot)
    if robot == "hopper":
        p = hopper.HopperParams()
        p = replace(p, base_mass=p.base_mass * settings.mass_scale)
        return p if settings.friction is None else replace(p, mu=float(settings.friction))
    p = cartpole.CartPoleParams()
    return replace(p, cart_mass=p.cart_mass * settings.mass_scale)


def default_state(robot: str) -> np.ndarray:
    """Hopper standing, cart-pole hanging at rest."""
    if robot == "hopper":
        return hopper.HopperParams().standing_state()
    return np.zeros(2 * cartpole.NQ)


def _foot_height(robot: str, x: np.ndarray) -> float:
    """The planner's phi = z - r cos(theta); inf for a robot without a foot."""
    if robot != "hopper":
        return math.inf
    return float(x[1] - x[3] * math.cos(x[2]))


def _validate(robot: str, settings: PlantSettings, nu: int) -> None:
    """Settings errors a user can make, as ValueError naming the field."""
    s = settings
    if s.kind not in KINDS:
        raise ValueError(f"plant kind {s.kind!r} unknown; expected one of {', '.join(KINDS)}")
    if not (math.isfinite(s.dt) and s.dt > 0):
        raise ValueError(f"plant dt must be a positive number of seconds, got {s.dt!r}")
    if not (math.isfinite(s.mass_scale) and s.mass_scale > 0):
        raise ValueError(f"plant mass_scale must be positive, got {s.mass_scale!r}")
    if isinstance(s.latency_steps, bool) or not isinstance(s.latency_steps, int) or s.latency_steps < 0:
        raise ValueError(f"plant latency_steps must be an integer >= 0, got {s.latency_steps!r}")
    if s.friction is not None:
        if ROBOTS[robot].foot_geom is None:
            raise ValueError(f"plant friction is set but robot {robot!r} has no foot contact")
        if not (math.isfinite(s.friction) and s.friction >= 0):
            raise ValueError(f"plant friction must be >= 0, got {s.friction!r}")
    if s.actuator_noise is not None:
        a = np.asarray(s.actuator_noise, dtype=float)
        if a.shape != (nu,) or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"plant actuator_noise must be {nu} amplitudes >= 0 for {robot!r}, "
                             f"got {s.actuator_noise!r}")
    for push in s.pushes:
        if (not isinstance(push, Push) or not math.isfinite(push.time) or push.time < 0
                or len(push.impulse) != 2 or not all(math.isfinite(v) for v in push.impulse)):
            raise ValueError(f"plant pushes: {push!r} is not a Push(time >= 0, impulse=(px, pz))")


def _push_schedule(pushes, dt: float) -> dict[int, np.ndarray]:
    """{plant step index: summed impulse (px, pz)}: a push acts in the step nearest its time."""
    schedule: dict[int, np.ndarray] = {}
    for push in pushes:
        i = int(round(push.time / dt))
        schedule[i] = schedule.get(i, np.zeros(2)) + np.asarray(push.impulse, dtype=float)
    return schedule


# ---------------------------------------------------------------------- common loop
class _PlantBase:
    """Clipping, latency, noise, pushes, counters and the finiteness checks."""

    def __init__(self, robot: str, settings: PlantSettings, seed: int, nq: int, u_min, u_max):
        self.robot = robot
        self.settings = settings
        self.seed = seed
        self.dt = float(settings.dt)
        self.nq, self.nx = nq, 2 * nq
        self.u_min = np.asarray(u_min, dtype=float).copy()
        self.u_max = np.asarray(u_max, dtype=float).copy()
        self.nu = self.u_min.size
        _validate(robot, settings, self.nu)
        self._noise = None if settings.actuator_noise is None else np.asarray(settings.actuator_noise, float)
        self._pushes = _push_schedule(settings.pushes, self.dt)
        self.steps = 0
        self.saturated_steps = 0

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""
        return self.steps * self.dt

    def reset(self, x0=None) -> None:
        """Back to state x0 (default: standing / hanging) at time 0, random stream restarted."""
        x0 = default_state(self.robot) if x0 is None else self._checked_state(x0, "reset")
        self._rng = np.random.default_rng(self.seed)
        self._queue = deque(np.zeros(self.nu) for _ in range(self.settings.latency_steps))
        self.steps = 0
        self.saturated_steps = 0
        self._reset_state(x0)

    def step(self, u) -> np.ndarray:
        """Advance one dt under the commanded control u (nu,); returns the control applied."""
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (self.nu,):
            raise ValueError(f"control must have {self.nu} entries, got shape {np.shape(u)}")
        if not math.isfinite(u.dot(u)):  # one dot product: cheaper than isfinite + all
            raise PlantError(f"step {self.steps}: control u = {u.tolist()} is not finite")
        commanded = np.minimum(np.maximum(u, self.u_min), self.u_max)
        if np.count_nonzero(commanded != u):
            self.saturated_steps += 1
        applied = self._delayed(commanded)
        if self._noise is not None:  # actuator error, uniform in [-a, a], kept within the physical limit
            noise = self._noise * (2.0 * self._rng.random(self.nu) - 1.0)
            applied = np.minimum(np.maximum(applied + noise, self.u_min), self.u_max)
        self._advance(applied, self._pushes.get(self.steps))
        self.steps += 1
        x = self.state()
        if not x.dot(x) < MAX_VALUE ** 2:  # False for NaN and Inf too
            raise PlantError(f"step {self.steps - 1}: state is not finite (or beyond {MAX_VALUE:g}) "
                             f"after the step: x = {x.tolist()}")
        return applied

    def _delayed(self, commanded: np.ndarray) -> np.ndarray:
        if not self._queue:
            return commanded
        self._queue.append(commanded)
        return self._queue.popleft()

    def _checked_state(self, x, what: str) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.nx,):
            raise ValueError(f"{what}: state must have {self.nx} entries, got shape {np.shape(x)}")
        if not np.all(np.isfinite(x)):
            raise PlantError(f"{what}: state x = {x.tolist()} is not finite")
        return x.copy()

    # subclasses
    def _reset_state(self, x0: np.ndarray) -> None:
        raise NotImplementedError

    def _advance(self, u: np.ndarray, push: np.ndarray | None) -> None:
        raise NotImplementedError

    def state(self) -> np.ndarray:
        raise NotImplementedError


# ---------------------------------------------------------------------- MuJoCo
def mjcf_path(robot: str, settings: PlantSettings) -> Path:
    """settings.mjcf (relative paths from the repository root) or mjcf/<robot>.xml."""
    path = Path(settings.mjcf) if settings.mjcf is not None else Path("mjcf") / f"{robot}.xml"
    return path if path.is_absolute() else REPO_ROOT / path


def load_mjcf(path: Path):
    """MjModel from a file; a missing or malformed file is one PlantError line naming it."""
    import mujoco

    if not path.is_file():
        raise PlantError(f"{path}: MJCF file not found")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with a multi-line message
        message = " ".join(str(exc).split())
        raise PlantError(f"{path}: cannot load MJCF: {message}") from None


class MujocoPlant(_PlantBase):
    """The "real robot": the MJCF simulated by MuJoCo, read in planner coordinates.

    ``model`` / ``data`` are the MjModel / MjData (perturbations applied).
    Joints and actuators are found by name; each joint's sign is read from its
    axis and the whole map is checked against the planner's kinematics at load.
    """

    def __init__(self, robot: str, settings: PlantSettings = PlantSettings(), seed: int = 0):
        import mujoco

        self._mj = mujoco
        spec = _robot(robot)
        self.path = mjcf_path(robot, settings)
        self.model = load_mjcf(self.path)
        self.data = mujoco.MjData(self.model)
        self._map_joints(spec)
        u_min, u_max = self._map_actuators(spec)
        super().__init__(robot, settings, seed, len(spec.joints), u_min, u_max)
        self._apply_perturbations(spec)
        self._check_kinematics()
        self._force6 = np.zeros(6)
        # Views into MjData (they alias its memory): attribute lookups through
        # the bindings cost about a microsecond each, at 1 kHz in the hot loop.
        d = self.data
        self._qpos, self._qvel, self._qacc, self._ctrl = d.qpos, d.qvel, d.qacc, d.ctrl
        self._plain_ctrl = (np.array_equal(self._actuator_ids, np.arange(self.model.nu))
                            and np.all(self._ctrl_scale == 1.0))
        self.reset()

    # ----------------------------------------------------------- load-time mapping
    def _id(self, kind, name: str, what: str) -> int:
        i = self._mj.mj_name2id(self.model, kind, name)
        if i < 0:
            raise PlantError(f"{self.path}: no {what} named {name!r} (robot needs it)")
        return i

    def _map_joints(self, spec: _Robot) -> None:
        """qpos / qvel addresses and signs: planner q_i = sign_i * qpos[adr_i]."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        mj.mj_kinematics(m, d)  # d.xaxis: joint axes in the world at qpos0
        ids = [self._id(mj.mjtObj.mjOBJ_JOINT, n, "joint") for n in spec.joints]
        signs = []
        for jid, name, axis in zip(ids, spec.joints, spec.axes):
            if int(m.jnt_type[jid]) not in (int(mj.mjtJoint.mjJNT_SLIDE), int(mj.mjtJoint.mjJNT_HINGE)):
                raise PlantError(f"{self.path}: joint {name!r} must be a slide or hinge joint")
            s = float(np.dot(d.xaxis[jid], axis))
            if abs(abs(s) - 1) > 1e-9:
                raise PlantError(f"{self.path}: joint {name!r} axis {d.xaxis[jid].tolist()} is not along "
                                 f"+-{list(axis)} at qpos0")
            signs.append(math.copysign(1.0, s))
        self._joint_ids = np.array(ids)
        self.qpos_index = np.array([m.jnt_qposadr[j] for j in ids])
        self.dof_index = np.array([m.jnt_dofadr[j] for j in ids])
        self.signs = np.array(signs)
        if m.nq != len(ids) or m.nv != len(ids):
            raise PlantError(f"{self.path}: expected exactly the joints {spec.joints}, model has nq = {m.nq}")
        n = np.arange(len(ids))
        self._identity = bool(np.all(self.qpos_index == n) and np.all(self.dof_index == n) and np.all(self.signs > 0))

    def _map_actuators(self, spec: _Robot):
        """ctrl = u / scale for plain motors; limits from ctrlrange, in planner units."""
        mj, m = self._mj, self.model
        ids, scales, lo, hi = [], [], [], []
        for name, joint in zip(spec.actuators, spec.actuated):
            aid = self._id(mj.mjtObj.mjOBJ_ACTUATOR, name, "actuator")
            k = spec.joints.index(joint)
            plain = (int(m.actuator_trntype[aid]) == int(mj.mjtTrn.mjTRN_JOINT)
                     and int(m.actuator_dyntype[aid]) == int(mj.mjtDyn.mjDYN_NONE)
                     and int(m.actuator_gaintype[aid]) == int(mj.mjtGain.mjGAIN_FIXED)
                     and int(m.actuator_biastype[aid]) == int(mj.mjtBias.mjBIAS_NONE))
            if not plain or m.actuator_trnid[aid, 0] != self._joint_ids[k]:
                raise PlantError(f"{self.path}: actuator {name!r} must be a motor on joint {joint!r}")
            scale = self.signs[k] * m.actuator_gear[aid, 0] * m.actuator_gainprm[aid, 0]
            limits = (sorted(scale * m.actuator_ctrlrange[aid]) if m.actuator_ctrllimited[aid]
                      else (-math.inf, math.inf))
            ids.append(aid)
            scales.append(scale)
            lo.append(limits[0])
            hi.append(limits[1])
        self._actuator_ids, self._ctrl_scale = np.array(ids), np.array(scales)
        return np.array(lo), np.array(hi)

    def _apply_perturbations(self, spec: _Robot) -> None:
        mj, m, s = self._mj, self.model, self.settings
        m.opt.timestep = self.dt
        self._base = self._id(mj.mjtObj.mjOBJ_BODY, spec.base, "body")
        m.body_mass[self._base] *= s.mass_scale
        m.body_inertia[self._base] *= s.mass_scale
        self._foot_geom = None
        if spec.foot_geom is not None:
            self._foot_geom = self._id(mj.mjtObj.mjOBJ_GEOM, spec.foot_geom, "geom")
            self._id(mj.mjtObj.mjOBJ_SITE, spec.foot_site, "site")
            if s.friction is not None:  # the foot geom has priority in the foot-floor contact
                m.geom_friction[self._foot_geom, 0] = s.friction
        mj.mj_setConst(m, self.data)  # constants that depend on the masses

    def _check_kinematics(self) -> None:
        """The map must reproduce the planner's geometry; catches sign and offset mistakes."""
        mj, d = self._mj, self.data
        if self.robot == "hopper":
            q = np.array([0.1, 0.5, 0.3, 0.25])
            self.set_state(np.concatenate([q, np.zeros(4)]))
            mujoco_foot = d.site(ROBOTS["hopper"].foot_site).xpos[[0, 2]]
            planner_foot = np.array([q[0] + q[3] * math.sin(q[2]), q[1] - q[3] * math.cos(q[2])])
            error = np.abs(mujoco_foot - planner_foot).max()
        else:
            q = np.array([0.1, 0.3])
            self.set_state(np.concatenate([q, np.zeros(2)]))
            pole = d.body("pole").xipos - d.body("cart").xpos
            error = max(abs(d.body("cart").xpos[0] - q[0]), abs(math.atan2(pole[0], -pole[2]) - q[1]))
        if error > 1e-9:
            raise PlantError(f"{self.path}: kinematics do not match the planner's coordinates "
                             f"(error {error:.3g} at q = {q.tolist()})")
        mj.mj_resetData(self.model, d)

    # ----------------------------------------------------------- state
    def set_state(self, x) -> None:
        """Set qpos / qvel from planner coordinates and run mj_forward (no step)."""
        x = self._checked_state(x, "set_state")
        self.data.qpos[self.qpos_index] = self.signs * x[: self.nq]
        self.data.qvel[self.dof_index] = self.signs * x[self.nq:]
        self._mj.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        if self._identity:  # qpos is already the planner's q (as in mjcf/*.xml): skip the gather
            return np.concatenate((self._qpos, self._qvel))
        return np.concatenate((self.signs * self._qpos[self.qpos_index], self.signs * self._qvel[self.dof_index]))

    def _reset_state(self, x0: np.ndarray) -> None:
        self._mj.mj_resetData(self.model, self.data)
        self.set_state(x0)  # mj_forward: contact() is defined before the first step

    def _advance(self, u: np.ndarray, push: np.ndarray | None) -> None:
        m, d = self.model, self.data
        if self._plain_ctrl:  # actuator i drives planner control i with gear 1 (mjcf/*.xml)
            self._ctrl[:] = u
        else:
            self._ctrl[self._actuator_ids] = u / self._ctrl_scale
        if push is not None:  # an impulse delivered as a force over exactly one step
            d.xfrc_applied[self._base, [0, 2]] = push / self.dt
        self._mj.mj_step(m, d)
        if push is not None:
            d.xfrc_applied[self._base, :] = 0.0
        self._check_acceleration()

    def _check_acceleration(self) -> None:
        """MuJoCo's own divergence test (its mjWARN_BADQACC: a NaN or |qacc| > 1e10), made here
        because autoreset is disabled in mjcf/*.xml: raise, never reset and go on."""
        a = self._qacc
        if not a.dot(a) < MAX_VALUE ** 2:
            raise PlantError(f"step {self.steps}: MuJoCo acceleration diverged: qacc = {a.tolist()}, "
                             f"x = {self.state().tolist()}")

    # ----------------------------------------------------------- contact
    def contact(self) -> ContactReading:
        """Force on the foot summed over its contacts (from the last mj_step), rotated to the world."""
        if self._foot_geom is None:
            return NO_FOOT
        m, d, foot = self.model, self.data, self._foot_geom
        normal = tangential = 0.0
        n = d.ncon
        if n:
            # The contact list's fields are arrays over all contacts: read them once
            # (one MjContact object per contact costs microseconds at 1 kHz).
            con = d.contact
            geom1, geom2, efc, frames = con.geom1, con.geom2, con.efc_address, con.frame
            for i in range(n):
                if efc[i] < 0 or foot not in (geom1[i], geom2[i]):
                    continue
                self._mj.mj_contactForce(m, d, i, self._force6)
                f, axes = self._force6, frames[i]  # frame rows: normal, tangent 1, tangent 2
                sign = 1.0 if geom2[i] == foot else -1.0  # the force acts on geom2 along +normal
                normal += sign * (f[0] * axes[2] + f[1] * axes[5] + f[2] * axes[8])
                tangential += sign * (f[0] * axes[0] + f[1] * axes[3] + f[2] * axes[6])
        q = self._qpos if self._identity else self.state()
        return ContactReading(float(normal), float(tangential), _foot_height(self.robot, q))


# ---------------------------------------------------------------------- the twin
class ModelPlant(_PlantBase):
    """The planner's own hard-contact model stepped at the plant rate: no model mismatch
    (apart from the perturbations in the settings, applied to its parameter table)."""

    def __init__(self, robot: str, settings: PlantSettings = PlantSettings(), seed: int = 0):
        spec = _robot(robot)
        self.params = planner_params(robot, settings)
        self.model = spec.module.make_model(self.params, dt=settings.dt)
        self._push_map = np.array(spec.push_map, dtype=float)
        super().__init__(robot, settings, seed, self.model.nq, self.model.u_min, self.model.u_max)
        # model.impulse() through Python CasADi costs ~100 us; bound buffers cost ~1 us.
        self._impulse = FastCall(self.model.impulse_function, [self.nx, self.nu], [2, 1])
        self.reset()

    def set_state(self, x) -> None:
        """Set the state (no step); the next contact() reads at it with zero control."""
        self._reset_state(self._checked_state(x, "set_state"))

    def state(self) -> np.ndarray:
        return self._x.copy()

    def _reset_state(self, x0: np.ndarray) -> None:
        self._x = x0.copy()
        self._last = (x0.copy(), np.zeros(self.nu))

    def _advance(self, u: np.ndarray, push: np.ndarray | None) -> None:
        x = self._x
        if push is not None:  # velocity jump M^-1 J_base^T p, before this step's contact
            x = x.copy()
            x[self.nq:] += np.linalg.solve(self.model.mass_matrix(x[: self.nq]), self._push_map @ push)
        self._last = (x, u.copy())
        self._x = self.model.step(x, u)

    def contact(self) -> ContactReading:
        """The hard impulse of the last step divided by dt, and the foot height now."""
        if not self.model.has_contact:
            return NO_FOOT
        f = self._impulse
        f.inputs[0][:], f.inputs[1][:] = self._last
        lam = f()[0]  # (normal, tangential) impulse in N s, as model.impulse returns it
        return ContactReading(float(lam[0]) / self.dt, float(lam[1]) / self.dt, _foot_height(self.robot, self._x))


def make_plant(robot: str, settings: PlantSettings = PlantSettings(), seed: int = 0) -> Plant:
    """The plant settings.kind names: "mujoco" (MujocoPlant) or "model" (ModelPlant)."""
    _robot(robot)
    if settings.kind == "mujoco":
        return MujocoPlant(robot, settings, seed)
    if settings.kind == "model":
        return ModelPlant(robot, settings, seed)
    raise ValueError(f"plant kind {settings.kind!r} unknown; expected one of {', '.join(KINDS)}")
