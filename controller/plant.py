"""The plant: the robot the MPC drives. MujocoPlant (the "real robot") and
ModelPlant (the planner's own model: the no-mismatch twin)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Push:
    """An impulse (N s) on the base at a time (s)."""

    time: float
    impulse: tuple[float, float]  # (x, z)


@dataclass(frozen=True)
class PlantSettings:
    """Scenario table: [plant]. Every perturbation is seeded by the scenario's seed."""

    kind: str = "mujoco"                        # "mujoco" | "model"
    dt: float = 0.001                           # s, plant step
    mjcf: str | None = None                     # path; None: mjcf/<robot>.xml
    actuator_noise: tuple[float, ...] | None = None  # uniform +-a per actuator (N m or N); None: none
    mass_scale: float = 1.0                     # scales the base mass
    friction: float | None = None               # foot-ground mu; None: the robot's table
    latency_steps: int = 0                      # control applied k plant steps late
    pushes: tuple[Push, ...] = field(default_factory=tuple)
