"""Planner points and contact forces in the world's (x, y, z): what the 3-D view and the video draw.

A planar robot's points are (x, z) in the world's x-z plane (y = 0) and its contact forces
(normal, x); a 3-D robot's points are (x, y, z) and its forces (normal, x, y). Plain numpy, so
that the rerun scene (controller/log/scene.py) and MuJoCo's renderer (controller/render.py)
draw the same arrows.
"""

from __future__ import annotations

import numpy as np

FORCE_ARROW_M_PER_N = 0.005  # a contact force's arrow length in the 3-D view and the video


def world_points(points: np.ndarray) -> np.ndarray:
    """Planar (..., 2) points (x, z) in the world's x-z plane (y = 0): (..., 3); 3-D points as they are."""
    if points.shape[-1] == 3:
        return points
    return np.stack([points[..., 0], np.zeros(points.shape[:-1]), points[..., 1]], axis=-1)


def force_vectors(force: np.ndarray) -> np.ndarray:
    """Contact forces (..., K, 2) (normal, x) or (..., K, 3) (normal, x, y) as world (x, y, z) vectors."""
    y = force[..., 2] if force.shape[-1] == 3 else np.zeros(force.shape[:-1])
    return np.stack([force[..., 1], y, force[..., 0]], axis=-1)


def contact_points(robot, x: np.ndarray) -> np.ndarray:
    """World positions [T, K, 3] of the robot's contact points for states x[T, nx]."""
    x = np.atleast_2d(x)
    points = robot.points_along(x[:, :robot.nq])
    at = [points[c.point] for c in robot.contacts]
    return world_points(np.stack(at, axis=1)) if at else np.zeros((len(x), 0, 3))
