"""A sagittal (planar) quadruped: a pitching trunk and two legs, 7 DOF, 4 actuators, 2 feet.

Each leg lumps a left/right pair of a real quadruped into one. ``q = (x, z,
pitch, hip_front, knee_front, hip_hind, knee_hind)``: the trunk's centre of
mass (x, z), its pitch (> 0 raises the front), then per leg the hip angle
from the trunk's downward normal and the knee angle relative to the thigh.
``u = (hip_front, knee_front, hip_hind, knee_hind)`` joint torques.

Planar, angles about -y positive (as the hopper): the trunk axis is
``(cos p, sin p)``, the hips sit at ``base +- hip_offset * axis``, a thigh
points along ``(sin(p + hip), -cos(p + hip))`` and its shank along
``(sin(p + hip + knee), -cos(p + hip + knee))``. The foot is a sphere at the
shank's end; its lowest point (centre - (0, foot_radius)) touches the ground.

The MJCF replica is ``mjcf/quadruped.xml``; ``ciddp check-robot quadruped``
holds the two together.

Besides the links, ``joint_armature``: the reflected rotor
inertia of each hip and knee motor (a geared motor's rotor turns gear-ratio
times faster than its joint, so it adds rotor inertia x ratio^2 there). The
table's links alone make an unloaded leg very light for its torque limits
(a shank about its knee ~0.0013 kg m^2 against 30 N m): without the rotors,
a swinging shank reaches 180 rad/s within 50 ms in the planner's rollouts,
and the bound and the pronk diverge within 2 s even with the planner's own
model as the plant (with single or multiple shooting alike). Real leg actuators carry this
inertia; leaving it out would model a robot that cannot be built.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ciddp.planner.statics import standing_control
from ciddp.planner.robot import Actuator, Body, Contact, Drawing, Joint, Robot

LEGS = ("front", "hind")


@dataclass(frozen=True)
class QuadrupedParams:
    """The quadruped's physical numbers: the one table the planner and mjcf/quadruped.xml share."""

    trunk_mass: float = 5.0           # kg
    trunk_inertia: float = 0.07       # kg m^2 about the COM (pitch)
    hip_offset: float = 0.2           # m, hips at +- this along the trunk axis (trunk length 0.4 m)
    thigh_mass: float = 0.4           # kg, each leg
    thigh_length: float = 0.2         # m, hip to knee; COM at mid-length
    thigh_inertia: float = 0.0013     # kg m^2 about its COM
    shank_mass: float = 0.1           # kg, each leg
    shank_length: float = 0.2         # m, knee to foot centre; COM at mid-length
    shank_inertia: float = 0.0003     # kg m^2 about its COM
    foot_radius: float = 0.02         # m, massless sphere at the shank's end
    mu: float = 0.8                   # foot-ground friction
    gravity: float = 9.81             # m/s^2
    hip_torque_max: float = 20.0      # N m
    knee_torque_max: float = 30.0     # N m
    # kg m^2 on each hip and knee, the motors' reflected inertia (see the module docstring):
    # a rotor of ~1e-4 kg m^2 (a 60-80 mm brushless motor sized for a few N m) behind a
    # ~7:1 gear reflects 1e-4 * 7^2 = 0.005 kg m^2; a lumped leg is a left/right pair,
    # two motors per joint: 0.01.
    joint_armature: float = 0.01
    hip_max: float = 1.6              # rad, hip range [-hip_max, hip_max]
    knee_min: float = -2.6            # rad, knee range [knee_min, knee_max]
    knee_max: float = -0.1
    stand_hip: float = 0.7            # rad: with the knee below, each foot under its hip
    stand_knee: float = -1.4          # rad

    @property
    def stand_height(self) -> float:
        """Trunk COM height standing on both feet at (stand_hip, stand_knee), pitch 0 (m)."""
        thigh = self.thigh_length * np.cos(self.stand_hip)
        shank = self.shank_length * np.cos(self.stand_hip + self.stand_knee)
        return float(thigh + shank + self.foot_radius)


