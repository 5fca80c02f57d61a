"""The RP hopper: planar, 4 DOF, 2 actuators, one foot (the seed paper's robot).

``q = (x, z, theta, r)``: base horizontal position, base (hip) height, hip
angle from the vertical (theta > 0 swings the foot towards +x) and leg length
(hip to foot). ``u = (tau, f)``: hip torque, leg force (f > 0 extends the leg).
The base translates but does not rotate; the ground is z = 0.

Everything physical is in ``mjcf/hopper.xml`` (joints, ranges, motors, masses,
inertias, lengths, the foot, the standing keyframe): the planner reads M(q),
c(q, qd), the named points (its sites) and the foot's contact rows from its
kinematic tree. This file says only what the MJCF cannot: that the robot is
planar, which site touches the ground, the base, the drawing and the scenario
defaults. The nominal control is derived: the leg force that holds the standing
keyframe (base and thigh; the ground carries the shank).
"""

from ciddp.planner.mjcf_robot import GroundContact, RobotFromMJCF
from ciddp.planner.robot import Drawing

ROBOT = RobotFromMJCF(
    name="hopper",
    mjcf="../../mjcf/hopper.xml",
    dim=2,
    base_body="base",
    # A point foot at the leg's end (the site), with the foot geom's friction.
    contacts=(GroundContact("foot", geom="foot", site="foot"),),
    standing="stand",
    nominal_control="standing",
    drawing=Drawing(links=(("base", "foot"),), boxes=(("base", (0.08, 0.05, 0.04)),),
                    reference_point="base", camera_height=0.32, camera_distance=1.0),
    fall_height=0.15,  # m: half the standing base height: the base is on the ground
    scenario_defaults={"mpc.horizon": 50, "mpc.rate_hz": 200.0},
)
