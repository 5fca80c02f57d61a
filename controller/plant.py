"""The plant: the robot the MPC drives. MujocoPlant (the "real robot") and
ModelPlant (the planner's own model: the no-mismatch twin).

Both take a :class:`planner.robot.Robot` and speak the planner's coordinates
and signs: ``x = [q; qd]`` in the robot's joint order, ``u`` in its actuator
order (N m / N). One step of either plant is one ``settings.dt`` (1 ms):

    commanded u --clip to limits--> latency (k steps) --+ noise, clip--> applied u

Every perturbation (noise, pushes, base mass, friction, latency) comes from
:class:`PlantSettings` and is seeded: the same seed gives a bit-identical
trajectory, and ``reset`` restarts the random stream.

This module is the only place in the project that steps MuJoCo in a closed loop
(controller/baselines.py steps it too, for its finite-difference linearisation).
"""

from __future__ import annotations

import ctypes
import math
import warnings
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from planner.compiled import FastCall
from planner.robot import Robot
from planner.settings import check as check_settings
from planner.settings import setting

KINDS = ("mujoco", "model")
MAX_VALUE = 1e10  # a state or acceleration entry beyond this has diverged (MuJoCo's mjMAXVAL)


class PlantError(RuntimeError):
    """The plant cannot go on: a bad MJCF file, a non-finite control or state."""


class PlantDiverged(PlantError):
    """The simulation diverged (a state or acceleration beyond MAX_VALUE, or not finite): the run ends
    there, its trace and log up to the step before."""


@dataclass(frozen=True)
class Push:
    """An impulse (N s) on the robot's base body at a time (s)."""

    time: float = setting(rule=">= 0")
    impulse: tuple[float, float] = setting()  # (x, z)


@dataclass(frozen=True)
class PlantSettings:
    """Scenario table: [plant]. Every perturbation is seeded by the scenario's seed."""

    kind: str = setting("mujoco", choices=KINDS)     # "mujoco" | "model"
    dt: float = setting(0.001, "> 0")                # s, plant step
    mjcf: str | None = None                          # path; None: the robot's own MJCF
    actuator_noise: tuple[float, ...] | None = setting(None, ">= 0", length="nu")  # uniform +-a per actuator; None: none
    mass_scale: float = setting(1.0, "> 0")          # scales the base body's mass and inertia
    friction: float | None = setting(None, ">= 0")   # every contact's mu; None: the robot's own
    latency_steps: int = setting(0, ">= 0")          # control applied k plant steps late
    pushes: tuple[Push, ...] = setting(default_factory=tuple)


class ContactReading(NamedTuple):
    """Ground force on each contact over the last step, force[K, 2] (N; normal +z,
    tangential +x), and each contact point's height now, height[K] (m, the planner's
    phi: negative when penetrating)."""

    force: np.ndarray
    height: np.ndarray


@runtime_checkable
class Plant(Protocol):
    """What the MPC loop needs of a robot. Arrays are (nx,) / (nu,), SI units."""

    robot: Robot
    dt: float
    nx: int
    nu: int
    n_contacts: int          # K: the rows of contact()'s force and height
    u_min: np.ndarray
    u_max: np.ndarray
    time: float              # s, steps * dt
    steps: int               # plant steps since reset
    saturated_steps: int     # steps in which a commanded control was clipped (the summary's saturation
                             # counts applied controls at a limit instead: it is read from the trace)

    def reset(self, x0) -> None: ...

    def step(self, u) -> np.ndarray:
        """Advance one dt; returns the control actually applied (latency, clip, noise)."""

    def state(self) -> np.ndarray: ...

    def contact(self) -> ContactReading: ...


