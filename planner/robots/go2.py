"""A Go2-class quadruped: Unitree Go2's published numbers on a six-joint floating base.

Everything physical is in ``mjcf/go2.xml`` (its header lists the numbers and the two
that were chosen); this file says only what the MJCF cannot: the four feet that touch
the ground and their friction, the base, the summary's pitch and roll joints and the
scenario defaults. The nominal control is derived: the torques that hold the standing
keyframe on four feet (``planner.statics``). nq = 18:
``q = (x, y, z, yaw, pitch, roll, FL_abduct, FL_flex, FL_knee, FR_..., RL_..., RR_...)``,
``u`` the 12 joint torques in that leg order (abduction and flexion +-23.7 N m, knee +-45.43 N m).
"""

from ciddp.planner.mjcf_robot import GroundContact, RobotFromMJCF

LEGS = ("FL", "FR", "RL", "RR")

ROBOT = RobotFromMJCF(
    name="go2",
    mjcf="../../mjcf/go2.xml",
    base_body="trunk",
    base_point="base",
    # The friction box inscribed in the MJCF's circular cone (mu 0.8 / sqrt 2), as hopper3d's:
    # a plan that pushes along a corner of the circumscribed box asks for a force the plant lacks.
    contacts=tuple(GroundContact(leg, geom=leg, mu=0.566) for leg in LEGS),
    standing="stand",
    nominal_control="standing",
    pitch="pitch", roll="roll", yaw="yaw",
    fall_height=0.12,   # m: the trunk origin below this (standing: 0.287 m) is on its knees
    camera_height=0.3, camera_distance=1.6,
    scenario_defaults={"model.dt": 0.02, "mpc.horizon": 25, "mpc.rate_hz": 40.0},
)
