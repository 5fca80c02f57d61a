"""The cart-pole: the contact-free baseline.

``q = (x, theta)``: cart position on a frictionless rail, pole angle with
theta = 0 hanging and pi upright (theta > 0 swings the pole's tip towards +x
from hanging). ``u = (F,)``: horizontal force on the cart. The rail is at
z = 0 (the MJCF's floor is a metre below it, for looks only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from ciddp.planner.robot import Actuator, Body, Drawing, Goal, Joint, Robot


@dataclass(frozen=True)
class CartPoleParams:
    """The cart-pole's physical numbers, shared with mjcf/cartpole.xml."""

    cart_mass: float = 1.0        # kg
    pole_mass: float = 0.3        # kg, uniform rod
    pole_com: float = 0.3         # m, pivot to COM (rod length 0.6 m)
    pole_inertia: float = 0.009   # kg m^2 about its COM (= m L^2 / 12)
    gravity: float = 9.81         # m/s^2
    force_max: float = 30.0       # N


def make_robot(p: CartPoleParams = CartPoleParams()) -> Robot:
    def points(q):
        x, th = q[0], q[1]
        return {"cart": ca.vertcat(x, 0),
                "pole_com": ca.vertcat(x + p.pole_com * ca.sin(th), -p.pole_com * ca.cos(th)),
                "tip": ca.vertcat(x + 2 * p.pole_com * ca.sin(th), -2 * p.pole_com * ca.cos(th))}

    def angles(q):
        return {"pole": q[1]}

    return Robot(
        name="cartpole",
        joints=(Joint("x", (1, 0, 0)), Joint("theta", (0, -1, 0), angle=True)),
        actuators=(Actuator("F", "x", p.force_max),),
        points=points, angles=angles,
        bodies=(Body("cart", p.cart_mass, 0.0, com="cart"),
                Body("pole", p.pole_mass, p.pole_inertia, com="pole_com", angle="pole")),
        contacts=(),
        mjcf="../../mjcf/cartpole.xml",
        base_body="cart", base_point="cart",
        standing=(0.0, 0.0, 0.0, 0.0),   # hanging at rest
        nominal_control=(0.0,),
        drawing=Drawing(links=(("cart", "tip"),), boxes=(("cart", (0.1, 0.06, 0.04)),),
                        reference_point="tip", camera_height=0.0, camera_distance=2.0),
        gravity=p.gravity,
        goals=(Goal("upright", (("theta", math.pi, 0.1), ("x", 0.0, 0.1)), hold_s=1.0),),
        scenario_defaults={"model.dt": 0.01, "mpc.horizon": 100, "mpc.rate_hz": 100.0},
        params=p,
    )


ROBOT = make_robot()
