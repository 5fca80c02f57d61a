"""The plant: the robot the MPC drives. MujocoPlant (the "real robot", :mod:`ciddp.controller.plant.mujoco`,
its step in C in :mod:`ciddp.controller.plant.native`) and ModelPlant (the planner's own model: the
no-mismatch twin, :mod:`ciddp.controller.plant.twin`), both on :mod:`ciddp.controller.plant.base` (the Plant
interface, its errors and settings, the shared step). This module re-exports their public names and
chooses between the two (:func:`make_plant`).
"""

from __future__ import annotations

from ciddp.controller.plant.base import (KINDS, MAX_VALUE, ContactReading, Kinematics, Plant, PlantDiverged, PlantError,
                                   PlantSettings, Push, plant_robot)
from ciddp.controller.plant.mujoco import MujocoMap, MujocoPlant, load_mjcf, mjcf_path
from ciddp.controller.plant.native import NativeStep
from ciddp.controller.plant.twin import ModelPlant
from ciddp.planner.robot import Robot

__all__ = ["KINDS", "MAX_VALUE", "ContactReading", "Kinematics", "ModelPlant", "MujocoMap", "MujocoPlant",
           "NativeStep", "Plant", "PlantDiverged", "PlantError", "PlantSettings", "Push", "load_mjcf", "make_plant",
           "mjcf_path", "plant_robot"]


def make_plant(robot: Robot, settings: PlantSettings = PlantSettings(), seed: int = 0, *,
               native: bool = True) -> Plant:
    """The plant settings.kind names: "mujoco" (MujocoPlant) or "model" (ModelPlant).

    native: MujocoPlant's step in C (the same numbers as its Python step, False)."""
    if settings.kind == "mujoco":
        return MujocoPlant(robot, settings, seed, native=native)
    if settings.kind == "model":
        return ModelPlant(robot, settings, seed)
    raise ValueError(f"plant.kind: expected one of {', '.join(KINDS)}, got {settings.kind!r}")
