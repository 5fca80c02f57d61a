"""The 3-D hopper: the planar hopper's masses on a floating base, a universal hip and a slide leg.

Everything physical is in ``mjcf/hopper3d.xml`` (the model, the joints, the motors, the
standing keyframe); this file says only what the MJCF cannot: which geom touches the
ground and with what friction, the base body, the nominal control, the summary's pitch
and roll joints, and the scenario defaults. nq = 9:
``q = (x, y, z, yaw, pitch, roll, hip_roll, hip_pitch, r)`` (the floating base as six
1-DoF joints, R = Rz(yaw) Ry(pitch) Rx(roll); docs/design.md, "A 3-D robot from its MJCF"),
``u = (tau_roll, tau_pitch, f)`` (+-10 N m, +-10 N m, +-80 N).
"""

from ciddp.planner.mjcf_robot import GroundContact, RobotFromMJCF

BASE_MASS, THIGH_MASS, GRAVITY = 3.0, 0.3, 9.81  # kg, kg, m/s^2: the MJCF's numbers

ROBOT = RobotFromMJCF(
    name="hopper3d",
    mjcf="../../mjcf/hopper3d.xml",
    base_body="base",
    # The planner's friction box is the one inscribed in the MJCF's circular cone (mu 0.8 / sqrt 2):
    # with the circumscribed box (0.8) plans slid the foot along a box corner, a force the
    # plant's cone cannot give, and every run drifted diagonally (0.3 m in 3 s).
    contacts=(GroundContact("foot", geom="foot", mu=0.566),),
    standing="stand",
    # Standing: no hip torques, the leg carrying base and thigh (the ground carries the shank).
    nominal_control=(0.0, 0.0, (BASE_MASS + THIGH_MASS) * GRAVITY),
    pitch="pitch", roll="roll",
    fall_height=0.15,   # m: half the standing base height
    camera_height=0.32, camera_distance=1.2,
    scenario_defaults={"mpc.horizon": 50, "mpc.rate_hz": 200.0},
)
