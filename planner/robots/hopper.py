"""The RP hopper: planar, 4 DOF, 2 actuators, one foot (the seed paper's robot).

``q = (x, z, theta, r)``: base horizontal position, base (hip) height, hip
angle from the vertical (theta > 0 swings the foot towards +x) and leg length
(hip to foot). ``u = (tau, f)``: hip torque, leg force (f > 0 extends the leg).
The base translates but does not rotate. Foot point
``p = (x + r sin theta, z - r cos theta)``, ground at z = 0.

The MJCF replica is ``mjcf/hopper.xml``; ``ciddp check-robot hopper`` holds
the two together.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ciddp.planner.robot import Actuator, Body, Contact, Drawing, Joint, Robot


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
        bodies=(Body("base", p.base_mass, 0.0, com="base"),
                Body("thigh", p.thigh_mass, p.thigh_inertia, com="thigh_com", angle="leg"),
                Body("shank", p.shank_mass, p.shank_inertia, com="foot", angle="leg")),
        contacts=(Contact("foot", point="foot", geom="foot", mu=p.mu),),
        mjcf="../../mjcf/hopper.xml",
        base_body="base", base_point="base",
        standing=(0.0, p.stand_z, 0.0, p.stand_r, 0.0, 0.0, 0.0, 0.0),
        # Standing: no hip torque, the leg carrying base and thigh (the ground carries the shank).
        nominal_control=(0.0, (p.base_mass + p.thigh_mass) * p.gravity),
        drawing=Drawing(links=(("base", "foot"),), boxes=(("base", (0.08, 0.05, 0.04)),),
                        reference_point="base", camera_height=0.32, camera_distance=1.0),
        gravity=p.gravity,
        fall_height=0.15,  # m: half the standing base height: the base is on the ground
        scenario_defaults={"mpc.horizon": 50, "mpc.rate_hz": 200.0},
        params=p,
    )


ROBOT = make_robot()
