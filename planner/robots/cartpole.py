"""The cart-pole: the contact-free baseline.

``q = (x, theta)``: cart position on a frictionless rail, pole angle with
theta = 0 hanging and pi upright (theta > 0 swings the pole's tip towards +x
from hanging). ``u = (F,)``: horizontal force on the cart. The rail is at
z = 0 (the MJCF's floor is a metre below it, for looks only).

Everything physical is in ``mjcf/cartpole.xml`` (the joints, the motor, the masses,
the pole's inertia and its sites): the planner reads M(q), c(q, qd) and the named
points from its kinematic tree. This file says what the MJCF cannot: that the robot
is planar, the hanging start, the upright goal, the drawing and the scenario defaults.
"""

import math

from ciddp.planner.mjcf_robot import RobotFromMJCF
from ciddp.planner.robot import Drawing, Goal

ROBOT = RobotFromMJCF(
    name="cartpole",
    mjcf="../../mjcf/cartpole.xml",
    dim=2,
    base_body="cart",
    contacts=(),
    standing=(0.0, 0.0, 0.0, 0.0),   # hanging at rest
    nominal_control=(0.0,),
    drawing=Drawing(links=(("cart", "tip"),), boxes=(("cart", (0.1, 0.06, 0.04)),),
                    reference_point="tip", camera_height=0.0, camera_distance=2.0),
    goals=(Goal("upright", (("theta", math.pi, 0.1), ("x", 0.0, 0.1)), hold_s=1.0),),
    scenario_defaults={"model.dt": 0.01, "mpc.horizon": 100, "mpc.rate_hz": 100.0},
)
