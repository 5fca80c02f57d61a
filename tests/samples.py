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
    """A planar robot's parameter table plus its MJCF's body numbers (the robot's masses live there alone):
    ``<body>_mass`` and ``<body>_inertia`` (about y, at the COM) of every body, and the MJCF's gravity."""
    import dataclasses
    from types import SimpleNamespace

    tree = robot.planar_tree
    fields = dataclasses.asdict(robot.params)
    for body in tree.bodies:
        fields[f"{body.name}_mass"] = body.mass
        fields[f"{body.name}_inertia"] = body.inertia[1][1]
    fields["gravity"] = -tree.gravity[2]
    return SimpleNamespace(**fields)
