"""The controls that hold a robot still on its contacts: the planner's first guess.

Statics at qd = 0 with no friction force: B u + J_n^T f_n = g(q), where g = c(q, 0)
(gravity and springs), J_n the K contacts' normal rows and f_n >= 0 their forces.
The unactuated rows (a floating base's) fix f_n: for a planar biped two equations
in two forces, for a 3-D quadruped three (z, pitch, roll) in four, whose least-norm
solution spreads the weight evenly where the posture is symmetric. The actuated
rows then give u.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

NO_ROW = 1e-12          # a base row with no normal component (x, y, yaw): no equation for f_n
HELD_RESIDUAL = 1e-9    # N (N m): what the normal forces may leave of the base's gravity rows


def standing_control(robot) -> np.ndarray:
    """Joint torques (nu,) that hold ``robot.standing`` at rest on its contacts, with no friction force.

    Raises ValueError when the posture needs friction (or a pull) to be held."""
    from ciddp.planner.model import rigid_body_system

    system = rigid_body_system(robot)
    q = np.asarray(robot.standing[:robot.nq], float)
    gravity = np.asarray(ca.Function("g", [system.q, system.qd], [system.bias])(q, np.zeros(robot.nq))).ravel()
    J = np.asarray(ca.Function("J", [system.q], [system.contact.jacobian])(q))
    normal_rows = J[0::system.contact.dim]                                      # K x nq
    B = robot.actuation()
    unactuated = np.flatnonzero(~B.any(axis=1))
    rows = [i for i in unactuated if np.abs(normal_rows[:, i]).max() > NO_ROW]
    A = normal_rows[:, rows].T
    f_n = np.linalg.solve(A, gravity[rows]) if A.shape[0] == A.shape[1] else np.linalg.lstsq(A, gravity[rows], rcond=None)[0]
    residual = normal_rows.T @ f_n - gravity
    if np.abs(residual[unactuated]).max() > HELD_RESIDUAL or (f_n < 0).any():
        raise ValueError(f"robot {robot.name!r}: the standing posture cannot be held on its contacts "
                         f"without friction forces")
    return np.linalg.lstsq(B, -residual, rcond=None)[0]
