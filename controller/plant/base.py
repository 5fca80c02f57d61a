"""The plant's interface and what every plant shares: the Plant protocol, its errors, its settings
(PlantSettings, Push), the robot's kinematics at plant speed, and PlantBase, the common step
(clipping, latency, noise, pushes, counters, the finiteness checks) that each plant completes
with its own state and its own advance.

Both plants take a :class:`ciddp.planner.robot.Robot` and speak the planner's coordinates
and signs: ``x = [q; qd]`` in the robot's joint order, ``u`` in its actuator
order (N m / N). One step of either plant is one ``settings.dt`` (1 ms):

    commanded u --clip to limits--> latency (k steps) --+ noise, clip--> applied u

Every perturbation (noise, pushes, base mass, friction, latency) comes from
:class:`PlantSettings` and is seeded: the same seed gives a bit-identical
trajectory, and ``reset`` restarts the random stream.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ciddp.planner.compiled import FastCall
from ciddp.planner.robot import Robot
from ciddp.planner.settings import check as check_settings
from ciddp.planner.settings import setting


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
    impulse: tuple[float, ...] = setting()  # (x, z) for a planar robot, (x, y, z) for a 3-D one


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


class Kinematics:
    """The robot's named points as compiled-speed numpy calls: contact heights, push map."""

    def __init__(self, robot: Robot):
        q = ca.SX.sym("q", robot.nq)
        points = robot.points(q)
        heights = ca.vertcat(*[points[c.point][-1] for c in robot.contacts]) if robot.contacts else ca.SX(0, 1)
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
        """J_base(q)^T, (nq, dim): the generalised impulse of a push (px, pz) or (px, py, pz) on the base."""
        return np.asarray(self._push_map(np.asarray(q, float)))

    def points(self, q) -> dict[str, np.ndarray]:
        """Every named point's (x, z) (or (x, y, z)) at q."""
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
    axes = "(px, pz)" if robot.dim == 2 else "(px, py, pz)"
    for push in settings.pushes:
        if not isinstance(push, Push) or len(push.impulse) != robot.dim:
            raise ValueError(f"plant.pushes: {push!r} is not a Push(time >= 0, impulse={axes}) "
                             f"for the {robot.dim}-D robot {robot.name!r}")
        check_settings(push, "plant.pushes")


def _push_schedule(pushes, dt: float, dim: int = 2) -> dict[int, np.ndarray]:
    """{plant step index: summed impulse (px, pz) or (px, py, pz)}: a push acts in the step nearest its time."""
    schedule: dict[int, np.ndarray] = {}
    for push in pushes:
        i = int(round(push.time / dt))
        schedule[i] = schedule.get(i, np.zeros(dim)) + np.asarray(push.impulse, dtype=float)
    return schedule


class PlantBase:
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
        self.dim = robot.dim  # rows of a contact force and entries of a push: 2 (x, z) or 3 (x, y, z)
        self._pushes = _push_schedule(settings.pushes, self.dt, self.dim)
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