# ---------------------------------------------------------------------- robot kinematics
class Kinematics:
    """The robot's named points as compiled-speed numpy calls: contact heights, push map."""

    def __init__(self, robot: Robot):
        q = ca.SX.sym("q", robot.nq)
        points = robot.points(q)
        heights = ca.vertcat(*[points[c.point][1] for c in robot.contacts]) if robot.contacts else ca.SX(0, 1)
        self.heights_function = ca.Function("contact_heights", [q], [ca.densify(heights)])
        self._heights = FastCall(self.heights_function, [robot.nq], [len(robot.contacts)])
        # d(base point)/dq, transposed: a push p (N s) on the base is J^T p in joint space.
        self._push_map = ca.Function("push_map", [q], [ca.densify(ca.jacobian(points[robot.base_point], q).T)])
        self._points = robot.point_function()
        self.point_names = robot.point_names

    def contact_heights(self, q) -> np.ndarray:
        """Heights [K] of the contact points above the ground (a copy)."""
        f = self._heights
        f.inputs[0][:] = q
        return f()[0].copy()

    def push_map(self, q) -> np.ndarray:
        """J_base(q)^T, (nq, 2): the generalised impulse of a push (px, pz) on the base."""
        return np.asarray(self._push_map(np.asarray(q, float)))

    def points(self, q) -> dict[str, np.ndarray]:
        """Every named point's (x, z) at q."""
        P = np.asarray(self._points(np.asarray(q, float)))
        return {name: P[:, k] for k, name in enumerate(self.point_names)}


def plant_robot(robot: Robot, settings: PlantSettings) -> Robot:
    """The robot as this plant builds it: base mass and friction perturbed."""
    return robot.with_mass_scale(settings.mass_scale).with_friction(settings.friction)


