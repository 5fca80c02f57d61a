"""The RP hopper: planar, 4 DOF, 2 actuators, one foot (the seed paper's robot).

``q = (x, z, theta, r)``: base horizontal position, base (hip) height, hip
angle from the vertical (theta > 0 swings the foot towards +x) and leg length
(hip to foot). ``u = (tau, f)``: hip torque, leg force (f > 0 extends the leg).
The base translates but does not rotate. Foot point
``p = (x + r sin theta, z - r cos theta)``, ground at z = 0.

The masses, inertias and COM offsets live in ``mjcf/hopper.xml`` alone: M(q)
and c(q, qd) come from its kinematic tree (``dynamics_from_mjcf``:
planner.tree's CRBA and RNEA). This file keeps what the MJCF cannot say: the
planar coordinates and their signs, the named points (the contact's among
them), the standing state and nominal control, the drawing and the scenario
defaults. ``ciddp check-robot hopper`` holds the points, limits and the
planar contact Jacobian against the MJCF.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from ciddp.planner.robot import Actuator, Contact, Drawing, Joint, Robot


@dataclass(frozen=True)
class HopperParams:
    """The hopper's numbers the MJCF does not hold for the planner (its masses it does: mjcf/hopper.xml)."""

    thigh_com: float = 0.10           # m down the leg from the hip: the point drawn and checked (site thigh_com)
    carried_mass: float = 3.3         # kg: base + thigh, what the leg carries standing (the nominal control;
                                      # tests/test_robots.py holds it to the MJCF's masses)
    mu: float = 0.8                   # foot-ground friction
    gravity: float = 9.81             # m/s^2
    tau_max: float = 10.0             # N m, hip torque limit
    f_max: float = 80.0               # N, leg force limit
    theta_max: float = 0.8            # rad, hip range is [-theta_max, theta_max]
    r_min: float = 0.15               # m
    r_max: float = 0.45               # m
    stand_z: float = 0.3              # m, standing base height
    stand_r: float = 0.3              # m, standing leg length


def make_robot(p: HopperParams = HopperParams()) -> Robot:
    def points(q):
        x, z, th, r = q[0], q[1], q[2], q[3]
        base = ca.vertcat(x, z)
        leg_dir = ca.vertcat(ca.sin(th), -ca.cos(th))
        return {"base": base, "thigh_com": base + p.thigh_com * leg_dir, "foot": base + r * leg_dir}

    def angles(q):
        return {"leg": q[2]}

    return Robot(
        name="hopper",
        joints=(Joint("x", (1, 0, 0)), Joint("z", (0, 0, 1)),
                # theta about -y swings a downward leg towards +x; r slides down the leg.
                Joint("theta", (0, -1, 0), -p.theta_max, p.theta_max, angle=True),
                Joint("r", (0, 0, -1), p.r_min, p.r_max)),
        actuators=(Actuator("tau", "theta", p.tau_max), Actuator("f", "r", p.f_max)),
        points=points, angles=angles,
        bodies=(), dynamics_from_mjcf=True,
        contacts=(Contact("foot", point="foot", geom="foot", mu=p.mu),),
        mjcf="../../mjcf/hopper.xml",
        base_body="base", base_point="base",
        standing=(0.0, p.stand_z, 0.0, p.stand_r, 0.0, 0.0, 0.0, 0.0),
        # Standing: no hip torque, the leg carrying base and thigh (the ground carries the shank).
        nominal_control=(0.0, p.carried_mass * p.gravity),
        drawing=Drawing(links=(("base", "foot"),), boxes=(("base", (0.08, 0.05, 0.04)),),
                        reference_point="base", camera_height=0.32, camera_distance=1.0),
        gravity=p.gravity,
        fall_height=0.15,  # m: half the standing base height: the base is on the ground
        scenario_defaults={"mpc.horizon": 50, "mpc.rate_hz": 200.0},
        params=p,
        file=Path(__file__),  # the MJCF (its dynamics) resolves next to this file before the registry locates it
    )


ROBOT = make_robot()
