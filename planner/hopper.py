"""The RP hopper: planar, 4 DOF, 2 actuators, one foot.

``q = (x, z, theta, r)``: base horizontal position, base (hip) height, hip
angle from the vertical (theta > 0 swings the foot towards +x) and leg length
(hip to foot). ``u = (tau, f)``: hip torque, leg force (f > 0 extends the leg).
The base translates but does not rotate. Foot point
``p = (x + r sin theta, z - r cos theta)``, ground at z = 0.

M(q) and c(q, qd) are derived symbolically from the kinetic and potential
energy of the three bodies in :class:`HopperParams` (the table in DESIGN.md):
(:func:`planner.model.planar_bodies`: ``M = sum m Jp^T Jp + I Jw^T Jw``,
``c = sum m Jp^T (dJp/dt qd) + dV/dq``), with no hand-typed matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.model import ContactGeometry, Model, RigidBodySystem, planar_bodies

NQ, NU = 4, 2
STATE_NAMES = ("x", "z", "theta", "r", "xd", "zd", "thetad", "rd")
CONTROL_NAMES = ("tau", "f")


@dataclass(frozen=True)
class HopperParams:
    """The hopper's physical numbers: the one table the planner and mjcf/hopper.xml share."""

    base_mass: float = 3.0            # kg, at (x, z)
    thigh_mass: float = 0.3           # kg, turns with theta
    thigh_com: float = 0.10           # m down the leg from the hip
    thigh_inertia: float = 0.002      # kg m^2 about its COM
    shank_mass: float = 0.2           # kg, slides with r; COM at the foot point
    shank_inertia: float = 0.001      # kg m^2 about its COM
    mu: float = 0.8                   # foot-ground friction
    gravity: float = 9.81             # m/s^2
    tau_max: float = 10.0             # N m, hip torque limit
    f_max: float = 80.0               # N, leg force limit
    theta_max: float = 0.8            # rad, hip range is [-theta_max, theta_max]
    r_min: float = 0.15               # m
    r_max: float = 0.45               # m
    stand_z: float = 0.3              # m, standing base height
    stand_r: float = 0.3              # m, standing leg length

    @property
    def total_mass(self) -> float:
        return self.base_mass + self.thigh_mass + self.shank_mass

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.tau_max, self.f_max])

    def standing_state(self, x: float = 0.0) -> np.ndarray:
        return np.array([x, self.stand_z, 0.0, self.stand_r, 0, 0, 0, 0], dtype=float)


def rigid_body_system(p: HopperParams = HopperParams()) -> RigidBodySystem:
    q = ca.SX.sym("q", NQ)
    qd = ca.SX.sym("qd", NQ)
    x, z, th, r = q[0], q[1], q[2], q[3]
    leg_dir = ca.vertcat(ca.sin(th), -ca.cos(th))
    base = ca.vertcat(x, z)
    turns_with_theta = ca.DM([[0, 0, 1, 0]])
    bodies = [  # (mass, COM position, rotational inertia about the COM, d angle / dq)
        (p.base_mass, base, 0.0, turns_with_theta * 0),
        (p.thigh_mass, base + p.thigh_com * leg_dir, p.thigh_inertia, turns_with_theta),
        (p.shank_mass, base + r * leg_dir, p.shank_inertia, turns_with_theta),
    ]
    M, bias = planar_bodies(q, qd, bodies, p.gravity)

    foot = base + r * leg_dir
    # Contact frame rows: normal (+z) first, then tangential (+x).
    J_contact = ca.vertcat(ca.jacobian(foot[1], q), ca.jacobian(foot[0], q))
    actuation = np.array([[0, 0], [0, 0], [1, 0], [0, 1]], dtype=float)
    return RigidBodySystem(q, qd, M, bias, actuation,
                           ContactGeometry(phi=foot[1], jacobian=J_contact, mu=p.mu))


class HopperModel(Model):
    """The hopper Model plus numpy kinematics for checks against MuJoCo."""

    def __init__(self, params: HopperParams, **settings):
        system = rigid_body_system(params)
        super().__init__("hopper", system, u_min=-params.u_max, u_max=params.u_max, **settings)
        self.params = params
        q = system.q
        foot_z, foot_x = system.contact.jacobian[0, :], system.contact.jacobian[1, :]
        foot = ca.vertcat(q[0] + q[3] * ca.sin(q[2]), q[1] - q[3] * ca.cos(q[2]))
        self._foot = ca.Function("foot", [q], [foot])
        self._foot_jac = ca.Function("foot_jacobian", [q], [ca.densify(ca.vertcat(foot_x, foot_z))])

    def _rebuilt(self, settings: dict) -> "HopperModel":
        return HopperModel(self.params, **settings)

    def nominal_control(self) -> np.ndarray:
        """Standing: no hip torque, the leg carrying base and thigh (the ground carries the shank)."""
        p = self.params
        return np.array([0.0, (p.base_mass + p.thigh_mass) * p.gravity])

    def foot_position(self, q) -> np.ndarray:
        """Foot point (x, z) in the world, (2,)."""
        return np.asarray(self._foot(np.asarray(q, float))).ravel()

    def foot_jacobian(self, q) -> np.ndarray:
        """d foot (x, z) / dq, 2x4 (row 0: x, row 1: z)."""
        return np.asarray(self._foot_jac(np.asarray(q, float)))

    def energy(self, x) -> float:
        """Kinetic plus potential energy (J), for conservation checks."""
        q, qd = np.asarray(x[:NQ], float), np.asarray(x[NQ:], float)
        p = self.params
        foot = self.foot_position(q)
        thigh_z = q[1] - p.thigh_com * np.cos(q[2])
        potential = p.gravity * (p.base_mass * q[1] + p.thigh_mass * thigh_z + p.shank_mass * foot[1])
        return 0.5 * qd @ self.mass_matrix(q) @ qd + potential


def make_model(params: HopperParams = HopperParams(), *, dt: float = 0.005, rho: float = 0.1,
               rho_sep: float = 0.01, integrator: str = "semi_implicit") -> HopperModel:
    """The planner's hopper: hard contact in the step, relaxed gradient (rho, rho_sep)."""
    return HopperModel(params, dt=dt, rho=rho, rho_sep=rho_sep, integrator=integrator)
