"""The cart-pole: the contact-free baseline.

``q = (x, theta)``: cart position on a frictionless rail, pole angle with
theta = 0 hanging and pi upright (theta > 0 swings the pole's tip towards +x
from hanging). ``u = (F,)``: horizontal force on the cart. The rail is at
z = 0 (the MJCF's floor is a metre below it, for looks only).

The masses and the pole's inertia live in ``mjcf/cartpole.xml`` alone: M(q)
and c(q, qd) come from its kinematic tree (``dynamics_from_mjcf``). This file
keeps the planar coordinates, the named points, the force limit, the goal and
the drawing; ``ciddp check-robot cartpole`` holds the points and limits
against the MJCF.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from ciddp.planner.robot import Actuator, Drawing, Goal, Joint, Robot


@dataclass(frozen=True)
class CartPoleParams:
    """The cart-pole's numbers the planner's points and limits need (its masses: mjcf/cartpole.xml)."""

    pole_com: float = 0.3         # m, pivot to the pole's COM (site pole_com; the tip at twice it)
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
        bodies=(), dynamics_from_mjcf=True,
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
        file=Path(__file__),  # the MJCF (its dynamics) resolves next to this file before the registry locates it
    )


ROBOT = make_robot()
