"""ModelPlant, the no-mismatch twin: the planner's own hard-contact model stepped at the plant rate."""

from __future__ import annotations

import numpy as np

from ciddp.controller.plant.base import ContactReading, PlantBase, PlantSettings, plant_robot
from ciddp.planner.compiled import FastCall
from ciddp.planner.robot import Robot


class ModelPlant(PlantBase):
    """The planner's own hard-contact model stepped at the plant rate: no model mismatch
    (apart from the perturbations in the settings, applied to the robot's table)."""

    def __init__(self, robot: Robot, settings: PlantSettings = PlantSettings(), seed: int = 0):
        from ciddp.planner.model import ModelSettings
        self.model = plant_robot(robot, settings).model(ModelSettings(dt=settings.dt))
        super().__init__(robot, settings, seed, self.model.u_min, self.model.u_max)
        # model.impulse() through Python CasADi costs ~100 us; bound buffers cost ~1 us.
        self._impulse = FastCall(self.model.impulse_function, [self.nx, self.nu],
                                 [self.dim * self.n_contacts, self.n_contacts])
        self.reset()

    def set_state(self, x) -> None:
        """Set the state (no step); the next contact() reads at it with zero control."""
        self._reset_state(self._checked_state(x, "set_state"))

    def state(self) -> np.ndarray:
        return self._x.copy()

    def _reset_state(self, x0: np.ndarray) -> None:
        self._x = x0.copy()
        self._last = (x0.copy(), np.zeros(self.nu))

    def _advance(self, u: np.ndarray, push: np.ndarray | None) -> None:
        x = self._x
        if push is not None:  # velocity jump M^-1 J_base^T p, before this step's contact
            x = x.copy()
            x[self.nq:] += np.linalg.solve(self.model.mass_matrix(x[: self.nq]), self.kinematics.push_map(x[: self.nq]) @ push)
        self._last = (x, u.copy())
        self._x = self.model.step(x, u)

    def contact(self) -> ContactReading:
        """The hard impulse of the last step divided by dt, and the contact heights now."""
        if self.n_contacts == 0:
            return ContactReading(np.zeros((0, self.dim)), np.zeros(0))
        f = self._impulse
        f.inputs[0][:], f.inputs[1][:] = self._last
        lam = f()[0].reshape(self.n_contacts, self.dim)  # (normal, tangential (x[, y])) impulse per contact, N s
        return ContactReading(lam / self.dt, self.kinematics.contact_heights(self._x[: self.nq]))

