"""Test data shared by more than one test file (not a test module itself)."""

import signal


def default_sigint() -> None:
    """A child's preexec_fn for the tests that interrupt it: SIGINT back to its default. A test
    runner started in the background by a shell (``pytest ... &``) inherits SIGINT ignored and
    passes that on, and a Python started with SIGINT ignored never raises KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def assert_one_line_error(code, stderr, *words):
    """A user error as the CLI gives it: exit code 2, one line, no traceback, every word in it."""
    assert code == 2, stderr
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    for word in words:
        assert word in lines[0], lines[0]

# The smallest valid hopper scenario: only the required keys.
MINIMAL_HOPPER = """
robot = "hopper"
duration = 1.0
initial_state = [0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]
[cost]
state = [10, 100, 5, 100, 1, 1, 0.1, 0.1]
control = [1e-2, 1e-4]
[reference]
target = [0.0, 0.6, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]
"""


def mjcf_numbers(robot):
    """A planar robot's numbers, all read from its MJCF's tree (where they live): ``<body>_mass`` and
    ``<body>_inertia`` (about y, at the COM) of every body, ``<site>``: each site's distance from its body's
    origin (a length along the link), ``<joint>_min`` / ``<joint>_max`` (ranges), ``<actuator>_max``
    (limits), ``stand_<joint>`` (the standing state), ``mu`` (the first contact's) and ``gravity``."""
    from types import SimpleNamespace

    import numpy as np

    tree = robot.tree
    fields = {"gravity": -tree.gravity[2]}
    for body in tree.bodies:
        fields[f"{body.name}_mass"] = body.mass
        fields[f"{body.name}_inertia"] = body.inertia[1][1]
    for site in tree.sites:
        fields[site.name] = float(np.linalg.norm(site.pos))
    for joint in robot.joints:
        fields[f"{joint.name}_min"], fields[f"{joint.name}_max"] = joint.lower, joint.upper
    for joint, value in zip(robot.joints, robot.standing):
        fields[f"stand_{joint.name}"] = value
    for actuator in robot.actuators:
        fields[f"{actuator.name}_max"] = actuator.upper
    if robot.contacts:
        fields["mu"] = robot.contacts[0].mu
    return SimpleNamespace(**fields)


def sweep_rows(name: str, tmp_path, seeds: int = 10) -> list[dict]:
    """The rows of the shipped runs/sweeps/<name>.toml on seeds 0..seeds-1 (two local workers), none
    of them an error."""
    import io

    from ciddp.controller import sweep as sw
    from ciddp.controller.scenario import SWEEPS_DIR

    result = sw.run_sweep(str(SWEEPS_DIR / f"{name}.toml"), out=str(tmp_path / name), workers=2, seeds=seeds,
                          stream=io.StringIO())
    rows = sw.RunTable(result.directory / sw.TABLE_NAME).rows()
    assert not any(r["error"] for r in rows)
    return rows
