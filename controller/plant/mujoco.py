"""MujocoPlant, the "real robot": the robot's MJCF simulated by MuJoCo and read in planner
coordinates; MujocoMap, how the robot's names map onto the compiled MJCF; loading an MJCF.

The plant modules are the only ones in the project that step MuJoCo in a closed loop
(controller/baselines.py steps it too, for its finite-difference linearisation).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from ciddp.controller.plant.base import MAX_VALUE, ContactReading, PlantBase, PlantDiverged, PlantError, PlantSettings
from ciddp.controller.plant.native import NativeStep
from ciddp.planner.robot import Robot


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


class MujocoPlant(PlantBase):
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
            error = np.abs(d.site_xpos[site][[0, 2] if self.dim == 2 else [0, 1, 2]] - point).max()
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
            d.xfrc_applied[base, [0, 2] if self.dim == 2 else [0, 1, 2]] = push / self.dt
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
        force = np.zeros((self.n_contacts, self.dim))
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
                if self.dim == 3:
                    force[k, 2] += sign * (f[0] * axes[1] + f[1] * axes[4] + f[2] * axes[7])
        q = self._qpos if self.map.identity else self.state()[: self.nq]
        return ContactReading(force, self.kinematics.contact_heights(q[: self.nq]))