def _validate(robot: Robot, settings: PlantSettings, nu: int) -> None:
    """Settings errors a user can make, as ValueError naming the field."""
    check_settings(settings, "plant")
    if settings.friction is not None and not robot.contacts:
        raise ValueError(f"plant.friction: is set but robot {robot.name!r} has no contacts")
    if settings.actuator_noise is not None and len(settings.actuator_noise) != nu:
        raise ValueError(f"plant.actuator_noise: must be {nu} amplitudes for {robot.name!r}, "
                         f"got {settings.actuator_noise!r}")
    for push in settings.pushes:
        if not isinstance(push, Push) or len(push.impulse) != 2:
            raise ValueError(f"plant.pushes: {push!r} is not a Push(time >= 0, impulse=(px, pz))")
        check_settings(push, "plant.pushes")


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

    def __init__(self, robot: Robot, settings: PlantSettings, seed: int, u_min, u_max):
        self.robot = robot
        self.settings = settings
        self.seed = seed
        self.dt = float(settings.dt)
        self.nq, self.nx = robot.nq, robot.nx
        self.n_contacts = len(robot.contacts)
        self.u_min = np.asarray(u_min, dtype=float).copy()
        self.u_max = np.asarray(u_max, dtype=float).copy()
        self.nu = self.u_min.size
        _validate(robot, settings, self.nu)
        self.kinematics = Kinematics(robot)
        self._noise = None if settings.actuator_noise is None else np.asarray(settings.actuator_noise, float)
        self._pushes = _push_schedule(settings.pushes, self.dt)
        self.steps = 0
        self.saturated_steps = 0

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""
        return self.steps * self.dt

    def reset(self, x0=None) -> None:
        """Back to state x0 (default: the robot's standing state) at time 0, random stream restarted."""
        x0 = self._checked_state(self.robot.standing if x0 is None else x0, "reset")
        self._rng = np.random.default_rng(self.seed)
        self._queue = deque(np.zeros(self.nu) for _ in range(self.settings.latency_steps))
        self.steps = 0
        self.saturated_steps = 0
        self._reset_state(x0)

    def step(self, u) -> np.ndarray:
        """Advance one dt under the commanded control u (nu,); returns the control applied."""
        u = self._control_vector(u)
        if not math.isfinite(u.dot(u)):  # one dot product: cheaper than isfinite + all
            raise self._control_error(u)
        commanded = np.minimum(np.maximum(u, self.u_min), self.u_max)
        if np.count_nonzero(commanded != u):
            self.saturated_steps += 1
        applied = self._delayed(commanded)
        if self._noise is not None:
            applied = np.minimum(np.maximum(applied + self._draw_noise(), self.u_min), self.u_max)
        self._advance(applied, self._pushes.get(self.steps))
        self.steps += 1
        x = self.state()
        if not x.dot(x) < MAX_VALUE ** 2:  # False for NaN and Inf too
            raise self._state_error(x)
        return applied

    def _control_vector(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.shape != (self.nu,):
            u = u.reshape(-1)
            if u.shape != (self.nu,):
                raise ValueError(f"control must have {self.nu} entries, got shape {np.shape(u)}")
        return u

    def _draw_noise(self) -> np.ndarray:
        """This step's actuator error, uniform in [-a, a] (the applied control is clipped after it)."""
        return self._noise * (2.0 * self._rng.random(self.nu) - 1.0)

    def _control_error(self, u: np.ndarray) -> PlantError:
        return PlantError(f"step {self.steps}: control u = {u.tolist()} is not finite")

    def _state_error(self, x: np.ndarray) -> PlantDiverged:
        """The state after step (steps - 1) is not finite."""
        return PlantDiverged(f"step {self.steps - 1}: state is not finite (or beyond {MAX_VALUE:g}) "
                             f"after the step: x = {x.tolist()}")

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
# MuJoCo's warnings for what PlantDiverged reports itself, with the step and the state
# (its mjWARN_BADQACC, BADQVEL, BADQPOS).
MUJOCO_DIVERGENCE_WARNING = "Nan, Inf or huge value in Q"


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warnings as Python warnings, not lines on stdout and a MUJOCO_LOG.TXT in the
    current directory (its default); the divergence warning is left to PlantDiverged."""
    if MUJOCO_DIVERGENCE_WARNING not in message:
        warnings.warn(f"MuJoCo: {message.strip()}", RuntimeWarning, stacklevel=2)


def load_mjcf(path: Path):
    """MjModel from a file; a missing or malformed file is one PlantError line naming it."""
    import mujoco

    mujoco.set_mju_user_warning(_mujoco_warning)
    if not path.is_file():
        raise PlantError(f"{path}: MJCF file not found")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with a multi-line message
        message = " ".join(str(exc).split())
        raise PlantError(f"{path}: cannot load MJCF: {message}") from None


def mjcf_path(robot: Robot, settings: PlantSettings) -> Path:
    """settings.mjcf if given, else the robot's own MJCF."""
    return Path(settings.mjcf) if settings.mjcf is not None else robot.mjcf_path


class MujocoMap:
    """How a robot's names map onto a compiled MJCF: joint addresses and signs, actuators, bodies.

    planner q_i = sign_i * qpos[qpos_index_i]; u_k = ctrl_scale_k * ctrl[actuator_k].
    Building it checks every name and type, and raises PlantError naming what is wrong.
    """

    def __init__(self, robot: Robot, model, path: Path):
        import mujoco

        self._mj, self.model, self.path = mujoco, model, path
        data = mujoco.MjData(model)
        mujoco.mj_resetData(model, data)
        mujoco.mj_kinematics(model, data)  # data.xaxis: joint axes in the world at qpos0
        self._map_joints(robot, data)
        self._map_actuators(robot)
        self.base_body = self.id(mujoco.mjtObj.mjOBJ_BODY, robot.base_body, "body")
        self.contact_geoms = np.array([self.id(mujoco.mjtObj.mjOBJ_GEOM, c.geom, "geom")
                                       for c in robot.contacts], dtype=int)

    def id(self, kind, name: str, what: str) -> int:
        i = self._mj.mj_name2id(self.model, kind, name)
        if i < 0:
            raise PlantError(f"{self.path}: no {what} named {name!r} (the robot file needs it)")
        return i

    def site(self, name: str) -> int:
        """The id of the site named like a point, or -1 if the MJCF has none."""
        return self._mj.mj_name2id(self.model, self._mj.mjtObj.mjOBJ_SITE, name)

    def _map_joints(self, robot: Robot, data) -> None:
        mj, m = self._mj, self.model
        ids = [self.id(mj.mjtObj.mjOBJ_JOINT, j.name, "joint") for j in robot.joints]
        signs = []
        for jid, joint in zip(ids, robot.joints):
            if int(m.jnt_type[jid]) not in (int(mj.mjtJoint.mjJNT_SLIDE), int(mj.mjtJoint.mjJNT_HINGE)):
                raise PlantError(f"{self.path}: joint {joint.name!r} must be a slide or hinge joint")
            s = float(np.dot(data.xaxis[jid], joint.axis))
            if abs(abs(s) - 1) > 1e-9:
                raise PlantError(f"{self.path}: joint {joint.name!r} axis {data.xaxis[jid].tolist()} is not "
                                 f"along +-{list(joint.axis)} at qpos0")
            signs.append(math.copysign(1.0, s))
        if m.nq != len(ids) or m.nv != len(ids):
            others = [mj.mj_id2name(m, mj.mjtObj.mjOBJ_JOINT, j) or f"#{j}" for j in range(m.njnt) if j not in ids]
            raise PlantError(f"{self.path}: expected exactly the joints {robot.joint_names}, the model has nq = "
                             f"{m.nq}{f', with joints the robot file lacks: {others}' if others else ''}")
        self.joint_ids = np.array(ids)
        self.qpos_index = np.array([m.jnt_qposadr[j] for j in ids])
        self.dof_index = np.array([m.jnt_dofadr[j] for j in ids])
        self.signs = np.array(signs)
        n = np.arange(len(ids))
        self.identity = bool(np.all(self.qpos_index == n) and np.all(self.dof_index == n) and np.all(self.signs > 0))

    def _map_actuators(self, robot: Robot) -> None:
        """ctrl = u / scale for plain motors; limits from ctrlrange, in planner units."""
        mj, m = self._mj, self.model
        ids, scales, lo, hi = [], [], [], []
        for actuator in robot.actuators:
            aid = self.id(mj.mjtObj.mjOBJ_ACTUATOR, actuator.name, "actuator")
            k = robot.joint_index(actuator.joint)
            plain = (int(m.actuator_trntype[aid]) == int(mj.mjtTrn.mjTRN_JOINT)
                     and int(m.actuator_dyntype[aid]) == int(mj.mjtDyn.mjDYN_NONE)
                     and int(m.actuator_gaintype[aid]) == int(mj.mjtGain.mjGAIN_FIXED)
                     and int(m.actuator_biastype[aid]) == int(mj.mjtBias.mjBIAS_NONE))
            if not plain or m.actuator_trnid[aid, 0] != self.joint_ids[k]:
                raise PlantError(f"{self.path}: actuator {actuator.name!r} must be a motor on joint "
                                 f"{actuator.joint!r}")
            scale = self.signs[k] * m.actuator_gear[aid, 0] * m.actuator_gainprm[aid, 0]
            limits = (sorted(scale * m.actuator_ctrlrange[aid]) if m.actuator_ctrllimited[aid]
                      else (-math.inf, math.inf))
            ids.append(aid)
            scales.append(scale)
            lo.append(limits[0])
            hi.append(limits[1])
        self.actuator_ids, self.ctrl_scale = np.array(ids), np.array(scales)
        self.u_min, self.u_max = np.array(lo), np.array(hi)

    def set_state(self, data, x) -> None:
        """qpos / qvel from planner coordinates (no mj_forward)."""
        nq = len(self.signs)
        data.qpos[self.qpos_index] = self.signs * x[:nq]
        data.qvel[self.dof_index] = self.signs * x[nq:]


class MujocoPlant(_PlantBase):
    """The "real robot": the robot's MJCF simulated by MuJoCo, read in planner coordinates.

    ``model`` / ``data`` are the MjModel / MjData (perturbations applied).
    Joints, actuators, the base body and the contact geoms are found by name;
    each joint's sign is read from its axis, and every named point with a
    same-named site is checked against the planner's kinematics at load.
    """

    def __init__(self, robot: Robot, settings: PlantSettings = PlantSettings(), seed: int = 0, *,
                 native: bool = True):
        """native: step in C (NativeStep, the same numbers; falls back to Python with a warning
        where it cannot be compiled); False: the Python step."""
        import mujoco

        self._mj = mujoco
        self.path = mjcf_path(robot, settings)
        self.model = load_mjcf(self.path)
        self.data = mujoco.MjData(self.model)
        self.map = MujocoMap(robot, self.model, self.path)
        super().__init__(robot, settings, seed, self.map.u_min, self.map.u_max)
        self.qpos_index, self.dof_index, self.signs = self.map.qpos_index, self.map.dof_index, self.map.signs
        self._apply_perturbations()
        self._check_kinematics()
        self._force6 = np.zeros(6)
        self._geom_to_contact = {int(g): k for k, g in enumerate(self.map.contact_geoms)}
        # Views into MjData (they alias its memory): attribute lookups through
        # the bindings cost about a microsecond each, at 1 kHz in the hot loop.
        d = self.data
        self._qpos, self._qvel, self._qacc, self._ctrl = d.qpos, d.qvel, d.qacc, d.ctrl
        self._plain_ctrl = bool(np.array_equal(self.map.actuator_ids, np.arange(self.model.nu))
                                and np.all(self.map.ctrl_scale == 1.0))
        self._native = NativeStep.build(self) if native else None
        self._contact_fresh = False  # the native step's contact reading is of the current state
        self.reset()

    def _apply_perturbations(self) -> None:
        mj, m, s = self._mj, self.model, self.settings
        m.opt.timestep = self.dt
        base = self.map.base_body
        m.body_mass[base] *= s.mass_scale
        m.body_inertia[base] *= s.mass_scale
        if s.friction is not None:  # the contact geoms have priority in their contacts with the floor
            m.geom_friction[self.map.contact_geoms, 0] = s.friction
        mj.mj_setConst(m, self.data)  # constants that depend on the masses

    def _check_kinematics(self) -> None:
        """Every named point with a same-named site must sit where the planner puts it."""
        mj, d = self._mj, self.data
        robot = self.robot
        q = np.array(robot.standing[:robot.nq], float) + 0.05
        q = np.clip(q, [j.lower for j in robot.joints], [j.upper for j in robot.joints])
        self.set_state(np.concatenate([q, np.zeros(robot.nq)]))
        for name, point in self.kinematics.points(q).items():
            site = self.map.site(name)
            if site < 0:
                continue
            error = np.abs(d.site_xpos[site][[0, 2]] - point).max()
            if error > 1e-9:
                raise PlantError(f"{self.path}: site {name!r} is {error:.3g} m from the planner's point "
                                 f"{name!r} at q = {q.tolist()} (joint axes, signs or lengths differ)")
        mj.mj_resetData(self.model, d)

    # ----------------------------------------------------------- state
    def set_state(self, x) -> None:
        """Set qpos / qvel from planner coordinates and run mj_forward (no step)."""
        x = self._checked_state(x, "set_state")
        self.map.set_state(self.data, x)
        self._mj.mj_forward(self.model, self.data)
        self._contact_fresh = False

    def state(self) -> np.ndarray:
        if self.map.identity:  # qpos is already the planner's q (as in mjcf/*.xml): skip the gather
            return np.concatenate((self._qpos, self._qvel))
        return np.concatenate((self.signs * self._qpos[self.qpos_index], self.signs * self._qvel[self.dof_index]))

    def _reset_state(self, x0: np.ndarray) -> None:
        self._mj.mj_resetData(self.model, self.data)
        self.set_state(x0)  # mj_forward: contact() is defined before the first step
        if self._native is not None:
            self._native.reset()

    def step(self, u) -> np.ndarray:
        """Advance one dt under the commanded control u (nu,); returns the control applied."""
        native = self._native
        if native is None:
            return super().step(u)
        u = self._control_vector(u)
        native.u[:] = u
        if self._noise is not None:
            native.noise[:] = self._draw_noise()
        push = self._pushes.get(self.steps)
        if push is not None:
            native.push[:] = push / self.dt
        status = native.step(self._noise is not None, push is not None)
        self.saturated_steps += native.context.saturated
        self._contact_fresh = status == NativeStep.OK
        if status == NativeStep.CONTROL_NOT_FINITE:
            raise self._control_error(u)
        if status == NativeStep.ACCELERATION_DIVERGED:
            raise self._acceleration_error()
        self.steps += 1
        if status == NativeStep.STATE_DIVERGED:
            raise self._state_error(self.state())
        return native.applied.copy()

    def _advance(self, u: np.ndarray, push: np.ndarray | None) -> None:
        m, d = self.model, self.data
        if self._plain_ctrl:  # actuator i drives planner control i with gear 1 (mjcf/*.xml)
            self._ctrl[:] = u
        else:
            self._ctrl[self.map.actuator_ids] = u / self.map.ctrl_scale
        base = self.map.base_body
        if push is not None:  # an impulse delivered as a force at the base's COM over exactly one step
            d.xfrc_applied[base, [0, 2]] = push / self.dt
        self._mj.mj_step(m, d)
        if push is not None:
            d.xfrc_applied[base, :] = 0.0
        self._check_acceleration()

    def _check_acceleration(self) -> None:
        """MuJoCo's own divergence test (its mjWARN_BADQACC: a NaN or |qacc| > 1e10), made here
        because autoreset is disabled in mjcf/*.xml: raise, never reset and go on."""
        a = self._qacc
        if not a.dot(a) < MAX_VALUE ** 2:
            raise self._acceleration_error()

    def _acceleration_error(self) -> PlantDiverged:
        return PlantDiverged(f"step {self.steps}: MuJoCo acceleration diverged: qacc = {self._qacc.tolist()}, "
                             f"x = {self.state().tolist()}")

    # ----------------------------------------------------------- contact
    def contact(self) -> ContactReading:
        """Force on each contact geom summed over its contacts (from the last mj_step), in the world."""
        native = self._native
        if native is None:
            return self._read_contact()
        if not self._contact_fresh:
            native.read_contact()
            self._contact_fresh = True
        return ContactReading(native.force.copy(), native.height.copy())

    def _read_contact(self) -> ContactReading:
        force = np.zeros((self.n_contacts, 2))
        if self.n_contacts == 0:
            return ContactReading(force, np.zeros(0))
        m, d, index = self.model, self.data, self._geom_to_contact
        n = d.ncon
        if n:
            # The contact list's fields are arrays over all contacts: read them once
            # (one MjContact object per contact costs microseconds at 1 kHz).
            con = d.contact
            geom1, geom2, efc, frames = con.geom1, con.geom2, con.efc_address, con.frame
            for i in range(n):
                if efc[i] < 0:
                    continue
                g1, g2 = int(geom1[i]), int(geom2[i])
                k = index.get(g2, index.get(g1))
                if k is None:
                    continue
                self._mj.mj_contactForce(m, d, i, self._force6)
                f, axes = self._force6, frames[i]  # frame rows: normal, tangent 1, tangent 2
                sign = 1.0 if g2 in index else -1.0  # the force acts on geom2 along +normal
                force[k, 0] += sign * (f[0] * axes[2] + f[1] * axes[5] + f[2] * axes[8])
                force[k, 1] += sign * (f[0] * axes[0] + f[1] * axes[3] + f[2] * axes[6])
        q = self._qpos if self.map.identity else self.state()[: self.nq]
        return ContactReading(force, self.kinematics.contact_heights(q[: self.nq]))


# ---------------------------------------------------------------------- the step in C
class _Context(ctypes.Structure):
    """The C step's Context (controller/plant_step.c): the same fields in the same order."""

    _i, _pi, _pd = ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)
    _fields_ = [("m", ctypes.c_void_p), ("d", ctypes.c_void_p),
                ("nu", _i), ("nq", _i), ("n_contacts", _i), ("identity", _i), ("plain_ctrl", _i),
                ("base_body", _i), ("latency_steps", _i), ("queue_head", _i), ("has_noise", _i),
                ("has_push", _i), ("saturated", _i),
                ("qpos_index", _pi), ("dof_index", _pi), ("actuator_ids", _pi), ("geom_contact", _pi),
                ("signs", _pd), ("ctrl_scale", _pd), ("u_min", _pd), ("u_max", _pd),
                ("u", _pd), ("noise", _pd), ("push", _pd), ("queue", _pd), ("applied", _pd), ("x", _pd),
                ("force", _pd), ("height", _pd), ("q_work", _pd), ("heights_w", _pd),
                ("heights_iw", ctypes.POINTER(ctypes.c_longlong))]