def leg_points(p: QuadrupedParams, leg: str, hip_point, pitch, hip, knee) -> dict:
    """One leg's named points (SX (2,) each), from its hip point and angles."""
    thigh_dir = ca.vertcat(ca.sin(pitch + hip), -ca.cos(pitch + hip))
    shank_dir = ca.vertcat(ca.sin(pitch + hip + knee), -ca.cos(pitch + hip + knee))
    knee_point = hip_point + p.thigh_length * thigh_dir
    foot = knee_point + p.shank_length * shank_dir
    return {f"{leg}_hip": hip_point,
            f"{leg}_thigh_com": hip_point + 0.5 * p.thigh_length * thigh_dir,
            f"{leg}_knee": knee_point,
            f"{leg}_shank_com": knee_point + 0.5 * p.shank_length * shank_dir,
            f"{leg}_foot": foot,                                      # the sphere's centre
            f"{leg}_toe": foot - ca.vertcat(0, p.foot_radius)}       # its lowest point


def make_robot(p: QuadrupedParams = QuadrupedParams()) -> Robot:
    def points(q):
        x, z, pitch = q[0], q[1], q[2]
        base = ca.vertcat(x, z)
        axis = ca.vertcat(ca.cos(pitch), ca.sin(pitch))
        named = {"base": base}
        named.update(leg_points(p, "front", base + p.hip_offset * axis, pitch, q[3], q[4]))
        named.update(leg_points(p, "hind", base - p.hip_offset * axis, pitch, q[5], q[6]))
        return named

    def angles(q):
        pitch = q[2]
        return {"trunk": pitch,
                "front_thigh": pitch + q[3], "front_shank": pitch + q[3] + q[4],
                "hind_thigh": pitch + q[5], "hind_shank": pitch + q[5] + q[6]}

    joints = (Joint("x", (1, 0, 0)), Joint("z", (0, 0, 1)),
              # Every hinge turns about -y: a positive pitch raises the front, a positive
              # hip swings its leg towards +x, a negative knee folds the shank back.
              Joint("pitch", (0, -1, 0), angle=True))
    actuators = []
    bodies = [Body("trunk", p.trunk_mass, p.trunk_inertia, com="base", angle="trunk")]
    for leg in LEGS:
        joints += (Joint(f"hip_{leg}", (0, -1, 0), -p.hip_max, p.hip_max, angle=True,
                         armature=p.joint_armature),
                   Joint(f"knee_{leg}", (0, -1, 0), p.knee_min, p.knee_max, angle=True,
                         armature=p.joint_armature))
        actuators += [Actuator(f"hip_{leg}", f"hip_{leg}", p.hip_torque_max),
                      Actuator(f"knee_{leg}", f"knee_{leg}", p.knee_torque_max)]
        bodies += [Body(f"{leg}_thigh", p.thigh_mass, p.thigh_inertia, com=f"{leg}_thigh_com", angle=f"{leg}_thigh"),
                   Body(f"{leg}_shank", p.shank_mass, p.shank_inertia, com=f"{leg}_shank_com", angle=f"{leg}_shank")]

    standing_q = (0.0, p.stand_height, 0.0, p.stand_hip, p.stand_knee, p.stand_hip, p.stand_knee)
    robot = Robot(
        name="quadruped",
        joints=joints,
        actuators=tuple(actuators),
        points=points, angles=angles,
        bodies=tuple(bodies),
        # The toe (the sphere's lowest point) touches the ground; it moves with the
        # sphere's centre, so the centre's site has the contact's Jacobian.
        contacts=tuple(Contact(leg, point=f"{leg}_toe", geom=f"{leg}_foot", mu=p.mu, site=f"{leg}_foot")
                       for leg in LEGS),
        mjcf="../../mjcf/quadruped.xml",
        base_body="trunk", base_point="base",
        standing=standing_q + (0.0,) * 7,
        nominal_control=(0.0,) * 4,  # replaced below, once M, c and J can be derived from the robot
        drawing=Drawing(links=(("hind_hip", "front_hip"),
                               ("front_hip", "front_knee", "front_foot"),
                               ("hind_hip", "hind_knee", "hind_foot")),
                        reference_point="base", camera_height=0.3, camera_distance=1.5),
        gravity=p.gravity,
        pitch="pitch",
        fall_height=0.15, fall_pitch=1.0,  # below half its standing height, or tipped past ~57 degrees
        scenario_defaults={"model.dt": 0.01, "mpc.horizon": 40, "mpc.rate_hz": 100.0},
        params=p,
    )
    return dataclasses.replace(robot, nominal_control=tuple(float(v) for v in standing_control(robot)))


ROBOT = make_robot()
