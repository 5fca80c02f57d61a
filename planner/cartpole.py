"""The cart-pole: the contact-free baseline.

``q = (x, theta)``: cart position on a frictionless rail, pole angle with
theta = 0 hanging and pi upright (theta > 0 swings the pole's tip towards +x
from hanging). ``u = (F,)``: horizontal force on the cart.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.model import Model, RigidBodySystem, planar_bodies

NQ, NU = 2, 1
STATE_NAMES = ("x", "theta", "xd", "thetad")
CONTROL_NAMES = ("F",)


@dataclass(frozen=True)
class CartPoleParams:
    """The cart-pole's physical numbers, shared with mjcf/cartpole.xml."""

    cart_mass: float = 1.0        # kg
    pole_mass: float = 0.3        # kg, uniform rod
    pole_com: float = 0.3         # m, pivot to COM (rod length 0.6 m)
    pole_inertia: float = 0.009   # kg m^2 about its COM (= m L^2 / 12)
    gravity: float = 9.81         # m/s^2
    force_max: float = 30.0       # N

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.force_max])


def rigid_body_system(p: CartPoleParams = CartPoleParams()) -> RigidBodySystem:
    q = ca.SX.sym("q", NQ)
    qd = ca.SX.sym("qd", NQ)
    x, th = q[0], q[1]
    cart = ca.vertcat(x, 0)
    pole = ca.vertcat(x + p.pole_com * ca.sin(th), -p.pole_com * ca.cos(th))
    turns_with_theta = ca.DM([[0, 1]])
    M, bias = planar_bodies(q, qd, [(p.cart_mass, cart, 0.0, turns_with_theta * 0),
                                    (p.pole_mass, pole, p.pole_inertia, turns_with_theta)], p.gravity)
    return RigidBodySystem(q, qd, M, bias, np.array([[1.0], [0.0]]))


class CartPoleModel(Model):
    def __init__(self, params: CartPoleParams, **settings):
        system = rigid_body_system(params)
        super().__init__("cartpole", system, u_min=-params.u_max, u_max=params.u_max, **settings)
        self.params = params

    def _rebuilt(self, settings: dict) -> "CartPoleModel":
        return CartPoleModel(self.params, **settings)

    def energy(self, x) -> float:
        q, qd = np.asarray(x[:NQ], float), np.asarray(x[NQ:], float)
        p = self.params
        return 0.5 * qd @ self.mass_matrix(q) @ qd - p.pole_mass * p.gravity * p.pole_com * np.cos(q[1])


def make_model(params: CartPoleParams = CartPoleParams(), *, dt: float = 0.01,
               rho: float = 0.0, rho_sep: float = 0.0, integrator: str = "semi_implicit") -> CartPoleModel:
    """The planner's cart-pole (no contact: rho and rho_sep are accepted and have no effect)."""
    return CartPoleModel(params, dt=dt, rho=rho, rho_sep=rho_sep, integrator=integrator)