class NativeStep:
    """A MujocoPlant's step as one C call (controller/plant_step.c): the Python step's numbers,
    bit for bit, without its numpy calls.

    The caller writes ``u`` (and ``noise``, ``push`` when the step has them),
    calls ``step`` and reads ``applied``; ``force``, ``height`` are the
    contact reading after the step (``read_contact`` makes it afresh).
    """

    OK, CONTROL_NOT_FINITE, ACCELERATION_DIVERGED, STATE_DIVERGED = 0, 1, 2, 3
    SOURCE = Path(__file__).with_name("plant_step.c")

    @classmethod
    def build(cls, plant: "MujocoPlant") -> "NativeStep | None":
        """Compile (or find in the cache) the C step for this plant's robot; None (with one warning)
        where it cannot be built."""
        import mujoco
        from planner.compiled import compile_library, generate_source

        package = Path(mujoco.__file__).parent
        libraries = sorted(package.glob("libmujoco.so*")) + sorted(package.glob("libmujoco*.dylib"))
        if not libraries or not (package / "include" / "mujoco" / "mujoco.h").is_file():
            warnings.warn(f"stepping MuJoCo from Python (slower): the mujoco package at {package} has no "
                          f"C library or headers to build the C step against", RuntimeWarning, stacklevel=3)
            return None
        heights = plant.kinematics.heights_function
        source = (f"/* mujoco {mujoco.__version__} */\n" + generate_source([heights], "contact_heights")
                  + cls.SOURCE.read_text())
        flags = ("-O2", "-ffp-contract=off", "-fPIC", "-shared", f"-I{package / 'include'}",
                 str(libraries[0]), f"-Wl,-rpath,{package}", "-lm")
        path, _ = compile_library(source, f"ciddp_plant_{plant.robot.name}", flags=flags,
                                  fallback="stepping MuJoCo from Python")
        if path is None:
            return None
        try:
            return cls(path, plant, heights)
        except OSError as err:  # built, but the system cannot load it (e.g. libmujoco not found)
            warnings.warn(f"stepping MuJoCo from Python (slower): cannot load {path}: {err}", RuntimeWarning,
                          stacklevel=3)
            return None

    def __init__(self, library: Path, plant: "MujocoPlant", heights: ca.Function):
        lib = ctypes.CDLL(str(library))
        self._step, self._read = lib.ciddp_plant_step, lib.ciddp_read_contact
        self._step.argtypes = self._read.argtypes = [ctypes.POINTER(_Context)]
        self._step.restype, self._read.restype = ctypes.c_int, None
        nu, nq, K = plant.nu, plant.nq, plant.n_contacts
        mj_map, model = plant.map, plant.model
        geom_contact = np.full(model.ngeom, -1, dtype=np.intc)
        geom_contact[mj_map.contact_geoms] = np.arange(K)
        z = np.zeros
        self.u, self.noise, self.push, self.applied = z(nu), z(nu), z(2), z(nu)
        self.x, self.force, self.height = z(2 * nq), z((K, 2)), z(K)
        self._queue = z((max(plant.settings.latency_steps, 1), nu))
        ints = {"qpos_index": mj_map.qpos_index, "dof_index": mj_map.dof_index,
                "actuator_ids": mj_map.actuator_ids, "geom_contact": geom_contact}
        doubles = {"signs": mj_map.signs, "ctrl_scale": mj_map.ctrl_scale, "u_min": plant.u_min,
                   "u_max": plant.u_max, "u": self.u, "noise": self.noise, "push": self.push,
                   "queue": self._queue, "applied": self.applied, "x": self.x, "force": self.force,
                   "height": self.height, "q_work": z(nq), "heights_w": z(max(heights.sz_w(), 1))}
        # The C reads these arrays through pointers: they must live as long as the context.
        self._arrays = {**{k: np.ascontiguousarray(v, dtype=np.intc) for k, v in ints.items()},
                        **{k: np.ascontiguousarray(v, dtype=np.float64) for k, v in doubles.items()},
                        "heights_iw": z(max(heights.sz_iw(), 1), dtype=np.longlong)}
        pointers = {k: a.ctypes.data_as(dict(_Context._fields_)[k]) for k, a in self._arrays.items()}
        self.context = _Context(m=plant.model._address, d=plant.data._address, nu=nu, nq=nq, n_contacts=K,
                                identity=int(mj_map.identity), plain_ctrl=int(plant._plain_ctrl),
                                base_body=mj_map.base_body, latency_steps=plant.settings.latency_steps,
                                **pointers)
        self._plant = plant  # its MjModel and MjData: the C holds their addresses
        self._context_ref = ctypes.byref(self.context)

    def reset(self) -> None:
        """An empty command queue (zeros), as after the plant's reset."""
        self._queue[:] = 0.0
        self.context.queue_head = 0

    def step(self, noise: bool, push: bool) -> int:
        """One plant step; returns OK or the divergence found (CONTROL_NOT_FINITE, ...)."""
        c = self.context
        c.has_noise, c.has_push = noise, push
        return self._step(self._context_ref)

    def read_contact(self) -> None:
        """force and height of the current state."""
        self._read(self._context_ref)


