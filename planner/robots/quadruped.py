"""A sagittal (planar) quadruped: a pitching trunk and two legs, 7 DOF, 4 actuators, 2 feet.

Each leg lumps a left/right pair of a real quadruped into one. ``q = (x, z,
pitch, hip_front, knee_front, hip_hind, knee_hind)``: the trunk's centre of
mass (x, z), its pitch (> 0 raises the front), then per leg the hip angle
from the trunk's downward normal and the knee angle relative to the thigh.
``u = (hip_front, knee_front, hip_hind, knee_hind)`` joint torques.

Everything physical is in ``mjcf/quadruped.xml`` (the links, the hips' and knees'
rotor inertia, the ranges, the motors, the feet, the standing keyframe): the planner
reads M(q), c(q, qd), the named points (its sites, and each foot sphere's lowest
point ``<leg>_contact``) and the feet's contact rows from its kinematic tree. This
file says what the MJCF cannot: that the robot is planar, which spheres touch the
ground, the base, the summary's pitch joint, the drawing and the scenario defaults.
The nominal control is derived: the torques that hold the standing keyframe on both
feet (``planner.statics``).
"""

from ciddp.planner.mjcf_robot import GroundContact, RobotFromMJCF
from ciddp.planner.robot import Drawing

LEGS = ("front", "hind")

ROBOT = RobotFromMJCF(
    name="quadruped",
    mjcf="../../mjcf/quadruped.xml",
    dim=2,
    base_body="trunk",
    base_point="base",
    # Each foot sphere's lowest point, sliding with the sphere's centre: the gaits were designed on
    # this point foot; the rolling term changes them (docs/design.md (C0)).
    contacts=tuple(GroundContact(leg, geom=f"{leg}_foot", rolling=False) for leg in LEGS),
    standing="stand",
    nominal_control="standing",
    drawing=Drawing(links=(("hind_hip", "front_hip"),
                           ("front_hip", "front_knee", "front_foot"),
                           ("hind_hip", "hind_knee", "hind_foot")),
                    reference_point="base", camera_height=0.3, camera_distance=1.5),
    pitch="pitch",
    fall_height=0.15, fall_pitch=1.0,  # below half its standing height, or tipped past ~57 degrees
    scenario_defaults={"model.dt": 0.01, "mpc.horizon": 40, "mpc.rate_hz": 100.0},
)
