"""ciddp: contact-implicit DDP model-predictive control of legged robots, on a MuJoCo plant.

- ``ciddp.planner``: the optimiser, pure maths (numpy + casadi); it knows no plant and no logger.
- ``ciddp.controller``: the closed loop composing planner, plant (MuJoCo) and logger (rerun),
  the scenarios, sweeps, replay and the ``ciddp`` command line.
- ``ciddp.runs`` and ``ciddp.mjcf``: the shipped scenario and sweep files, and the robots' MJCF.

The repository root is this package (see pyproject.toml), so its folders keep their names.
"""

__version__ = "0.2.0"