# ---------------------------------------------------------------------- the twin
class ModelPlant(_PlantBase):
    """The planner's own hard-contact model stepped at the plant rate: no model mismatch
    (apart from the perturbations in the settings, applied to the robot's table)."""

    def __init__(self, robot: Robot, settings: PlantSettings = PlantSettings(), seed: int = 0):
        from planner.model import ModelSettings
        self.model = plant_robot(robot, settings).model(ModelSettings(dt=settings.dt))
        super().__init__(robot, settings, seed, self.model.u_min, self.model.u_max)
        # model.impulse() through Python CasADi costs ~100 us; bound buffers cost ~1 us.
        self._impulse = FastCall(self.model.impulse_function, [self.nx, self.nu],
                                 [2 * self.n_contacts, self.n_contacts])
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
            x[self.nq:] += np.linalg.solve(self.model.mass_matrix(x[: self.nq]), self.kinematics.push_map(x[: self.nq]) @ push)
        self._last = (x, u.copy())
        self._x = self.model.step(x, u)

    def contact(self) -> ContactReading:
        """The hard impulse of the last step divided by dt, and the contact heights now."""
        if self.n_contacts == 0:
            return ContactReading(np.zeros((0, 2)), np.zeros(0))
        f = self._impulse
        f.inputs[0][:], f.inputs[1][:] = self._last
        lam = f()[0].reshape(self.n_contacts, 2)  # (normal, tangential) impulse per contact, N s
        return ContactReading(lam / self.dt, self.kinematics.contact_heights(self._x[: self.nq]))


def make_plant(robot: Robot, settings: PlantSettings = PlantSettings(), seed: int = 0, *,
               native: bool = True) -> Plant:
    """The plant settings.kind names: "mujoco" (MujocoPlant) or "model" (ModelPlant).

    native: MujocoPlant's step in C (the same numbers as its Python step, False)."""
    if settings.kind == "mujoco":
        return MujocoPlant(robot, settings, seed, native=native)
    if settings.kind == "model":
        return ModelPlant(robot, settings, seed)
    raise ValueError(f"plant.kind: expected one of {', '.join(KINDS)}, got {settings.kind!r}")
